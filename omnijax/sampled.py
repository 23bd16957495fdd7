"""The sampled-data loop (`SimSettings.mode = "sampled"`): a digital controller with zero-order hold.

Every `control_period` the law (10) runs once on what the controller measures (the true state, or
with a `Sensing` the measured signals of `omnijax.sensing`), its saturated torque is queued and the
torque of `delay_periods` periods ago is held while the plant is integrated in `substeps` steps of
dt. With `SimSettings.predict_periods = h`, the law runs instead on the state it predicts h periods
ahead (its nominal model, no disturbance, under the commands already queued for those periods) and
on the reference there: for a delay of h periods, its command is computed for the instant it acts.
d_hat is updated by the controller's own explicit Euler step d_hat += control_period * d_hat',
from the same measurement. Every grid point is recorded on the true state (`omnijax.records`).
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.tree_util as jtu
from jax import lax

from omnijax import controller as _controller
from omnijax import fusion as _fusion
from omnijax import integrators as _integrators
from omnijax import records as _records
from omnijax import robot as _robot
from omnijax import scan as _scan
from omnijax import sensing as _sensing
from omnijax import trig as _trig
from omnijax import vec3
from omnijax.records import Record
from omnijax.sensing import Measured

__all__ = ["rollout"]


def _plant(coef, disturbance, boundary):
    """The plant field for a held torque: (t, (x1, x2), tau) -> (x1', x2'), with `coef` the plant's
    coefficients and `disturbance(t)` its disturbance (the predictor: the model's, and none)."""

    def field(t, y, tau):
        x1, x2 = y
        sin_t, cos_t = _trig.sincos(x1[2])
        dx2 = _robot.acceleration(coef, x2, tau, disturbance(t))
        return boundary(t, (_robot.body_to_world(x2, cos_t, sin_t), dx2))

    return field


def _predict(coef_c, settings, period, x1, x2, queue, h: int):
    """The state h control periods ahead: the nominal model (the controller's coefficients, no
    disturbance) integrated from (x1, x2) by `settings.integrator`, one step of `period` per period,
    under the commands that a delay of h periods applies in them: the queued commands of h, h - 1,
    ..., 1 periods ago (`queue` newest first)."""
    model = _plant(coef_c, lambda t: 0.0, lambda t, dy: dy)
    y = (x1, x2)
    for j in range(h):
        tau = queue[h - 1 - j]
        step = _integrators.make(settings.integrator, lambda t, yy, tau=tau: model(t, yy, tau))
        y = step(0.0, y, period, model(0.0, y, tau))
    return vec3.of(y[0]), vec3.of(y[1])


def _law(controller, scenario, reference, coef_c, settings, period, boundary, save):
    """(t, k, y, d_hat, queue) -> ((torque applied, d_hat', tau_h, `Measured` or None), queue).

    The `Measured` record only where a trajectory is saved (`save`): carried through every grid
    point's bookkeeping, it would cost a summary-only batch what its nine values cost to hold."""
    gains, barrier, tmax = controller.gains, controller.barrier, controller.torque_max
    sensing = scenario.sensing
    key = None if sensing is None else _sensing.base_key(sensing)

    def law(t, k, y, d_hat, queue):
        x1, x2 = y
        if sensing is not None:
            x1, x2 = _sensing.measure(sensing, key, k, x1, x2, period, scenario.plant, controller.model)
        # What the law sees, held apart: XLA compiles the law alike whether it reads the state or a
        # measurement of it (x + 0 n included), so zero noise is bitwise the true state's loop.
        x1, x2 = lax.optimization_barrier((vec3.of(x1), vec3.of(x2)))
        seen = x1, x2
        h, t_law = settings.predict_periods, t
        if h:  # the law runs on the state and the reference of the instant its command will act
            x1, x2 = _predict(coef_c, settings, period, x1, x2, queue, h)
            t_law = t + h * period
        ref = _fusion.reference_at(reference, t_law, boundary)
        sin_t, cos_t = _trig.sincos(x1[2])
        tau, d_hat_dot, _, tau_h = _controller.blf_law(
            coef_c, gains, barrier, ref, x1, x2, d_hat, cos_t, sin_t, settings.law
        )
        command = _controller.saturate(tau, tmax)
        measured = Measured(*seen, command) if sensing is not None and save else None
        out = boundary(t, (command, d_hat_dot, tau_h, measured))
        if not queue:
            return out, queue
        if settings.delay_start == "first_command":  # the queue starts full of the first command
            queue = tuple(vec3.map(lambda a, c: jnp.where(k == 0, c, a), held, out[0]) for held in queue)
        applied, queue = _sensing.delayed(queue, out[0], jnp.clip(sensing.delay_periods, 0, len(queue)))
        return (applied,) + out[1:], queue

    return law


def rollout(controller, scenario, reference, loop, coef_c, coef_p, grid, settings, save):
    """The sampled-mode rollout: (the final `Accumulator`, the recorded (Record, margins) or None)."""
    boundary = _fusion.boundaries(settings)
    plant = _plant(coef_p, scenario.disturbance.components, boundary)
    period = loop.dt * settings.substeps
    law = _law(controller, scenario, reference, coef_c, settings, period, boundary, save)
    gains = controller.gains

    def observe(t, y, d_hat, held_law):
        x1, x2 = y
        tau, _, tau_h, measured = held_law
        ref = _fusion.reference_at(reference, t, boundary)
        sin_t, cos_t = _trig.sincos(x1[2])
        e = _controller.errors(ref, x1, x2, cos_t, sin_t, gains.ka)
        return boundary(t, Record(x1, x2, d_hat, e.z1, e.z2, e.alpha1, tau, tau_h, measured))

    init = scenario.initial
    y0 = (init.pose, init.twist)
    held0 = _records.empty(init, measured=scenario.sensing is not None and save)
    depth = 0 if scenario.sensing is None else settings.max_delay_periods
    queue0 = (held0.tau,) * depth
    carry0 = (y0, y0, init.d_hat, jnp.zeros((), bool), held0, _records.init_accumulator(held0, loop), queue0)

    def control_period(carry, xs):
        t_sub, k = xs
        proposed, y, d_hat, frozen, held, acc, queue = carry
        frozen, y, acc = _records.accept(frozen, y, proposed, acc, t_sub[0])
        out, queue = law(t_sub[0], k, y, d_hat, queue)
        step = _integrators.make(settings.integrator, lambda t, yy: plant(t, yy, out[0]))

        def substep(c, t):
            proposed, y, frozen, held, acc = c
            frozen, y, acc = _records.accept(frozen, y, proposed, acc, t)
            frozen, rec, m, acc = _records.record(loop, t, frozen, held, observe(t, y, d_hat, out), acc)
            return (step(t, y, loop.dt, plant(t, y, out[0])), y, frozen, rec, acc), ((rec, m) if save else None)

        (proposed, y, frozen, held, acc), ys = lax.scan(substep, (y, y, frozen, held, acc), t_sub)
        d_hat_next = d_hat + period * out[1]
        ok = jnp.isfinite(d_hat_next)
        d_hat = jnp.where(frozen | ~ok, d_hat, d_hat_next)
        return (proposed, y, d_hat, frozen, held, acc, queue), ys

    t_grid = grid[:-1].reshape(-1, settings.substeps)
    periods = jnp.arange(t_grid.shape[0], dtype=jnp.uint32)
    carry, ys = _scan.scan(control_period, carry0, (t_grid, periods), settings)
    proposed, y, d_hat, frozen, held, acc, queue = carry
    frozen, y, acc = _records.accept(frozen, y, proposed, acc, loop.T)
    # The last grid point, t = T, closes the last control period: recorded with the law's torque
    # there (the one the queue would apply next), which is never applied.
    out, _ = law(loop.T, jnp.uint32(t_grid.shape[0]), y, d_hat, queue)
    _, rec, m, acc = _records.record(loop, loop.T, frozen, held, observe(loop.T, y, d_hat, out), acc)
    if save:
        ys = jtu.tree_map(lambda a, b: jnp.concatenate([a.reshape((-1,) + a.shape[2:]), b[None]]), ys, (rec, m))
    return acc, ys
