"""Falsification: search a scenario set for the scenario with the smallest constraint margin.

    f = Falsifier(mc, FalsifySettings(starts=64, steps=30))   # mc: a `tuning.montecarlo.MonteCarlo`
    result = f.run()                                            # gradient search and random search
    write_outputs(f, result, "runs/falsify")                    # worst.toml, plots, result.json

Notation. The scenario set is the box B = prod_j [lo_j, hi_j] of the supports of the config's
distributions (`tuning.scenarios.Sampled.support`: the bounds of a uniform, loguniform or
truncnormal; mean +- U_MAX std for a normal), times, when d_max > 0, the box [-d_max, d_max]^(3 M)
of the values of a piecewise-constant disturbance of M intervals of T / M seconds each
(`omnijax.Disturbance.pwc`, which then replaces the config's own pwc). The search runs in unit
coordinates s in [0, 1]^P: x_j = lo_j + (hi_j - lo_j) s_j (geometric for a loguniform:
log x_j linear in s_j), pwc = d_max (2 s - 1). The projection onto B is clip(s, 0, 1).

Objective. m(s) is the minimum over the time grid and the constraint components (3 per family, of
every family or of one chosen family) of the normalised margin (`omnijax.constraints`: 1 - |z|/k,
>= 0 satisfied). Its gradient exists almost everywhere but flows to one time point only; the search
descends the soft-minimum

    m_tau(s) = -tau log( 1/(C T) int_0^T sum_c exp(-max(m_c(t), M_FLOOR) / tau) dt ),

integrated inside the rollout's scan by `omnijax.simulate`'s running_cost hook (no trajectory is
materialised), with temperature tau (default 0.02, in units of normalised margin) and C the number
of components. m_tau >= max(m, M_FLOOR), and m_tau -> m as tau -> 0; the floor M_FLOOR = -1 keeps
exp(-m/tau) finite in float32 for a state far outside a monitored-only bound (a falsified start,
whose gradient there is zero). The exact m of every evaluated point is what is reported.

Search. Projected gradient descent: Adam (optax) on s, then clip to [0, 1], for `steps` steps from
`starts` uniform random starts in one vmapped batch sharded over the devices, repeated for
`restarts` rounds of fresh starts. The baseline, random search, draws uniform points of B. With
band-limited noise (`noise_terms` > 0) every start and every random point draws its own noise
seed, which the gradient search keeps fixed: the noise realisation is not searched.

Budget. One rollout is one forward simulation of one scenario. A value and reverse-mode gradient
(with `jax.checkpoint`, i.e. a forward pass, a recomputed forward pass and the backward pass) is
counted as `grad_cost` rollouts (default 5: the measured ratio of wall times was 4.9 on 2 CPU
devices, float32, 16 starts of 10 s of `experiments/configs/mc_paper.toml`; result.json reports the
ratio measured in each run). Random search gets starts x steps x restarts x grad_cost rollouts: the same budget.

The worst scenario found is written as a plain config (`worst.toml`) that `omnijax simulate
--config` runs: the values are the ones the search simulated, in the run's dtype, written by repr.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax

from omnijax import config as _config
from omnijax import constraints as _constraints
from omnijax import rollout as _rollout
from omnijax.constraints import FAMILIES
from tuning import cost as _cost
from tuning import montecarlo as _mc
from tuning import scenarios as _scenarios
from tuning import tune as _tune

ConfigError = _config.ConfigError
M_FLOOR = -1.0
FAMILY_CHOICES = ("all",) + FAMILIES


@dataclasses.dataclass(frozen=True)
class FalsifySettings:
    """Settings of one falsification run (see the module docstring).

    starts: random starts per round; steps: PGD steps per round; restarts: rounds of fresh starts;
    learning_rate: Adam's step in unit coordinates; temperature: tau of the soft-minimum [normalised
    margin]; family: "all" or one of `FAMILIES`; seed: of the starts and of random search; d_max:
    bound of the adversarial piecewise-constant disturbance (0: none) [m/s^2, m/s^2, rad/s^2];
    pwc_intervals: its M; grad_cost: rollouts one value-and-gradient counts for.
    """

    starts: int = 64
    steps: int = 30
    restarts: int = 1
    learning_rate: float = 0.05
    temperature: float = 0.02
    family: str = "all"
    seed: int = 0
    d_max: float = 0.0
    pwc_intervals: int = 8
    grad_cost: int = 5


def check_settings(s: FalsifySettings) -> None:
    """ConfigError naming the field if a setting is out of range (before anything is traced)."""
    n = _config._number
    for name in ("starts", "steps", "restarts", "pwc_intervals", "grad_cost"):
        n(f"falsify.{name}", getattr(s, name), lo=1, strict=False, integer=True)
    n("falsify.seed", s.seed, lo=0, strict=False, integer=True)
    n("falsify.learning_rate", s.learning_rate, lo=0.0)
    n("falsify.temperature", s.temperature, lo=0.0)
    n("falsify.d_max", s.d_max, lo=0.0, strict=False)
    _config._choice("falsify.family", s.family, FAMILY_CHOICES)


@dataclasses.dataclass(frozen=True)
class SoftMin:
    """The running cost of the soft-minimum: sum_c exp(-max(m_c(t), M_FLOOR) / tau), shape=(1,).

    A hashable callable for `omnijax.simulate(running_cost=...)`; families: the families counted.
    """

    temperature: float
    families: tuple = FAMILIES

    def __call__(self, rec, barrier, bounds) -> jnp.ndarray:
        m = _constraints.margins(rec.z1, rec.z2, rec.pose, rec.twist, barrier.k1, barrier.k2, bounds)
        terms = [jnp.exp(-jnp.maximum(c, M_FLOOR) / self.temperature) for f in self.families for c in getattr(m, f)]
        return sum(terms)[None]

    @property
    def components(self) -> int:
        return 3 * len(self.families)


def load(path) -> _mc.MonteCarlo:
    """A Monte Carlo config for falsification; a tuning config's [tune] and [cost] are ignored."""
    d = dict(_config.read_toml(path))
    d.pop("tune", None)
    d.pop("cost", None)
    return _mc.from_dict(d)


def scenario_of(base: _config.SimConfig, space, x, pwc, noise_seed, pwc_interval: float):
    """The `Scenario` of the sampled components x (dim,) and the waveform pwc (3, M) (M = 0: the
    config's own disturbance waveform); base.scenario must already be arrays of the run's dtype."""
    sc = _scenarios.scenario(base, space, x, noise_seed)
    if pwc.shape[-1]:
        dist = sc.disturbance._replace(pwc=pwc, pwc_interval=jnp.asarray(pwc_interval, pwc.dtype))
        sc = sc._replace(disturbance=dist)
    return sc


class Falsifier:
    """The jitted, vmapped, sharded objective and PGD step of one scenario set (see module docstring)."""

    def __init__(self, mc: _mc.MonteCarlo, settings: FalsifySettings = FalsifySettings(), devices=None):
        check_settings(settings)
        space = mc.space
        if space.dim == 0 and settings.d_max == 0:
            raise ConfigError(
                "nothing to search: the config has no distribution in [initial], [disturbance] or [plant] "
                "and falsify.d_max = 0 (give distributions, or --d-max > 0)"
            )
        self.mc, self.settings = mc, settings
        self.ev = _mc.Evaluator(mc, devices)  # its mesh, shardings and arrays of the run's dtype
        self.dtype = self.ev.dtype
        cfg = mc.cfg
        self.sim_settings = dataclasses.replace(cfg.settings, checkpoint=True)
        self.families = FAMILIES if settings.family == "all" else (settings.family,)
        self.softmin = SoftMin(settings.temperature, self.families)
        self.n_pwc = settings.pwc_intervals if settings.d_max > 0 else 0
        self.pwc_interval = cfg.settings.T / settings.pwc_intervals
        self.dim = space.dim + 3 * self.n_pwc
        supports = [s.support() for s in space.sampled]
        self.lo = np.array([a for a, _ in supports], float)
        self.hi = np.array([b for _, b in supports], float)
        self.log = np.array([s.kind == "loguniform" for s in space.sampled], bool)
        self.starts = self.ev.padded(settings.starts)
        self._build()

    # -- the objective of one scenario -------------------------------------------------------------

    def decode(self, s, d_max):
        """Unit coordinates s (P,) -> (x (dim,) the sampled components, pwc (3, M))."""
        dt = self.dtype
        k = self.mc.space.dim
        lo, hi = jnp.asarray(self.lo, dt), jnp.asarray(self.hi, dt)
        u = s[:k]
        if k:
            log_lo = jnp.log(jnp.where(self.log, lo, 1.0))
            log_hi = jnp.log(jnp.where(self.log, hi, 1.0))
            geometric = jnp.exp(log_lo + (log_hi - log_lo) * u)
            x = jnp.where(self.log, geometric, lo + (hi - lo) * u)
            x = jnp.clip(x, lo, hi)  # exp(log lo) may round just outside the box
        else:
            x = jnp.zeros((0,), dt)
        pwc = d_max * (2.0 * s[k:] - 1.0)
        return x, pwc.reshape(3, self.n_pwc)

    def _scenario(self, x, pwc, noise_seed):
        base = dataclasses.replace(self.mc.cfg, scenario=self.ev.args[1])
        return scenario_of(base, self.mc.space, x, pwc, noise_seed, self.pwc_interval)

    def set_gains(self, gains) -> None:
        """Falsify other gains with the same compiled functions (the gains are an array argument)."""
        controller = self.ev.args[0]
        gains = type(controller.gains)(*(jnp.asarray(g, self.dtype) for g in gains))
        self.ev.args = jax.device_put((controller._replace(gains=gains),) + tuple(self.ev.args[1:]), self.ev.replicated)

    def _objective(self, args, s, d_max, noise_seed):
        """(soft-min, (exact min, violated, x, pwc)) of one scenario."""
        controller, _, reference, bounds = args
        x, pwc = self.decode(s, d_max)
        sc = self._scenario(x, pwc, noise_seed)
        _, summary = _rollout.simulate(controller, sc, reference, bounds, self.sim_settings, False, self.softmin)
        mean = summary.cost[0] / (self.softmin.components * self.mc.cfg.settings.T)
        soft = -self.softmin.temperature * jnp.log(mean)
        return soft, (self._exact(summary), summary.violated, x, pwc)

    def _exact(self, summary):
        return jnp.min(jnp.stack([jnp.min(getattr(summary.min_margin, f)) for f in self.families]))

    def _forward_one(self, args, s, d_max, noise_seed):
        controller, _, reference, bounds = args
        x, pwc = self.decode(s, d_max)
        sc = self._scenario(x, pwc, noise_seed)
        _, summary = _rollout.simulate(controller, sc, reference, bounds, self.mc.cfg.settings, False)
        return self._exact(summary), summary.violated, x, pwc

    def _build(self):
        opt = optax.adam(self.settings.learning_rate)
        vg = jax.vmap(jax.value_and_grad(self._objective, argnums=1, has_aux=True), in_axes=(None, 0, None, 0))

        def step(args, s, opt_state, d_max, noise_seed):
            (soft, aux), g = vg(args, s, d_max, noise_seed)
            finite = jnp.all(jnp.isfinite(g), axis=1)
            safe = jnp.where(jnp.isfinite(g), g, 0.0)  # never a NaN step (none expected: see the tests)
            updates, opt_state = opt.update(safe, opt_state, s)
            s_next = jnp.clip(optax.apply_updates(s, updates), 0.0, 1.0)
            return s_next, opt_state, soft, aux, finite, g

        self.optimizer = opt
        self._step = jax.jit(step)
        self._forward = jax.jit(jax.vmap(self._forward_one, in_axes=(None, 0, None, 0)))

    # -- the searches ---------------------------------------------------------------------------------

    def _noise_seeds(self, n, stream):
        key = jr.fold_in(jr.PRNGKey(self.settings.seed), stream)
        return np.asarray(jr.randint(key, (n,), 0, 2**31 - 1, dtype=jnp.int32))

    def uniform(self, n, stream):
        """n uniform points of the unit box (n, P) and their noise seeds, from (seed, stream)."""
        key = jr.fold_in(jr.fold_in(jr.PRNGKey(self.settings.seed), stream), 1)
        return np.asarray(jr.uniform(key, (n, self.dim), self.dtype)), self._noise_seeds(n, stream)

    def _put(self, a):
        return jax.device_put(a, self.ev.sharding)

    def value_and_grad(self, s, d_max=None, noise_seed=None, args=None):
        """(soft-min (n,), exact margin (n,), violated (n,), gradient (n, P)) at unit points s (n, P),
        n a multiple of the device count; args: (controller, scenario, reference, bounds) arrays
        (default the config's). The same compiled function as a PGD step's."""
        s = self._put(np.asarray(s, self.dtype))
        seeds = self._put(np.zeros(len(s), np.int32) if noise_seed is None else np.asarray(noise_seed, np.int32))
        d_max = jnp.asarray(self.settings.d_max if d_max is None else d_max, self.dtype)
        args = self.ev.args if args is None else jax.device_put(args, self.ev.replicated)  # as compiled
        _, _, soft, (exact, violated, _, _), _, g = self._step(args, s, self.optimizer.init(s), d_max, seeds)
        return tuple(np.asarray(a) for a in (soft, exact, violated, g))

    def evaluate(self, s, d_max=None, noise_seed=None):
        """Exact margins of unit points s (n, P), padded to the devices: (margin (n,), violated (n,),
        x (n, dim), pwc (n, 3, M)) as NumPy arrays. noise_seed: (n,) (default 0)."""
        s = np.asarray(s, self.dtype)
        n = len(s)
        seeds = np.zeros(n, np.int32) if noise_seed is None else np.asarray(noise_seed, np.int32)
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], self.ev.padded(n) - n, axis=0)])  # noqa: E731
        d_max = jnp.asarray(self.settings.d_max if d_max is None else d_max, self.dtype)
        out = self._forward(self.ev.args, self._put(pad(s)), d_max, self._put(pad(seeds)))
        return tuple(np.asarray(a)[:n] for a in out)

    @property
    def budget(self) -> int:
        """Rollouts of one run (each method): starts x steps x restarts x grad_cost."""
        s = self.settings
        return self.starts * s.steps * s.restarts * s.grad_cost

    def gradient_search(self, d_max=None, progress=False) -> dict:
        """Projected gradient descent from `starts` random starts, `restarts` rounds."""
        from tqdm import tqdm

        s = self.settings
        d_max = jnp.asarray(s.d_max if d_max is None else d_max, self.dtype)
        best = {"margin": math.inf}
        curve, all_finite, violating, used = [], True, 0, 0
        bar = tqdm(total=s.steps * s.restarts, desc="falsify (gradient)", disable=not progress)
        t0 = time.perf_counter()
        for r in range(s.restarts):
            u, seeds = self.uniform(self.starts, 2 * r)
            u, seeds = self._put(u), self._put(seeds)
            opt_state = self.optimizer.init(u)
            ever_violated = np.zeros(self.starts, bool)
            for _ in range(s.steps):
                u_next, opt_state, soft, (exact, violated, x, pwc), finite, _ = self._step(self.ev.args, u, opt_state, d_max, seeds)
                exact = np.asarray(exact)
                all_finite &= bool(np.all(np.asarray(finite)))
                ever_violated |= np.asarray(violated)
                used += self.starts * s.grad_cost
                i = int(np.argmin(exact))
                if exact[i] < best["margin"]:
                    best = {"margin": float(exact[i]), "x": np.asarray(x[i]), "pwc": np.asarray(pwc[i]),
                            "noise_seed": int(np.asarray(seeds)[i]), "s": np.asarray(u[i])}
                curve.append((used, best["margin"]))
                u = u_next
                bar.set_postfix(best=f"{best['margin']:.4f}")
                bar.update(1)
            violating += int(ever_violated.sum())
        bar.close()
        return {"best": best, "curve": curve, "rollouts": used, "wall_s": time.perf_counter() - t0,
                "all_gradients_finite": all_finite, "starts_that_violated": violating}

    def random_search(self, d_max=None, progress=False) -> dict:
        """Uniform random points of the box, as many rollouts as the gradient search's budget."""
        from tqdm import tqdm

        s = self.settings
        d_max = jnp.asarray(s.d_max if d_max is None else d_max, self.dtype)
        chunk = self.starts * s.grad_cost
        best = {"margin": math.inf}
        curve, used, violating = [], 0, 0
        t0 = time.perf_counter()
        for k in tqdm(range(s.steps * s.restarts), desc="falsify (random)", disable=not progress):
            u, seeds = self.uniform(chunk, 2 * k + 1)
            exact, violated, x, pwc = self._forward(self.ev.args, self._put(u), d_max, self._put(seeds))
            exact = np.asarray(exact)
            violating += int(np.sum(np.asarray(violated)))
            used += chunk
            i = int(np.argmin(exact))
            if exact[i] < best["margin"]:
                best = {"margin": float(exact[i]), "x": np.asarray(x[i]), "pwc": np.asarray(pwc[i]),
                        "noise_seed": int(seeds[i]), "s": u[i]}
            curve.append((used, best["margin"]))
        return {"best": best, "curve": curve, "rollouts": used, "wall_s": time.perf_counter() - t0,
                "samples_that_violated": violating}

    def measured_grad_cost(self, repeats: int = 2) -> float:
        """Wall time of one batched PGD step (value, gradient, Adam) over that of one batched forward
        rollout of the same batch: the measured counterpart of `grad_cost`."""
        u, seeds = self.uniform(self.starts, 1 << 20)
        u, seeds, d = self._put(u), self._put(seeds), jnp.asarray(self.settings.d_max, self.dtype)
        opt_state = self.optimizer.init(u)
        times = []
        for f in (lambda: self._step(self.ev.args, u, opt_state, d, seeds), lambda: self._forward(self.ev.args, u, d, seeds)):
            jax.block_until_ready(f())  # compiled (already, after a search)
            t0 = time.perf_counter()
            for _ in range(repeats):
                jax.block_until_ready(f())
            times.append((time.perf_counter() - t0) / repeats)
        return times[0] / times[1]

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
        return float(self._exact(summary)), traj, summary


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


# ----------------------------------------------------------------------------------------------------
# Outputs.


def _jsonable_best(f: Falsifier, best: dict) -> dict:
    out = {"margin": best["margin"], "noise_seed": best.get("noise_seed")}
    if "x" in best:
        out["x"] = dict(zip(f.mc.space.names, np.asarray(best["x"], float).tolist()))
        if f.n_pwc:
            out["pwc"] = np.asarray(best["pwc"], float).tolist()
    return out


def write_outputs(f: Falsifier, result: dict, out, plots: bool = True, bisection: dict | None = None) -> dict:
    """worst.toml, result.json, manifest.json and (plots=True) worst_errors.png, worst_margins.png,
    budget.png into `out`; returns the JSON written to result.json."""
    from tuning import outputs

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    worst = result["worst"]
    d = f.scenario_config(worst)
    _mc.write_toml(d, out / "worst.toml")
    margin, traj, summary = f.margin_of_config(d)
    s = f.settings
    js = {
        "family": s.family,
        "budget_rollouts": result["budget_rollouts"],
        "grad_cost": result["grad_cost"],
        "grad_cost_definition": "one value-and-gradient counts as grad_cost rollouts",
        "starts": f.starts,
        "steps": s.steps,
        "restarts": s.restarts,
        "temperature": s.temperature,
        "d_max": result["d_max"],
        "pwc_intervals": f.n_pwc,
        "search_space": {n: [float(a), float(b)] for n, a, b in zip(f.mc.space.names, f.lo, f.hi)},
        "worst": {
            **_jsonable_best(f, worst),
            "method": worst["method"],
            "resimulated_margin": margin,
            "violated": bool(summary.violated),
            "min_margin": {k: float(np.min(v)) for k, v in summary.min_margin._asdict().items()},
            "config": "worst.toml",
        },
    }
    for name in ("gradient", "random"):
        if name in result:
            r = result[name]
            js[name] = {"best_margin": r["best"]["margin"], "rollouts": r["rollouts"], "wall_s": r["wall_s"],
                        "curve": [[int(a), float(b)] for a, b in r["curve"]]}
            for k in ("all_gradients_finite", "starts_that_violated", "samples_that_violated"):
                if k in r:
                    js[name][k] = r[k]
    if "measured_grad_cost" in result:
        js["measured_grad_cost"] = result["measured_grad_cost"]
    if bisection is not None:
        js["bisection"] = {k: v for k, v in bisection.items() if k != "best"}
    outputs.write_json(out / "result.json", js)
    resolved = f.mc.resolved()
    resolved["falsify"] = dataclasses.asdict(s)
    outputs.write_json(out / "manifest.json", outputs.manifest("falsify", resolved, seed=s.seed))
    if plots:
        from tuning import falsify_plots, plots as _plots

        b = f.mc.cfg.controller.barrier
        _plots.fig2_errors(traj, np.asarray(b.k1), np.asarray(b.k2), out / "worst_errors.png",
                           title=f"Worst scenario found ({worst['method']}): margin {margin:.4f}")
        _plots.margins_plot(traj, out / "worst_margins.png")
        falsify_plots.budget_curves(js, out / "budget.png")
    return js


# ----------------------------------------------------------------------------------------------------
# Counterexample-guided tuning: falsify -> tune -> falsify.


@dataclasses.dataclass
class CounterexampleTuner(_tune.Tuner):
    """A `tuning.tune.Tuner` whose training loss is the mean cost over each minibatch and the
    counterexamples ((x (dim,), pwc (3, M), noise_seed), ...) together (risk = "mean" only)."""

    counterexamples: tuple = ()
    pwc_interval: float = 1.0  # [s], of the counterexamples' waveform (M > 0)

    def _build_loss(self):
        batch_loss = super()._build_loss()
        if not self.counterexamples:
            return batch_loss
        if self.settings.risk != "mean":
            raise ConfigError(f"tune.risk = {self.settings.risk!r}: counterexample rounds need risk = 'mean'")
        dt = self.dtype
        xs = jnp.asarray(np.stack([np.asarray(c[0], float) for c in self.counterexamples]), dt)
        pwcs = jnp.asarray(np.stack([np.asarray(c[1], float) for c in self.counterexamples]), dt)
        seeds = jnp.asarray([c[2] for c in self.counterexamples], jnp.int32)
        controller0, _, reference, bounds = self._args
        space, base, settings, weights = self.mc.space, self._base, self._settings, self.weights

        def one(gains, x, pwc, seed):
            sc = scenario_of(base, space, x, pwc, seed, self.pwc_interval)
            _, summary = _rollout.simulate(controller0._replace(gains=gains), sc, reference, bounds, settings, False, weights)
            return _cost.combine(summary.cost, weights).total, summary.worst_margin

        def loss(theta, indices):
            value, aux = batch_loss(theta, indices)
            total, margin = jax.vmap(one, in_axes=(None, 0, 0, 0))(self.param.to_gains(theta), xs, pwcs, seeds)
            b, e = indices.shape[0], xs.shape[0]
            aux = {**aux, "worst_margin": jnp.minimum(aux["worst_margin"], jnp.min(margin))}
            return (b * value + jnp.sum(total)) / (b + e), aux

        return loss

    def fingerprint(self) -> str:
        """The tuner's, and the counterexamples: a resumed round must train on the same ones."""
        cx = [(np.asarray(x).tolist(), np.asarray(p).tolist(), int(n)) for x, p, n in self.counterexamples]
        return hashlib.sha256((super().fingerprint() + repr(cx)).encode()).hexdigest()[:16]


def counterexample_tuning(tuner, settings: FalsifySettings, rounds: int, out, progress=False) -> dict:
    """falsify -> tune -> falsify, `rounds` times: each round adds the worst scenario found (by the
    gradient search) to the tuner's training set and tunes from the current gains.

    tuner: a `tuning.tune.Tuner` (its [tune] settings, cost and scenario set; risk = "mean");
    writes each round's tuning outputs to out/round_<k>. Returns the worst-case margin found before
    and after, per round, with the gains.
    """
    _config._number("rounds", rounds, lo=1, strict=False, integer=True)
    out = Path(out)
    f = Falsifier(tuner.mc, settings)
    gains = tuner.mc.cfg.controller.gains
    history, found = [], []
    for k in range(rounds + 1):
        f.set_gains(gains)
        best = f.gradient_search(progress=progress)["best"]
        history.append({"round": k, "gains": _tune._gain_columns(gains), "worst_margin": best["margin"],
                        "worst": _jsonable_best(f, best)})
        if k == rounds:
            break
        found.append((best["x"], best["pwc"], best["noise_seed"]))
        controller = tuner.mc.cfg.controller._replace(gains=gains)
        mc = dataclasses.replace(tuner.mc, cfg=dataclasses.replace(tuner.mc.cfg, controller=controller))
        t = CounterexampleTuner(mc, tuner.settings, tuner.weights, tuner.optimizer, counterexamples=tuple(found), pwc_interval=f.pwc_interval)
        t.run(out / f"round_{k}", progress=progress, evaluate_test=False)
        g = _config.read_toml(out / f"round_{k}" / "gains.toml")["gains"]
        gains = type(gains)(**g)
    return {"rounds": history, "worst_margin_before": history[0]["worst_margin"],
            "worst_margin_after": history[-1]["worst_margin"], "counterexamples": len(found)}


# ----------------------------------------------------------------------------------------------------
# The command.


def command(args) -> int:
    """`omnijax falsify`: load, check, search, write; prints the two methods side by side."""
    settings = FalsifySettings(
        starts=args.starts, steps=args.steps, restarts=args.restarts, learning_rate=args.lr,
        temperature=args.temperature, family=args.family, seed=args.seed, d_max=args.d_max,
        pwc_intervals=args.pwc_intervals, grad_cost=args.grad_cost,
    )
    check_settings(settings)
    if args.bisect and settings.d_max == 0:
        raise ConfigError("--bisect needs --d-max > 0 (the upper end of the bisection)")
    _config._number("--bisect", args.bisect, lo=0, strict=False, integer=True)
    progress = not args.quiet
    if args.tune_rounds:
        return counterexample_command(args.config, args.out, args.tune_rounds, settings, progress, "falsify --tune-rounds")
    f = Falsifier(load(args.config), settings)
    result = f.run(progress=progress)
    result["measured_grad_cost"] = f.measured_grad_cost()
    bisection = smallest_breaking_d_max(f, settings.d_max, args.bisect, progress) if args.bisect else None
    js = write_outputs(f, result, args.out, plots=not args.no_plots, bisection=bisection)
    print(f"budget {js['budget_rollouts']} rollouts each (one gradient = {js['grad_cost']} rollouts; measured "
          f"{js['measured_grad_cost']:.2f}); smallest margin ({settings.family}) found:")
    print(f"  projected gradient: {js['gradient']['best_margin']:.5g}  ({js['gradient']['wall_s']:.1f} s)")
    print(f"  random search:      {js['random']['best_margin']:.5g}  ({js['random']['wall_s']:.1f} s)")
    w = js["worst"]
    print(f"worst scenario ({w['method']}): margin {w['resimulated_margin']:.5g} re-simulated, "
          + ("VIOLATED" if w["violated"] else "constraints hold"))
    if bisection is not None:
        b = bisection
        print("smallest breaking d_max: " + (f"<= {b['upper']:.4g} (none found below {b['lower']:.4g})" if b["broken"]
              else f"none found up to {b['lower']:.4g}"))
    print(f"wrote {args.out}/worst.toml (omnijax simulate --config {args.out}/worst.toml), result.json, manifest.json"
          + ("" if args.no_plots else ", worst_errors.png, worst_margins.png, budget.png"))
    return 0


def counterexample_command(config, out, rounds: int, settings: FalsifySettings, progress: bool, command: str) -> int:
    """`omnijax falsify --tune-rounds R` and `omnijax tune --counterexample-rounds R`: the rounds of
    `counterexample_tuning` on a tuning config, written to `out` with a manifest, and printed."""
    from tuning import outputs

    tuner = _tune.Tuner.load(config)
    out = Path(out)
    r = counterexample_tuning(tuner, settings, rounds, out, progress)
    outputs.write_json(out / "tune_rounds.json", r)
    resolved = tuner.resolved()
    resolved["falsify"] = dataclasses.asdict(settings)
    outputs.write_json(out / "manifest.json", outputs.manifest(command, resolved, seed=settings.seed))
    for h in r["rounds"]:
        print(f"round {h['round']}: worst-case margin found {h['worst_margin']:.5g} with gains {h['gains']}")
    print(f"worst-case margin {r['worst_margin_before']:.5g} before, {r['worst_margin_after']:.5g} after "
          f"{rounds} round(s) of tuning with counterexamples; wrote {out}/tune_rounds.json, round_*/")
    return 0


def add_parser(sub) -> None:
    """The `falsify` subcommand's arguments (called by `tuning.cli`)."""
    d = FalsifySettings()
    f = sub.add_parser("falsify", help="search the scenario set for the smallest constraint margin")
    f.add_argument("--config", required=True, help="a Monte Carlo config: its distributions' ranges are the set")
    f.add_argument("--out", default="runs/falsify", help="output folder (default: runs/falsify)")
    f.add_argument("--starts", type=int, default=d.starts, help=f"random starts per round (default {d.starts})")
    f.add_argument("--steps", type=int, default=d.steps, help=f"gradient steps per round (default {d.steps})")
    f.add_argument("--restarts", type=int, default=d.restarts, help=f"rounds of fresh starts (default {d.restarts})")
    f.add_argument("--family", default=d.family, help=f"one of {', '.join(FAMILY_CHOICES)} (default all)")
    f.add_argument("--seed", type=int, default=d.seed)
    f.add_argument("--lr", type=float, default=d.learning_rate, help=f"Adam step, unit box (default {d.learning_rate})")
    f.add_argument("--temperature", type=float, default=d.temperature, help=f"soft-min tau (default {d.temperature})")
    f.add_argument("--d-max", type=float, default=d.d_max,
                   help="bound of an adversarial piecewise-constant disturbance (default 0: none)")
    f.add_argument("--pwc-intervals", type=int, default=d.pwc_intervals, help=f"its intervals M (default {d.pwc_intervals})")
    f.add_argument("--bisect", type=int, default=0, help="bisection steps for the smallest breaking d_max in [0, D]")
    f.add_argument("--grad-cost", type=int, default=d.grad_cost, help=f"rollouts per gradient (default {d.grad_cost})")
    f.add_argument("--tune-rounds", type=int, default=0,
                   help="falsify -> tune -> falsify rounds (the config's [tune], [cost]; default 0: no tuning)")
    f.add_argument("--no-plots", action="store_true")
    f.add_argument("--quiet", action="store_true", help="no progress bar")
    f.add_argument("--cpu-devices", type=int, help="JAX devices on the CPU (default: one per core)")
    f.set_defaults(func=command)
