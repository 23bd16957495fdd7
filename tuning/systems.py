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
from omnijax.system import System
from omnijax.system_loop import SystemSummary, cast, simulate
from tuning import optim
from tuning.mc import stats
from tuning.system_batch import (
    checked,
    chunk,
    constant_sample,
    draw,
    feasibility,
    first_of,
    last_feasible,
    sampler,
    summaries,
)

__all__ = [
    "Chance",
    "FalsifyResult",
    "MonteCarloResult",
    "TuneResult",
    "checked",
    "chunk",
    "draw",
    "falsify",
    "feasibility",
    "monte_carlo",
    "summaries",
    "tune",
    "verdicts",
]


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
    sample = sampler(system, sample)
    theta = checked(system, theta, sample, settings, seed)
    parts = [chunk(system, theta, sample, start, min(chunk_size, n - start), seed, settings)
             for start in range(0, n, chunk_size)]  # fmt: skip
    return verdicts(jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts), confidence)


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
    evaluations: L-BFGS-B's (summed over the outer iterations of a chance constraint); message: its
    stopping reason; certificate: with a `Chance`, `tuning.tune.chance.certify` of theta and theta0
    on fresh samples (theta is then the first certified of the two, or the tuned one where neither
    is); None without."""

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
    certificate: dict | None = None


@dataclasses.dataclass(frozen=True)
class Chance:
    """A chance constraint for `tune`: minimise the mean cost subject to P(any constraint violated)
    <= max_violation, by an augmented Lagrangian on the CVaR surrogate (margins of at least
    margin_target in the tail; `penalty` is rho's start; `outer_iterations` multiplier updates),
    then certified at `confidence` on n_certify fresh samples (0: the planner's size for zero
    failures); see `tuning.tune.chance`."""

    max_violation: float
    confidence: float = 0.999
    margin_target: float = 0.0
    penalty: float = 10.0
    outer_iterations: int = 5
    n_certify: int = 0

    def __post_init__(self):
        for name in ("max_violation", "confidence"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 < v < 1.0):
                raise ConfigError(f"Chance.{name} = {v!r} must lie in (0, 1)")
        if not (math.isfinite(self.margin_target) and self.margin_target >= 0):
            raise ConfigError(f"Chance.margin_target = {self.margin_target!r} must be a finite number >= 0")
        if not (math.isfinite(self.penalty) and self.penalty > 0):
            raise ConfigError(f"Chance.penalty = {self.penalty!r} must be a finite number > 0")
        for name in ("outer_iterations", "n_certify"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= (1 if name == "outer_iterations" else 0)):
                raise ConfigError(f"Chance.{name} = {v!r} must be an integer >= {int(name == 'outer_iterations')}")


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
         max_evaluations: int | None = None, chance: Chance | None = None) -> TuneResult:  # fmt: skip
    """Minimise mean(cost + barrier x barrier term) over n_train samples (seed's first), by L-BFGS-B
    with exact reverse-mode gradients, inside the params' bounds and `System.feasible`'s set (its
    margins' relaxed log-barrier joins the barrier term; where L-BFGS-B still ends outside, the
    result is the last feasible point on the way from theta0 to it); judge theta0 and the result on
    n_val fresh samples (the ones after them). sample: default `System.sample`. evaluate(fun, x)
    -> (value, gradient), where given, stands between L-BFGS-B and the objective fun (a log that a
    resumed run replays: `tuning.system_commands`). batches: (train, val), each a batched (x0, p),
    instead of drawing them (sample unused; another tool's samples). max_evaluations: L-BFGS-B's
    limit on objective evaluations (a budget), besides max_iter. chance: a `Chance` constraint,
    then certified on the fresh samples after the validation ones (`TuneResult.certificate`)."""
    sample = sampler(system, sample if batches is None else functools.partial(constant_sample, first_of(batches[0])))
    for name, v in (("n_train", n_train), ("n_val", n_val), ("max_iter", max_iter)):
        if not (isinstance(v, int) and v >= 1):
            raise ConfigError(f"{name} = {v!r} must be an integer >= 1")
    if not (math.isfinite(barrier) and barrier >= 0):
        raise ConfigError(f"barrier = {barrier!r} must be a finite number >= 0")
    if chance is not None and not system.constraints:
        raise ConfigError("tune(chance=...) needs a system with constraints: P(violation) of none is 0")
    if chance is not None and batches is not None:
        raise ConfigError("tune(chance=...) certifies on fresh samples of `sample`: it does not take batches")
    theta0 = checked(system, theta0, sample, settings, seed)
    dtype = jnp.dtype(settings.dtype)
    if batches is None:
        train, val = cast(draw(sample, n_train, seed), dtype), cast(draw(sample, n_val, seed, n_train), dtype)
    else:
        train, val = (cast(b, dtype) for b in batches)
    flat0, unravel = ravel_pytree(theta0)
    per_sample = _per_sample(system, settings, unravel, barrier, barrier_delta)

    def judge(flat):
        s = summaries(system, unravel(jnp.asarray(flat, dtype)), val[0], val[1], settings, barrier_delta)
        return float(np.mean(s.cost + barrier * s.barrier)), int(np.sum(s.violated))

    before = judge(flat0)
    options = {"maxiter": max_iter, **({} if max_evaluations is None else {"maxfun": max_evaluations})}
    minimise = functools.partial(_minimise, evaluate=evaluate, bounds=_bounds(system, theta0), options=options)
    x0 = np.asarray(flat0, np.float64)
    if chance is None:
        res = minimise(_mean_objective(per_sample, train, dtype), x0)
        fun, nit, nfev, message = float(res.fun), int(res.nit), int(res.nfev), str(res.message)
    else:
        fun, nit, nfev, message, res = _augmented_lagrangian(per_sample, train, dtype, chance, minimise, x0)
    end = last_feasible(system, x0, res.x, unravel)
    certificate = None
    if chance is not None:  # the tuned point and the start on the same fresh samples; the first certified kept
        first = n_train + n_val if batches is None else 0
        candidates = [("tuned", end), ("initial", x0)]
        certificate = _certify(system, sample, settings, seed, first, chance, unravel, candidates)
        end = x0 if certificate["kept"] == "initial" else end
    after = judge(end)
    theta = {k: np.asarray(v) for k, v in unravel(jnp.asarray(end, dtype)).items()}
    return TuneResult(theta, {k: np.asarray(v) for k, v in theta0.items()}, fun, before[0], after[0],
                      before[1], after[1], nit, nfev, message, certificate)  # fmt: skip


def _per_sample(system: System, settings: SimSettings, unravel, barrier: float, barrier_delta: float):
    """(the tuning objective, the worst margin, violated) of one sample (flat, x0, p)."""

    def per_sample(flat, x0, p):
        theta = unravel(flat)
        s = simulate(system, theta, x0, p, settings, False, barrier_delta)[1]
        steer = 0.0 if system.feasible is None else jnp.sum(relaxed_log_barrier(system.feasible(theta), barrier_delta))
        return s.cost + barrier * (s.barrier + steer), s.worst_margin, s.violated

    return per_sample


def _minimise(fun, x0, evaluate, bounds, options):
    objective = fun if evaluate is None else (lambda x: evaluate(fun, x))
    return optimize.minimize(objective, x0, jac=True, method="L-BFGS-B", bounds=bounds, options=options)


def _mean_objective(per_sample, train, dtype):
    """L-BFGS-B's objective: the mean over the training samples, a failed sample left out."""

    @jax.jit
    def value_and_grad(flat, batch):
        v, g = jax.vmap(jax.value_and_grad(lambda *a: per_sample(*a)[0]), in_axes=(None, 0, 0))(flat, *batch)
        ok = jnp.isfinite(v) & jnp.all(jnp.isfinite(g), axis=1)  # a failed sample is left out
        count = jnp.maximum(jnp.sum(ok).astype(v.dtype), 1.0)
        return jnp.sum(jnp.where(ok, v, 0.0)) / count, jnp.sum(jnp.where(ok[:, None], g, 0.0), axis=0) / count

    def fun(x):
        v, g = value_and_grad(jnp.asarray(x, dtype), train)
        return float(v), np.asarray(g, np.float64)

    return fun


def _augmented_lagrangian(per_sample, train, dtype, chance: Chance, minimise, x0):
    """`tuning.tune.chance`'s augmented Lagrangian on the training samples: (the mean objective at
    the end, iterations, evaluations, message, the last L-BFGS-B result). max_iter and
    max_evaluations bound each of the outer iterations' inner solves."""
    from tuning.tune import chance as _chance

    @jax.jit
    def value_and_grad(flat, batch, multipliers):
        def both(flat, x0, p):
            j, m, violated = per_sample(flat, x0, p)
            out = jnp.stack([j, m])
            return out, (out, violated)

        # (n, 2, P), ((n, 2), (n,)): the objective's and the margin's gradients, their values, violated
        jac, (vals, violated) = jax.vmap(jax.jacrev(both, has_aux=True), in_axes=(None, 0, 0))(flat, *batch)
        finite = jnp.all(jnp.isfinite(vals), axis=1)
        ok = finite & jnp.all(jnp.isfinite(jac), axis=(1, 2))  # a sample's gradient counts where finite
        count = jnp.maximum(jnp.sum(ok).astype(vals.dtype), 1.0)
        margin = _chance.counted_margin(vals[:, 1], violated | ~finite)  # a failed sample: a violation

        def loss(v, m):
            g = _chance.surrogate(m, chance.max_violation, chance.margin_target)
            f = jnp.sum(jnp.where(ok, v, 0.0)) / count
            return f + _chance.lagrangian_term(g, multipliers), (g, f)

        (value, (g, f)), (dv, dm) = jax.value_and_grad(loss, argnums=(0, 1), has_aux=True)(vals[:, 0], margin)
        weights = jnp.where(ok[:, None], jnp.stack([dv, dm], axis=1), 0.0)  # d loss / d (objective, margin)
        grad = jnp.einsum("ik,ikp->p", weights, jnp.where(ok[:, None, None], jac, 0.0))
        return value, grad, g, f

    last: dict = {"nit": 0, "nfev": 0}  # summed over the inner solves; the last one's result and objective

    def solve(k, x, multipliers):
        m = jnp.asarray(multipliers, dtype)

        def fun(x):
            v, grad, _, _ = value_and_grad(jnp.asarray(x, dtype), train, m)
            return float(v), np.asarray(grad, np.float64)

        res = minimise(fun, x)
        _, _, g, f = value_and_grad(jnp.asarray(res.x, dtype), train, m)
        last.update(res=res, f=float(f), nit=last["nit"] + int(res.nit), nfev=last["nfev"] + int(res.nfev))
        return res.x, float(g)

    _chance.outer_loop(solve, x0, chance.penalty, chance.outer_iterations)
    res = last["res"]
    return last["f"], last["nit"], last["nfev"], str(res.message), res


def _certify(system, sample, settings, seed, first: int, chance: Chance, unravel, candidates) -> dict:
    """`tuning.tune.chance.certify` of the candidates ((label, flat theta), ...) on the same fresh
    samples first .. first + N - 1 of `sample`."""
    from tuning.tune import chance as _chance

    n = _chance.certificate_size(chance.max_violation, chance.confidence, len(candidates), chance.n_certify)
    dtype = jnp.dtype(settings.dtype)
    x0, p = cast(draw(sample, n, seed, first), dtype)
    outcomes = []
    for label, flat in candidates:
        s = summaries(system, unravel(jnp.asarray(flat, dtype)), x0, p, settings)
        outcomes.append((label, np.asarray(s.violated), np.asarray(s.worst_margin)))
    summary = f"sample(key) of the system, samples {first} .. {first + n - 1} of seed {seed}"
    return _chance.certify(chance.max_violation, chance.confidence, outcomes, {"summary": summary})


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
