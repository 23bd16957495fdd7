"""`omnijax study`: one command reproduces the paper, answers the questions it leaves open, and
writes a self-contained report.

    result = run(DEFAULT, "runs/study")            # or: omnijax study --out runs/study

A study config is a Monte Carlo config (the scenario distribution, `[sim]`, `[sampling]`), plus the
`[cost]` and `[tune]` tables of `tuning.tune` and a `[study]` table (`StudySettings`). `DEFAULT` is
the built-in one; `experiments/configs/study.toml` is the same config written out. Parts, each in
its own sub-folder of the output, each resumable (a finished part is not recomputed; the Monte Carlo
chunks and the tuner's checkpoint resume within a part):

  paper        Figs. 2 and 3 on the paper's Sect. 4 scenario, and its claims in numbers
  mc           Monte Carlo of the paper's gains over the scenario distribution (`tuning.montecarlo`)
  tune         gradient tuning from the paper's gains, certified on fresh samples (`tuning.tune`)
  sweeps       Theorem 1's knobs: eps x gamma_d and k_a x k_b grids, each one vmapped batch
  baselines    the quadratic-Lyapunov backstepping and the BLF law without adaptation (`sim.law`),
               on the distribution and with its disturbances scaled up
  saturation   P(satisfy) and tracking against the per-wheel torque limit

`scale` multiplies every sample count (not the tuner's steps): 0.01 for a smoke test, 100 for
10^6 Monte Carlo samples on a GPU. Every number of the report comes from the run that wrote it.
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

import jax.tree_util as jtu
import numpy as np

from omnijax import config as _config
from omnijax import reference as _reference
from tuning import montecarlo as _mc
from tuning import tune as _tune

ConfigError = _config.ConfigError
PARTS = ("paper", "mc", "tune", "sweeps", "baselines", "saturation")
LAW_LABELS = {
    "blf": "BLF backstepping (paper, eqs. 10, 12)",
    "quadratic": "quadratic-Lyapunov backstepping (no barrier terms)",
    "no_adaptation": "BLF without the adaptive law (d_hat = 0)",
}
MAX_BATCH = 16384  # rollouts per compiled call of a sweep (memory: one Summary each, plus carries)
_TWO_PI = 2 * math.pi

# The study's scenario distribution is that of experiments/configs/mc_paper.toml: initial pose errors
# filling most of the barrier, disturbances of random bias (|b| <= 0.2), amplitude (<= 0.3), frequency
# (0.01..2 rad/s, log-uniform) and phase -- up to ten times the paper's 0.05 --, the plant +-20 % off the
# controller's model, the controller sampled at 50 Hz with zero-order hold and 4 N m per wheel.
DEFAULT = {
    "initial": {"pose": [{"uniform": [-0.5, 0.5]}, {"uniform": [-0.25, 0.25]}, {"uniform": [0.135, 1.435]}]},
    "disturbance": {
        "bias": [{"uniform": [-0.2, 0.2]}] * 3,
        "amp": [{"uniform": [0.0, 0.3]}] * 3,
        "freq": [{"loguniform": [0.01, 2.0]}] * 3,
        "phase": [{"uniform": [0.0, _TWO_PI]}] * 3,
    },
    "plant": {
        "m": {"uniform": [7.52, 11.28]},
        "Iv": {"uniform": [9.0, 13.5]},
        "Iw": {"uniform": [0.016864, 0.025296]},
        "c": {"loguniform": [1e-6, 1e-4]},
        "k": {"uniform": [0.8, 1.2]},
    },
    "sim": {"T": 45.0, "dt": 0.01, "dtype": "float32", "mode": "sampled", "control_period": 0.02, "torque_max": 4.0},
    "sampling": {"seed": 0, "chunk_size": 4096, "trajectories": 64, "confidence": 0.95, "certify_eps": 0.01, "certify_beta": 0.001},
    "cost": {"tracking": 1.0, "barrier": 0.01, "effort": 0.001, "delta": 0.05},
    # k_a <= 1.7: z2(0) = -J^T (x_d'(0) - k_a z1(0)) stays inside the barrier k2 for every initial pose of
    # the distribution (beyond, some starts are infeasible: the k_a x k_b sweep shows it).
    "tune": {"params": ["ka", "kb", "eps", "gamma_d"], "bounds": {"ka": [0.3, 1.7]}, "steps": 30, "batch": 32,
             "n_val": 128, "val_every": 5, "learning_rate": 0.05},
    "study": {
        "n_mc": 10000,
        "n_test": 4000,
        "n_sweep": 256,
        "n_baseline": 2000,
        "n_saturation": 1000,
        "paper_T": 45.0,
        "settled_after": 10.0,
        "eps": [0.3, 1.0, 3.0, 10.0, 30.0],
        "gamma_d": [0.1, 0.5, 1.0, 4.0, 16.0],
        "gain_scale": [0.25, 0.5, 1.0, 2.0, 4.0],
        "torque_max": [math.inf, 4.0, 2.0, 1.0, 0.75, 0.5, 0.35, 0.25],
        "disturbance_scale": [1.0, 3.0, 6.0],
    },
}


@dataclasses.dataclass(frozen=True)
class StudySettings:
    """The `[study]` table. n_*: samples of each part at scale 1 (n_sweep per grid point, n_baseline
    per law and scenario set, n_saturation per limit); paper_T: horizon of the paper's scenario [s];
    settled_after: the time after which the paper's error is "settled" [s]; eps, gamma_d: the grid of
    the first sweep; gain_scale: factors on the paper's k_a (rows) and k_b (columns) of the second;
    torque_max: the per-wheel limits of the saturation part [N m] (inf: none); disturbance_scale:
    the factors on every disturbance bias and amplitude range at which the baselines are compared
    (1: the distribution itself)."""

    n_mc: int = 10000
    n_test: int = 4000
    n_sweep: int = 256
    n_baseline: int = 2000
    n_saturation: int = 1000
    paper_T: float = 45.0
    settled_after: float = 10.0
    eps: tuple = (0.3, 1.0, 3.0, 10.0, 30.0)
    gamma_d: tuple = (0.1, 0.5, 1.0, 4.0, 16.0)
    gain_scale: tuple = (0.25, 0.5, 1.0, 2.0, 4.0)
    torque_max: tuple = (math.inf, 4.0, 2.0, 1.0, 0.75, 0.5, 0.35, 0.25)
    disturbance_scale: tuple = (1.0, 3.0, 6.0)

    def scaled(self, name: str, scale: float) -> int:
        return max(1, int(round(getattr(self, name) * scale)))


def _count(p, v):
    return _config._number(p, v, lo=1, strict=False, integer=True)


def _grid(p, v, positive_inf=False):
    if not isinstance(v, list) or not v:
        _config._fail(p, v, "must be a non-empty list of numbers")
    out = []
    for i, x in enumerate(v):
        if positive_inf and isinstance(x, float) and x == math.inf:
            out.append(x)
        else:
            out.append(_config._number(f"{p}[{i}]", x, lo=0.0))
    return tuple(out)


_STUDY_SPEC = {
    "n_mc": _count,
    "n_test": _count,
    "n_sweep": _count,
    "n_baseline": _count,
    "n_saturation": _count,
    "paper_T": lambda p, v: _config._number(p, v, lo=0.0),
    "settled_after": lambda p, v: _config._number(p, v, lo=0.0, strict=False),
    "eps": _grid,
    "gamma_d": _grid,
    "gain_scale": _grid,
    "torque_max": lambda p, v: _grid(p, v, positive_inf=True),
    "disturbance_scale": _grid,
}


@dataclasses.dataclass(frozen=True)
class Study:
    """A parsed study config: the raw tables, `[study]`, the scale, and the configs of its parts."""

    raw: dict
    settings: StudySettings
    scale: float

    @property
    def mc_tables(self) -> dict:
        """The Monte Carlo config of the paper's gains (`omnijax mc`), at this scale."""
        d = {k: copy.deepcopy(v) for k, v in self.raw.items() if k not in ("study", "tune", "cost")}
        d.setdefault("sampling", {})["n"] = self.settings.scaled("n_mc", self.scale)
        return d

    @property
    def tune_tables(self) -> dict:
        """The tuning config (`omnijax tune`), its test set at this scale."""
        d = {k: copy.deepcopy(v) for k, v in self.raw.items() if k != "study"}
        d.setdefault("tune", {})["n_test"] = self.settings.scaled("n_test", self.scale)
        return d

    def law_tables(self, law: str, factor: float = 1.0) -> dict:
        """The Monte Carlo config of one control law (`sim.law`), every disturbance bias and amplitude
        range multiplied by `factor`."""
        d = self.mc_tables
        d["sim"] = {**d.get("sim", {}), "law": law}
        d["sampling"]["n"] = self.settings.scaled("n_baseline", self.scale)
        if factor != 1.0:
            f = factor
            dist = d.setdefault("disturbance", {})
            for key in ("bias", "amp"):
                if key in dist:
                    dist[key] = _scale_ranges(dist[key], f)
        return d

    def fingerprint(self) -> str:
        blob = json.dumps({"raw": self.raw, "scale": self.scale}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _scale_ranges(value, f):
    """A number, a distribution table or a list of them with every parameter multiplied by f (for
    uniform, loguniform, normal and truncnormal alike this scales the random variable by f)."""
    if isinstance(value, list):
        return [_scale_ranges(v, f) for v in value]
    if isinstance(value, dict):
        return {kind: [p * f for p in params] for kind, params in value.items()}
    return value * f


def from_dict(d: dict, scale: float = 1.0) -> Study:
    """Parse and check a study config; every part's config is built (and so validated) here, before
    anything is traced."""
    if not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
        raise ConfigError(f"--scale = {scale!r} must be a finite number > 0")
    d = copy.deepcopy(dict(d))
    table = d.get("study", {})
    _config._check_keys("study", table, list(_STUDY_SPEC))
    settings = StudySettings(**{k: _STUDY_SPEC[k](f"study.{k}", v) for k, v in table.items()})
    study = Study(d, settings, float(scale))
    _mc.from_dict(study.mc_tables)
    _tune.Tuner.from_dict(study.tune_tables)
    for law in LAW_LABELS:
        for f in settings.disturbance_scale:
            _mc.from_dict(study.law_tables(law, f))
    return study


def load(path, scale: float = 1.0) -> Study:
    return from_dict(_config.read_toml(path), scale)


HEADER = """The built-in study of `omnijax study` (tuning.study.DEFAULT), written by
omnijax study --export-configs experiments/configs/study
Run: omnijax study --config experiments/configs/study/study.toml [--scale S] [--only PART ...]"""
PART_HEADERS = {
    "paper": "Part 1 of the study: the paper's Sect. 4 scenario. Run: omnijax simulate --config FILE",
    "mc": "Part 2 of the study: Monte Carlo of the paper's gains. Run: omnijax mc --config FILE [--n N]",
    "tune": "Part 3 of the study: tuning and test-set certification. Run: omnijax tune --config FILE",
    "law": "Part 5 of the study: {label}, disturbance ranges x the factor in the\n"
           "file name. Run: omnijax mc --config FILE [--n N]",
}


def part_configs(study: Study) -> dict[str, dict]:
    """Each part as a config the plain commands run: file name -> tables."""
    return {name: tables for name, (tables, _) in _part_configs(study).items()}


def _part_configs(study: Study) -> dict[str, tuple[dict, str]]:
    paper = {"sim": {"T": study.settings.paper_T}}
    out = {
        "study_paper.toml": (paper, PART_HEADERS["paper"]),
        "study_mc.toml": (study.mc_tables, PART_HEADERS["mc"]),
        "study_tune.toml": (study.tune_tables, PART_HEADERS["tune"]),
    }
    for law, label in LAW_LABELS.items():
        for f in study.settings.disturbance_scale:
            out[f"study_{law}_d{f:g}.toml"] = (study.law_tables(law, f), PART_HEADERS["law"].format(label=label))
    return out


def export_configs(study: Study, folder) -> None:
    """Write the study config (`study.toml`) and each part's config, with a header saying how to run
    it, into `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _mc.write_toml(study.raw, folder / "study.toml", HEADER)
    for name, (tables, header) in _part_configs(study).items():
        _mc.write_toml(tables, folder / name, header)


# ----------------------------------------------------------------------------------------------------
# Helpers shared by the parts.


def paper_claims(traj, summary, settled_after: float, barrier) -> dict:
    """The paper's statements in numbers: every constraint held over the horizon (Theorem 1), and the
    tracking error settled into a small set after `settled_after` seconds (Fig. 2)."""
    t = np.asarray(traj.t)
    late = np.abs(np.asarray(traj.z1))[t >= settled_after]
    if late.size == 0:
        late = np.abs(np.asarray(traj.z1))[-1:]
    k1 = np.asarray(barrier.k1, float)
    settled = late.max(axis=0)
    return {
        "all_constraints_held": not bool(summary.violated),
        "all_z_inside_barrier": not bool(summary.family_violated.z1 or summary.family_violated.z2),
        "min_margin": {k: float(np.min(v)) for k, v in summary.min_margin._asdict().items()},
        "settled_after_s": float(settled_after),
        "settled_error": settled.tolist(),
        "settled_error_over_barrier": (settled / k1).tolist(),
        "max_position_error_settled_m": float(settled[:2].max()),
        "max_heading_error_settled_rad": float(settled[2]),
        "final_error": np.asarray(summary.final_error).tolist(),
        "peak_torque_Nm": np.asarray(summary.peak_torque).tolist(),
    }


def _sweep(ev, controllers, n: int, start: int = 0) -> dict:
    """`Evaluator.summaries_for` over G controllers in blocks of at most MAX_BATCH rollouts; every
    block has the same size, so the whole sweep compiles once."""
    g = int(np.shape(jtu.tree_leaves(controllers)[0])[0])
    block = max(1, min(n, MAX_BATCH // g))
    parts = [ev.summaries_for(controllers, start + k, block) for k in range(0, n, block)]
    return {key: np.concatenate([p[key] for p in parts], axis=1)[:, :n] for key in parts[0]}


# ----------------------------------------------------------------------------------------------------
# The parts. Each takes the study and its folder and returns a JSON-ready dict.


def part_paper(study: Study, out: Path, progress: bool) -> dict:
    from tuning import outputs, plots

    cfg = _config.from_dict({"sim": {"T": study.settings.paper_T}})
    traj, summary = cfg.simulate()
    k1, k2 = np.asarray(cfg.controller.barrier.k1), np.asarray(cfg.controller.barrier.k2)
    plots.fig2_errors(traj, k1, k2, out / "fig2_errors.png", "Fig. 2 regenerated: tracking errors z1, z2 and barriers (dashed)")
    ref = _reference.on_grid(cfg.reference, traj.t)
    plots.fig3_tracking(traj, ref.pos, out / "fig3_tracking.png", "Fig. 3 regenerated: tracking, torques, d_hat, alpha1")
    plots.margins_plot(traj, out / "margins.png")
    outputs.write_trajectory(out / "trajectory.npz", traj)
    return {"claims": paper_claims(traj, summary, study.settings.settled_after, cfg.controller.barrier)}


def part_mc(study: Study, out: Path, progress: bool) -> dict:
    mc = _mc.from_dict(study.mc_tables)
    result = _mc.run(mc, out, progress=progress, plots=True)
    samples = dict(np.load(out / "samples.npz"))
    result["outcome"] = _mc.outcome(samples, mc.sampling.confidence, (mc.sampling.certify_eps, mc.sampling.certify_beta))
    return result


def part_tune(study: Study, out: Path, progress: bool) -> dict:
    tuner = _tune.Tuner.from_dict(study.tune_tables)
    return tuner.run(out, progress=progress)


def part_sweeps(study: Study, out: Path, progress: bool) -> dict:
    from scipy import stats

    from tuning import study_plots

    s = study.settings
    mc = _mc.from_dict(study.mc_tables)
    ev = _mc.Evaluator(mc)
    c0 = mc.cfg.controller
    n = s.scaled("n_sweep", study.scale)
    conf = mc.sampling.confidence
    result = {"n_per_point": n}

    grids = {
        "eps_gamma": (("eps", s.eps), ("gamma_d", s.gamma_d),
                      lambda a, b: c0._replace(gains=c0.gains._replace(eps=a, gamma_d=b))),
        "ka_kb": (("ka_scale", s.gain_scale), ("kb_scale", s.gain_scale),
                  lambda a, b: c0._replace(gains=c0.gains._replace(
                      ka=tuple(a * float(x) for x in np.broadcast_to(c0.gains.ka, 3)),
                      kb=tuple(b * float(x) for x in np.broadcast_to(c0.gains.kb, 3))))),
    }
    for name, ((rname, rows), (cname, cols), make) in grids.items():
        controllers = [make(a, b) for a in rows for b in cols]
        samples = _sweep(ev, _mc.stack_controllers(controllers), n)
        cells = []
        for k, (a, b) in enumerate((a, b) for a in rows for b in cols):
            one = {key: v[k] for key, v in samples.items()}
            cells.append({rname: a, cname: b, **_mc.outcome(one, conf)})
        table = {"rows": {"name": rname, "values": list(rows)}, "cols": {"name": cname, "values": list(cols)}, "cells": cells}
        # Theorem 1's claim, measured: does the settled error fall with eps and rise with gamma_d?
        x_r = np.array([c[rname] for c in cells])
        x_c = np.array([c[cname] for c in cells])
        err = np.array([c["final_position_error_mean"] for c in cells])
        table["spearman_final_error"] = {
            rname: _spearman(stats, x_r, err),
            cname: _spearman(stats, x_c, err),
        }
        result[name] = table
        study_plots.heatmaps(table, out / f"sweep_{name}.png")
    return result


def _spearman(stats, x, y) -> dict:
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        return {"rho": None, "p_value": None}
    r = stats.spearmanr(x, y)
    return {"rho": float(r.statistic), "p_value": float(r.pvalue)}


def part_baselines(study: Study, out: Path, progress: bool) -> dict:
    from tuning import study_plots

    rows = []
    for f in study.settings.disturbance_scale:
        for law in LAW_LABELS:
            mc = _mc.from_dict(study.law_tables(law, f))
            ev = _mc.Evaluator(mc)
            samples = _sweep(ev, _mc.stack_controllers([mc.cfg.controller]), mc.sampling.n)
            rows.append({"law": law, "disturbance_scale": f, **_mc.outcome({k: v[0] for k, v in samples.items()}, mc.sampling.confidence)})
    study_plots.baselines(rows, LAW_LABELS, out / "baselines.png")
    return {"rows": rows}


def part_saturation(study: Study, out: Path, progress: bool) -> dict:
    from tuning import study_plots

    mc = _mc.from_dict(study.mc_tables)
    ev = _mc.Evaluator(mc)
    c0 = mc.cfg.controller
    levels = study.settings.torque_max
    n = study.settings.scaled("n_saturation", study.scale)
    samples = _sweep(ev, _mc.stack_controllers([c0._replace(torque_max=(t, t, t)) for t in levels]), n)
    rows = [{"torque_max": t, **_mc.outcome({k: v[i] for k, v in samples.items()}, mc.sampling.confidence)} for i, t in enumerate(levels)]
    study_plots.saturation(rows, out / "saturation.png")
    return {"n_per_level": n, "levels": rows}


_PARTS = {
    "paper": part_paper,
    "mc": part_mc,
    "tune": part_tune,
    "sweeps": part_sweeps,
    "baselines": part_baselines,
    "saturation": part_saturation,
}


# ----------------------------------------------------------------------------------------------------
# The run and its report.


def run(study: Study, out, only=None, progress: bool = True) -> dict:
    """Run the parts (all, or those in `only`) into `out` and write the report.

    Each finished part leaves `out/<part>/result.json`; a rerun with the same config and scale skips
    it, so a killed study resumes where it stopped. The report is rewritten from every finished part.
    """
    from tqdm import tqdm

    from tuning import outputs

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    only = tuple(PARTS if not only else only)
    for p in only:
        if p not in PARTS:
            raise ConfigError(f"--only {p!r} must be one of {PARTS}")
    state_path = out / "study_state.json"
    fp = study.fingerprint()
    if state_path.exists():
        old = json.loads(state_path.read_text()).get("fingerprint")
        if old != fp:
            raise ConfigError(f"{out} holds a study of a different config or scale (fingerprint {old}, now {fp}): use another --out")
    else:
        outputs.write_json(state_path, {"fingerprint": fp})
    export_configs(study, out / "configs")

    results, timing = {}, {}
    bar = tqdm(only, desc="study", unit="part", disable=not progress)
    for name in bar:
        bar.set_postfix_str(name)
        folder = out / name
        folder.mkdir(exist_ok=True)
        path = folder / "result.json"
        if path.exists():
            results[name] = json.loads(path.read_text())
            continue
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        t0 = time.perf_counter()
        r = _PARTS[name](study, folder, progress)
        r["wall_s"] = time.perf_counter() - t0
        r["load_average_at_start"] = load
        outputs.write_json(path, _jsonable(r))
        results[name] = json.loads(path.read_text())
    # The report covers every finished part, also those of earlier calls, in the order of PARTS.
    results = {name: json.loads((out / name / "result.json").read_text()) for name in PARTS if (out / name / "result.json").exists()}
    timing = {name: r.get("wall_s") for name, r in results.items()}
    from tuning import study_report

    machine = machine_info()
    outputs.write_json(out / "study.json", {"scale": study.scale, "machine": machine, "parts": results, "wall_s": timing})
    (out / "headline.md").write_text(study_report.headline(results) + "\n")
    (out / "report.md").write_text(study_report.report(study, results, machine))
    outputs.write_json(out / "manifest.json", outputs.manifest("study", _jsonable({**study.raw, "scale": study.scale}), seed=study.raw.get("sampling", {}).get("seed", 0)))
    return results


def machine_info() -> dict:
    """Where the study ran: CPU model and count, JAX devices and version."""
    import platform

    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "devices": [str(d) for d in jax.devices()], "jax": jax.__version__}


def _jsonable(obj):
    """Plain JSON values: NumPy scalars and arrays as Python numbers and lists; inf and nan as strings
    (JSON has no such numbers), so that a NaN shows up as "nan" rather than disappearing."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.generic, np.ndarray)):
        return _jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return "inf" if obj > 0 else ("-inf" if obj < 0 else "nan")
    return obj


README_BEGIN = "<!-- study:begin -->"
README_END = "<!-- study:end -->"
README_FIGURES = (
    ("Fig. 2 regenerated", "paper/fig2_errors.png"),
    ("Monte Carlo envelopes of the paper's gains", "mc/envelopes.png"),
    ("eps x gamma_d sweep", "sweeps/sweep_eps_gamma.png"),
    ("k_a x k_b sweep", "sweeps/sweep_ka_kb.png"),
    ("baselines", "baselines/baselines.png"),
    ("input saturation", "saturation/saturation.png"),
)


def readme_block(out: Path, relative_to: Path) -> str:
    """The README's study block: the headline table and main figures of the study in `out`."""
    import os

    rel = Path(os.path.relpath(Path(out).resolve(), Path(relative_to).resolve())).as_posix()
    lines = [README_BEGIN, "", (Path(out) / "headline.md").read_text().rstrip(), ""]
    lines += [f"![{alt}]({rel}/{name})" for alt, name in README_FIGURES if (Path(out) / name).exists()]
    lines += ["", f"The full report: [{rel}/report.md]({rel}/report.md).", "", README_END]
    return "\n".join(lines)


def update_readme(readme, out: Path) -> None:
    """Rewrite the block between README_BEGIN and README_END of `readme` from the study in `out`."""
    readme = Path(readme)
    text = readme.read_text()
    if README_BEGIN not in text or README_END not in text:
        raise ConfigError(f"{readme} has no study block: add the lines {README_BEGIN} and {README_END}")
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    readme.write_text(head + readme_block(out, readme.parent) + tail)
