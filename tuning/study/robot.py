"""Part 9 of `omnijax study`: tuned for the robot as it runs.

For each delay range 0 .. D of `[study] robot_ranges`, the tuner (`tuning.tune`) runs the tune
part's problem with the sensing conditions as distributions (`Study.robot_tables`: the delay
uniform on 0 .. D, the pose noise's std uniform on [0, robot_noise], the controller's predictor
over D periods where robot_predict) under the chance constraint P(any constraint violated) <= eps,
and certifies the gains on fresh samples of that distribution, into `robot/D<D>/` (each resumes
from its own checkpoint). Then every gain set runs on the sensing part's delay and pose-noise
grids (`tuning.study.sensing.evaluate`: the same samples and noise as part 7, the other sensors
exact), each with the predictor it was tuned with:

  chance-tuned, delay 0..D   the gains each range kept (its certified set; the tuned set where none
                             certified, marked so)
  paper                      the paper's gains, no predictor (part 7's loop)
  paper, predictor H         the paper's gains with the predictor of the largest range
  accuracy-tuned (part 3)    the tune part's gains, without and with the predictor of the largest
                             range; left out, with a note, where that part has not run in this study
                             folder
  quadratic                  the quadratic-Lyapunov law at the paper's gains, no predictor

The front (`tuning.study.robot_report.front`): per gain set, its tracking with exact sensors against
the largest delay (and pose noise) up to which P(hold) stays at least 1 - eps.
"""

from __future__ import annotations

from pathlib import Path

from tuning import io
from tuning.study.config import Study
from tuning.study.robot_report import ACCURACY, CHANCE, PAPER, QUADRATIC, front
from tuning.study.sensing import evaluate, outcomes, setting, tuned_gains
from tuning.tune.params import gains_from_columns
from tuning.tune.tuner import Tuner

__all__ = ["NO_TUNE_NOTE", "gain_sets", "grid", "part_robot", "tune_range"]

NO_TUNE_NOTE = (
    "The tune part had not run in this study folder when this part ran, so the accuracy-tuned gains are "
    "left out: run the tune part, delete robot/result.json and run `omnijax study --only robot` again."
)


def grid(study: Study, gains: dict, predict: dict | None = None) -> dict:
    """P(hold), tracking and barrier torque of every gain set at every point of the study's delay and
    pose-noise grids, the other sensors exact. gains: label -> gains (None: the paper's); predict:
    label -> the controller's predictor horizon in periods (absent: none); the quadratic law at the
    paper's gains, without a predictor, is added last."""
    s = study.settings
    levels = [("delay_periods", v) for v in s.delay_periods] + [("pose_noise_std", v) for v in s.pose_noise_std]
    points = list(dict.fromkeys(setting(g, v) for g, v in levels))  # the exact sensors are on both grids: once
    horizon = {name: (predict or {}).get(name, 0) for name in gains}
    arrays: dict = {}
    for h in dict.fromkeys(horizon.values()):  # one batch per predictor horizon
        names = [n for n in gains if horizon[n] == h]
        found, confidence = evaluate(study, "blf", [gains[n] for n in names], points, predict=h)
        arrays.update(zip(names, found))
    (arrays[QUADRATIC],), confidence = evaluate(study, "quadratic", [None], points)
    return {
        name: [
            {"pose_noise_std": p, "delay_periods": d, **o}
            for (p, d, _), o in zip(points, outcomes(arrays[name], confidence))
        ]
        for name in [*gains, QUADRATIC]
    }


def tune_range(tables: dict, out: Path, progress: bool) -> dict:
    """One chance-constrained tuning (`omnijax tune` of `tables`) into `out`, summarised: its wall
    time, certificate and the gains it kept (the tuned ones where none certified)."""
    result = Tuner.from_dict(tables).run(out, progress=progress)
    return {
        "wall_s": result["wall_s"],
        "certified": result["certified"],
        "kept": result["kept"],
        "gains": result["kept_gains"] if result["kept_gains"] is not None else result["best_gains"],
        "certificate": result["test"]["certificate"],
        "test_violations": result["test"]["tuned"]["satisfaction"],
    }


def gain_sets(runs: dict, accuracy: dict | None) -> tuple[dict, dict]:
    """The gain sets of the comparison and their predictor horizons, from the ranges' runs (D ->
    `tune_range` with its predict_periods) and the tune part's gain columns (None: not run)."""
    gains: dict = {}
    predict: dict = {}
    for d, r in runs.items():
        name = f"{CHANCE}, delay 0..{d}" + ("" if r["certified"] else " (not certified)")
        gains[name], predict[name] = gains_from_columns(r["gains"]), r["predict_periods"]
    horizon = max(r["predict_periods"] for r in runs.values())
    starts = {PAPER: None, **({ACCURACY: gains_from_columns(accuracy)} if accuracy is not None else {})}
    for label, g in starts.items():
        gains[label] = g
        if horizon:
            gains[f"{label}, predictor {horizon}"], predict[f"{label}, predictor {horizon}"] = g, horizon
    return gains, predict


def part_robot(study: Study, out: Path, progress: bool) -> dict:
    """The robot part into `out` (module docstring): the tunings, the grid, the front, the figure."""
    from tuning.study import plots

    s = study.settings
    runs = {}
    for d in s.robot_ranges:
        tables = study.robot_tables(d)
        horizon = tables["sensing"].get("predict_periods", 0)  # robot_tables' choice, read back
        summary = tune_range(tables, out / f"D{d}", progress)
        runs[str(d)] = {"delay_range": [0, d], "noise_std_max": s.robot_noise, "predict_periods": horizon, **summary}
    accuracy = tuned_gains(out.parent)
    gains, predict = gain_sets(runs, accuracy)
    eps = next(iter(runs.values()))["certificate"]["eps"]
    results = grid(study, gains, predict)
    result = {
        "eps": eps,
        "n_per_point": int(results[PAPER][0]["n"]),
        "runs": runs,
        "grid": results,
        "front": front(results, eps),
        "predict": {name: predict.get(name, 0) for name in results},
        "notes": [] if accuracy is not None else [NO_TUNE_NOTE],
    }
    io.save_figure(plots.robot(result), out / "robot.png")
    return result
