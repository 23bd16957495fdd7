"""Monte Carlo, gain tuning and falsification of any `omnijax.system.System`, from Python: each
returns its result as an object (docs/systems.md).

  monte_carlo(system, theta, sample, n)   P(every constraint holds) with Clopper-Pearson and Wilson
                                          intervals, per constraint too, on n samples drawn by
                                          sample(key) -> (x0, p), sharded over `jax.devices()`
  tune(system, sample, ...)               L-BFGS-B on the mean of cost + barrier weight x barrier
                                          over fixed training samples, inside the params' bounds;
                                          verdicts on fresh validation samples before and after
  falsify(system, theta, world, lo, hi)   the worst case over a box: projected gradient descent on
                                          the worst margin of world(v) -> (x0, p), from several
                                          starts

Every entry point checks the system first (`omnijax.system.check`: a ConfigError naming the
function and the shapes), so a bad system fails before anything long runs. A sample whose
rollout fails is data: counted as a violation, and its gradient (non-finite) left out of the
mean, so it never turns its neighbours' gradients into NaN.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from scipy import optimize

from omnijax.barrier import relaxed_log_barrier
from omnijax.schema import ConfigError
from omnijax.settings import SimSettings
from omnijax.system import System, check, default_theta
from omnijax.system_loop import SystemSummary, cast, simulate
from tuning import cluster, optim
from tuning.mc import start as _start
from tuning.mc import stats

__all__ = [
    "FalsifyResult",
    "MonteCarloResult",
    "TuneResult",
    "checked",
    "chunk",
    "draw",
    "falsify",
    "monte_carlo",
    "summaries",
    "tune",
    "verdicts",
]


def draw(sample, n: int, seed: int = 0, start: int = 0):
    """Samples start .. start + n - 1 of sample(key) -> (x0, p), batched (a leading axis n): sample
    i is drawn from `jax.random.fold_in(key(seed), i)`, so it does not depend on n or on chunks."""
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(start, start + n))
    return jax.vmap(sample)(keys)


def _first(tree):
    return jax.tree_util.tree_map(lambda a: a[0], tree)


def _constant(sample, key):
    """sample(key) of a given sample: the check's one sample where the batches are given."""
    return sample


def _sampler(system: System, sample):
    """The scenario distribution: the one given, else the system's own (`System.sample`)."""
    sample = system.sample if sample is None else sample
    if not callable(sample):
        raise ConfigError(
            f"system {system.name}: no scenario distribution: give sample(key) -> (x0, p), or System.sample"
        )
    return sample


def checked(system: System, theta, sample, settings: SimSettings, seed: int):
    """theta (default: the params' defaults) cast to the settings' dtype, once `system` has been
    checked on the first sample of `sample` (`omnijax.system.check`: a ConfigError naming the
    function)."""
    if not isinstance(system, System):
        raise ConfigError(f"system must be an omnijax.system.System, got {type(system).__name__}")
    dtype = jnp.dtype(settings.dtype)
    theta = cast(default_theta(system, dtype) if theta is None else theta, dtype)
    x0, p = cast(draw(sample, 1, seed), dtype)
    check(system, theta, _first(x0), _first(p), dtype)
    m = feasibility(system, theta)
    if m is not None and not np.all(m >= 0):
        k = int(np.argmin(m))
        raise ConfigError(
            f"system {system.name}: theta is not feasible: feasible(theta)[{k}] = {m[k]:.6g} < 0 "
            f"(theta = { {n: np.asarray(v).tolist() for n, v in theta.items()} })"
        )
    return theta


def feasibility(system: System, theta) -> np.ndarray | None:
    """`System.feasible`'s margins at theta, flattened (>= 0: admissible); None without one."""
    if system.feasible is None:
        return None
    return np.atleast_1d(np.asarray(system.feasible(theta), np.float64)).ravel()


def _last_feasible(system: System, start: np.ndarray, end: np.ndarray, unravel, iterations: int = 50) -> np.ndarray:
    """end if feasible; else the last feasible point of the segment from the feasible start to end
    (bisection on the fraction of the way)."""

    def ok(s):
        m = feasibility(system, unravel(jnp.asarray(start + s * (end - start))))
        return m is None or bool(np.all(m >= 0))

    s = _start.largest(ok, 0.0, 1.0, iterations)
    return end if s == 1.0 else start + s * (end - start)


def summaries(system, theta, x0, p, settings, delta=0.05) -> SystemSummary:
    """The batch's summaries, the batch sharded over every device of every process (padded to a
    multiple of their number by repeating its last sample, the padding dropped; every process
    passes the same batch and gets the whole result, `tuning.cluster`)."""
    n = jax.tree_util.tree_leaves(x0)[0].shape[0]
    devices = jax.devices()
    pad = -n % len(devices)
    x0, p = jax.tree_util.tree_map(lambda a: np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]), (x0, p))
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    x0, p = cluster.put((x0, p), jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch")))
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    theta = cluster.put(cast(theta, jnp.dtype(settings.dtype)), replicated)
    s = cluster.fetch(_batched(system, settings, delta)(theta, x0, p))
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], s)


@functools.lru_cache(maxsize=32)
def _batched(system: System, settings: SimSettings, delta: float):
    """The jitted batch of summaries, one per (system, settings, delta): chunks compile once."""
    return jax.jit(
        jax.vmap(lambda theta, x0, p: simulate(system, theta, x0, p, settings, False, delta)[1], (None, 0, 0))
    )


@dataclasses.dataclass
class MonteCarloResult:
    """n samples' verdicts: violations (any constraint or a failure), p_hold (`tuning.mc.stats.
    proportion` of the samples that held: p_hat, clopper_pearson, wilson, one-sided lower bounds),
    per_constraint {name: the same of that constraint alone}, failures (non-finite rollouts),
    summaries (the per-sample `SystemSummary`, NumPy arrays)."""

    n: int
    violations: int
    failures: int
    p_hold: dict
    per_constraint: dict
    summaries: SystemSummary


def monte_carlo(system: System, theta=None, sample=None, n: int = 1000, seed: int = 0,
                settings: SimSettings = SimSettings(), confidence: float = 0.95,
                chunk_size: int = 4096) -> MonteCarloResult:  # fmt: skip
    """P(every constraint holds over [0, T]) of `system` under theta (default: the params'
    defaults) on n samples of sample(key) -> (x0, p) (default: `System.sample`), in chunks of
    chunk_size."""
    if not (isinstance(n, int) and n >= 1) or not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ConfigError(f"n = {n!r} and chunk_size = {chunk_size!r} must be integers >= 1")
    sample = _sampler(system, sample)
    theta = checked(system, theta, sample, settings, seed)
    parts = [chunk(system, theta, sample, start, min(chunk_size, n - start), seed, settings)
             for start in range(0, n, chunk_size)]  # fmt: skip
    return verdicts(jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts), confidence)


def chunk(system: System, theta, sample, start: int, n: int, seed: int, settings: SimSettings) -> SystemSummary:
    """The summaries (NumPy) of samples start .. start + n - 1 of `sample` under a checked theta
    (`checked`): one compiled batch per (system, settings, n), sharded over every device."""
    x0, p = cast(draw(sample, n, seed, start), jnp.dtype(settings.dtype))
    return summaries(system, theta, x0, p, settings)


def verdicts(s: SystemSummary, confidence: float = 0.95) -> MonteCarloResult:
    """The verdicts of a batch of summaries: violations, failures, P(hold) and per constraint."""
    n = int(np.size(s.violated))
    violations = int(np.sum(s.violated))
    per = {k: stats.proportion(n - int(np.sum(v)), n, confidence) for k, v in s.constraint_violated.items()}
    return MonteCarloResult(
        n, violations, int(np.sum(s.failed)), stats.proportion(n - violations, n, confidence), per, s
    )


@dataclasses.dataclass
class TuneResult:
    """theta: the tuned parameters; theta0: the start; train_cost: the training objective at the
    end; validation_before / validation_after: the mean objective on fresh validation samples at
    theta0 and theta; violations_before / violations_after: their violated samples; iterations,
    evaluations: L-BFGS-B's; message: its stopping reason."""

    theta: dict
    theta0: dict
    train_cost: float
    validation_before: float
    validation_after: float
    violations_before: int
    violations_after: int
    iterations: int
    evaluations: int
    message: str


def _bounds(system: System, theta0) -> list:
    """L-BFGS-B's box, per flattened coordinate: each Param's bounds, an open 0 nudged inside."""
    out = []
    for name in sorted(theta0):  # ravel_pytree flattens a dict in sorted key order
        p = system.params[name]
        lo = None if math.isinf(p.lower) else p.lower + 1e-9 * max(1.0, abs(p.lower))
        hi = None if math.isinf(p.upper) else p.upper
        out += [(lo, hi)] * int(np.size(theta0[name]))
    return out


def tune(system: System, sample=None, settings: SimSettings = SimSettings(), theta0=None, n_train: int = 64,
         n_val: int = 256, seed: int = 0, barrier: float = 0.01, barrier_delta: float = 0.05,
         max_iter: int = 100, evaluate=None, batches=None,
         max_evaluations: int | None = None) -> TuneResult:  # fmt: skip
    """Minimise mean(cost + barrier x barrier term) over n_train samples (seed's first), by L-BFGS-B
    with exact reverse-mode gradients, inside the params' bounds and `System.feasible`'s set (its
    margins' relaxed log-barrier joins the barrier term; where L-BFGS-B still ends outside, the
    result is the last feasible point on the way from theta0 to it); judge theta0 and the result on
    n_val fresh samples (the ones after them). sample: default `System.sample`. evaluate(fun, x)
    -> (value, gradient), where given, stands between L-BFGS-B and the objective fun (a log that a
    resumed run replays: `tuning.system_commands`). batches: (train, val), each a batched (x0, p),
    instead of drawing them (sample unused; another tool's samples). max_evaluations: L-BFGS-B's
    limit on objective evaluations (a budget), besides max_iter."""
    sample = _sampler(system, sample if batches is None else functools.partial(_constant, _first(batches[0])))
    for name, v in (("n_train", n_train), ("n_val", n_val), ("max_iter", max_iter)):
        if not (isinstance(v, int) and v >= 1):
            raise ConfigError(f"{name} = {v!r} must be an integer >= 1")
    if not (math.isfinite(barrier) and barrier >= 0):
        raise ConfigError(f"barrier = {barrier!r} must be a finite number >= 0")
    theta0 = checked(system, theta0, sample, settings, seed)
    dtype = jnp.dtype(settings.dtype)
    if batches is None:
        train, val = cast(draw(sample, n_train, seed), dtype), cast(draw(sample, n_val, seed, n_train), dtype)
    else:
        train, val = (cast(b, dtype) for b in batches)
    flat0, unravel = ravel_pytree(theta0)

    def per_sample(flat, x0, p):
        theta = unravel(flat)
        s = simulate(system, theta, x0, p, settings, False, barrier_delta)[1]
        steer = 0.0 if system.feasible is None else jnp.sum(relaxed_log_barrier(system.feasible(theta), barrier_delta))
        return s.cost + barrier * (s.barrier + steer)

    @jax.jit
    def value_and_grad(flat, batch):
        v, g = jax.vmap(jax.value_and_grad(per_sample), in_axes=(None, 0, 0))(flat, *batch)
        ok = jnp.isfinite(v) & jnp.all(jnp.isfinite(g), axis=1)  # a failed sample is left out
        count = jnp.maximum(jnp.sum(ok).astype(v.dtype), 1.0)
        return jnp.sum(jnp.where(ok, v, 0.0)) / count, jnp.sum(jnp.where(ok[:, None], g, 0.0), axis=0) / count

    def judge(flat):
        s = summaries(system, unravel(jnp.asarray(flat, dtype)), val[0], val[1], settings, barrier_delta)
        return float(np.mean(s.cost + barrier * s.barrier)), int(np.sum(s.violated))

    def fun(x):
        v, g = value_and_grad(jnp.asarray(x, dtype), train)
        return float(v), np.asarray(g, np.float64)

    before = judge(flat0)
    objective = fun if evaluate is None else (lambda x: evaluate(fun, x))
    options = {"maxiter": max_iter, **({} if max_evaluations is None else {"maxfun": max_evaluations})}
    res = optimize.minimize(objective, np.asarray(flat0, np.float64), jac=True, method="L-BFGS-B",
                            bounds=_bounds(system, theta0), options=options)  # fmt: skip
    end = _last_feasible(system, np.asarray(flat0, np.float64), res.x, unravel)
    after = judge(end)
    theta = {k: np.asarray(v) for k, v in unravel(jnp.asarray(end, dtype)).items()}
    return TuneResult(theta, {k: np.asarray(v) for k, v in theta0.items()}, float(res.fun), before[0], after[0],
                      before[1], after[1], int(res.nit), int(res.nfev), str(res.message))  # fmt: skip


@dataclasses.dataclass
class FalsifyResult:
    """v: the worst point of the box found; worst_margin: its worst margin (< 0: a counterexample);
    violated: whether it violates; starts: the worst margin each start ended on."""

    v: np.ndarray
    worst_margin: float
    violated: bool
    starts: np.ndarray


def falsify(
    system: System,
    theta,
    world,
    lower,
    upper,
    settings: SimSettings = SimSettings(),
    starts: int = 8,
    steps: int = 100,
    learning_rate: float = 0.05,
    seed: int = 0,
) -> FalsifyResult:
    """Search the box lower <= v <= upper for the v whose world(v) -> (x0, p) gives the smallest
    worst margin: Adam on the worst margin from `starts` uniform points, projected onto the box
    after every step (the step in units of the box's width)."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    if lo.shape != hi.shape or lo.ndim != 1 or not np.all(lo < hi) or not np.all(np.isfinite(lo + hi)):
        raise ConfigError(f"falsify's box needs finite 1-D lower < upper of one shape, got {lo!r} and {hi!r}")
    dtype = jnp.dtype(settings.dtype)
    theta = checked(system, theta, lambda key: world(jnp.asarray((lo + hi) / 2, dtype)), settings, seed)
    width = jnp.asarray(hi - lo, dtype)

    def margin(u):  # u in [0, 1]^d
        x0, p = cast(world(jnp.asarray(lo, dtype) + u * width), dtype)
        return simulate(system, theta, x0, p, settings, False)[1].worst_margin

    opt = optax.adam(learning_rate)

    @jax.jit
    def search(u0):
        def step(carry, _):
            u, state = carry
            g = jax.grad(margin)(u)
            upd, state = optim.update(opt, jnp.where(jnp.isfinite(g), g, 0.0), state, u)
            return (jnp.clip(optax.apply_updates(u, upd), 0.0, 1.0), state), None

        (u, _), _ = jax.lax.scan(step, (u0, opt.init(u0)), None, length=steps)
        return u, margin(u)

    u0 = jax.random.uniform(jax.random.key(seed), (starts, lo.size), dtype)
    us, ms = jax.vmap(search)(u0)
    best = int(jnp.argmin(ms))
    v = lo + np.asarray(us[best]) * (hi - lo)
    return FalsifyResult(v, float(ms[best]), bool(ms[best] < 0), np.asarray(ms))
