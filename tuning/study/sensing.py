"""Part 7 of `omnijax study`: the controller as it runs on a robot, with sensors (`omnijax.sensing`).

Three grids, each varying one sensor with the others exact (`[study]` keys): white pose-measurement
noise of one std on x [m], y [m] and theta [rad] (`pose_noise_std`), an input delay of whole control
periods (`delay_periods`), wheel encoders of N counts per revolution (`encoder_counts`, inf: none).
At every point three variants on the same samples (`Study.sensing_tables`, samples 0 .. n - 1):

  blf_paper        the BLF law (eqs. 10, 12) with the paper's gains
  quadratic_paper  the quadratic-Lyapunov backstepping (`sim.law = "quadratic"`), the paper's gains
  blf_tuned        the BLF law with the gains the tune part found in this study folder
                   (`tune/result.json`'s best_gains); left out, with a note, where that part has not
                   run: this part never tunes

Each sample's sensing seed is its noise seed, so every point and variant sees the same noise
realisation, scaled by the std. Every distinct sensor setting of the three grids is evaluated once
(the grids share their exact point): the two BLF variants are one vmapped batch
(`tuning.study.batches.sweep`), the quadratic law, which is static, another.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from omnijax.sensing import Sensing
from tuning import io
from tuning import mc as _mc
from tuning.study.batches import sweep
from tuning.study.config import Study

__all__ = [
    "GRIDS",
    "NO_TUNE_NOTE",
    "VARIANTS",
    "evaluate",
    "outcomes",
    "part_sensing",
    "points",
    "setting",
    "severity_order",
    "tuned_gains",
]

GRIDS = {  # the [study] key of each grid: what it sweeps
    "pose_noise_std": "pose noise std [m, m, rad]",
    "delay_periods": "input delay [control periods]",
    "encoder_counts": "encoder resolution [counts per wheel revolution]",
}
VARIANTS = {
    "blf_paper": "BLF, paper's gains",
    "quadratic_paper": "quadratic Lyapunov, paper's gains",
    "blf_tuned": "BLF, tuned gains (part 3)",
}
NO_TUNE_NOTE = (
    "The tune part had not run in this study folder when this part ran, so the tuned gains' variant is "
    "left out (this part does not tune): run the tune part, delete sensing/result.json and run "
    "`omnijax study --only sensing` again to add it."
)
SIGNIFICANCE = 0.05  # of the per-level exact McNemar test of tuned against paper's gains


def severity_order(grid: str, levels) -> list[int]:
    """The positions of `levels` from the mildest to the harshest: noise and delay ascending, encoder
    counts descending (inf, no quantisation, first)."""
    key = [-float(v) if grid == "encoder_counts" else float(v) for v in levels]
    return sorted(range(len(levels)), key=lambda i: key[i])


def setting(grid: str, level) -> tuple[float, int, float]:
    """(pose noise std, delay, encoder counts) of one grid point, the other two exact."""
    return (
        float(level) if grid == "pose_noise_std" else 0.0,
        int(level) if grid == "delay_periods" else 0,
        float(level) if grid == "encoder_counts" else math.inf,
    )


def points(settings) -> tuple[list[tuple[float, int, float]], dict[str, list[int]]]:
    """The distinct sensor settings of the three grids, and for each grid the setting of each level."""
    distinct: list[tuple[float, int, float]] = []
    where: dict[str, list[int]] = {}
    for grid in GRIDS:
        where[grid] = []
        for level in getattr(settings, grid):
            s = setting(grid, level)
            if s not in distinct:
                distinct.append(s)
            where[grid].append(distinct.index(s))
    return distinct, where


def tuned_gains(study_folder: Path) -> dict | None:
    """The tune part's best gains (columns ka1 .. gamma_d) in this study folder, or None."""
    path = Path(study_folder) / "tune" / "result.json"
    return io.read_json(path)["best_gains"] if path.exists() else None


def evaluate(study: Study, law: str, gain_sets: list, settings: list, predict: int = 0) -> tuple[list[dict], float]:
    """Per gain set (None: the paper's), `flatten_summary` arrays (U, n, ...) at the U sensor
    settings (pose noise std, delay, encoder counts), all in one batch of this law; predict: the
    controller's predictor over the delay, in periods (`[sensing] predict_periods`; 0: none)."""
    d = study.sensing_tables(law)
    queue = max(d["sensing"]["delay_periods"], predict, *(k for _, k, _ in settings))
    d["sensing"] = {"delay_periods": queue, **({"predict_periods": predict} if predict else {})}
    mc = _mc.from_dict(d)
    c0 = mc.cfg.controller
    controllers = [c0 if g is None else c0._replace(gains=g) for g in gain_sets]
    sensors = [Sensing(pose_noise_std=(p, p, p), delay_periods=d, encoder_counts=c) for p, d, c in settings]
    out = sweep(
        _mc.Evaluator(mc),
        _mc.stack_controllers([c for c in controllers for _ in sensors]),
        mc.sampling.n,
        sensing=_mc.stack_controllers(sensors * len(controllers)),
    )
    u = len(sensors)
    return [
        {k: v[i * u : (i + 1) * u] for k, v in out.items()} for i in range(len(controllers))
    ], mc.sampling.confidence


def outcomes(arrays: dict, confidence: float) -> list[dict]:
    """`tuning.mc.outcome` at each of the U settings of one gain set's `evaluate` arrays (U, n, ...),
    without the list of violating samples."""
    out = []
    for i in range(len(arrays["violated"])):
        o = _mc.outcome({k: v[i] for k, v in arrays.items()}, confidence)
        o.pop("violating_samples")
        out.append(o)
    return out


def _rms_position(samples: dict) -> np.ndarray:
    return np.hypot(samples["rms_error"][..., 0], samples["rms_error"][..., 1])


def _row(samples: dict, level, confidence: float) -> dict:
    """`tuning.mc.outcome` of one point (with the mean over samples of the largest barrier-term torque)."""
    return {"level": level, **_mc.outcome(samples, confidence)}


def _paired(tuned: dict, paper: dict, level) -> dict:
    """Tuned against paper's gains on the same samples: the discordant violations with the exact
    McNemar test (a two-sided binomial test on them), and the paired difference of RMS position error."""
    from scipy import stats

    vt, vp = tuned["violated"].astype(bool), paper["violated"].astype(bool)
    b, c = int(np.sum(vt & ~vp)), int(np.sum(vp & ~vt))
    d = _rms_position(tuned) - _rms_position(paper)
    return {
        "level": level,
        "tuned_only_violations": b,
        "paper_only_violations": c,
        "mcnemar_p_value": float(stats.binomtest(b, b + c).pvalue) if b + c else 1.0,
        "rms_position_error_difference_mean": float(d.mean()),
        "rms_position_error_difference_se": float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else 0.0,
    }


def part_sensing(study: Study, out: Path, progress: bool) -> dict:
    from tuning.study import plots
    from tuning.tune.params import gains_from_columns

    settings, where = points(study.settings)
    columns = tuned_gains(out.parent)
    blf_gains = [None] + ([] if columns is None else [gains_from_columns(columns)])
    blf, confidence = evaluate(study, "blf", blf_gains, settings)
    (quadratic,), _ = evaluate(study, "quadratic", [None], settings)
    per_variant = {
        "blf_paper": blf[0],
        "quadratic_paper": quadratic,
        **({"blf_tuned": blf[1]} if columns is not None else {}),
    }
    grids: dict[str, dict] = {}
    for grid in GRIDS:
        levels = list(getattr(study.settings, grid))
        rows = {
            v: [_row({k: a[u] for k, a in s.items()}, lvl, confidence) for lvl, u in zip(levels, where[grid])]
            for v, s in per_variant.items()
        }
        grids[grid] = {"levels": levels, "rows": rows}
        if columns is not None:
            grids[grid]["tuned_vs_paper"] = [
                _paired({k: a[u] for k, a in blf[1].items()}, {k: a[u] for k, a in blf[0].items()}, lvl)
                for lvl, u in zip(levels, where[grid])
            ]
    n = int(per_variant["blf_paper"]["violated"].shape[1])
    result = {
        "n_per_point": n,
        "variants": {v: VARIANTS[v] for v in per_variant},
        "tuned_gains": columns,
        "notes": [] if columns is not None else [NO_TUNE_NOTE],
        "settings": [{"pose_noise_std": p, "delay_periods": d, "encoder_counts": c} for p, d, c in settings],
        "grids": grids,
    }
    _save_samples(out / "samples.npz", per_variant, settings)
    for grid in GRIDS:
        io.save_figure(plots.sensing(grid, result), out / f"{grid}.png")
    return result


def _save_samples(path: Path, per_variant: dict, settings: list) -> None:
    """Per variant and setting, each sample's violation flag, RMS position error and largest barrier
    torque (arrays (U, n); `settings` (U, 3): pose noise std, delay, encoder counts)."""
    arrays = {"settings": np.array(settings, float)}
    for v, s in per_variant.items():
        arrays[f"{v}_violated"] = s["violated"].astype(bool)
        arrays[f"{v}_rms_position_error"] = _rms_position(s)
        arrays[f"{v}_peak_barrier_torque"] = s["peak_barrier_torque"].max(axis=-1)
    io.write_npz(path, arrays)
