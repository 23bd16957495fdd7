"""The tuning methods: each minimises the same objective through the same `Oracle`.

    lbfgs    quasi-Newton (L-BFGS-B of scipy.optimize) on fixed training sets: sample-average
             approximations with common random numbers, so that the line search compares the
             same scenarios at every trial point. The sets grow in stages (n_train, 4 n_train, ...
             up to n_train_max, nested): a small set finds the basin in a few cheap evaluations,
             a larger one removes the small set's bias; a stage ends when L-BFGS-B's relative
             reduction of the loss falls below STAGE_FTOL (the last stage runs until the budget
             or convergence), and the next starts from its end point. The line search runs
             on the host between calls of one compiled value-and-gradient: optax's lbfgs compiles
             the whole line search, the gradient inside it, into one program that took three
             times as long to compile as the gradient alone (docs/tuning.md).
    adam     Adam (optax) on a fresh minibatch of `batch` scenarios at every step, with gradient
             clipping and a cosine schedule over the steps the budget buys.
    cma      CMA-ES (Hansen's `cma`, the reference implementation) with `population` candidates
             per generation, all scored on the generation's minibatch in one vmapped call, from a
             step size `sigma` in the parameter space (one number, or one per coordinate:
             `Tuner.sigmas`, given to `cma` as sigma0 times CMA_stds; "auto": chosen by a short
             pilot scored on the validation set, `_pilot`). With fresh_batches =
             "stages" each generation is scored on L-BFGS's training set of the stage the budget
             spent so far is in (`Tuner.stage`: equal budget shares).
    random   random search: the incumbent and `population` Gaussian perturbations of it (scale
             `sigma`, per coordinate the same way) scored on the step's minibatch (or stage set),
             the best kept.

Every method is a function (oracle, tuner, theta0) that runs until the oracle's budget stops it
(`Budget`) or it has converged; its randomness comes from `[tune] seed`, so a replayed run retraces
it exactly.
"""

from __future__ import annotations

import itertools
import math

import jax.numpy as jnp
import numpy as np
import optax

from tuning import optim
from tuning.tune.oracle import Oracle

__all__ = ["DEFAULT", "METHODS", "NAMES", "adam", "cma_es", "lbfgs", "random_search"]


STAGE_FTOL = 1e-4  # a stage's end: relative loss reduction of an iteration below this (scipy's ftol)


def lbfgs(oracle: Oracle, tuner, theta0) -> None:
    """L-BFGS-B on the stages' training sets, until the budget or convergence of the last."""
    from scipy import optimize

    theta = np.asarray(theta0, np.float64)
    sizes = tuner.train_sizes()
    for stage, n in enumerate(sizes):
        fun, callback = _stage(oracle, tuner.train_set(n))
        ftol = 1e-12 if stage == len(sizes) - 1 else STAGE_FTOL
        theta = optimize.minimize(
            fun, theta, jac=True, method="L-BFGS-B", callback=callback,
            options={"maxcor": 10, "maxfun": 10**9, "maxiter": 10**9, "gtol": 1e-10, "ftol": ftol},
        ).x  # fmt: skip


def _stage(oracle: Oracle, idx):
    """The loss-and-gradient and the iteration callback of L-BFGS-B on the training set idx."""

    def fun(x):
        value, grad, _ = oracle.value_and_grad(x, idx)
        # A non-finite sample never reaches here (the objective freezes it); a non-finite gradient
        # component would stall the line search, so it is refused as a very bad point.
        if not (math.isfinite(value) and np.all(np.isfinite(grad))):
            return 1e30, np.zeros_like(grad)
        return value, grad

    def callback(intermediate_result):  # scipy passes the OptimizeResult to a parameter of this name
        oracle.iterate(intermediate_result.x, intermediate_result.fun, n_train=len(idx))

    return fun, callback


def adam(oracle: Oracle, tuner, theta0) -> None:
    """Adam on fresh minibatches (or subsets of the training set) until the budget; the cosine
    schedule spans the steps the budget buys."""
    s = tuner.settings
    steps = max(1, int(s.budget // (s.batch * tuner.grad_cost(s.batch))))
    opt = tuner.make_optimizer(steps)
    theta = jnp.asarray(theta0, tuner.dtype)
    state = opt.init(theta)
    for k in itertools.count():
        value, grad, aux = oracle.value_and_grad(theta, tuner.train_indices(k))
        g = jnp.asarray(np.where(np.isfinite(grad), grad, 0.0), tuner.dtype)  # never a NaN step
        updates, state = optim.update(opt, g, state, theta)
        theta = optax.apply_updates(theta, updates)
        oracle.iterate(theta, value, grad_norm=float(np.linalg.norm(grad)), **aux)


class _Normal:
    """Standard normal draws of shape (lam, n) from one seeded generator (CMA-ES's `randn`)."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def __call__(self, lam: int, n: int) -> np.ndarray:
        return self.rng.standard_normal((lam, n))


def cma_es(oracle: Oracle, tuner, theta0) -> None:
    """CMA-ES, one generation per minibatch, its mean the iterate, until the budget (sigma =
    "auto": from the pilot's best run, `_pilot`)."""
    s = tuner.settings
    if s.sigma == "auto":
        es, start = _pilot(oracle, tuner, theta0)
    else:
        es, start = _cma(tuner, theta0, None if tuner.isotropic_sigma() else tuner.sigmas()), 0
    stages = s.fresh_batches == "stages"
    for k in itertools.count(start):
        idx, values = _generation(oracle, tuner, es, k)
        extra = {"n_train": len(idx)} if stages else {}
        oracle.iterate(es.mean, float(np.min(values)), sigma=float(es.sigma), **extra)


def _cma(tuner, theta0, sigmas):
    """A CMA-ES from theta0 with step size `[tune] sigma` (sigmas None) or `sigmas` (P,) per
    coordinate (sigma0 the largest, `cma`'s CMA_stds the others' ratios to it)."""
    import cma

    s = tuner.settings
    opts = {"popsize": s.population, "seed": np.nan, "randn": _Normal(s.seed), "verbose": -9, "tolfun": 0.0}
    sigma0 = s.sigma
    if sigmas is not None:
        sigma0 = float(np.max(sigmas))
        opts["CMA_stds"] = sigmas / sigma0
    return cma.CMAEvolutionStrategy(np.asarray(theta0, np.float64), sigma0, opts)


def _generation(oracle: Oracle, tuner, es, k: int):
    """One generation of `es` on the training samples of step k: (indices, values)."""
    candidates = np.asarray(es.ask())
    idx = tuner.train_indices(k, oracle.spent)
    values = oracle.values(candidates, idx)
    es.tell(list(candidates), values.tolist())
    return idx, values


PILOT = (1 / 3, 1.0, 3.0)  # sigma = "auto": the multipliers of the base step sizes the pilot tries
PILOT_GENERATIONS = 3


def _pilot(oracle: Oracle, tuner, theta0):
    """sigma = "auto": a CMA-ES from theta0 for each multiplier of PILOT times the base step sizes
    (`Tuner.sigmas`: 0.3 in sigma_units), PILOT_GENERATIONS generations each on the same training
    samples as the others (and the same normal draws), then their means scored on the validation
    set in one batch (those rows counted in the budget like the training rows); the best run goes
    on: (its CMA-ES, the next step)."""
    base = tuner.sigmas()
    runs = [_cma(tuner, theta0, m * base) for m in PILOT]
    for k in range(PILOT_GENERATIONS):
        for es in runs:
            _generation(oracle, tuner, es, k)
    scores = oracle.values(np.stack([es.mean for es in runs]), tuner.val_indices())
    return runs[int(np.argmin(scores))], PILOT_GENERATIONS


def random_search(oracle: Oracle, tuner, theta0) -> None:
    """The incumbent and `population` Gaussian perturbations of it on each minibatch, the best kept."""
    s = tuner.settings
    rng = np.random.default_rng(s.seed)
    best = np.asarray(theta0, np.float64)
    sigma = s.sigma if tuner.isotropic_sigma() else tuner.sigmas()  # one number, or one per coordinate
    stages = s.fresh_batches == "stages"
    for k in itertools.count():
        candidates = np.vstack([best, best + sigma * rng.standard_normal((s.population, best.size))])
        idx = tuner.train_indices(k, oracle.spent)
        values = oracle.values(candidates, idx)
        best = candidates[int(np.argmin(values))]
        oracle.iterate(best, float(np.min(values)), **({"n_train": len(idx)} if stages else {}))


# The one list of the methods: `[tune] method`, `omnijax tune --method` and the study report take
# their names, display names and default from here.
METHODS = {"lbfgs": lbfgs, "adam": adam, "cma": cma_es, "random": random_search}
NAMES = {"lbfgs": "L-BFGS", "adam": "Adam", "cma": "CMA-ES", "random": "random search"}  # as tables print them
DEFAULT = "lbfgs"
