"""What a rollout records and how violations are booked: `Trajectory`, `Summary`, and the per-point
bookkeeping that freezes a sample at its first violation.

At every grid point the state's margins are recorded (`record`); a state outside a barrier (z1 or
z2) is flagged with its time and the sample is frozen there: its state and every recorded quantity
are held from then on, so no NaN or inf reaches an output or a gradient. A non-finite integrator
result is refused the same way (`accept`) and counted as a numerical failure. The running summary
(`Accumulator`) becomes the per-sample `Summary` at the end (`summarise`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import jax.tree_util as jtu

from omnijax import constraints as _constraints
from omnijax import vec3
from omnijax.barrier import Barrier
from omnijax.constraints import Families, StateBounds
from omnijax.sensing import Measured
from omnijax.vec3 import Vec3


class Trajectory(NamedTuple):
    """A rollout on the grid t_k = k dt, k = 0..N (N + 1 rows, t = 0 included).

    t (N+1,) [s]; pose, twist, z1, z2, alpha1, tau, tau_barrier (N+1, 3); dhat (N+1,); margins:
    `Families` of (N+1, 3). tau is the torque applied over [t_k, t_k+1) (after saturation);
    tau_barrier the part of the law's torque that its cross term h contributes (`blf_law`), from
    the law's last evaluation. measured: with a `Sensing`, what the controller measured and commanded
    at its last sample (`omnijax.sensing.Measured` of (N+1, 3)); None without one (the law sees the
    true state). At a barrier violation the state beyond the barrier is recorded with the last torque
    applied, and every field holds those values from then on.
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
    tau_barrier: jnp.ndarray | None = None
    measured: Measured | None = None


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
    peak_barrier_torque: (3,) max |tau_barrier| per wheel, the largest torque the barrier's cross
      term asked for: noise near a barrier, amplified by 1 / (k1^2 - z1^2), shows here.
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
    peak_barrier_torque: jnp.ndarray


class Record(NamedTuple):
    """What is recorded at one grid point (internal); vectors are `Vec3`s, dhat shape=(); measured
    is None without a `Sensing`."""

    pose: Vec3
    twist: Vec3
    dhat: jnp.ndarray
    z1: Vec3
    z2: Vec3
    alpha1: Vec3
    tau: Vec3
    tau_barrier: Vec3
    measured: Measured | None = None


_MARGINS = 3 * len(Families._fields)  # the running minimum margins: 3 components of each family


class Accumulator(NamedTuple):
    """Running summary carried through the scan (internal)."""

    violated: Families  # () bool each
    first_time: Families  # () each
    min_margin: jnp.ndarray  # (_MARGINS,): every family's components in one array (one kernel a step)
    failed: jnp.ndarray
    fail_time: jnp.ndarray
    sq_error: Vec3
    peak_torque: Vec3
    last_error: Vec3
    cost: jnp.ndarray  # (K,) the running cost's integral so far (K = 0 without one)
    peak_barrier: Vec3


class Grid(NamedTuple):
    """What every grid point needs besides the state (internal, closed over)."""

    k1: Vec3
    k2: Vec3
    bounds: StateBounds  # of Vec3s
    T: jnp.ndarray
    dt: jnp.ndarray
    running_cost: Callable[[Record, Barrier, StateBounds], jnp.ndarray] | None  # -> (K,)

    def cost_at(self, rec) -> jnp.ndarray:
        """The running cost's integrand at one recorded point."""
        if self.running_cost is None:
            return jnp.zeros((0,), self.dt.dtype)
        return self.running_cost(rec, Barrier(self.k1, self.k2), self.bounds)


def where_tree(pred, a, b):
    return jtu.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def all_finite(tree) -> jnp.ndarray:
    """Whether every number of `tree` is finite, as one fused sum: x * 0 is 0 for a finite x and
    NaN for an infinite or NaN one, so the sum of the zeros is finite exactly when every leaf is
    (no overflow: the terms are all 0). One kernel, where a test per leaf made one each."""
    zeros = [jnp.sum(x * jnp.zeros((), x.dtype)) for x in jtu.tree_leaves(tree)]
    return jnp.isfinite(functools.reduce(jnp.add, zeros))


def empty(init, measured: bool = False) -> Record:
    """An all-zero record shaped like one sample's (with a `Measured` where `measured`), the `held`
    value before the first record (it is recorded only if the initial state itself were non-finite,
    which validation excludes). `init`: the sample's `InitialState`."""
    zero = jnp.zeros_like(init.d_hat)
    z3 = Vec3(zero, zero, zero)
    return Record(z3, z3, zero, z3, z3, z3, z3, z3, Measured(z3, z3, z3) if measured else None)


def init_accumulator(obs: Record, loop: Grid) -> Accumulator:
    false, t_end = jnp.zeros((), bool), loop.T
    big = jnp.full((_MARGINS,), jnp.inf, obs.z1.x.dtype)
    zero3 = vec3.map(jnp.zeros_like, obs.z1)
    return Accumulator(
        violated=Families(false, false, false, false),
        first_time=Families(t_end, t_end, t_end, t_end),
        min_margin=big,
        failed=false,
        fail_time=t_end,
        sq_error=zero3,
        peak_torque=zero3,
        last_error=zero3,
        cost=jnp.zeros_like(loop.cost_at(obs)),
        peak_barrier=zero3,
    )


def record(loop: Grid, t, frozen, held: Record, obs: Record, acc: Accumulator):
    """Record one grid point: choose what to record, update the summary, decide freezing.

    Returns (frozen after this point, the recorded `Record`, its margins, the updated `Accumulator`).

    Every choice between two differentiable values is masked by a flag that is cheap to recompute:
    `frozen` comes in from the loop's carry, and a non-finite value is replaced by its held one
    leaf by leaf. A mask that depended on every recorded leaf at once (all finite?) would make XLA
    recompute the whole vector field inside each of the backward pass's fusions that needs the
    mask (see `omnijax.fusion`).
    """
    finite = all_finite(obs)  # a flag of the summary and of freezing only: it masks no value
    rec = jtu.tree_map(lambda h, o: jnp.where(frozen | ~jnp.isfinite(o), h, o), held, obs)
    m = _constraints.margins(rec.z1, rec.z2, rec.pose, rec.twist, loop.k1, loop.k2, loop.bounds)
    now = Families(*(f.min() < 0 for f in m))
    # Beyond a barrier the law is undefined and never applied: keep the last torque applied, so
    # that the recorded torque (and its peak) is one the robot really saw.
    crossed = ~frozen & (now.z1 | now.z2)
    rec = rec._replace(
        tau=where_tree(crossed, held.tau, rec.tau), tau_barrier=where_tree(crossed, held.tau_barrier, rec.tau_barrier)
    )
    newly = Families(*(n & ~v for n, v in zip(now, acc.violated)))
    acc = acc._replace(
        violated=Families(*(n | v for n, v in zip(now, acc.violated))),
        first_time=Families(*(jnp.where(n, t, ft) for n, ft in zip(newly, acc.first_time))),
        min_margin=jnp.minimum(acc.min_margin, jnp.stack([c for f in m for c in f])),
        failed=acc.failed | (~frozen & ~finite),
        fail_time=jnp.where(~frozen & ~finite & ~acc.failed, t, acc.fail_time),
        sq_error=acc.sq_error + rec.z1**2,
        peak_torque=vec3.map(jnp.maximum, acc.peak_torque, abs(rec.tau)),
        last_error=abs(rec.z1),
        # Trapezoid rule on the grid: half weights at t = 0 and t = T.
        cost=acc.cost + jnp.where((t == 0) | (t >= loop.T), 0.5 * loop.dt, loop.dt) * loop.cost_at(rec),
        peak_barrier=vec3.map(jnp.maximum, acc.peak_barrier, abs(rec.tau_barrier)),
    )
    frozen = frozen | ~finite | now.z1 | now.z2
    return frozen, rec, m, acc


def accept(frozen, held, proposed, acc: Accumulator, t):
    """The state at grid time t: the integrator's proposal from the step before, unless the sample
    is frozen or the proposal is non-finite (then the state held, and a failure at t is flagged).

    The check runs at the top of a step, on the proposal carried in from the step before, rather
    than at the end of the step that made it: there the mask would depend on the whole step, and
    XLA would fuse a copy of the step into every consumer of the mask (measured before the fusion
    boundaries: the forward step 8 % slower, the reverse-mode gradient's compile 41 s instead of 32 s).
    """
    ok = all_finite(proposed)
    fail = ~frozen & ~ok
    acc = acc._replace(failed=acc.failed | fail, fail_time=jnp.where(fail & ~acc.failed, t, acc.fail_time))
    frozen = frozen | ~ok
    return frozen, where_tree(frozen, held, proposed), acc


def safe_sqrt(x):
    """sqrt with a finite gradient at 0 (d sqrt(x)/dx = inf there; the double where keeps the
    unused branch's cotangent from turning into 0 * inf = NaN)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def summarise(acc: Accumulator, n_points: int) -> Summary:
    any_family = functools.reduce(jnp.logical_or, acc.violated)
    first = functools.reduce(jnp.minimum, acc.first_time)
    first = jnp.minimum(first, acc.fail_time)
    worst = jnp.min(acc.min_margin)
    min_margin = Families(*(acc.min_margin[i : i + 3] for i in range(0, _MARGINS, 3)))
    summary = Summary(
        violated=any_family | acc.failed,
        first_violation_time=first,
        failed=acc.failed,
        family_violated=acc.violated,
        family_first_time=acc.first_time,
        min_margin=min_margin,
        worst_margin=worst,
        rms_error=vec3.map(safe_sqrt, acc.sq_error / n_points).array(),
        final_error=acc.last_error.array(),
        peak_torque=acc.peak_torque.array(),
        cost=acc.cost,
        peak_barrier_torque=acc.peak_barrier.array(),
    )
    return vec3.stack(summary)
