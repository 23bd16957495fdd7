"""Batch Monte Carlo: N sampled scenarios as one vmapped, sharded, chunked batch, with statistics.

    mc = load("experiments/configs/mc_paper.toml")
    result = run(mc, "runs/mc")          # chunks on disk as they finish; a rerun resumes

Sample i is a pure function of (seed, i) (see `tuning.scenarios`), so results do not depend on the
chunk size, the device count or on interruptions. Each chunk is one call of a jitted
`vmap(draw -> simulate)` whose sample axis is sharded over a `Mesh` of the local devices; only the
per-sample `Summary` leaves the devices. A small subset of samples (the first `trajectories`
indices) is re-run with full trajectories for the envelope plots.

Multi-host: call `jax.distributed.initialize()` before `run` on every host; `jax.devices()` then
spans all hosts and the same mesh shards each chunk across them (each host must see the same
config and write to its own --out, or only process 0 writes). Not testable on one machine.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from omnijax import config as _config
from omnijax import rollout as _rollout
from omnijax.constraints import FAMILIES
from tuning import scenarios as _scenarios
from tuning import stats as _stats

ConfigError = _config.ConfigError


@dataclasses.dataclass(frozen=True)
class Sampling:
    """The `[sampling]` table: n samples from `seed`, evaluated `chunk_size` at a time; the first
    `trajectories` samples are also kept as full trajectories; intervals at `confidence`; the
    certificate asks whether P(violation) <= certify_eps at confidence 1 - certify_beta."""

    n: int = 1000
    seed: int = 0
    chunk_size: int = 1024
    trajectories: int = 64
    confidence: float = 0.95
    certify_eps: float = 1e-2
    certify_beta: float = 1e-3


_SAMPLING_SPEC = {
    "n": lambda p, v: _config._number(p, v, lo=1, strict=False, integer=True),
    "seed": lambda p, v: _config._number(p, v, lo=0, strict=False, integer=True),
    "chunk_size": lambda p, v: _config._number(p, v, lo=1, strict=False, integer=True),
    "trajectories": lambda p, v: _config._number(p, v, lo=0, strict=False, integer=True),
    "confidence": lambda p, v: _open_unit(p, v),
    "certify_eps": lambda p, v: _open_unit(p, v),
    "certify_beta": lambda p, v: _open_unit(p, v),
}


def _open_unit(path, v):
    v = _config._number(path, v)
    if not 0.0 < v < 1.0:
        raise ConfigError(f"{path} = {v!r} must lie in (0, 1)")
    return v


@dataclasses.dataclass(frozen=True)
class Rare:
    """The `[rare]` table: cross-entropy importance sampling after the plain run (`tuning.rare`)."""

    enabled: bool = False
    n_per_level: int = 1000
    rho: float = 0.1
    max_levels: int = 12
    n_final: int = 2000
    seed: int = 1


def _bool(path, v):
    if not isinstance(v, bool):
        raise ConfigError(f"{path} = {v!r} must be true or false")
    return v


_RARE_SPEC = {
    "enabled": _bool,
    "n_per_level": lambda p, v: _config._number(p, v, lo=10, strict=False, integer=True),
    "rho": lambda p, v: _open_unit(p, v),
    "max_levels": lambda p, v: _config._number(p, v, lo=1, strict=False, integer=True),
    "n_final": lambda p, v: _config._number(p, v, lo=10, strict=False, integer=True),
    "seed": lambda p, v: _config._number(p, v, lo=0, strict=False, integer=True),
}


@dataclasses.dataclass(frozen=True)
class MonteCarlo:
    """A parsed Monte Carlo config: the nominal `SimConfig`, the random components, the sampling."""

    cfg: _config.SimConfig
    space: _scenarios.ScenarioSpace
    sampling: Sampling
    raw: dict  # the config as given (distribution tables included), for the manifest
    rare: Rare = Rare()

    def resolved(self) -> dict:
        """The resolved config: defaults filled in, each random component as its distribution."""
        r = copy.deepcopy(self.cfg.resolved)
        for s in self.space.sampled:
            dist = {s.kind: list(s.params)}
            if s.index is None:
                r[s.section][s.key] = dist
            else:
                r[s.section][s.key][s.index] = dist
        r["sampling"] = dataclasses.asdict(self.sampling)
        r["rare"] = dataclasses.asdict(self.rare)
        return r


def from_dict(d: dict, **overrides) -> MonteCarlo:
    """Parse a Monte Carlo config (a simulate config plus distributions and `[sampling]`)."""
    d = dict(d)
    table = d.pop("sampling", {})
    _config._check_keys("sampling", table, list(_SAMPLING_SPEC))
    kw = {k: _SAMPLING_SPEC[k](f"sampling.{k}", v) for k, v in table.items()}
    for k, v in overrides.items():
        if v is not None:
            kw[k] = _SAMPLING_SPEC[k](f"sampling.{k}", v)
    rare_table = d.pop("rare", {})
    _config._check_keys("rare", rare_table, list(_RARE_SPEC))
    rare = Rare(**{k: _RARE_SPEC[k](f"rare.{k}", v) for k, v in rare_table.items()})
    cfg, space = _scenarios.from_config(d)
    if rare.enabled and space.dim == 0:
        raise ConfigError("rare.enabled = true needs at least one distribution in [initial], [disturbance] or [plant]")
    return MonteCarlo(cfg, space, Sampling(**kw), d, rare)


def load(path, **overrides) -> MonteCarlo:
    """Read a Monte Carlo TOML config (`from_dict`); overrides (e.g. n=...) replace `[sampling]`."""
    return from_dict(_config.read_toml(path), **overrides)


# ----------------------------------------------------------------------------------------------------
# The batched evaluation.


def flatten_summary(summary) -> dict[str, np.ndarray]:
    """A batched `Summary` as flat NumPy arrays: e.g. `min_margin_z1` (n, 3), `family_violated_pose` (n,)."""
    out = {}
    for name, value in summary._asdict().items():
        if isinstance(value, tuple) and hasattr(value, "_fields"):
            for fam, v in value._asdict().items():
                out[f"{name}_{fam}"] = np.asarray(v)
        else:
            out[name] = np.asarray(value)
    return out


class Evaluator:
    """The jitted `indices -> (u, x, noise_seed, Summary)` of one Monte Carlo config, sharded."""

    def __init__(self, mc: MonteCarlo, devices=None):
        self.mc = mc
        self.devices = list(devices if devices is not None else jax.devices())
        self.mesh = Mesh(np.array(self.devices), ("samples",))
        self.sharding = NamedSharding(self.mesh, PartitionSpec("samples"))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())
        cfg = mc.cfg
        dtype = jnp.dtype(cfg.settings.dtype)
        self.dtype = dtype
        self.args = jax.device_put(
            tuple(_rollout._as_arrays(x, dtype) for x in (cfg.controller, cfg.scenario, cfg.reference, cfg.bounds)),
            self.replicated,
        )
        space, seed, settings = mc.space, mc.sampling.seed, cfg.settings
        base = dataclasses.replace(cfg, scenario=self.args[1])

        def rollout(controller, args, u, noise_seed, save):
            _, _, reference, bounds = args
            scenario = _scenarios.scenario(base, space, _scenarios.values(space, u), noise_seed)
            return _rollout.simulate(controller, scenario, reference, bounds, settings, save)

        def one(args, index, save):
            u, noise_seed = _scenarios.draw_u(seed, index, space.dim, dtype)
            traj, summary = rollout(args[0], args, u, noise_seed, save)
            return (u, _scenarios.values(space, u), noise_seed, summary) if not save else traj

        def with_controller(args, controller, index):
            u, noise_seed = _scenarios.draw_u(seed, index, space.dim, dtype)
            return rollout(controller, args, u, noise_seed, False)[1]

        def from_u(args, u, noise_seed):
            return rollout(args[0], args, u, noise_seed, False)[1]

        self._summaries = jax.jit(jax.vmap(lambda a, i: one(a, i, False), in_axes=(None, 0)))
        self._from_u = jax.jit(jax.vmap(from_u, in_axes=(None, 0, 0)))
        self._with_controller = jax.jit(jax.vmap(with_controller, in_axes=(None, 0, 0)))
        self._trajectories = jax.jit(jax.vmap(lambda a, i: one(a, i, True), in_axes=(None, 0)))

    def padded(self, size: int) -> int:
        """`size` rounded up to a multiple of the device count (every device gets equal work)."""
        k = len(self.devices)
        return -(-size // k) * k

    def summaries(self, start: int, size: int) -> dict[str, np.ndarray]:
        """Per-sample outcomes of samples [start, start + size): index, u, x, noise_seed, Summary."""
        n = self.padded(size)
        idx = jax.device_put(np.arange(start, start + n, dtype=np.int32), self.sharding)
        u, x, noise_seed, summary = self._summaries(self.args, idx)
        out = {"index": np.asarray(idx), "u": np.asarray(u), "x": np.asarray(x), "noise_seed": np.asarray(noise_seed)}
        out.update(flatten_summary(summary))
        return {k: v[:size] for k, v in out.items()}

    def summaries_for(self, controllers, start: int, size: int) -> dict[str, np.ndarray]:
        """Per-sample outcomes of G controllers on the same samples [start, start + size).

        controllers: a `Controller` whose leaves have a leading axis G (`stack_controllers`); gains,
        barrier widths, torque limits and the nominal model are all traced, so a sweep over any of
        them is one compiled program. The G * size rollouts are one flattened batch, sharded like
        `summaries`. Returns `flatten_summary` arrays of shape (G, size, ...).
        """
        controllers = _rollout._as_arrays(controllers, self.dtype)
        g = int(jtu.tree_leaves(controllers)[0].shape[0])
        total = g * size
        n = self.padded(total)
        which = np.minimum(np.arange(n) // size, g - 1)
        index = (start + np.arange(n) % size).astype(np.int32)
        flat = jtu.tree_map(lambda a: jax.device_put(np.asarray(a)[which], self.sharding), controllers)
        summary = self._with_controller(self.args, flat, jax.device_put(index, self.sharding))
        out = flatten_summary(summary)
        return {k: v[:total].reshape((g, size) + v.shape[1:]) for k, v in out.items()}

    def summaries_at(self, u, noise_seed):
        """`Summary` (NumPy, batched) of the scenarios given by standard normal draws u (n, dim)
        and noise seeds (n,): what an importance sampler evaluates."""
        u = np.asarray(u, self.dtype)
        size = len(u)
        n = self.padded(size)
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], n - size, axis=0)])  # noqa: E731
        summary = self._from_u(
            self.args,
            jax.device_put(pad(u), self.sharding),
            jax.device_put(pad(np.asarray(noise_seed, np.int32)), self.sharding),
        )
        return jtu.tree_map(lambda a: np.asarray(a)[:size], summary)

    def trajectories(self, indices) -> _rollout.Trajectory:
        """Full trajectories of the given samples (a small subset: memory grows with the horizon)."""
        indices = np.asarray(indices, dtype=np.int32)
        n = self.padded(len(indices))
        idx = np.concatenate([indices, np.full(n - len(indices), indices[-1] if len(indices) else 0, np.int32)])
        traj = self._trajectories(self.args, jax.device_put(idx, self.sharding))
        return jtu.tree_map(lambda a: np.asarray(a)[: len(indices)], traj)


def stack_controllers(controllers) -> "_rollout.Controller":
    """A list of `Controller`s as one with a leading axis on every leaf (for `summaries_for`)."""

    def as_numpy(tree):  # tuples inside the NamedTuples are values ((3,) gains), not pytree nodes
        if isinstance(tree, tuple) and hasattr(tree, "_fields"):
            return type(tree)(*(as_numpy(v) for v in tree))
        return np.asarray(tree, float)

    return jtu.tree_map(lambda *xs: np.stack(xs), *(as_numpy(c) for c in controllers))


# ----------------------------------------------------------------------------------------------------
# Chunks on disk, resume.


def fingerprint(mc: MonteCarlo) -> str:
    """What the chunk files depend on: everything but n (a larger n reuses the finished chunks)."""
    r = mc.resolved()
    r["sampling"] = {k: v for k, v in r["sampling"].items() if k in ("seed", "chunk_size")}
    r.pop("rare")
    return hashlib.sha256(json.dumps(r, sort_keys=True).encode()).hexdigest()[:16]


def _chunk_path(out: Path, k: int) -> Path:
    return out / "chunks" / f"chunk_{k:06d}.npz"


def _save_npz(path: Path, arrays: dict) -> None:
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # a kill never leaves half a chunk


def evaluate(mc: MonteCarlo, out: Path, devices=None, progress: bool = True, evaluator=None) -> dict[str, np.ndarray]:
    """All n per-sample outcomes, computing only the chunks that are not already in `out/chunks`."""
    from tqdm import tqdm

    out = Path(out)
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    fp = fingerprint(mc)
    state_path = out / "mc_state.json"
    if state_path.exists():
        old = json.loads(state_path.read_text()).get("fingerprint")
        if old != fp:
            raise ConfigError(
                f"{out} holds chunks of a different Monte Carlo config (fingerprint {old}, now {fp}): "
                "use another --out, or delete its chunks/ folder"
            )
    else:
        state_path.write_text(json.dumps({"fingerprint": fp}) + "\n")
    size = mc.sampling.chunk_size
    n_chunks = -(-mc.sampling.n // size)
    todo = [k for k in range(n_chunks) if not _chunk_path(out, k).exists()]
    ev = evaluator or Evaluator(mc, devices)
    bar = tqdm(total=mc.sampling.n, unit="sample", desc="mc", disable=not progress, initial=min(mc.sampling.n, (n_chunks - len(todo)) * size))
    for k in todo:
        _save_npz(_chunk_path(out, k), ev.summaries(k * size, size))
        bar.update(min(size, mc.sampling.n - k * size))
    bar.close()
    chunks = [dict(np.load(_chunk_path(out, k))) for k in range(n_chunks)]
    return {name: np.concatenate([c[name] for c in chunks])[: mc.sampling.n] for name in chunks[0]}


# ----------------------------------------------------------------------------------------------------
# Statistics of the outcomes.


def satisfaction(samples: dict, confidence: float) -> dict:
    """P(constraints hold on [0, T]) overall and per family, with intervals (`tuning.stats`).

    A sample with a numerical failure counts as a violation in every family (its outcome is unknown).
    """
    failed = samples["failed"].astype(bool)
    n = len(failed)
    out = {"all": _stats.proportion(int(np.sum(~samples["violated"].astype(bool))), n, confidence)}
    for fam in FAMILIES:
        ok = ~samples[f"family_violated_{fam}"].astype(bool) & ~failed
        out[fam] = _stats.proportion(int(np.sum(ok)), n, confidence)
    return out


def _describe(x: np.ndarray, confidence: float) -> dict:
    from scipy import stats

    x = np.asarray(x, float)
    d = {"mean": float(np.mean(x)), "std": float(np.std(x, ddof=1)) if x.size > 1 else 0.0}
    if x.size > 1 and np.ptp(x) > 0:
        d["mean_ci"] = [float(v) for v in stats.ttest_1samp(x, 0.0).confidence_interval(confidence)]
    for q in (0.05, 0.5, 0.95):
        key = f"q{int(round(q * 100)):02d}"
        d[key] = float(np.quantile(x, q))
        if x.size > 1 and np.ptp(x) > 0:
            ci = stats.quantile_test(x, q=d[key], p=q).confidence_interval(confidence)
            # An end that N samples cannot resolve (e.g. the 95 % quantile's upper end at N = 20)
            # comes back as NaN: it is written as null, never as a number.
            d[key + "_ci"] = [float(v) if np.isfinite(v) else None for v in (ci.low, ci.high)]
    d["min"], d["max"] = float(np.min(x)), float(np.max(x))
    return d


def distributions(samples: dict, confidence: float) -> dict:
    """Mean, 5/50/95 % quantiles (with distribution-free intervals), min and max of the outcomes."""
    axes = ("x", "y", "theta")
    out = {}
    for name in ("rms_error", "final_error", "peak_torque"):
        for i, a in enumerate(axes if name != "peak_torque" else ("1", "2", "3")):
            out[f"{name}_{a}"] = _describe(samples[name][:, i], confidence)
    out["worst_margin"] = _describe(samples["worst_margin"], confidence)
    for fam in FAMILIES:
        out[f"min_margin_{fam}"] = _describe(samples[f"min_margin_{fam}"].min(axis=1), confidence)
    return out


def report(mc: MonteCarlo, samples: dict) -> dict:
    """The statistics of `summary.json`: satisfaction, failures, distributions, certificate."""
    conf = mc.sampling.confidence
    sat = satisfaction(samples, conf)
    n = len(samples["violated"])
    violations = n - sat["all"]["successes"]
    return {
        "n": n,
        "satisfaction": sat,
        "numerical_failures": int(np.sum(samples["failed"])),
        "certificate": _stats.certificate(violations, n, mc.sampling.certify_eps, mc.sampling.certify_beta),
        "distributions": distributions(samples, conf),
    }


def outcome(samples: dict, confidence: float, certify=None) -> dict:
    """The statistics one row of a table needs, from `flatten_summary` arrays of one controller:
    P(all constraints hold) with intervals, violations by family and at t = 0, tracking and torque
    (position errors are the norm of the x, y components); certify = (eps, beta) adds a certificate."""
    violated = samples["violated"].astype(bool)
    n = int(violated.size)
    pos_rms = np.hypot(samples["rms_error"][:, 0], samples["rms_error"][:, 1])
    pos_final = np.hypot(samples["final_error"][:, 0], samples["final_error"][:, 1])
    peak = samples["peak_torque"].max(axis=1)
    out = {
        "n": n,
        "satisfaction": _stats.proportion(int(np.sum(~violated)), n, confidence),
        # A start outside a barrier (z2(0) depends on k_a) is infeasible, not a closed-loop failure.
        "violations_at_start": int(np.sum(violated & (samples["first_violation_time"] <= 0.0))),
        "family_violations": {f: int(np.sum(samples[f"family_violated_{f}"])) for f in ("z1", "z2", "pose", "twist")},
        "numerical_failures": int(np.sum(samples["failed"])),
        "rms_position_error_mean": float(pos_rms.mean()),
        "rms_position_error_p95": float(np.quantile(pos_rms, 0.95)),
        "final_position_error_mean": float(pos_final.mean()),
        "final_heading_error_mean": float(samples["final_error"][:, 2].mean()),
        "peak_torque_mean": float(peak.mean()),
        "peak_torque_p95": float(np.quantile(peak, 0.95)),
        "worst_margin_min": float(samples["worst_margin"].min()),
    }
    if certify is not None:
        out["certificate"] = _stats.certificate(int(np.sum(violated)), n, *certify)
    return out


def run(mc: MonteCarlo, out, devices=None, progress: bool = True, plots: bool = True) -> dict:
    """Evaluate, write `summary.json`, `samples.npz`, the manifest and the figures into `out`."""
    from tuning import outputs

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ev = Evaluator(mc, devices)
    samples = evaluate(mc, out, progress=progress, evaluator=ev)
    t_eval = time.perf_counter() - t0
    t1 = time.perf_counter()
    stats_ = report(mc, samples)
    t_stats = time.perf_counter() - t1
    _save_npz(out / "samples.npz", {**samples, "x_names": np.array(mc.space.names or [""])[: mc.space.dim]})
    n_traj = min(mc.sampling.trajectories, mc.sampling.n)
    if plots and n_traj > 0:
        from tuning import mc_plots

        traj = ev.trajectories(np.arange(n_traj))
        mc_plots.envelopes(traj, mc.cfg.controller.barrier, out / "envelopes.png")
        mc_plots.margin_histograms(samples, out / "margins_hist.png")
        mc_plots.estimate_vs_n(samples, mc.sampling.confidence, out / "estimate_vs_n.png")
    if mc.rare.enabled:
        from tuning import rare

        r = mc.rare
        stats_["rare_event"] = rare.cross_entropy(
            mc, r.n_per_level, r.rho, r.max_levels, r.n_final, r.seed, mc.sampling.confidence, evaluator=ev
        )
    steps = mc.cfg.settings.n_steps
    stats_["timing"] = {
        "wall_s": time.perf_counter() - t0,
        "evaluate_s": t_eval,
        "statistics_s": t_stats,
        "sample_steps_per_s": mc.sampling.n * steps / t_eval if t_eval > 0 else None,
    }
    outputs.write_json(out / "summary.json", stats_)
    outputs.write_json(out / "manifest.json", outputs.manifest("mc", mc.resolved(), seed=mc.sampling.seed))
    return stats_


def sample_config(out, index: int) -> dict:
    """A plain config that `omnijax simulate` runs to reproduce sample `index` of the run in `out`."""
    out = Path(out)
    manifest = json.loads((out / "manifest.json").read_text())
    mc = from_dict(manifest["config"])
    samples = np.load(out / "samples.npz")
    where = np.nonzero(samples["index"] == index)[0]
    if where.size == 0:
        raise ConfigError(f"sample {index} is not in {out}/samples.npz (n = {len(samples['index'])})")
    j = int(where[0])
    if list(samples["x_names"][: mc.space.dim]) != mc.space.names:
        raise ConfigError(f"{out}/samples.npz does not match its manifest (random components differ)")
    return _scenarios.sample_config(mc.cfg.resolved, mc.space, samples["x"][j], samples["noise_seed"][j])


def write_toml(d: dict, path, header: str = "") -> None:
    """Write a config of tables of numbers, strings, lists and inline tables (distributions) as TOML
    (floats by repr, which round-trips exactly)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):  # an inline table, e.g. a distribution {uniform = [lo, hi]}
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        if isinstance(v, float) and not math.isfinite(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)

    lines = [f"# {line}" for line in header.splitlines()] + ([""] if header else [])
    for section, table in d.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {value(v)}" for k, v in table.items()]
        lines.append("")
    Path(path).write_text("\n".join(lines))
