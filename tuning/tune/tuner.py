"""Gain tuning through the vmapped simulator: the `[tune]` table and the `Tuner` problem.

    tuner = Tuner.from_dict(config)        # a Monte Carlo config plus [tune] and [cost] tables
    result = tuner.run("runs/tune")        # logs every evaluation; a rerun resumes

The objective is the cost of `tuning.tune.objective` averaged over scenarios of the config's
distribution; `[tune] method` chooses who minimises it (`tuning.tune.methods`): L-BFGS on a fixed
training set (a sample-average approximation: the same scenarios at every evaluation, so that a
line search compares like with like), Adam on minibatches, CMA-ES or random search. Every method
sees the same parameterisation (`tuning.tune.params`: log-gains; k_a bounded by the largest gains
that keep every start of the initial-state box inside the barriers, `tuning.mc.start`), the same
budget of training rollouts, the same validation schedule and the same fresh test set. Scenario
indices are disjoint by construction: training samples < VAL_OFFSET <= validation < TEST_OFFSET
<= test, so the reported probabilities are estimated on samples the tuner never saw.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh

from omnijax import config as _config
from omnijax import schema
from omnijax.schema import fail, field
from omnijax.settings import SimSettings
from tuning import cluster, io
from tuning import mc as _mc
from tuning.mc import start as _start
from tuning.mc.runner import chunk_config
from tuning.mc.sample import Problem
from tuning.timing import best_seconds
from tuning.tune import chance as _chance
from tuning.tune import cost as _cost
from tuning.tune import methods as _methods
from tuning.tune import objective as _objective
from tuning.tune.objective import TEST_OFFSET, VAL_OFFSET
from tuning.tune.params import GAIN_NAMES, Parameterisation, parse_bounds, parse_params, parse_sigma

__all__ = ["METHODS", "TEST_OFFSET", "VAL_OFFSET", "TuneSettings", "Tuner"]

METHODS = tuple(_methods.METHODS)  # the method names, in the order of tuning.tune.methods
SEED_BLOCK = 1 << 24  # training indices of seed s: [s * SEED_BLOCK, (s + 1) * SEED_BLOCK)
MAX_SEED = VAL_OFFSET // SEED_BLOCK - 1
MAX_TEST = schema.MAX_SAMPLES + 1 - TEST_OFFSET  # test indices [TEST_OFFSET, TEST_OFFSET + n_test) fit int32
SIGMA = 0.3  # `[tune] sigma`'s default, and that of a gain a sigma table leaves out
STAGES = "stages"  # fresh_batches = "stages": CMA-ES and random search on L-BFGS's nested training sets


def parse_batches(path, v):
    """`[tune] fresh_batches`: true, false or "stages"."""
    if isinstance(v, bool) or v == STAGES:
        return v
    fail(path, v, f"must be true, false or {STAGES!r}")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """The `[tune]` table (docs/configs.md says what each key does)."""

    method: str = field(_methods.DEFAULT, schema.Choice(METHODS))
    params: tuple = field(GAIN_NAMES, parse_params)
    tie_axes: bool = field(False, schema.Boolean())
    bounds: tuple = field((), parse_bounds)  # ((name, lo, hi), ...)
    budget: int = field(4800, schema.Integer(lo=1))  # training rollouts, forward-equivalent
    grad_cost: float = field(5.0, schema.Real(lo=0.0))  # rollouts one value-and-gradient row counts for
    batch: int = field(32, schema.Integer(lo=1, hi=SEED_BLOCK // 2))
    fresh_batches: bool | str = field(True, parse_batches)  # or "stages" (cma, random)
    n_train: int = field(
        8, schema.Integer(lo=1, hi=SEED_BLOCK)
    )  # L-BFGS's first training set (and fresh_batches = false's)
    n_train_max: int = field(128, schema.Integer(lo=1, hi=SEED_BLOCK))  # L-BFGS's last: n_train x 4^k up to this
    n_val: int = field(128, schema.Integer(lo=1, hi=TEST_OFFSET - VAL_OFFSET))
    validations: int = field(10, schema.Integer(lo=1))
    patience: int = field(4, schema.Integer(lo=1))
    seed: int = field(0, schema.Integer(lo=0, hi=MAX_SEED))
    learning_rate: float = field(0.05, schema.POSITIVE)
    clip_norm: float = field(1.0, schema.POSITIVE)
    schedule: str = field("cosine", schema.Choice(("cosine", "constant")))
    population: int = field(10, schema.Integer(lo=2))
    sigma: float | str | tuple = field(SIGMA, parse_sigma)  # or "auto", or ((name, value), ...): per gain
    sigma_units: str = field("theta", schema.Choice(("theta", "relative")))  # "relative": fractions of the gains
    pad_stages: bool = field(False, schema.Boolean())  # L-BFGS: one gradient program for every stage
    risk: str = field("mean", schema.Choice(_objective.RISKS))
    alpha: float = field(0.9, schema.Real(lo=0.0, strict=False, hi=1.0))
    margin_weight: float = field(1.0, schema.NONNEGATIVE)  # of CVaR of -min margin (risk = "cvar_margin")
    gradient: str = field("forward", schema.Choice(("forward", "reverse", "auto")))
    n_test: int = field(1000, schema.Integer(lo=1, hi=MAX_TEST))
    # The chance constraint (tuning.tune.chance): P(any constraint violated) <= max_violation, certified
    # at `confidence` on n_certify fresh samples (0: the planner's size for zero failures). Its fields
    # come last (`tuning.tune.chance.resolved_table`).
    max_violation: float | None = field(None, schema.UnitInterval())
    confidence: float = field(0.999, schema.UnitInterval())
    n_certify: int = field(0, schema.Integer(lo=0, hi=MAX_TEST))
    margin_target: float = field(0.0, schema.NONNEGATIVE)
    penalty: float = field(10.0, schema.POSITIVE)  # rho's start
    outer_iterations: int = field(5, schema.Integer(lo=1))
    inner_iterations: int = field(20, schema.Integer(lo=1))


@dataclasses.dataclass(frozen=True)
class Tuner:
    """A tuning problem: the Monte Carlo config (scenarios, simulation, start gains), `[tune]`,
    `[cost]`, and optionally fixed counterexample scenarios averaged into every evaluation."""

    mc: _mc.MonteCarlo
    settings: TuneSettings
    weights: _cost.CostWeights
    optimizer: optax.GradientTransformation | None = None  # Adam's, by default (method = "adam")
    fixed: _objective.Fixed | None = None
    sim: SimSettings | None = None  # SimSettings of the rollouts (default: the config's, with jax.checkpoint on)
    grad_costs: tuple = ()  # ((batch size, rollouts one gradient row counts for), ...): measured, overrides grad_cost

    def __post_init__(self):
        s = self.settings
        if self.fixed is not None and s.risk != "mean":
            raise schema.ConfigError(f"tune.risk = {s.risk!r}: counterexample rounds need risk = 'mean'")
        if s.n_train_max < s.n_train:
            raise schema.ConfigError(f"tune.n_train_max = {s.n_train_max} must be >= tune.n_train = {s.n_train}")
        if s.fresh_batches == STAGES and s.method == "adam":
            raise schema.ConfigError(
                f"tune.fresh_batches = {STAGES!r} is for method = 'cma' or 'random' (L-BFGS always runs on "
                "the stages); Adam takes true or false"
            )
        if s.sigma == "auto" and s.method == "random":
            raise schema.ConfigError(
                "tune.sigma = 'auto' is for method = 'cma' (its pilot); random search takes a number"
            )
        if s.pad_stages and s.risk != "mean":
            raise schema.ConfigError(f"tune.pad_stages = true needs risk = 'mean', not {s.risk!r}")
        if s.max_violation is not None:
            self._check_chance()

    def _check_chance(self) -> None:
        """What the chance constraint (`tuning.tune.chance`) does not combine with, refused by name."""
        s = self.settings
        if s.risk != "mean":
            raise schema.ConfigError(
                f"tune.risk = {s.risk!r} with tune.max_violation = {s.max_violation}: the chance constraint is its "
                "own risk measure (CVaR of the margins, as a constraint); it needs risk = 'mean'"
            )
        if s.method != "lbfgs":
            raise schema.ConfigError(
                f"tune.method = {s.method!r} with tune.max_violation = {s.max_violation}: the augmented Lagrangian's "
                "inner solves are L-BFGS-B's; it needs method = 'lbfgs'"
            )
        if s.pad_stages:
            raise schema.ConfigError("tune.pad_stages = true does not combine with tune.max_violation")
        if self.fixed is not None:
            raise schema.ConfigError("counterexample rounds do not combine with tune.max_violation")

    @classmethod
    def from_dict(cls, d: dict, optimizer=None, **overrides) -> Tuner:
        """A tuner from a Monte Carlo config with `[tune]` and `[cost]` tables; overrides (None:
        not given) replace keys of `[tune]`."""
        d = copy.deepcopy(dict(d))
        settings = schema.parse_into(TuneSettings, "tune", d.pop("tune", {}), overrides)
        weights = schema.parse_into(_cost.CostWeights, "cost", d.pop("cost", {}))
        tuner = cls(_mc.from_dict(d), settings, weights, optimizer)
        tuner.param.from_gains(tuner.mc.cfg.controller.gains)  # the start must be representable
        tuner.sigmas()  # and the step sizes fit the parameters
        return tuner

    @classmethod
    def load(cls, path, **overrides) -> Tuner:
        return cls.from_dict(_config.read_toml(path), **overrides)

    # -- the objective ------------------------------------------------------------------------------

    @property
    def dtype(self):
        return jnp.dtype(self.mc.cfg.settings.dtype)

    @functools.cached_property
    def ka_limits(self) -> np.ndarray:
        """The largest k_a (per axis, shape=(3,)) that keeps every start of the config's initial-state
        box inside the z2 barrier (`tuning.mc.start.ka_limits`): the upper bound of the tuned k_a."""
        cfg = self.mc.cfg
        box = _start.of_config(cfg, self.mc.space.sampled)
        return _start.ka_limits(box, np.asarray(cfg.controller.barrier.k2, float))

    @functools.cached_property
    def param(self) -> Parameterisation:
        """The parameterisation: `[tune] bounds`, and k_a below its feasibility limits (strictly:
        a gain on the limit would put a start on the barrier)."""
        s = self.settings
        bounds = [b for b in s.bounds if b[0] != "ka"]
        if "ka" in s.params:
            limit = self.ka_limits * (1.0 - 1e-6)
            if s.tie_axes:
                limit = np.full(3, limit.min())
            lo, hi = np.zeros(3), limit
            for name, user_lo, user_hi in s.bounds:
                if name == "ka":
                    lo, hi = np.full(3, user_lo), np.minimum(hi, user_hi)
            if s.tie_axes:
                bounds.append(("ka", float(lo[0]), float(hi[0])))
            else:
                bounds.append(("ka", tuple(lo.tolist()), tuple(hi.tolist())))
        return Parameterisation.of(self.mc.cfg.controller.gains, s.params, s.tie_axes, tuple(bounds))

    @functools.cached_property
    def objective(self) -> _objective.Objective:
        s, cfg = self.settings, self.mc.cfg
        sim = self.sim if self.sim is not None else dataclasses.replace(cfg.settings, checkpoint=True)
        mesh = Mesh(np.array(jax.devices()), ("samples",))  # every device of every process
        return _objective.Objective(
            self.mc.space, sim, self.weights, self.param, self.mc.sampling.seed, s.risk, s.alpha, s.margin_weight, mesh,
            s.max_violation, s.margin_target,
        )  # fmt: skip

    @functools.cached_property
    def problem(self) -> Problem:
        return Problem.of(self.mc.cfg)

    def theta0(self) -> jnp.ndarray:
        """The parameters of the config's gains."""
        return jnp.asarray(self.param.from_gains(self.mc.cfg.controller.gains), self.dtype)

    def evaluate(self, theta, indices):
        """(loss, aux) of the samples `indices` at theta (no gradient)."""
        return _objective.loss(
            self.objective, jnp.asarray(theta, self.dtype), self.problem, jnp.asarray(indices), self.fixed
        )

    def evaluate_many(self, thetas, indices):
        """The losses (G,) of G parameter vectors thetas (G, P) on the same samples, one batch."""
        thetas = jnp.asarray(thetas, self.dtype)
        return _objective.population_loss(self.objective, thetas, self.problem, jnp.asarray(indices), self.fixed)

    def value_and_grad(self, theta, indices, mode: str | None = None, multipliers=None):
        """(loss, aux, gradient) at theta on the samples `indices`; mode "forward" or "reverse"
        (default `[tune] gradient`; "auto": forward here, a run chooses once by `choose_gradient_mode`);
        with pad_stages, L-BFGS's batch padded to one shape (`padded_size`); multipliers (lam, rho):
        the chance constraint's augmented Lagrangian (`tuning.tune.chance`)."""
        mode = mode or ("forward" if self.settings.gradient == "auto" else self.settings.gradient)
        fn = _objective.GRADIENTS[mode]
        theta = jnp.asarray(theta, self.dtype)
        size = self.padded_size(len(indices))
        if size is None:
            m = None if multipliers is None else jnp.asarray(multipliers, self.dtype)
            return fn(self.objective, theta, self.problem, jnp.asarray(indices), self.fixed, None, m)
        idx = np.asarray(indices, np.int32)
        idx = np.concatenate([idx, np.full(size - idx.size, idx[0], np.int32)])  # copies of a sample of the set
        count = jnp.asarray(len(indices), jnp.int32)
        return fn(self.objective, theta, self.problem, jnp.asarray(idx), self.fixed, count)

    def padded_size(self, n: int) -> int | None:
        """The shape L-BFGS's value-and-gradient of n samples runs at: with pad_stages, every stage
        padded to the largest (zero-weighted copies of the stage's first sample: one compiled
        program for every stage, `Objective.value`'s count); None: unpadded."""
        s = self.settings
        if s.pad_stages and s.method == "lbfgs" and n <= s.n_train_max:
            return s.n_train_max
        return None

    # -- indices ----------------------------------------------------------------------------------

    def train_indices(self, step: int, spent: float = 0.0) -> np.ndarray:
        """The minibatch of step `step` (Adam, CMA-ES, random search): `batch` fresh samples, or a
        subset of the fixed training set (fresh_batches = false), or (fresh_batches = "stages") the
        whole training set of L-BFGS's stage `stage(spent)` after `spent` training rollouts."""
        s = self.settings
        base = s.seed * SEED_BLOCK
        if s.fresh_batches == STAGES:
            return self.train_set(self.train_sizes()[self.stage(spent)])
        if s.fresh_batches:
            start = (step * s.batch) % (SEED_BLOCK - s.batch)
            return np.arange(base + start, base + start + s.batch, dtype=np.int32)
        rng = np.random.default_rng([self.mc.sampling.seed, s.seed, step])
        return (base + rng.choice(s.n_train, size=min(s.batch, s.n_train), replace=False)).astype(np.int32)

    def train_sizes(self) -> list[int]:
        """L-BFGS's training sets, smallest first: n_train, 4 n_train, ... up to n_train_max."""
        s = self.settings
        sizes = [s.n_train]
        while sizes[-1] < s.n_train_max:
            sizes.append(min(4 * sizes[-1], s.n_train_max))
        return sizes

    def stage(self, spent: float) -> int:
        """The stage a population method's generation runs on (fresh_batches = "stages") after
        `spent` training rollouts: each of L-BFGS's K stages gets an equal share of the budget
        (stage k from k/K of it, the last until the end): a generation costs population x n_k rows,
        so a small set gets more of them."""
        k = len(self.train_sizes())
        return min(k - 1, int(spent * k // self.settings.budget))

    def sigmas(self) -> np.ndarray:
        """The step sizes (P,) in theta of CMA-ES (its sigma0 per coordinate) and random search:
        `[tune] sigma` (one number, or per gain: a gain left out takes SIGMA; "auto": SIGMA, the
        base of CMA-ES's pilot), in theta or
        (sigma_units = "relative") as fractions of the start gains, converted by the slope of each
        parameter's map at the start (`Parameterisation.relative_slope`: 1 for a log gain)."""
        s = self.settings
        if isinstance(s.sigma, tuple):
            table, default = s.sigma, SIGMA
        else:
            table, default = (), (SIGMA if s.sigma == "auto" else float(s.sigma))
        sigma = self.param.per_coordinate(table, default, "tune.sigma")
        if s.sigma_units == "relative":
            sigma = sigma / self.param.relative_slope(np.asarray(self.theta0(), float))
        return sigma

    def isotropic_sigma(self) -> bool:
        """Whether `sigmas` is one number in theta for every coordinate (the scalar `[tune] sigma`)."""
        return isinstance(self.settings.sigma, (int, float)) and self.settings.sigma_units == "theta"

    def train_set(self, n: int | None = None) -> np.ndarray:
        """A fixed training set (L-BFGS): the first n (default n_train) samples of the seed's block;
        the sets of the stages are nested."""
        base = self.settings.seed * SEED_BLOCK
        return np.arange(base, base + (n or self.settings.n_train), dtype=np.int32)

    def grad_cost(self, n: int) -> float:
        """Training rollouts one value-and-gradient row of a batch of n counts for: the measured
        ratio of `grad_costs` where given, else `[tune] grad_cost`."""
        return float(dict(self.grad_costs).get(n, self.settings.grad_cost))

    def val_indices(self) -> np.ndarray:
        return np.arange(VAL_OFFSET, VAL_OFFSET + self.settings.n_val, dtype=np.int32)

    # -- what the methods need --------------------------------------------------------------------

    def make_optimizer(self, steps: int) -> optax.GradientTransformation:
        """Adam with gradient clipping and (schedule = "cosine") a cosine decay over `steps`."""
        if self.optimizer is not None:
            return self.optimizer
        s = self.settings
        lr = (
            optax.cosine_decay_schedule(s.learning_rate, steps, alpha=0.1)
            if s.schedule == "cosine"
            else s.learning_rate
        )
        return optax.chain(optax.clip_by_global_norm(s.clip_norm), optax.adam(lr))

    def measure_grad_cost(self, theta, indices, mode: str | None = None, repeats: int = 3) -> dict:
        """The measured counterpart of `[tune] grad_cost` for a batch of len(indices): the wall time
        of one value-and-gradient over that of one forward evaluation of the same samples, compiled,
        best of `repeats` each; with the rows the measurement itself ran (outside the training budget)."""
        # The program the run ran: with a chance constraint, the augmented Lagrangian's (its multipliers traced).
        multipliers = None if self.settings.max_violation is None else (0.0, self.settings.penalty)
        grad = best_seconds(lambda: self.value_and_grad(theta, indices, mode, multipliers), repeats)
        forward = best_seconds(lambda: self.evaluate(theta, indices), repeats)
        rows = (repeats + 1) * len(indices)
        return {"grad_cost": grad / forward, "gradient_rows": rows, "forward_rows": rows}

    def choose_gradient_mode(self, theta, indices) -> tuple[str, dict]:
        """The configured mode; "auto" times both on this batch (compiled, once each) and takes the
        faster, with the seconds of each."""
        if self.settings.gradient != "auto":
            return self.settings.gradient, {}
        modes = list(_objective.GRADIENTS)
        times = {m: best_seconds(lambda m=m: self.value_and_grad(theta, indices, m), 1) for m in modes}
        faster = cluster.same(
            modes.index(min(times, key=times.__getitem__))
        )  # process 0's: the same program everywhere
        return modes[faster], times

    def resolved(self) -> dict:
        r = self.mc.resolved()
        r["tune"] = dataclasses.asdict(self.settings)
        r["cost"] = dataclasses.asdict(self.weights)
        return r

    def guard_config(self) -> dict:
        """What a run folder's files depend on (`tuning.runs.claim`): the chunk-relevant Monte Carlo
        config, `[tune]` (without the chance constraint's keys where there is none, so that a folder
        of an unconstrained run written before they existed still resumes), `[cost]`, the start
        gains and the counterexamples."""
        r = chunk_config(self.mc)
        r["tune"] = _chance.resolved_table(self.settings)
        r["cost"] = dataclasses.asdict(self.weights)
        if self.fixed is not None:
            r["counterexamples"] = io.jsonable(self.fixed)
        if self.grad_costs:
            r["grad_costs"] = [list(c) for c in self.grad_costs]
        return r

    # -- the run ------------------------------------------------------------------------------------

    def run(self, out, progress: bool = True, stop_after: int | None = None, evaluate_test: bool = True) -> dict:
        """Tune, logging every evaluation into `out`; a rerun replays the log and resumes.

        stop_after: end after that many new iterations of this call (an interruption, for tests).
        """
        from tuning.tune import loop

        return loop.run(self, Path(out), progress, stop_after, evaluate_test)
