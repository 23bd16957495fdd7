"""Gradient-based gain tuning with optax through the vmapped simulator.

    tuner = Tuner.from_dict(config)        # a Monte Carlo config plus [tune] and [cost] tables
    result = tuner.run("runs/tune")        # checkpoints every step; a rerun resumes

Each step draws a minibatch of scenarios from the config's distribution (fresh every step, or from
a fixed training set), evaluates the cost of `tuning.tune.objective` by one vmapped rollout with
the running cost integrated inside the scan, and takes an optax step (Adam with gradient clipping
and a cosine schedule by default). Scenario indices are disjoint by construction: training samples
use indices < VAL_OFFSET, validation samples [VAL_OFFSET, TEST_OFFSET), the final test set
>= TEST_OFFSET, so the reported satisfaction probabilities are estimated on samples the tuner never
saw. The loop's state is a `TuneState` pytree (optax style), saved after every step as one file.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from omnijax import config as _config
from omnijax import schema
from omnijax.schema import field
from tuning import io, optim
from tuning import mc as _mc
from tuning.mc.runner import chunk_config
from tuning.mc.sample import Problem
from tuning.tune import cost as _cost
from tuning.tune import objective as _objective
from tuning.tune.objective import TEST_OFFSET, VAL_OFFSET
from tuning.tune.params import GAIN_NAMES, Parameterisation, gain_columns, parse_bounds, parse_params

__all__ = ["TEST_OFFSET", "VAL_OFFSET", "TuneSettings", "TuneState", "Tuner"]


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """The `[tune]` table (see docs/configs.md for each key)."""

    params: tuple = field(GAIN_NAMES, parse_params)
    tie_axes: bool = field(False, schema.Boolean())
    bounds: tuple = field((), parse_bounds)  # ((name, lo, hi), ...)
    steps: int = field(50, schema.Integer(lo=1))
    batch: int = field(64, schema.Integer(lo=1))
    fresh_batches: bool = field(True, schema.Boolean())
    n_train: int = field(256, schema.Integer(lo=1))
    n_val: int = field(256, schema.Integer(lo=1))
    val_every: int = field(5, schema.Integer(lo=1))
    patience: int = field(4, schema.Integer(lo=1))
    learning_rate: float = field(0.05, schema.POSITIVE)
    clip_norm: float = field(1.0, schema.POSITIVE)
    schedule: str = field("cosine", schema.Choice(("cosine", "constant")))
    risk: str = field("mean", schema.Choice(_objective.RISKS))
    alpha: float = field(0.9, schema.Real(lo=0.0, strict=False, hi=1.0))
    margin_weight: float = field(1.0, schema.NONNEGATIVE)  # of CVaR of -min margin (risk = "cvar_margin")
    gradient: str = field("reverse", schema.Choice(("reverse", "forward", "auto")))
    n_test: int = field(1000, schema.Integer(lo=1))


class TuneState(NamedTuple):
    """The tuning loop's state after `step` steps (a pytree: checkpointed as one file)."""

    step: Any  # shape=(), int32: optimiser steps taken
    theta: Any  # shape=(P,): the parameters now
    opt_state: Any  # the optimiser's state (an optax pytree)
    best_theta: Any  # shape=(P,): the parameters of the best validation cost so far
    best_val: Any  # shape=(): that cost
    bad: Any  # shape=(), int32: validations in a row without improvement


@dataclasses.dataclass(frozen=True)
class Tuner:
    """A tuning problem: the Monte Carlo config (scenarios, simulation, start gains), `[tune]`,
    `[cost]`, and optionally fixed counterexample scenarios averaged into every minibatch."""

    mc: _mc.MonteCarlo
    settings: TuneSettings
    weights: _cost.CostWeights
    optimizer: optax.GradientTransformation | None = None
    fixed: _objective.Fixed | None = None
    sim: Any = None  # SimSettings of the rollouts (default: the config's, with jax.checkpoint on)

    def __post_init__(self):
        if self.fixed is not None and self.settings.risk != "mean":
            raise schema.ConfigError(f"tune.risk = {self.settings.risk!r}: counterexample rounds need risk = 'mean'")

    @classmethod
    def from_dict(cls, d: dict, optimizer=None, **overrides) -> Tuner:
        """A tuner from a Monte Carlo config with `[tune]` and `[cost]` tables; overrides (None:
        not given) replace keys of `[tune]`."""
        d = copy.deepcopy(dict(d))
        settings = schema.parse_into(TuneSettings, "tune", d.pop("tune", {}), overrides)
        weights = schema.parse_into(_cost.CostWeights, "cost", d.pop("cost", {}))
        tuner = cls(_mc.from_dict(d), settings, weights, optimizer)
        tuner.param.from_gains(tuner.mc.cfg.controller.gains)  # the start must be representable
        return tuner

    @classmethod
    def load(cls, path, **overrides) -> Tuner:
        return cls.from_dict(_config.read_toml(path), **overrides)

    # -- the objective ------------------------------------------------------------------------------

    @property
    def dtype(self):
        return jnp.dtype(self.mc.cfg.settings.dtype)

    @functools.cached_property
    def param(self) -> Parameterisation:
        s = self.settings
        return Parameterisation.of(self.mc.cfg.controller.gains, s.params, s.tie_axes, s.bounds)

    @functools.cached_property
    def objective(self) -> _objective.Objective:
        s, cfg = self.settings, self.mc.cfg
        sim = self.sim if self.sim is not None else dataclasses.replace(cfg.settings, checkpoint=True)
        return _objective.Objective(
            self.mc.space, sim, self.weights, self.param, self.mc.sampling.seed, s.risk, s.alpha, s.margin_weight
        )

    @functools.cached_property
    def problem(self) -> Problem:
        return Problem.of(self.mc.cfg)

    def theta0(self) -> jnp.ndarray:
        """The parameters of the config's gains."""
        return jnp.asarray(self.param.from_gains(self.mc.cfg.controller.gains), self.dtype)

    def evaluate(self, theta, indices):
        """(loss, aux) of the samples `indices` at theta (no gradient)."""
        return _objective.loss(self.objective, theta, self.problem, jnp.asarray(indices), self.fixed)

    def value_and_grad(self, theta, indices, mode: str = "reverse"):
        """(loss, aux, gradient) at theta on the samples `indices`; mode "reverse" or "forward"."""
        fn = _objective.GRADIENTS[mode]
        return fn(self.objective, theta, self.problem, jnp.asarray(indices), self.fixed)

    # -- indices ----------------------------------------------------------------------------------

    def train_indices(self, step: int) -> np.ndarray:
        s = self.settings
        if s.fresh_batches:
            start = (step * s.batch) % (VAL_OFFSET - s.batch)
            return np.arange(start, start + s.batch, dtype=np.int32)
        rng = np.random.default_rng([self.mc.sampling.seed, step])
        return rng.choice(s.n_train, size=min(s.batch, s.n_train), replace=False).astype(np.int32)

    def val_indices(self) -> np.ndarray:
        return np.arange(VAL_OFFSET, VAL_OFFSET + self.settings.n_val, dtype=np.int32)

    # -- the optimiser ----------------------------------------------------------------------------

    def make_optimizer(self) -> optax.GradientTransformation:
        if self.optimizer is not None:
            return self.optimizer
        s = self.settings
        lr = (
            optax.cosine_decay_schedule(s.learning_rate, s.steps, alpha=0.1)
            if s.schedule == "cosine"
            else s.learning_rate
        )
        return optax.chain(optax.clip_by_global_norm(s.clip_norm), optax.adam(lr))

    def init(self, theta, val) -> TuneState:
        """The state before the first step, at theta with validation cost `val`."""
        zero = jnp.zeros((), jnp.int32)
        return TuneState(zero, theta, self.make_optimizer().init(theta), theta, jnp.asarray(val, self.dtype), zero)

    def update(self, state: TuneState, mode: str) -> tuple[TuneState, dict]:
        """One optimiser step on the step's minibatch: (new state, the step's log row)."""
        step = int(state.step)
        value, aux, grad = self.value_and_grad(state.theta, self.train_indices(step), mode)
        grad = jnp.where(jnp.isfinite(grad), grad, 0.0)  # never a NaN step (none expected)
        updates, opt_state = optim.update(self.make_optimizer(), grad, state.opt_state, state.theta)
        theta = optax.apply_updates(state.theta, updates)
        row = {
            "step": step + 1,
            "loss": float(value),
            **{k: float(v) for k, v in aux.items()},
            "grad_norm": float(optax.tree.norm(grad)),
            **gain_columns(self.param.to_gains(theta)),
        }
        return state._replace(step=state.step + 1, theta=theta, opt_state=opt_state), row

    def validate(self, state: TuneState) -> tuple[TuneState, float]:
        """The validation cost at state.theta, and the state with the best-so-far bookkeeping."""
        val, _ = self.evaluate(state.theta, self.val_indices())
        if float(val) < float(state.best_val):
            return state._replace(
                best_theta=state.theta, best_val=jnp.asarray(val, self.dtype), bad=jnp.zeros_like(state.bad)
            ), float(val)
        return state._replace(bad=state.bad + 1), float(val)

    def choose_gradient_mode(self, theta, indices) -> tuple[str, dict]:
        """'reverse' or 'forward' as configured; 'auto' times both on this batch and takes the faster."""
        if self.settings.gradient != "auto":
            return self.settings.gradient, {}
        times: dict[str, float] = {}
        for mode in _objective.GRADIENTS:
            jax.block_until_ready(self.value_and_grad(theta, indices, mode))  # compile
            t0 = time.perf_counter()
            jax.block_until_ready(self.value_and_grad(theta, indices, mode))
            times[mode] = time.perf_counter() - t0
        return min(times, key=times.__getitem__), times

    def resolved(self) -> dict:
        r = self.mc.resolved()
        r["tune"] = dataclasses.asdict(self.settings)
        r["cost"] = dataclasses.asdict(self.weights)
        return r

    def guard_config(self) -> dict:
        """What a run folder's files depend on (`tuning.io.claim`): the chunk-relevant Monte Carlo
        config, `[tune]`, `[cost]`, the start gains and the counterexamples."""
        r = chunk_config(self.mc)
        r["tune"] = dataclasses.asdict(self.settings)
        r["cost"] = dataclasses.asdict(self.weights)
        if self.fixed is not None:
            r["counterexamples"] = io.jsonable(self.fixed)
        return r

    # -- the run ------------------------------------------------------------------------------------

    def run(self, out, progress: bool = True, stop_after: int | None = None, evaluate_test: bool = True) -> dict:
        """Tune, checkpointing every step into `out`; a rerun resumes from the last checkpoint.

        stop_after: end after that many steps of this call (an interruption, for tests).
        """
        from tuning.tune import loop

        return loop.run(self, Path(out), progress, stop_after, evaluate_test)
