"""The closed-loop rollout: plant (4) under the BLF controller (10), (12), rolled out with `lax.scan`.

`simulate` is the one entry point. It runs one scenario; `jax.vmap` it over scenarios at the outermost
call (batch helpers live in `omnijax.batch`). Every time-only quantity -- the reference and its
derivatives -- depends on unbatched inputs, so under `vmap` it is computed once per step for the
whole batch.

Controller modes (`SimSettings.mode`):
  "continuous"  the control law is evaluated inside every integrator stage and d_hat is part of the
                ODE state, as in the paper's analysis;
  "sampled"     the law is evaluated every `control_period` seconds and its torque held (zero-order
                hold) while the plant is integrated in steps of dt; d_hat is updated by the
                controller's own explicit Euler step d_hat += control_period * d_hat', as a digital
                controller would.

Violations are data. At every time point of the grid the state's margins are recorded; a state
outside a barrier (z1 or z2) is flagged, with its time, and the sample is frozen there: its state and
every recorded quantity are held from that point on, so no NaN or inf reaches an output or a
gradient. A non-finite integrator result is refused the same way and counted as a numerical failure.

Layout: inside the time loop every 3-vector is a `omnijax.vec3.Vec3` of three components, so that
under `vmap` the whole step is elementwise work on (N,) arrays (structure of arrays); the outputs
are stacked back into (..., 3) arrays. `_fusion_boundaries` keeps XLA's CPU fusion from copying
each RK stage into all of its consumers. Both are measured by `omnijax bench`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from jax import lax
from jax.typing import ArrayLike

from omnijax import constraints as _constraints
from omnijax import controller as _controller
from omnijax import integrators as _integrators
from omnijax import reference as _reference
from omnijax import robot as _robot
from omnijax import trig as _trig
from omnijax import vec3
from omnijax.constraints import Families, StateBounds
from omnijax.controller import Controller
from omnijax.disturbance import Disturbance
from omnijax.vec3 import Vec3

MODES = ("continuous", "sampled")
DTYPES = ("float64", "float32")


class InitialState(NamedTuple):
    """Initial condition (Sect. 4): pose (3,) [m, m, rad], twist (3,) [m/s, m/s, rad/s], d_hat ()."""

    pose: ArrayLike = (-0.5, 0.2, 0.1)
    twist: ArrayLike = (0.0, 0.0, 0.0)
    d_hat: ArrayLike = 0.2


class Scenario(NamedTuple):
    """Everything the world chooses: the true plant, the disturbance and the initial state."""

    plant: _robot.RobotParams = _robot.RobotParams()
    disturbance: Disturbance = Disturbance()
    initial: InitialState = InitialState()


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """Static settings of a rollout: changing them recompiles, changing any array does not.

    T: horizon [s]; dt: integration step [s], dividing T; integrator: "rk4" | "euler";
    mode: "continuous" | "sampled"; control_period: the controller's period in sampled mode [s], a
    multiple of dt (None: dt); dtype: "float64" | "float32" (every input is cast to it);
    input_matrix: B's first row, "printed" | "symmetric" (see `omnijax.robot.coefficients`);
    law: "blf" (the paper's) | "quadratic" | "no_adaptation" (ablations, see `omnijax.controller`);
    checkpoint: wrap each step in `jax.checkpoint` (reverse-mode memory O(horizon) carries, not
    O(horizon) stage intermediates); unroll: `lax.scan` unroll factor; fusion_boundaries: keep
    XLA's CPU backend from fusing a copy of each RK stage into every consumer of its outputs (see
    `_fusion_boundaries`; no effect on other backends, no effect on results).
    """

    T: float = 45.0
    dt: float = 0.01
    integrator: str = "rk4"
    mode: str = "continuous"
    control_period: float | None = None
    dtype: str = "float64"
    input_matrix: str = "printed"
    law: str = "blf"
    checkpoint: bool = False
    unroll: int = 1
    fusion_boundaries: bool = True

    def __post_init__(self):
        check_settings(self)

    @property
    def n_steps(self) -> int:
        return int(round(self.T / self.dt))

    @property
    def substeps(self) -> int:
        """Plant steps per controller period (1 in continuous mode)."""
        if self.mode == "continuous" or self.control_period is None:
            return 1
        return int(round(self.control_period / self.dt))


def _is_multiple(a: float, b: float) -> bool:
    n = round(a / b)
    return n >= 1 and math.isclose(n * b, a, rel_tol=1e-9, abs_tol=0.0)


def check_settings(s: SimSettings) -> None:
    """Raise ValueError naming the field if a static setting is out of range."""
    for name in ("T", "dt"):
        v = getattr(s, name)
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"sim.{name} = {v!r} must be a finite number > 0")
    if not _is_multiple(s.T, s.dt):
        raise ValueError(f"sim.dt = {s.dt!r} must divide sim.T = {s.T!r} into a whole number of steps")
    if s.integrator not in _integrators.INTEGRATORS:
        raise ValueError(f"sim.integrator = {s.integrator!r} must be one of {_integrators.INTEGRATORS}")
    if s.mode not in MODES:
        raise ValueError(f"sim.mode = {s.mode!r} must be one of {MODES}")
    if s.dtype not in DTYPES:
        raise ValueError(f"sim.dtype = {s.dtype!r} must be one of {DTYPES}")
    if s.law not in _controller.LAWS:
        raise ValueError(f"sim.law = {s.law!r} must be one of {_controller.LAWS}")
    if s.input_matrix not in _robot.INPUT_MATRICES:
        raise ValueError(f"robot.input_matrix = {s.input_matrix!r} must be one of {_robot.INPUT_MATRICES}")
    if s.control_period is not None:
        p = s.control_period
        if not isinstance(p, (int, float)) or not math.isfinite(p) or p <= 0:
            raise ValueError(f"sim.control_period = {p!r} must be a finite number > 0")
        if not _is_multiple(p, s.dt):
            raise ValueError(f"sim.control_period = {p!r} must be a whole multiple of sim.dt = {s.dt!r}")
        if s.mode == "sampled" and not _is_multiple(s.T, p):
            raise ValueError(f"sim.control_period = {p!r} must divide sim.T = {s.T!r}")
    if not isinstance(s.fusion_boundaries, bool):
        raise ValueError(f"sim.fusion_boundaries = {s.fusion_boundaries!r} must be true or false")
    if not isinstance(s.unroll, int) or s.unroll < 1:
        raise ValueError(f"sim.unroll = {s.unroll!r} must be an integer >= 1")


class Trajectory(NamedTuple):
    """A rollout on the grid t_k = k dt, k = 0..N (N + 1 rows, t = 0 included).

    t (N+1,) [s]; pose, twist, z1, z2, alpha1, tau (N+1, 3); dhat (N+1,); margins: `Families`
    of (N+1, 3). tau is the torque applied over [t_k, t_k+1) (after saturation). At a barrier
    violation the state beyond the barrier is recorded with the last torque applied, and every field
    holds those values from then on.
    """

    t: jnp.ndarray
    pose: jnp.ndarray
    twist: jnp.ndarray
    dhat: jnp.ndarray
    z1: jnp.ndarray
    z2: jnp.ndarray
    alpha1: jnp.ndarray
    tau: jnp.ndarray
    margins: Families


class Summary(NamedTuple):
    """Per-sample outcome of a rollout; shapes for one sample.

    violated: () bool, any family violated or a numerical failure.
    first_violation_time: () [s], the first grid time of a violation or failure; T where there is
      none (censored at the horizon, as in survival analysis: read it together with `violated`).
    failed: () bool, the integrator produced a non-finite state (refused and frozen).
    family_violated: `Families` of () bool; family_first_time: `Families` of () [s], T if never.
    min_margin: `Families` of (3,), the smallest margin over the grid per component;
    worst_margin: () the smallest of them all.
    rms_error: (3,) RMS of z1 over the grid; final_error: (3,) |z1(T)|; peak_torque: (3,) max |tau|.
    cost: (K,) the integral over [0, T] (trapezoid rule on the grid) of `simulate`'s running_cost;
      shape (0,) without one. After a barrier violation the held state keeps accruing it.
    """

    violated: jnp.ndarray
    first_violation_time: jnp.ndarray
    failed: jnp.ndarray
    family_violated: Families
    family_first_time: Families
    min_margin: Families
    worst_margin: jnp.ndarray
    rms_error: jnp.ndarray
    final_error: jnp.ndarray
    peak_torque: jnp.ndarray
    cost: jnp.ndarray


class _Obs(NamedTuple):
    """What is recorded at one grid point (internal); vectors are `Vec3`s, dhat shape=()."""

    pose: Vec3
    twist: Vec3
    dhat: jnp.ndarray
    z1: Vec3
    z2: Vec3
    alpha1: Vec3
    tau: Vec3


class _Acc(NamedTuple):
    """Running summary carried through the scan (internal)."""

    violated: Families  # () bool each
    first_time: Families  # () each
    min_margin: Families  # Vec3 each
    failed: jnp.ndarray
    fail_time: jnp.ndarray
    sq_error: Vec3
    peak_torque: Vec3
    last_error: Vec3
    cost: jnp.ndarray  # (K,) the running cost's integral so far (K = 0 without one)


class _Loop(NamedTuple):
    """What every grid point needs besides the state (internal, closed over)."""

    k1: Vec3
    k2: Vec3
    bounds: StateBounds  # of Vec3s
    T: jnp.ndarray
    dt: jnp.ndarray
    running_cost: object  # None, or (record, Barrier, StateBounds) -> (K,)

    def cost_at(self, rec) -> jnp.ndarray:
        """The running cost's integrand at one recorded point."""
        if self.running_cost is None:
            return jnp.zeros((0,), self.dt.dtype)
        return self.running_cost(rec, _controller.Barrier(self.k1, self.k2), self.bounds)


def _where(pred, a, b):
    return jtu.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _all_finite(tree) -> jnp.ndarray:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jtu.tree_leaves(tree)]
    return functools.reduce(jnp.logical_and, leaves)


def _init_acc(obs: _Obs, loop: _Loop) -> _Acc:
    false, t_end = jnp.zeros((), bool), loop.T
    big = vec3.map(lambda z: jnp.full_like(z, jnp.inf), obs.z1)
    zero3 = vec3.map(jnp.zeros_like, obs.z1)
    return _Acc(
        violated=Families(false, false, false, false),
        first_time=Families(t_end, t_end, t_end, t_end),
        min_margin=Families(big, big, big, big),
        failed=false,
        fail_time=t_end,
        sq_error=zero3,
        peak_torque=zero3,
        last_error=zero3,
        cost=jnp.zeros_like(loop.cost_at(obs)),
    )


def _record(loop: _Loop, t, frozen, held: _Obs, obs: _Obs, acc: _Acc):
    """Record one grid point: choose what to record, update the summary, decide freezing.

    Returns (frozen after this point, the recorded `_Obs`, its margins, the updated `_Acc`).

    Every choice between two differentiable values is masked by a flag that is cheap to recompute:
    `frozen` comes in from the loop's carry, and a non-finite value is replaced by its held one
    leaf by leaf. A mask that depended on every recorded leaf at once (all finite?) would make XLA
    recompute the whole vector field inside each of the backward pass's fusions that needs the
    mask (see `_fusion_boundaries`).
    """
    finite = _all_finite(obs)  # a flag of the summary and of freezing only: it masks no value
    rec = jtu.tree_map(lambda h, o: jnp.where(frozen | ~jnp.isfinite(o), h, o), held, obs)
    m = _constraints.margins(rec.z1, rec.z2, rec.pose, rec.twist, loop.k1, loop.k2, loop.bounds)
    now = Families(*(f.min() < 0 for f in m))
    # Beyond a barrier the law is undefined and never applied: keep the last torque applied, so
    # that the recorded torque (and its peak) is one the robot really saw.
    crossed = ~frozen & (now.z1 | now.z2)
    rec = rec._replace(tau=_where(crossed, held.tau, rec.tau))
    newly = Families(*(n & ~v for n, v in zip(now, acc.violated)))
    acc = acc._replace(
        violated=Families(*(n | v for n, v in zip(now, acc.violated))),
        first_time=Families(*(jnp.where(n, t, ft) for n, ft in zip(newly, acc.first_time))),
        min_margin=Families(*(vec3.map(jnp.minimum, a, b) for a, b in zip(acc.min_margin, m))),
        failed=acc.failed | (~frozen & ~finite),
        fail_time=jnp.where(~frozen & ~finite & ~acc.failed, t, acc.fail_time),
        sq_error=acc.sq_error + rec.z1**2,
        peak_torque=vec3.map(jnp.maximum, acc.peak_torque, abs(rec.tau)),
        last_error=abs(rec.z1),
        # Trapezoid rule on the grid: half weights at t = 0 and t = T.
        cost=acc.cost + jnp.where((t == 0) | (t >= loop.T), 0.5 * loop.dt, loop.dt) * loop.cost_at(rec),
    )
    frozen = frozen | ~finite | now.z1 | now.z2
    return frozen, rec, m, acc


def _accept(frozen, held, proposed, acc: _Acc, t):
    """The state at grid time t: the integrator's proposal from the step before, unless the sample
    is frozen or the proposal is non-finite (then the state held, and a failure at t is flagged).

    The check runs at the top of a step, on the proposal carried in from the step before, rather
    than at the end of the step that made it: there the mask would depend on the whole step, and
    XLA would fuse a copy of the step into every consumer of the mask (measured before the fusion
    boundaries: the forward step 8 % slower, the reverse-mode gradient's compile 41 s instead of 32 s).
    """
    ok = _all_finite(proposed)
    fail = ~frozen & ~ok
    acc = acc._replace(failed=acc.failed | fail, fail_time=jnp.where(fail & ~acc.failed, t, acc.fail_time))
    frozen = frozen | ~ok
    return frozen, _where(frozen, held, proposed), acc


def _safe_sqrt(x):
    """sqrt with a finite gradient at 0 (d sqrt(x)/dx = inf there; the double where keeps the
    unused branch's cotangent from turning into 0 * inf = NaN)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _summary(acc: _Acc, n_points: int) -> Summary:
    any_family = functools.reduce(jnp.logical_or, acc.violated)
    first = functools.reduce(jnp.minimum, acc.first_time)
    first = jnp.minimum(first, acc.fail_time)
    worst = functools.reduce(jnp.minimum, (m.min() for m in acc.min_margin))
    summary = Summary(
        violated=any_family | acc.failed,
        first_violation_time=first,
        failed=acc.failed,
        family_violated=acc.violated,
        family_first_time=acc.first_time,
        min_margin=acc.min_margin,
        worst_margin=worst,
        rms_error=vec3.map(_safe_sqrt, acc.sq_error / n_points),
        final_error=acc.last_error,
        peak_torque=acc.peak_torque,
        cost=acc.cost,
    )
    return vec3.stack(summary)


class _State(NamedTuple):
    """The ODE state of the continuous mode: pose, twist and d_hat ()."""

    x1: Vec3
    x2: Vec3
    d_hat: jnp.ndarray


def _fusion_boundaries(settings: SimSettings):
    """The function (t, tree) -> tree that holds `tree` behind a boundary XLA's CPU fusion keeps
    (`SimSettings.fusion_boundaries`; the identity when off or on another backend).

    XLA fuses a cheap elementwise producer into every one of its consumers and recomputes it in
    each. In a vector field whose seven outputs each feed all seven inputs of the next RK stage,
    and whose reverse pass mirrors that, the copies multiply: without boundaries the compiled
    reverse-mode step held 114k HLO lines, took 32 s to compile and ran slower than with them.
    The CPU backend removes `lax.optimization_barrier` before fusion, but keeps a conditional on a
    value it cannot fold: t < inf holds at every grid time, so the other branch never runs.
    Measured by `omnijax bench` (its levers); see the README's Performance section.
    """
    if not settings.fusion_boundaries or jax.default_backend() != "cpu":
        return lambda t, tree: tree

    def boundary(t, tree):
        return lax.cond(t < jnp.inf, lambda v: v, lambda v: jtu.tree_map(jnp.zeros_like, v), tree)

    return boundary


def _reference_at(reference, t, boundary):
    """The reference at time t (unbatched: once per stage for the whole batch), held apart from
    the batched fusions so that they read its nine values instead of recomputing them."""
    return boundary(t, _reference.evaluate(reference, t))


def _closed_loop(controller: Controller, coef_c, coef_p, disturbance, reference, law, boundary):
    """The continuous-mode vector field: (t, state) -> (state', `_Obs` at that state)."""
    gains, barrier, tmax = controller.gains, controller.barrier, controller.torque_max

    def field(t, y: _State):
        ref = _reference_at(reference, t, boundary)
        sin_t, cos_t = _trig.sincos(y.x1[2])
        tau, d_hat_dot, e = _controller.blf_law(
            coef_c, gains, barrier, ref, y.x1, y.x2, y.d_hat, cos_t, sin_t, law
        )
        tau = _controller.saturate(tau, tmax)
        dx1 = _robot.body_to_world(y.x2, cos_t, sin_t)
        dx2 = _robot.acceleration(coef_p, y.x2, tau, disturbance.components(t))
        obs = _Obs(y.x1, y.x2, y.d_hat, e.z1, e.z2, e.alpha1, tau)
        return boundary(t, (_State(dx1, dx2, d_hat_dot), obs))

    return field


def _plant(coef_p, disturbance, boundary):
    """The sampled-mode plant field for a held torque: (t, (x1, x2), tau) -> (x1', x2')."""

    def field(t, y, tau):
        x1, x2 = y
        sin_t, cos_t = _trig.sincos(x1[2])
        dx2 = _robot.acceleration(coef_p, x2, tau, disturbance.components(t))
        return boundary(t, (_robot.body_to_world(x2, cos_t, sin_t), dx2))

    return field


def _scan(body, carry, xs, settings: SimSettings):
    if settings.checkpoint:
        body = jax.checkpoint(body)
    return lax.scan(body, carry, xs, unroll=settings.unroll)


def _zeros_obs(init: "InitialState") -> _Obs:
    """An all-zero record shaped like one sample's, the `held` value before the first record (it
    is recorded only if the initial state itself were non-finite, which validation excludes)."""
    zero = jnp.zeros_like(init.d_hat)
    z3 = Vec3(zero, zero, zero)
    return _Obs(z3, z3, zero, z3, z3, z3, z3)


def _rollout_continuous(controller, scenario, reference, loop, coef_c, coef_p, grid, settings, save):
    field = _closed_loop(
        controller, coef_c, coef_p, scenario.disturbance, reference, settings.law, _fusion_boundaries(settings)
    )
    step = _integrators.make(settings.integrator, lambda t, y: field(t, y)[0])
    init = scenario.initial
    y0 = _State(init.pose, init.twist, init.d_hat)
    held0 = _zeros_obs(init)
    carry0 = (y0, y0, jnp.zeros((), bool), held0, _init_acc(held0, loop))

    def body(carry, t):
        proposed, y, frozen, held, acc = carry
        frozen, y, acc = _accept(frozen, y, proposed, acc, t)
        dy, obs = field(t, y)
        frozen, rec, m, acc = _record(loop, t, frozen, held, obs, acc)
        return (step(t, y, loop.dt, dy), y, frozen, rec, acc), ((rec, m) if save else None)

    # Every grid point t_0 .. t_N = T is recorded inside the one loop (the step taken after the
    # last record is discarded): no copy of the vector field outside it for XLA to compile.
    (_, _, _, _, acc), ys = _scan(body, carry0, grid, settings)
    return acc, ys


def _rollout_sampled(controller, scenario, reference, loop, coef_c, coef_p, grid, settings, save):
    gains, barrier, tmax = controller.gains, controller.barrier, controller.torque_max
    boundary = _fusion_boundaries(settings)
    plant = _plant(coef_p, scenario.disturbance, boundary)
    period = loop.dt * settings.substeps

    def observe(t, y, d_hat, tau):
        x1, x2 = y
        ref = _reference_at(reference, t, boundary)
        sin_t, cos_t = _trig.sincos(x1[2])
        e = _controller.errors(ref, x1, x2, cos_t, sin_t, gains.ka)
        return boundary(t, _Obs(x1, x2, d_hat, e.z1, e.z2, e.alpha1, tau))

    def law(t, y, d_hat):
        x1, x2 = y
        ref = _reference_at(reference, t, boundary)
        sin_t, cos_t = _trig.sincos(x1[2])
        tau, d_hat_dot, _ = _controller.blf_law(
            coef_c, gains, barrier, ref, x1, x2, d_hat, cos_t, sin_t, settings.law
        )
        return boundary(t, (_controller.saturate(tau, tmax), d_hat_dot))

    init = scenario.initial
    y0 = (init.pose, init.twist)
    held0 = _zeros_obs(init)
    carry0 = (y0, y0, init.d_hat, jnp.zeros((), bool), held0, _init_acc(held0, loop))

    def control_period(carry, t_sub):
        proposed, y, d_hat, frozen, held, acc = carry
        frozen, y, acc = _accept(frozen, y, proposed, acc, t_sub[0])
        tau, d_hat_dot = law(t_sub[0], y, d_hat)
        step = _integrators.make(settings.integrator, lambda t, yy: plant(t, yy, tau))

        def substep(c, t):
            proposed, y, frozen, held, acc = c
            frozen, y, acc = _accept(frozen, y, proposed, acc, t)
            obs = observe(t, y, d_hat, tau)
            frozen, rec, m, acc = _record(loop, t, frozen, held, obs, acc)
            return (step(t, y, loop.dt, plant(t, y, tau)), y, frozen, rec, acc), ((rec, m) if save else None)

        (proposed, y, frozen, held, acc), ys = lax.scan(substep, (y, y, frozen, held, acc), t_sub)
        d_hat_next = d_hat + period * d_hat_dot
        ok = jnp.isfinite(d_hat_next)
        d_hat = jnp.where(frozen | ~ok, d_hat, d_hat_next)
        return (proposed, y, d_hat, frozen, held, acc), ys

    t_grid = grid[:-1].reshape(-1, settings.substeps)
    (proposed, y, d_hat, frozen, held, acc), ys = _scan(control_period, carry0, t_grid, settings)
    frozen, y, acc = _accept(frozen, y, proposed, acc, loop.T)
    # The last grid point, t = T, closes the last control period: recorded with the law's torque
    # there, which is never applied.
    tau, _ = law(loop.T, y, d_hat)
    obs = observe(loop.T, y, d_hat, tau)
    _, rec, m, acc = _record(loop, loop.T, frozen, held, obs, acc)
    if save:
        ys = jtu.tree_map(lambda a, b: jnp.concatenate([a.reshape((-1,) + a.shape[2:]), b[None]]), ys, (rec, m))
    return acc, ys


def _as_arrays(tree, dtype):
    """Every number of a (possibly nested) NamedTuple as a jnp array of `dtype`; others untouched."""
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        return type(tree)(*(_as_arrays(v, dtype) for v in tree))
    if isinstance(tree, _reference.Custom):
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
    loop = _Loop(controller.barrier.k1, controller.barrier.k2, bounds, T, dt, running_cost)
    # Hoisted out of the time loop: both models' coefficients and the inverse of the nominal B.
    coef_c = _robot.as_components(_robot.coefficients(controller.model, settings.input_matrix))
    coef_p = _robot.as_components(_robot.coefficients(scenario.plant, settings.input_matrix))
    if settings.law == "no_adaptation":  # d_hat = 0 throughout, as recorded
        scenario = scenario._replace(initial=scenario.initial._replace(d_hat=jnp.zeros((), dtype)))
    run = _rollout_continuous if settings.mode == "continuous" else _rollout_sampled
    acc, ys = run(controller, scenario, reference, loop, coef_c, coef_p, grid, settings, save_trajectory)
    summary = _summary(acc, n + 1)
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
        layout). See `tuning.cost.CostWeights`.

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
    dtype = jnp.dtype(settings.dtype)
    reference = _reference.as_reference(reference)
    controller, scenario, reference, bounds = (
        _as_arrays(x, dtype) for x in (controller, scenario, reference, bounds)
    )
    return _simulate(controller, scenario, reference, bounds, settings, bool(save_trajectory), running_cost)
