"""The rollout of any `omnijax.system.System`: `simulate(system, theta, x0, p, settings)`.

The same machinery as the paper's robot (`omnijax.rollout`), for a plant and a controller written
as pure functions: a fixed-step integrator (`SimSettings.integrator`), the continuous mode (the
law inside every integrator stage, z part of the ODE state) and the sampled mode (the command held
over each control period, z stepped by explicit Euler once a period, and where the system has a
`delay` the command of d periods before applied, zero before the first; the queue holds
`SimSettings.max_delay_periods` commands), the grid t_k = k dt,
k = 0..N, recorded inside one `lax.scan` (two-level checkpointed with `SimSettings.checkpoint`),
float32 or float64 (`SimSettings.dtype`; every floating input is cast to it).

Violations are data. At every grid point each constraint's margin is recorded, with its first
violation time. A `freeze` constraint violated, or a non-finite integrator result, freezes the
sample: its state and records are held from then on, and the law is evaluated at the last state
inside the barriers, never beyond, so no NaN reaches an output. The running cost is integrated with
the trapezoid rule over the grid, the held state accruing it after a freeze, as in
`omnijax.records`. `vmap` it over samples (x0, p) at the outermost call; theta is shared.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from jax import lax

from omnijax import integrators as _integrators
from omnijax.barrier import relaxed_log_barrier
from omnijax.records import all_finite, where_tree
from omnijax.scan import scan as _scan
from omnijax.settings import SimSettings
from omnijax.system import System

__all__ = ["SystemSummary", "SystemTrajectory", "cast", "simulate"]


class SystemTrajectory(NamedTuple):
    """A rollout on the grid (N + 1 rows): t (N+1,); x, z, u: the state, the controller's state and
    the command applied over [t_k, t_k+1), each a pytree with a leading axis N + 1; margins: {name:
    (N+1, ...)}. After a freeze every field holds its values at the freeze."""

    t: jnp.ndarray
    x: object
    z: object
    u: object
    margins: dict


class SystemSummary(NamedTuple):
    """One sample's outcome. violated: any constraint violated, or a numerical failure;
    first_violation_time: its first grid time (T where none: read with `violated`); failed: a
    non-finite integrator result (refused and frozen); constraint_violated, constraint_first_time,
    min_margin: {name: ()} per constraint (the smallest entry over the grid); worst_margin: the
    smallest of them all (inf without constraints); cost: the running cost's integral over [0, T];
    barrier: the integral of the relaxed log-barrier of every margin entry, summed (the tuning
    cost's barrier term: `omnijax.barrier.relaxed_log_barrier` at `simulate`'s barrier_delta);
    output_mean, output_peak: {name: ()} of `System.outputs`, their time-mean over [0, T]
    (trapezoid rule) and largest value on the grid (empty without outputs)."""

    violated: jnp.ndarray
    first_violation_time: jnp.ndarray
    failed: jnp.ndarray
    constraint_violated: dict
    constraint_first_time: dict
    min_margin: dict
    worst_margin: jnp.ndarray
    cost: jnp.ndarray
    barrier: jnp.ndarray
    output_mean: dict
    output_peak: dict


class _Acc(NamedTuple):
    violated: dict
    first_time: dict
    min_margin: dict
    failed: jnp.ndarray
    fail_time: jnp.ndarray
    cost: jnp.ndarray
    barrier: jnp.ndarray
    out_sum: dict
    out_peak: dict


def cast(tree, dtype):
    """Every floating leaf of `tree` as an array of `dtype`; others unchanged."""

    def one(a):
        a = jnp.asarray(a)
        return a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a

    return jtu.tree_map(one, tree)


def _margins(system: System, t, x, z, theta, r) -> dict:
    return {c.name: jnp.asarray(c.margin(t, x, z, theta, r)) for c in system.constraints}


def _violated(m: jnp.ndarray) -> jnp.ndarray:
    return ~jnp.all(m >= 0)  # a NaN margin is a violation


def _law_fields(system: System, theta, p, settings: SimSettings):
    """The vector fields of the two modes: continuous (t, (x, z)) -> ((dx, dz), u); sampled: the
    plant's (t, x) -> dx under a held command u."""

    def continuous(t, y):
        x, z = y
        u, dz = system.control(t, system.observe(t, x, p), z, theta, system.r(t))
        return (system.dynamics(t, x, u, p), dz), u

    def plant(u):
        return lambda t, x: system.dynamics(t, x, u, p)

    return continuous, plant


def _advance(system: System, theta, p, settings: SimSettings, dt):
    """The step of the mode: (t, k, the law's state, frozen, the command held, the pending dz/dt,
    r) -> (the proposed next state, the command applied over [t, t + dt), the pending dz/dt)."""
    continuous, plant = _law_fields(system, theta, p, settings)
    s = settings.substeps
    period = dt * s

    delay = None if system.delay is None else jnp.clip(system.delay(p), 0, settings.max_delay_periods)

    def sampled(t, k, law_y, frozen, u_held, dz_pending, queue, r):
        # A command and dz/dt at each period's first point, the command queued where the system
        # has a delay; z takes its Euler step at the period's end.
        x_law, z_law = law_y

        def command():
            u, dz = system.control(t, system.observe(t, x_law, p), z_law, theta, r)
            q = queue
            if q and settings.delay_start == "first_command":  # the queue starts full of the first command
                q = tuple(where_tree(k == 0, u, qi) for qi in q)
            applied, q = _delayed(q, u, delay)
            return applied, dz, q

        u, dz_pending, queue = lax.cond(k % s == 0, command, lambda: (u_held, dz_pending, queue))
        u = where_tree(frozen, u_held, u)
        f = plant(u)
        x_next = _integrators.make(settings.integrator, f)(t, x_law, dt, f(t, x_law))
        z_next = where_tree((k + 1) % s == 0, jtu.tree_map(lambda a, b: a + period * b, z_law, dz_pending), z_law)
        return (x_next, z_next), u, dz_pending, queue

    def continuous_step(t, k, law_y, frozen, u_held, dz_pending, queue, r):
        dy, u = continuous(t, law_y)
        step = _integrators.make(settings.integrator, lambda tt, yy: continuous(tt, yy)[0])
        return step(t, law_y, dt, dy), where_tree(frozen, u_held, u), dz_pending, queue

    return sampled if settings.mode == "sampled" else continuous_step


def _delayed(queue: tuple, command, delay):
    """(the command applied now, the queue after this period): queue holds the commands of the
    last D periods, newest first (zeros before the first); the one applied is that of `delay`
    periods ago (this period's for 0). No queue (D = 0, or no delay): the command itself."""
    if not queue:
        return command, queue
    applied = command
    for j, q in enumerate(queue, start=1):
        applied = where_tree(delay == j, q, applied)
    return applied, (command, *queue[:-1])


def _book(acc: _Acc, m: dict, now: dict, t, cost, weight, delta) -> _Acc:
    """The accumulator after one grid point: each constraint's verdict, first time and smallest
    margin (NaN counts as -inf), and the cost's and the barrier's increments."""
    barrier = sum((jnp.sum(relaxed_log_barrier(v, delta)) for v in m.values()), jnp.zeros((), weight.dtype))
    return acc._replace(
        violated={key: acc.violated[key] | now[key] for key in m},
        first_time={key: jnp.where(now[key] & ~acc.violated[key], t, acc.first_time[key]) for key in m},
        min_margin={
            key: jnp.minimum(acc.min_margin[key], jnp.min(jnp.where(jnp.isnan(v), -jnp.inf, v))) for key, v in m.items()
        },
        cost=acc.cost + cost,
        barrier=acc.barrier + weight * jnp.where(jnp.isfinite(barrier), barrier, 0.0),
    )


def _book_outputs(acc: _Acc, o: dict, weight) -> _Acc:
    """The accumulator after one grid point's outputs: their trapezoid sums and their peaks;
    weight None: the first accumulator, of the outputs' names (o their shapes)."""
    dtype = acc.cost.dtype
    if weight is None:
        return acc._replace(
            out_sum=dict.fromkeys(o, jnp.zeros((), dtype)), out_peak=dict.fromkeys(o, jnp.asarray(-jnp.inf, dtype))
        )
    o = {key: jnp.asarray(v, dtype) for key, v in o.items()}
    return acc._replace(
        out_sum={key: acc.out_sum[key] + weight * v for key, v in o.items()},
        out_peak={key: jnp.maximum(acc.out_peak[key], v) for key, v in o.items()},
    )


def _first_acc(system: System, T, outputs) -> _Acc:
    """The accumulator before the first grid point; outputs: the shapes of `System.outputs`."""
    names = [c.name for c in system.constraints]
    false, zero = jnp.zeros((), bool), jnp.zeros((), T.dtype)
    acc = _Acc(
        violated=dict.fromkeys(names, false),
        first_time=dict.fromkeys(names, T),
        min_margin=dict.fromkeys(names, jnp.asarray(jnp.inf, T.dtype)),
        failed=false,
        fail_time=T,
        cost=zero,
        barrier=zero,
        out_sum={},
        out_peak={},
    )
    return acc if outputs is None else _book_outputs(acc, outputs, None)


def _loop(system: System, theta, x0, p, settings: SimSettings, save: bool, delta: float):
    dtype = jnp.dtype(settings.dtype)
    n = settings.n_steps
    dt = jnp.asarray(settings.dt, dtype)
    T = jnp.asarray(n * settings.dt, dtype)
    grid = jnp.concatenate([jnp.arange(n, dtype=dtype) * dt, T[None]])
    advance = _advance(system, theta, p, settings, dt)
    t0 = jnp.zeros((), dtype)
    r0 = system.r(t0)
    z0 = cast(system.init(theta, system.observe(t0, x0, p), r0), dtype)
    u0, dz0 = system.control(t0, system.observe(t0, x0, p), z0, theta, r0)
    y0 = (x0, z0)
    acc0 = _first_acc(
        system, T, None if system.outputs is None else jax.eval_shape(system.outputs, t0, x0, u0, z0, theta, r0)
    )
    false = jnp.zeros((), bool)
    freeze = tuple(c.name for c in system.constraints if c.freeze)
    # carry: the proposed state, the recorded state, the law's state (inside the barriers), frozen,
    # the command applied, sampled mode's pending dz/dt, the delayed commands (newest first, zeros
    # before the first), the accumulator
    depth = settings.max_delay_periods if system.delay is not None and settings.mode == "sampled" else 0
    queue0 = (jtu.tree_map(jnp.zeros_like, u0),) * depth
    carry0 = (y0, y0, y0, false, u0, jtu.tree_map(jnp.zeros_like, dz0), queue0, acc0)

    def body(carry, tk):
        t, k = tk
        proposed, held, inside, frozen, u_held, dz_pending, queue, acc = carry
        ok = all_finite(proposed)
        fail = ~frozen & ~ok
        acc = acc._replace(failed=acc.failed | fail, fail_time=jnp.where(fail & ~acc.failed, t, acc.fail_time))
        y = where_tree(frozen | ~ok, held, proposed)
        r = system.r(t)
        m = _margins(system, t, y[0], y[1], theta, r)
        now = {key: _violated(v) for key, v in m.items()}
        crossed = ~frozen & functools.reduce(jnp.logical_or, [now[key] for key in freeze], false)
        frozen = frozen | ~ok | crossed
        law_y = where_tree(frozen, inside, y)  # the law never sees a state beyond a barrier
        proposal, u, dz_pending, queue = advance(t, k, law_y, frozen, u_held, dz_pending, queue, r)
        weight = jnp.where((k == 0) | (k == n), 0.5 * dt, dt)
        c = jnp.asarray(system.cost(t, y[0], u, y[1], r), dtype)
        acc = _book(acc, m, now, t, weight * jnp.where(jnp.isfinite(c), c, 0.0), weight, delta)
        if system.outputs is not None:
            acc = _book_outputs(acc, system.outputs(t, y[0], u, y[1], theta, r), weight)
        inside = where_tree(frozen, inside, y)
        out = (t, y[0], y[1], u, m) if save else None
        return (proposal, y, inside, frozen, u, dz_pending, queue, acc), out

    ks = jnp.arange(n + 1, dtype=jnp.int32)
    (_, _, _, _, _, _, _, acc), ys = _scan(body, carry0, (grid, ks), settings)
    return acc, ys, T


def _summarise(acc: _Acc, T) -> SystemSummary:
    false = jnp.zeros((), bool)
    any_violated = functools.reduce(jnp.logical_or, acc.violated.values(), false)
    first = functools.reduce(jnp.minimum, acc.first_time.values(), T)
    worst = functools.reduce(jnp.minimum, acc.min_margin.values(), jnp.asarray(jnp.inf, T.dtype))
    return SystemSummary(
        violated=any_violated | acc.failed,
        first_violation_time=jnp.minimum(first, acc.fail_time),
        failed=acc.failed,
        constraint_violated=acc.violated,
        constraint_first_time=acc.first_time,
        min_margin=acc.min_margin,
        worst_margin=worst,
        cost=acc.cost,
        barrier=acc.barrier,
        output_mean={key: v / T for key, v in acc.out_sum.items()},
        output_peak=acc.out_peak,
    )


@functools.partial(jax.jit, static_argnames=("system", "settings", "save_trajectory", "barrier_delta"))
def _simulate(system, theta, x0, p, settings, save_trajectory, barrier_delta):
    acc, ys, T = _loop(system, theta, x0, p, settings, save_trajectory, barrier_delta)
    summary = _summarise(acc, T)
    if not save_trajectory:
        return None, summary
    t, x, z, u, m = ys
    return SystemTrajectory(t=t, x=x, z=z, u=u, margins=m), summary


def simulate(
    system: System,
    theta,
    x0,
    p=(),
    settings: SimSettings = SimSettings(),
    save_trajectory: bool = True,
    barrier_delta: float = 0.05,
):
    """Roll out `system` under parameters theta from state x0 in world p, for one sample.

    Args:
      system: the `omnijax.system.System` (static: hashed by identity).
      theta: {name: array} of the system's params (the tuner's variable).
      x0: the initial state (a pytree of floating arrays); p: the world's parameters (a pytree).
      settings: static `SimSettings` (T, dt, integrator, mode, control_period, dtype, checkpoint,
        unroll; the paper's law and robot fields are not used here).
      save_trajectory: False returns the summary alone (what a large batch wants).
      barrier_delta: the relaxed log-barrier's switch point of `SystemSummary.barrier` (static).

    Returns:
      (trajectory, summary): a `SystemTrajectory` (None if not saved) and a `SystemSummary`.

    Jitted; vmap it over x0 and p, differentiate it with respect to theta, x0 or p. Inputs are not
    checked here (they may be tracers): `omnijax.system.check` checks a system on one sample.
    """
    if not isinstance(settings, SimSettings):
        raise TypeError(f"settings must be a SimSettings, got {type(settings).__name__}")
    if not isinstance(system, System):
        raise TypeError(f"system must be an omnijax.system.System, got {type(system).__name__}")
    dtype = jnp.dtype(settings.dtype)
    if dtype == jnp.float64 and not jax.config.read("jax_enable_x64"):
        raise ValueError("sim.dtype = 'float64' needs 64-bit JAX: jax.config.update('jax_enable_x64', True)")
    theta, x0, p = (cast(a, dtype) for a in (theta, x0, p))
    return _simulate(system, theta, x0, p, settings, bool(save_trajectory), float(barrier_delta))
