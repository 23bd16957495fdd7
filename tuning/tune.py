"""Gradient-based gain tuning with optax through the vmapped simulator.

    tuner = Tuner.from_dict(config)        # a Monte Carlo config plus [tune] and [cost] tables
    result = tuner.run("runs/tune")        # checkpoints every step; a rerun resumes

The parameters theta are unconstrained reals mapped to positive gains: gain = exp(theta), or
lo + (hi - lo) sigmoid(theta) inside optional bounds. Each step draws a minibatch of scenarios from
the config's distribution (fresh every step, or a fixed training set), evaluates the cost of
`tuning.cost` by one vmapped rollout with the running cost integrated inside the scan, and takes an
optax step (Adam with gradient clipping and a cosine schedule by default). Scenario indices are
disjoint by construction: training samples use indices < VAL_OFFSET, validation samples
[VAL_OFFSET, TEST_OFFSET), the final test set >= TEST_OFFSET, so the reported satisfaction
probabilities are estimated on samples the tuner never saw.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import optax

from omnijax import config as _config
from omnijax import rollout as _rollout
from omnijax.controller import Gains
from tuning import cost as _cost
from tuning import montecarlo as _mc
from tuning import scenarios as _scenarios

ConfigError = _config.ConfigError
VAL_OFFSET = 1 << 29
TEST_OFFSET = 1 << 30
GAIN_NAMES = ("ka", "kb", "eps", "gamma_d")
_VECTOR = ("ka", "kb")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """The `[tune]` table (see the README for each key)."""

    params: tuple = GAIN_NAMES
    tie_axes: bool = False
    bounds: tuple = ()  # ((name, lo, hi), ...)
    steps: int = 50
    batch: int = 64
    fresh_batches: bool = True
    n_train: int = 256
    n_val: int = 256
    val_every: int = 5
    patience: int = 4
    learning_rate: float = 0.05
    clip_norm: float = 1.0
    schedule: str = "cosine"
    risk: str = "mean"  # "mean" | "cvar_cost" | "cvar_margin"
    alpha: float = 0.9
    margin_weight: float = 1.0  # weight of CVaR of -min margin when risk = "cvar_margin"
    gradient: str = "reverse"  # "reverse" | "forward" | "auto"
    n_test: int = 1000


def _parse_settings(table: dict) -> TuneSettings:
    n = _config._number
    spec = {
        "params": lambda p, v: _params(p, v),
        "tie_axes": _mc._bool,
        "bounds": lambda p, v: _bounds(p, v),
        "steps": lambda p, v: n(p, v, lo=1, strict=False, integer=True),
        "batch": lambda p, v: n(p, v, lo=1, strict=False, integer=True),
        "fresh_batches": _mc._bool,
        "n_train": lambda p, v: n(p, v, lo=1, strict=False, integer=True),
        "n_val": lambda p, v: n(p, v, lo=1, strict=False, integer=True),
        "val_every": lambda p, v: n(p, v, lo=1, strict=False, integer=True),
        "patience": lambda p, v: n(p, v, lo=1, strict=False, integer=True),
        "learning_rate": lambda p, v: n(p, v, lo=0.0),
        "clip_norm": lambda p, v: n(p, v, lo=0.0),
        "schedule": lambda p, v: _config._choice(p, v, ("cosine", "constant")),
        "risk": lambda p, v: _config._choice(p, v, ("mean", "cvar_cost", "cvar_margin")),
        "alpha": lambda p, v: n(p, v, lo=0.0, strict=False) if v < 1 else _config._fail(p, v, "must be < 1"),
        "margin_weight": lambda p, v: n(p, v, lo=0.0, strict=False),
        "gradient": lambda p, v: _config._choice(p, v, ("reverse", "forward", "auto")),
        "n_test": lambda p, v: n(p, v, lo=1, strict=False, integer=True),
    }
    _config._check_keys("tune", table, list(spec))
    return TuneSettings(**{k: spec[k](f"tune.{k}", v) for k, v in table.items()})


def _params(path, v):
    if not isinstance(v, list) or not v or any(x not in GAIN_NAMES for x in v) or len(set(v)) != len(v):
        _config._fail(path, v, f"must be a non-empty list of distinct names from {list(GAIN_NAMES)}")
    return tuple(x for x in GAIN_NAMES if x in v)


def _bounds(path, v):
    if not isinstance(v, dict):
        _config._fail(path, v, "must be a table name = [lo, hi]")
    out = []
    for name, lohi in v.items():
        if name not in GAIN_NAMES:
            _config._fail(f"{path}.{name}", lohi, f"names no gain; gains are {list(GAIN_NAMES)}")
        lo, hi = _config._vector(f"{path}.{name}", lohi, 2, lo=0.0)
        if not lo < hi:
            _config._fail(f"{path}.{name}", lohi, "needs lo < hi")
        out.append((name, lo, hi))
    return tuple(out)


def _parse_weights(table: dict) -> _cost.CostWeights:
    n = _config._number
    spec = {
        "tracking": lambda p, v: n(p, v, lo=0.0, strict=False),
        "barrier": lambda p, v: n(p, v, lo=0.0, strict=False),
        "effort": lambda p, v: n(p, v, lo=0.0, strict=False),
        "state": lambda p, v: n(p, v, lo=0.0, strict=False),
        "tracking_w": lambda p, v: tuple(_config._vector(p, v, 3, lo=0.0, strict=False)),
        "delta": lambda p, v: n(p, v, lo=0.0) if v < 1 else _config._fail(p, v, "must be < 1"),
    }
    _config._check_keys("cost", table, list(spec))
    return _cost.CostWeights(**{k: spec[k](f"cost.{k}", v) for k, v in table.items()})


# ----------------------------------------------------------------------------------------------------
# Parameterisation.


@dataclasses.dataclass(frozen=True)
class Parameterisation:
    """theta (P,) <-> Gains: which gains are tuned, tied across axes or not, and their bounds."""

    base: tuple  # the untuned gains, as floats: (ka (3,), kb (3,), eps, gamma_d)
    params: tuple
    tie_axes: bool
    bounds: tuple

    def sizes(self):
        return [(3 if (p in _VECTOR and not self.tie_axes) else 1) for p in self.params]

    def _bound(self, name):
        for b in self.bounds:
            if b[0] == name:
                return b[1], b[2]
        return None

    def to_gains(self, theta) -> Gains:
        values = dict(zip(GAIN_NAMES, (jnp.asarray(v, theta.dtype) for v in self.base)))
        i = 0
        for name, size in zip(self.params, self.sizes()):
            t = theta[i : i + size]
            i += size
            b = self._bound(name)
            g = jnp.exp(t) if b is None else b[0] + (b[1] - b[0]) * jax.nn.sigmoid(t)
            if name in _VECTOR:
                g = jnp.broadcast_to(g, (3,))
            else:
                g = g[0]
            values[name] = g
        return Gains(**values)

    def from_gains(self, gains: Gains) -> np.ndarray:
        out = []
        for name, size in zip(self.params, self.sizes()):
            v = np.atleast_1d(np.asarray(getattr(gains, name), float))
            if size == 1 and v.size == 3:
                if not np.allclose(v, v[0]):
                    raise ConfigError(f"tune.tie_axes = true needs equal components of gains.{name}, got {v.tolist()}")
                v = v[:1]
            b = self._bound(name)
            if b is None:
                out.append(np.log(v))
            else:
                if np.any(v <= b[0]) or np.any(v >= b[1]):
                    raise ConfigError(f"gains.{name} = {v.tolist()} must lie inside tune.bounds.{name} = {[b[0], b[1]]}")
                p = (v - b[0]) / (b[1] - b[0])
                out.append(np.log(p / (1 - p)))
        return np.concatenate(out)


# ----------------------------------------------------------------------------------------------------
# The tuner.


@dataclasses.dataclass
class Tuner:
    mc: _mc.MonteCarlo
    settings: TuneSettings
    weights: _cost.CostWeights
    optimizer: optax.GradientTransformation | None = None

    @classmethod
    def from_dict(cls, d: dict, optimizer=None, **overrides) -> "Tuner":
        d = copy.deepcopy(dict(d))
        tune_table = d.pop("tune", {})
        cost_table = d.pop("cost", {})
        settings = _parse_settings(tune_table)
        settings = dataclasses.replace(settings, **{k: v for k, v in overrides.items() if v is not None})
        weights = _parse_weights(cost_table)
        mc = _mc.from_dict(d)
        tuner = cls(mc, settings, weights, optimizer)
        tuner.param.from_gains(mc.cfg.controller.gains)  # the start must be representable
        return tuner

    @classmethod
    def load(cls, path, **overrides) -> "Tuner":
        return cls.from_dict(_config.read_toml(path), **overrides)

    def __post_init__(self):
        g = self.mc.cfg.controller.gains
        base = (tuple(map(float, g.ka)), tuple(map(float, g.kb)), float(g.eps), float(g.gamma_d))
        s = self.settings
        self.param = Parameterisation(base, s.params, s.tie_axes, s.bounds)
        self.dtype = jnp.dtype(self.mc.cfg.settings.dtype)
        cfg = self.mc.cfg
        self._settings = dataclasses.replace(cfg.settings, checkpoint=True)
        self._args = tuple(_rollout._as_arrays(x, self.dtype) for x in (cfg.controller, cfg.scenario, cfg.reference, cfg.bounds))
        self._base = dataclasses.replace(cfg, scenario=self._args[1])
        self._loss_and_aux = self._build_loss()
        self.value_and_grad = {"reverse": jax.jit(self._reverse), "forward": jax.jit(self._forward)}
        self.evaluate = jax.jit(self._loss_and_aux)

    # -- the cost of a batch --------------------------------------------------------------------

    def _build_loss(self):
        space, seed, settings, weights = self.mc.space, self.mc.sampling.seed, self._settings, self.weights
        controller0, _, reference, bounds = self._args
        base, dtype, s = self._base, self.dtype, self.settings

        def per_sample(gains, index):
            u, noise_seed = _scenarios.draw_u(seed, index, space.dim, dtype)
            scenario = _scenarios.scenario(base, space, _scenarios.values(space, u), noise_seed)
            controller = controller0._replace(gains=gains)
            _, summary = _rollout.simulate(controller, scenario, reference, bounds, settings, False, weights)
            return summary.cost, summary.violated, summary.worst_margin

        def loss(theta, indices):
            gains = self.param.to_gains(theta)
            integrals, violated, margin = jax.vmap(per_sample, in_axes=(None, 0))(gains, indices)
            terms = _cost.combine(integrals, weights)
            if s.risk == "cvar_cost":
                value = _cost.cvar(terms.total, s.alpha)
            elif s.risk == "cvar_margin":
                value = jnp.mean(terms.total) + s.margin_weight * _cost.cvar(-margin, s.alpha)
            else:
                value = jnp.mean(terms.total)
            aux = {
                **{name: jnp.mean(getattr(terms, name)) for name in _cost.TERMS},
                "violating": jnp.sum(violated),
                "worst_margin": jnp.min(margin),
            }
            return value, aux

        return loss

    def _reverse(self, theta, indices):
        (value, aux), grad = jax.value_and_grad(self._loss_and_aux, has_aux=True)(theta, indices)
        return value, aux, grad

    def _forward(self, theta, indices):
        def value_and_aux(t):
            value, aux = self._loss_and_aux(t, indices)
            return value, (value, aux)

        grad, (value, aux) = jax.jacfwd(value_and_aux, has_aux=True)(theta)
        return value, aux, grad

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

    def choose_gradient_mode(self, theta, indices) -> tuple[str, dict]:
        """'reverse' or 'forward' as configured; 'auto' times both on this batch and takes the faster."""
        if self.settings.gradient != "auto":
            return self.settings.gradient, {}
        times = {}
        for mode, f in self.value_and_grad.items():
            jax.block_until_ready(f(theta, indices))  # compile
            t0 = time.perf_counter()
            jax.block_until_ready(f(theta, indices))
            times[mode] = time.perf_counter() - t0
        return min(times, key=times.get), times

    def fingerprint(self) -> str:
        d = {"mc": _mc.fingerprint(self.mc), "tune": dataclasses.asdict(self.settings), "cost": dataclasses.asdict(self.weights)}
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    # -- the run ------------------------------------------------------------------------------------

    def run(self, out, progress: bool = True, stop_after: int | None = None, evaluate_test: bool = True) -> dict:
        """Tune, checkpointing every step into `out`; a rerun resumes from the last checkpoint.

        stop_after: end after that many steps of this call (an interruption, for tests).
        """
        from tqdm import tqdm

        from tuning import outputs

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        s = self.settings
        opt = self.make_optimizer()
        theta0 = jnp.asarray(self.param.from_gains(self.mc.cfg.controller.gains), self.dtype)
        ckpt = _Checkpoint(out, self.fingerprint())
        state = ckpt.load(opt.init(theta0))
        if state is None:
            val0, _ = self.evaluate(theta0, self.val_indices())
            state = {"step": 0, "theta": theta0, "opt_state": opt.init(theta0), "best_theta": theta0,
                     "best_val": float(val0), "bad": 0, "history": [], "val_history": [(0, float(val0))], "mode": None, "mode_times": {}}
        if state["mode"] is None:
            state["mode"], state["mode_times"] = self.choose_gradient_mode(state["theta"], self.train_indices(0))
        grad_fn = self.value_and_grad[state["mode"]]
        bar = tqdm(total=s.steps, initial=state["step"], desc="tune", disable=not progress)
        done_here = 0
        while state["step"] < s.steps and state["bad"] < s.patience:
            if stop_after is not None and done_here >= stop_after:
                break
            step = state["step"]
            value, aux, grad = grad_fn(state["theta"], self.train_indices(step))
            grad = jnp.where(jnp.isfinite(grad), grad, 0.0)  # never a NaN step (none expected)
            updates, state["opt_state"] = opt.update(grad, state["opt_state"], state["theta"])
            state["theta"] = optax.apply_updates(state["theta"], updates)
            gains = self.param.to_gains(state["theta"])
            row = {"step": step + 1, "loss": float(value), **{k: float(v) for k, v in aux.items()},
                   "grad_norm": float(optax.tree.norm(grad)), **_gain_columns(gains)}
            state["history"].append(row)
            state["step"] = step + 1
            if state["step"] % s.val_every == 0 or state["step"] == s.steps:
                val, _ = self.evaluate(state["theta"], self.val_indices())
                state["val_history"].append((state["step"], float(val)))
                if float(val) < state["best_val"]:
                    state["best_val"], state["best_theta"], state["bad"] = float(val), state["theta"], 0
                else:
                    state["bad"] += 1
            ckpt.save(state)
            bar.set_postfix(loss=f"{row['loss']:.4g}", grad=f"{row['grad_norm']:.2g}", viol=int(row["violating"]))
            bar.update(1)
            done_here += 1
        bar.close()
        finished = state["step"] >= s.steps or state["bad"] >= s.patience
        best = self.param.to_gains(state["best_theta"])
        result = {
            "finished": finished,
            "steps": state["step"],
            "early_stopped": state["bad"] >= s.patience,
            "gradient_mode": state["mode"],
            "gradient_mode_times_s": state["mode_times"],
            "best_validation_cost": state["best_val"],
            "initial_validation_cost": state["val_history"][0][1],
            "validation": state["val_history"],
            "best_gains": _gain_columns(best),
            "train_index_range": [0, int(max(self.train_indices(k).max() for k in range(max(state['step'], 1)))) + 1],
            "validation_index_range": [VAL_OFFSET, VAL_OFFSET + s.n_val],
        }
        _write_log(out / "log.csv", state["history"])
        write_gains_toml(best, out / "gains.toml")
        if finished and evaluate_test:
            result["test"] = self.compare_on_test_set(best)
            (out / "comparison.md").write_text(comparison_table(result["test"]) + "\n")
            from tuning import tune_plots

            tune_plots.learning_curves(state["history"], state["val_history"], out / "learning_curves.png")
        outputs.write_json(out / "summary.json", result)
        outputs.write_json(out / "manifest.json", outputs.manifest("tune", self.resolved(), seed=self.mc.sampling.seed))
        return result

    def resolved(self) -> dict:
        r = self.mc.resolved()
        r["tune"] = dataclasses.asdict(self.settings)
        r["cost"] = dataclasses.asdict(self.weights)
        return r

    def compare_on_test_set(self, tuned: Gains) -> dict:
        """The paper's (the config's) gains and the tuned ones on the same fresh test samples."""

        labelled = (("initial", self.mc.cfg.controller.gains), ("tuned", tuned))
        controllers = [self.mc.cfg.controller._replace(gains=Gains(*(np.asarray(x, float) for x in g))) for _, g in labelled]
        # Both gain sets in one compiled, sharded batch over the same test samples.
        batch = _mc.Evaluator(self.mc).summaries_for(_mc.stack_controllers(controllers), TEST_OFFSET, self.settings.n_test)
        certify = (self.mc.sampling.certify_eps, self.mc.sampling.certify_beta)
        rows = {
            label: {"gains": _gain_columns(gains), **_mc.outcome({k: v[i] for k, v in batch.items()}, self.mc.sampling.confidence, certify)}
            for i, (label, gains) in enumerate(labelled)
        }
        rows["test_index_range"] = [TEST_OFFSET, TEST_OFFSET + self.settings.n_test]
        return rows


def _gain_columns(gains: Gains) -> dict:
    out = {}
    for name in GAIN_NAMES:
        v = np.atleast_1d(np.asarray(getattr(gains, name), float))
        if v.size == 1:
            out[name] = float(v[0])
        else:
            out.update({f"{name}{i + 1}": float(x) for i, x in enumerate(v)})
    return out


def comparison_table(test: dict) -> str:
    """Markdown: initial vs tuned gains on the test set."""
    lines = [
        "| gains | mean RMS position error [m] | p95 RMS position error [m] | mean peak torque [N m] | P(all constraints hold) | Clopper-Pearson 95 % |",
        "|---|---|---|---|---|---|",
    ]
    for label in ("initial", "tuned"):
        r = test[label]
        cp = r["satisfaction"]["clopper_pearson"]
        lines.append(
            f"| {label} | {r['rms_position_error_mean']:.4g} | {r['rms_position_error_p95']:.4g} | "
            f"{r['peak_torque_mean']:.3g} | {r['satisfaction']['p_hat']:.4f} ({r['satisfaction']['successes']}/{r['satisfaction']['n']}) | [{cp[0]:.4f}, {cp[1]:.4f}] |"
        )
    return "\n".join(lines)


def write_gains_toml(gains: Gains, path) -> None:
    """`[gains]` as TOML, usable in any config."""
    g = {name: (np.asarray(getattr(gains, name), float).tolist()) for name in GAIN_NAMES}
    _mc.write_toml({"gains": g}, path)


def _write_log(path: Path, rows: list) -> None:
    if not rows:
        return
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


class _Checkpoint:
    """theta, the optimiser state and the loop's bookkeeping after every step, written atomically."""

    def __init__(self, out: Path, fingerprint: str):
        self.path = out / "checkpoint.npz"
        self.meta = out / "checkpoint.json"
        self.fingerprint = fingerprint

    def save(self, state: dict) -> None:
        leaves = jtu.tree_leaves(state["opt_state"])
        arrays = {"theta": np.asarray(state["theta"]), "best_theta": np.asarray(state["best_theta"])}
        arrays.update({f"opt_{i}": np.asarray(x) for i, x in enumerate(leaves)})
        tmp = self.path.with_name("checkpoint.tmp.npz")
        np.savez(tmp, **arrays)
        meta = {k: state[k] for k in ("step", "best_val", "bad", "history", "val_history", "mode", "mode_times")}
        meta["fingerprint"] = self.fingerprint
        tmp_meta = self.meta.with_suffix(".tmp")
        tmp_meta.write_text(json.dumps(meta))
        os.replace(tmp, self.path)
        os.replace(tmp_meta, self.meta)

    def load(self, opt_state_template):
        if not (self.path.exists() and self.meta.exists()):
            return None
        meta = json.loads(self.meta.read_text())
        if meta.get("fingerprint") != self.fingerprint:
            raise ConfigError(f"{self.path.parent} holds a checkpoint of a different tuning config: use another --out")
        z = np.load(self.path)
        treedef = jtu.tree_structure(opt_state_template)
        template = jtu.tree_leaves(opt_state_template)
        leaves = [jnp.asarray(z[f"opt_{i}"], dtype=t.dtype) for i, t in enumerate(template)]
        state = {k: meta[k] for k in ("step", "best_val", "bad", "history", "mode", "mode_times")}
        state["val_history"] = [tuple(v) for v in meta["val_history"]]
        state["theta"] = jnp.asarray(z["theta"])
        state["best_theta"] = jnp.asarray(z["best_theta"])
        state["opt_state"] = jtu.tree_unflatten(treedef, leaves)
        return state
