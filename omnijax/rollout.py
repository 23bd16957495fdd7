"""The closed-loop rollout: plant (4) under the BLF controller (10), (12), rolled out with `lax.scan`.

`simulate` is the one entry point. It runs one scenario; `jax.vmap` it over scenarios at the outermost
call. Every time-only quantity -- the reference and its derivatives -- depends on unbatched inputs, so
under `vmap` it is computed once per step for the whole batch.

Controller modes (`SimSettings.mode`):
  "continuous"  the control law is evaluated inside every integrator stage and d_hat is part of the
                ODE state, as in the paper's analysis;
  "sampled"     the law is evaluated every `control_period` seconds and its torque held (zero-order
                hold) while the plant is integrated in steps of dt; d_hat is updated by the
                controller's own explicit Euler step d_hat += control_period * d_hat', as a digital
                controller would.

Violations are data (`omnijax.records`): a sample that crosses a barrier or produces a non-finite
state is flagged, with its time, and frozen there, so no NaN or inf reaches an output or a gradient.

Layout: inside the time loop every 3-vector is a `omnijax.vec3.Vec3` of three components, so that
under `vmap` the whole step is elementwise work on (N,) arrays (structure of arrays); the outputs
are stacked back into (..., 3) arrays. `omnijax.fusion` keeps XLA's CPU fusion from copying each RK
stage into all of its consumers (multi-output fusion, or fusion boundaries where it is off). Both
are measured by `python -m benchmarks`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from omnijax import controller as _controller
from omnijax import fusion as _fusion
from omnijax import integrators as _integrators
from omnijax import records as _records
from omnijax import reference as _reference
from omnijax import robot as _robot
from omnijax import sampled as _sampled
from omnijax import trig as _trig
from omnijax import vec3
from omnijax.constraints import StateBounds
from omnijax.controller import Controller
from omnijax.records import Record, Summary, Trajectory
from omnijax.scan import scan as _scan
from omnijax.scan import segments
from omnijax.scenario import InitialState, Scenario
from omnijax.sensing import Sensing
from omnijax.settings import SimSettings
from omnijax.vec3 import Vec3

__all__ = ["InitialState", "Scenario", "SimSettings", "Summary", "Trajectory", "as_arrays", "segments", "simulate"]


class _State(NamedTuple):
    """The ODE state of the continuous mode: pose, twist and d_hat ()."""

    x1: Vec3
    x2: Vec3
    d_hat: jnp.ndarray


def _closed_loop(controller: Controller, coef_c, coef_p, disturbance, reference, law, boundary):
    """The continuous-mode vector field: (t, state) -> (state', `_Obs` at that state)."""
    gains, barrier, tmax = controller.gains, controller.barrier, controller.torque_max

    def field(t, y: _State):
        ref = _fusion.reference_at(reference, t, boundary)
        sin_t, cos_t = _trig.sincos(y.x1[2])
        tau, d_hat_dot, e, tau_h = _controller.blf_law(
            coef_c, gains, barrier, ref, y.x1, y.x2, y.d_hat, cos_t, sin_t, law
        )
        tau = _controller.saturate(tau, tmax)
        dx1 = _robot.body_to_world(y.x2, cos_t, sin_t)
        dx2 = _robot.acceleration(coef_p, y.x2, tau, disturbance.components(t))
        obs = Record(y.x1, y.x2, y.d_hat, e.z1, e.z2, e.alpha1, tau, tau_h)
        return boundary(t, (_State(dx1, dx2, d_hat_dot), obs))

    return field


def _rollout_continuous(controller, scenario, reference, loop, coef_c, coef_p, grid, settings, save):
    field = _closed_loop(
        controller, coef_c, coef_p, scenario.disturbance, reference, settings.law, _fusion.boundaries(settings)
    )
    step = _integrators.make(settings.integrator, lambda t, y: field(t, y)[0])
    init = scenario.initial
    y0 = _State(init.pose, init.twist, init.d_hat)
    held0 = _records.empty(init)
    carry0 = (y0, y0, jnp.zeros((), bool), held0, _records.init_accumulator(held0, loop))

    def body(carry, t):
        proposed, y, frozen, held, acc = carry
        frozen, y, acc = _records.accept(frozen, y, proposed, acc, t)
        dy, obs = field(t, y)
        frozen, rec, m, acc = _records.record(loop, t, frozen, held, obs, acc)
        return (step(t, y, loop.dt, dy), y, frozen, rec, acc), ((rec, m) if save else None)

    # Every grid point t_0 .. t_N = T is recorded inside the one loop (the step taken after the
    # last record is discarded): no copy of the vector field outside it for XLA to compile.
    (_, _, _, _, acc), ys = _scan(body, carry0, grid, settings)
    return acc, ys


def as_arrays(tree, dtype):
    """Every number of a (possibly nested) NamedTuple as a jnp array of `dtype`; others untouched.

    What `simulate` does to its inputs; call it once on inputs that are reused (a batch's shared
    controller, a Monte Carlo run's nominal scenario) so that they are arrays of the run's dtype.
    """
    if isinstance(tree, Sensing):
        return tree.as_arrays(dtype)
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        return type(tree)(*(as_arrays(v, dtype) for v in tree))
    if tree is None or isinstance(tree, _reference.Custom):
        return tree
    return jnp.asarray(tree, dtype=dtype)


@functools.partial(jax.jit, static_argnames=("settings", "save_trajectory", "running_cost"))
def _simulate(controller, scenario, reference, bounds, settings, save_trajectory, running_cost):
    dtype = jnp.dtype(settings.dtype)
    n = settings.n_steps
    dt = jnp.asarray(settings.dt, dtype)
    T = jnp.asarray(n * settings.dt, dtype)
    grid = jnp.concatenate([jnp.arange(n, dtype=dtype) * dt, T[None]])  # t_0 .. t_N = T
    # Every 3-vector as three components from here on (see `omnijax.vec3`): under vmap each is a
    # contiguous (N,) array, and the time loop never slices or stacks a batched (N, 3) one.
    controller, scenario, bounds = vec3.split((controller, scenario, bounds))
    loop = _records.Grid(controller.barrier.k1, controller.barrier.k2, bounds, T, dt, running_cost)
    # Hoisted out of the time loop: both models' coefficients and the inverse of the nominal B.
    coef_c = _robot.as_components(_robot.coefficients(controller.model, settings.input_matrix))
    coef_p = _robot.as_components(_robot.coefficients(scenario.plant, settings.input_matrix))
    if settings.law == "no_adaptation":  # d_hat = 0 throughout, as recorded
        scenario = scenario._replace(initial=scenario.initial._replace(d_hat=jnp.zeros((), dtype)))
    run = _rollout_continuous if settings.mode == "continuous" else _sampled.rollout
    acc, ys = run(controller, scenario, reference, loop, coef_c, coef_p, grid, settings, save_trajectory)
    summary = _records.summarise(acc, n + 1)
    if not save_trajectory:
        return None, summary
    (rec, m) = vec3.stack(ys)
    traj = Trajectory(
        t=grid,
        pose=rec.pose,
        twist=rec.twist,
        dhat=rec.dhat,
        z1=rec.z1,
        z2=rec.z2,
        alpha1=rec.alpha1,
        tau=rec.tau,
        margins=m,
        tau_barrier=rec.tau_barrier,
        measured=rec.measured,
    )
    return traj, summary


def simulate(
    controller: Controller = Controller(),
    scenario: Scenario = Scenario(),
    reference=_reference.FigureEight(),
    bounds: StateBounds = StateBounds(),
    settings: SimSettings = SimSettings(),
    save_trajectory: bool = True,
    running_cost=None,
):
    """Roll out the closed loop of the seed paper for one scenario.

    Args:
      controller: the nominal model, gains, barrier widths and torque limit (`Controller`).
      scenario: the true plant, the disturbance and the initial state (`Scenario`).
      reference: a reference pytree with a `pose(t)` method (`FigureEight`, `Circle`, `SetPoint`),
        or any pure function t -> (x_d, y_d, theta_d).
      bounds: the full-state constraints (`StateBounds`); inf components are not checked.
      settings: static `SimSettings`.
      save_trajectory: False returns the summary alone, without materialising any trajectory
        (static; what a large batch wants).
      running_cost: None, or a hashable callable (record, barrier, bounds) -> (K,) integrated over
        the horizon into `Summary.cost` without materialising the trajectory (static). record has
        the `Trajectory` fields pose, twist, dhat, z1, z2, alpha1, tau at one time point, each a
        `omnijax.vec3.Vec3` (dhat shape ()); barrier and bounds hold `Vec3`s too. Write it with
        `Vec3` arithmetic and `vec3.map` (or `v.array()` for a (3,) array, which costs the fast
        layout). See `tuning.tune.cost.CostWeights`.

    Returns:
      (trajectory, summary): a `Trajectory` (None if not saved) and a `Summary`.

    Every floating input is cast to `settings.dtype`. The function is jitted; it can be vmapped
    over any array argument and differentiated with respect to any floating one. Inputs are not
    value-checked here (they may be tracers): use `omnijax.config` to validate user input first.
    """
    if not isinstance(settings, SimSettings):
        raise TypeError(f"settings must be a SimSettings, got {type(settings).__name__}")
    if settings.dtype == "float64" and not jax.config.read("jax_enable_x64"):
        raise ValueError(
            "sim.dtype = 'float64' needs 64-bit JAX: call jax.config.update('jax_enable_x64', True) "
            "at start-up, or use dtype = 'float32'"
        )
    if getattr(scenario, "sensing", None) is not None and settings.mode != "sampled":
        raise ValueError(
            f"a Scenario with sensing needs sim.mode = 'sampled', not {settings.mode!r}: the controller measures "
            "once a control period"
        )
    if settings.predict_periods and getattr(scenario, "sensing", None) is None:
        raise ValueError(
            f"sensing.predict_periods = {settings.predict_periods}: the predictor needs a Scenario with sensing "
            "(the loop that queues the delayed commands it integrates over)"
        )
    dtype = jnp.dtype(settings.dtype)
    reference = _reference.as_reference(reference)
    controller, scenario, reference, bounds = (as_arrays(x, dtype) for x in (controller, scenario, reference, bounds))
    return _simulate(controller, scenario, reference, bounds, settings, bool(save_trajectory), running_cost)
