"""Falsification: search a scenario set for the scenario with the smallest constraint margin.

    f = Falsifier(tuning.mc.from_dict(config), FalsifySettings(starts=64, steps=30))
    result = f.run()                                      # gradient search and random search
    tuning.falsify.outputs.write(f, result, "runs/falsify")   # worst.toml, plots, result.json

The objective (the box, the soft-minimum of the margins) is `tuning.falsify.objective`.

Search. Projected gradient descent: Adam (optax) on s, then clip to [0, 1], for `steps` steps from
`starts` uniform random starts in one vmapped batch sharded over the devices, repeated for
`restarts` rounds of fresh starts. The baseline, random search, draws uniform points of B. With
band-limited noise (`noise_terms` > 0) every start and every random point draws its own noise
seed, which the gradient search keeps fixed: the noise realisation is not searched.

Budget. One rollout is one forward simulation of one scenario. A value and reverse-mode gradient
(with `jax.checkpoint`, i.e. a forward pass, a recomputed forward pass and the backward pass) is
counted as `grad_cost` rollouts (default 5: the measured ratio of wall times was 4.9 on 2 CPU
devices, float32, 16 starts of 10 s of `experiments/configs/mc_paper.toml`; result.json reports the
ratio measured in each run). Random search gets starts x steps x restarts x grad_cost rollouts: the
same budget.

The worst scenario found is written as a plain config (`worst.toml`) that `omnijax simulate
--config` runs: the values are the ones the search simulated, in the run's dtype, written by repr.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

import omnijax
from omnijax import config as _config
from omnijax.constraints import FAMILIES
from omnijax.schema import ConfigError
from tuning import cluster, timing
from tuning import mc as _mc
from tuning.falsify import objective as _objective
from tuning.falsify.objective import FalsifySettings, check_settings
from tuning.mc import memory
from tuning.mc import scenarios as _scenarios
from tuning.mc.sample import Problem

__all__ = ["Falsifier", "load", "smallest_breaking_d_max"]


def load(path) -> _mc.MonteCarlo:
    """A Monte Carlo config for falsification; a tuning config's [tune] and [cost] are ignored."""
    d = dict(_config.read_toml(path))
    d.pop("tune", None)
    d.pop("cost", None)
    return _mc.from_dict(d)


def _improved(best: dict, exact, x, pwc, seeds, s) -> dict:
    """The best point so far: `best`, or the batch's smallest exact margin if it is smaller, with
    its components x, waveform, noise seed and unit coordinates."""
    exact = np.asarray(exact)
    i = int(np.argmin(exact))
    if exact[i] >= best["margin"]:
        return best
    return {
        "margin": float(exact[i]),
        "x": np.asarray(x[i]),
        "pwc": np.asarray(pwc[i]),
        "noise_seed": int(np.asarray(seeds)[i]),
        "s": np.asarray(s[i]),
    }


class Falsifier:
    """The searches of one scenario set: the compiled PGD step and forward margins of
    `tuning.falsify.objective`, on batches sharded over the devices."""

    def __init__(self, mc: _mc.MonteCarlo, settings: FalsifySettings | None = None, devices=None):
        settings = FalsifySettings() if settings is None else settings
        check_settings(settings)
        if mc.space.dim == 0 and settings.d_max == 0:
            raise ConfigError(
                "nothing to search: the config has no distribution in [initial], [disturbance] or [plant] "
                "and falsify.d_max = 0 (give distributions, or --d-max > 0)"
            )
        if settings.d_max > 0 and settings.pwc_intervals > mc.cfg.settings.n_steps:
            raise ConfigError(
                f"--pwc-intervals = {settings.pwc_intervals} must be <= sim.T / sim.dt = {mc.cfg.settings.n_steps}: "
                "an interval shorter than a step changes nothing"
            )
        self.mc, self.settings = mc, settings
        self.ev = _mc.Evaluator(mc, devices)  # its mesh and shardings
        self.dtype = self.ev.dtype
        self.problem = self.ev.problem
        cfg = mc.cfg
        self.families = FAMILIES if settings.family == "all" else (settings.family,)
        self.n_pwc = settings.pwc_intervals if settings.d_max > 0 else 0
        checkpointed = dataclasses.replace(cfg.settings, checkpoint=True)  # what the gradients run
        per_start = memory.gradient_bytes(checkpointed, **{**memory.sizes(mc), "pwc_intervals": self.n_pwc})
        memory.check_rows(f"--starts = {settings.starts}", settings.starts, per_start, self.ev.devices,
                          "use --starts <= {fits}")  # fmt: skip
        self.pwc_interval = cfg.settings.T / settings.pwc_intervals
        box = _objective.Box.of(mc.space, self.n_pwc, self.pwc_interval)
        self.objective = _objective.Objective(
            box,
            checkpointed,
            cfg.settings,
            _objective.SoftMin(settings.temperature, self.families),
            settings.learning_rate,
        )
        self.dim = box.dim
        self.starts = self.ev.padded(settings.starts)

    def with_controller(self, controller) -> Problem:
        """The problem with another controller (the run's dtype and shapes), on the devices."""
        controller = omnijax.as_arrays(controller, self.dtype)
        return cluster.put(self.problem._replace(controller=controller), self.ev.replicated)

    def decode(self, s, d_max):
        """Unit coordinates s (P,) -> (x (dim,), pwc (3, M)) (`tuning.falsify.objective.Box.decode`)."""
        return self.objective.box.decode(jnp.asarray(s, self.dtype), d_max)

    # -- the searches ---------------------------------------------------------------------------------

    def _noise_seeds(self, n, stream):
        key = jr.fold_in(jr.PRNGKey(self.settings.seed), stream)
        return np.asarray(jr.randint(key, (n,), 0, 2**31 - 1, dtype=jnp.int32))

    def uniform(self, n, stream):
        """n uniform points of the unit box (n, P) and their noise seeds, from (seed, stream)."""
        key = jr.fold_in(jr.fold_in(jr.PRNGKey(self.settings.seed), stream), 1)
        return np.asarray(jr.uniform(key, (n, self.dim), self.dtype)), self._noise_seeds(n, stream)

    def _put(self, a):
        return self.ev.put(a)

    def _start(self, s, seeds) -> _objective.SearchState:
        """The search state at the (sharded) unit points s, laid out as `pgd_step` returns it: Adam's
        moments sharded like s (as they come), its step count replicated over the same devices
        (it comes on one). So every step of a search is one compiled program, the first as well."""
        state = _objective.init_search(self.objective, s, seeds)
        rep = self.ev.replicated
        opt = jax.tree_util.tree_map(lambda a: cluster.put(np.asarray(a), rep) if a.ndim == 0 else a, state.opt_state)
        return state._replace(opt_state=opt)

    def value_and_grad(self, s, d_max=None, noise_seed=None, problem=None):
        """(soft-min (n,), exact margin (n,), violated (n,), gradient (n, P)) at unit points s (n, P),
        n a multiple of the device count; problem: another `Problem` (default the config's). The same
        compiled function as a PGD step's."""
        s = self._put(np.asarray(s, self.dtype))
        seeds = self._put(np.zeros(len(s), np.int32) if noise_seed is None else np.asarray(noise_seed, np.int32))
        d_max = jnp.asarray(self.settings.d_max if d_max is None else d_max, self.dtype)
        problem = self.problem if problem is None else cluster.put(problem, self.ev.replicated)
        state = self._start(s, seeds)
        _, soft, (exact, violated, _, _), _, g = _objective.pgd_step(self.objective, problem, state, d_max)
        return cluster.fetch((soft, exact, violated, g))

    def evaluate(self, s, d_max=None, noise_seed=None):
        """Exact margins of unit points s (n, P), padded to the devices: (margin (n,), violated (n,),
        x (n, dim), pwc (n, 3, M)) as NumPy arrays. noise_seed: (n,) (default 0)."""
        s = np.asarray(s, self.dtype)
        n = len(s)
        seeds = np.zeros(n, np.int32) if noise_seed is None else np.asarray(noise_seed, np.int32)

        def pad(a):
            return np.concatenate([a, np.repeat(a[-1:], self.ev.padded(n) - n, axis=0)])

        d_max = jnp.asarray(self.settings.d_max if d_max is None else d_max, self.dtype)
        out = _objective.margins(self.objective, self.problem, self._put(pad(s)), d_max, self._put(pad(seeds)))
        return tuple(a[:n] for a in cluster.fetch(out))

    @property
    def budget(self) -> int:
        """Rollouts of one run (each method): starts x steps x restarts x grad_cost."""
        s = self.settings
        return self.starts * s.steps * s.restarts * s.grad_cost

    def gradient_search(self, d_max=None, progress=False, controller=None) -> dict:
        """Projected gradient descent from `starts` random starts, `restarts` rounds; controller:
        another controller than the config's (the same compiled step: it is an array argument)."""
        from tqdm import tqdm

        s = self.settings
        problem = self.problem if controller is None else self.with_controller(controller)
        d_max = jnp.asarray(s.d_max if d_max is None else d_max, self.dtype)
        best: dict[str, Any] = {"margin": math.inf}
        curve, all_finite, violating, used = [], True, 0, 0
        bar = tqdm(total=s.steps * s.restarts, desc="falsify (gradient)", disable=not progress)
        t0 = time.perf_counter()
        for r in range(s.restarts):
            u, seeds = self.uniform(self.starts, 2 * r)
            state = self._start(self._put(u), self._put(seeds))
            ever_violated = np.zeros(self.starts, bool)
            for _ in range(s.steps):
                at = state
                state, _, margins, finite, _ = _objective.pgd_step(self.objective, problem, at, d_max)
                (exact, violated, x, pwc), finite, at_s = cluster.fetch((margins, finite, at.s))
                all_finite &= bool(np.all(finite))
                ever_violated |= violated
                used += self.starts * s.grad_cost
                best = _improved(best, exact, x, pwc, seeds, at_s)
                curve.append((used, best["margin"]))
                bar.set_postfix(best=f"{best['margin']:.4f}")
                bar.update(1)
            violating += int(ever_violated.sum())
        bar.close()
        return {
            "best": best,
            "curve": curve,
            "rollouts": used,
            "wall_s": time.perf_counter() - t0,
            "all_gradients_finite": all_finite,
            "starts_that_violated": violating,
        }

    def random_search(self, d_max=None, progress=False) -> dict:
        """Uniform random points of the box, as many rollouts as the gradient search's budget."""
        from tqdm import tqdm

        s = self.settings
        d_max = jnp.asarray(s.d_max if d_max is None else d_max, self.dtype)
        chunk = self.starts * s.grad_cost
        best: dict[str, Any] = {"margin": math.inf}
        curve, used, violating = [], 0, 0
        t0 = time.perf_counter()
        for k in tqdm(range(s.steps * s.restarts), desc="falsify (random)", disable=not progress):
            u, seeds = self.uniform(chunk, 2 * k + 1)
            exact, violated, x, pwc = cluster.fetch(
                _objective.margins(self.objective, self.problem, self._put(u), d_max, self._put(seeds))
            )
            violating += int(np.sum(violated))
            used += chunk
            best = _improved(best, exact, x, pwc, seeds, u)
            curve.append((used, best["margin"]))
        return {
            "best": best,
            "curve": curve,
            "rollouts": used,
            "wall_s": time.perf_counter() - t0,
            "samples_that_violated": violating,
        }

    def measured_grad_cost(self, repeats: int = 2) -> float:
        """Wall time of one batched PGD step (value, gradient, Adam) over that of one batched forward
        rollout of the same batch: the measured counterpart of `grad_cost`."""
        u, seeds = self.uniform(self.starts, 1 << 20)
        u, seeds, d = self._put(u), self._put(seeds), jnp.asarray(self.settings.d_max, self.dtype)
        o, p = self.objective, self.problem
        state = self._start(u, seeds)
        step = timing.mean_seconds(lambda: _objective.pgd_step(o, p, state, d), repeats)  # compiled after a search
        return step / timing.mean_seconds(lambda: _objective.margins(o, p, u, d, seeds), repeats)

    def run(self, d_max=None, progress=False, baseline=True) -> dict:
        """Gradient search and (baseline=True) random search at the same budget; the worst of both."""
        g = self.gradient_search(d_max, progress)
        out = {"budget_rollouts": self.budget, "grad_cost": self.settings.grad_cost, "gradient": g}
        worst, method = g["best"], "gradient"
        if baseline:
            r = self.random_search(d_max, progress)
            out["random"] = r
            if r["best"]["margin"] < worst["margin"]:
                worst, method = r["best"], "random"
        out["worst"] = {**worst, "method": method}
        out["d_max"] = float(self.settings.d_max if d_max is None else d_max)
        return out

    # -- the worst scenario as a config ---------------------------------------------------------------

    def scenario_config(self, best: dict) -> dict:
        """A plain config (for `omnijax simulate`) of the scenario `best` (an entry of a search)."""
        d = _scenarios.sample_config(self.mc.cfg.resolved, self.mc.space, best["x"], best["noise_seed"])
        if self.n_pwc:
            d["disturbance"]["pwc"] = np.asarray(best["pwc"], float).tolist()
            d["disturbance"]["pwc_interval"] = float(self.pwc_interval)
        return d

    def margin_of_config(self, d: dict):
        """(exact margin of the chosen families, trajectory, summary) of a plain config, re-simulated."""
        cfg = _config.from_dict(d)
        traj, summary = cfg.simulate()
        return float(self.objective.exact(summary)), traj, summary


def smallest_breaking_d_max(f: Falsifier, hi: float, iterations: int, progress=False) -> dict:
    """Bisection over d_max in [0, hi] for the smallest d_max whose falsification run violates.

    Each step is one gradient search (no random baseline) with the waveform bound d_max; a step that
    finds a margin < 0 lowers the upper end. The search is a heuristic, so the result is an upper
    bound on the true smallest breaking d_max: below `upper`, no counterexample was found, which is
    not a proof that none exists. f must have been built with d_max > 0 (the waveform's M).
    """
    if f.n_pwc == 0:
        raise ConfigError("falsify.d_max must be > 0 to bisect over it")
    steps = []
    top = f.gradient_search(hi, progress)
    steps.append((hi, top["best"]["margin"]))
    if top["best"]["margin"] >= 0:
        return {"broken": False, "upper": None, "lower": hi, "steps": steps}
    lo, up, best = 0.0, hi, top["best"]
    for _ in range(iterations):
        mid = 0.5 * (lo + up)
        r = f.gradient_search(mid, progress)
        steps.append((mid, r["best"]["margin"]))
        if r["best"]["margin"] < 0:
            up, best = mid, r["best"]
        else:
            lo = mid
    return {"broken": True, "upper": up, "lower": lo, "steps": steps, "best": best}
