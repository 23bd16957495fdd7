"""The nine parts of `omnijax study`. Each takes the study and its folder and returns a JSON-ready dict.

paper        Figs. 2 and 3 on the paper's Sect. 4 scenario, and its claims in numbers
mc           Monte Carlo of the paper's gains over the scenario distribution (`tuning.mc`)
tune         gradient tuning from the paper's gains, certified on fresh samples (`tuning.tune`)
sweeps       Theorem 1's knobs: eps x gamma_d and k_a x k_b grids, each one vmapped batch
baselines    the quadratic-Lyapunov backstepping and the BLF law without adaptation (`sim.law`),
             on the distribution and with its disturbances scaled up
saturation   P(satisfy) and tracking against the per-wheel torque limit
sensing      pose-measurement noise, input delay and encoder quantisation, each a grid, for the BLF
             law with the paper's and the tuned gains and the quadratic baseline
             (`tuning.study.sensing`)
laws         the BLF law against a PID and a sliding-mode law, each tuned the same way, through the
             system contract (`tuning.study.laws`)
robot        gains tuned under a chance constraint over sensing distributions (delay, noise), certified
             on fresh samples, against the paper's, the tuned and the quadratic law on the sensing
             grids (`tuning.study.robot`)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from omnijax import config as _config
from omnijax import reference as _reference
from tuning import io
from tuning import mc as _mc
from tuning.study.batches import sweep as _sweep
from tuning.study.config import LAW_LABELS, Study
from tuning.study.laws import part_laws
from tuning.study.robot import part_robot
from tuning.study.sensing import part_sensing
from tuning.tune.tuner import Tuner

__all__ = ["PART_FUNCTIONS", "paper_claims"]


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


# ----------------------------------------------------------------------------------------------------
# The parts. Each takes the study and its folder and returns a JSON-ready dict.


def part_paper(study: Study, out: Path, progress: bool) -> dict:
    from tuning import plots

    cfg = _config.from_dict({"sim": {"T": study.settings.paper_T}})
    traj, summary = cfg.simulate()
    k1, k2 = np.asarray(cfg.controller.barrier.k1), np.asarray(cfg.controller.barrier.k2)
    title2 = "Fig. 2 regenerated: tracking errors z1, z2 and barriers (dashed)"
    io.save_figure(plots.fig2_errors(traj, k1, k2, title2), out / "fig2_errors.png")
    ref = _reference.on_grid(cfg.reference, traj.t)
    title3 = "Fig. 3 regenerated: tracking, torques, d_hat, alpha1"
    io.save_figure(plots.fig3_tracking(traj, ref.pos, title3), out / "fig3_tracking.png")
    io.save_figure(plots.margins_plot(traj), out / "margins.png")
    io.write_trajectory(out / "trajectory.npz", traj)
    return {"claims": paper_claims(traj, summary, study.settings.settled_after, cfg.controller.barrier)}


def part_mc(study: Study, out: Path, progress: bool) -> dict:
    mc = _mc.from_dict(study.mc_tables)
    result = _mc.run(mc, out, progress=progress, plots=True)
    samples = io.read_npz(out / "samples.npz")
    result["outcome"] = _mc.outcome(
        samples, mc.sampling.confidence, (mc.sampling.certify_eps, mc.sampling.certify_beta)
    )
    return result


def part_tune(study: Study, out: Path, progress: bool) -> dict:
    """The default method from the paper's gains, CMA-ES beside it (into out/cma) on the same
    problem and budget, and the three gain sets on the same fresh test samples."""
    from tuning.tune import plots
    from tuning.tune import report as _report
    from tuning.tune.params import gains_from_columns

    tuner = Tuner.from_dict(study.tune_tables)
    result = tuner.run(out, progress=progress, evaluate_test=False)
    result["tuner_wall_s"] = result["wall_s"]  # the run's own seconds (the part's replace wall_s)
    tuned = {"tuned": gains_from_columns(result["best_gains"])}
    if tuner.settings.method != "cma":
        peer = dataclasses.replace(tuner, settings=dataclasses.replace(tuner.settings, method="cma"))
        result["cma"] = peer.run(out / "cma", progress=progress, evaluate_test=False)
        tuned["cma"] = gains_from_columns(result["cma"]["best_gains"])
    result["test"] = _report.compare_on_test_set(tuner, tuned)
    io.write_text(out / "comparison.md", _report.comparison_table(result["test"]) + "\n")
    runs = {tuner.settings.method: result, **({"cma": result["cma"]} if "cma" in result else {})}
    io.save_figure(plots.validation_curves(runs), out / "validation.png")
    return result


def part_sweeps(study: Study, out: Path, progress: bool) -> dict:
    from scipy import stats

    from tuning.study import plots

    s = study.settings
    mc = _mc.from_dict(study.mc_tables)
    ev = _mc.Evaluator(mc)
    c0 = mc.cfg.controller
    n = s.scaled("n_sweep", study.scale)
    conf = mc.sampling.confidence
    result: dict[str, Any] = {"n_per_point": n}

    grids = {
        "eps_gamma": (
            ("eps", s.eps),
            ("gamma_d", s.gamma_d),
            lambda a, b: c0._replace(gains=c0.gains._replace(eps=a, gamma_d=b)),
        ),
        "ka_kb": (
            ("ka_scale", s.gain_scale),
            ("kb_scale", s.gain_scale),
            lambda a, b: c0._replace(
                gains=c0.gains._replace(
                    ka=tuple(a * float(x) for x in np.broadcast_to(c0.gains.ka, 3)),
                    kb=tuple(b * float(x) for x in np.broadcast_to(c0.gains.kb, 3)),
                )
            ),
        ),
    }
    for name, ((rname, rows), (cname, cols), make) in grids.items():
        controllers = [make(a, b) for a in rows for b in cols]
        samples = _sweep(ev, _mc.stack_controllers(controllers), n)
        cells = []
        for k, (a, b) in enumerate((a, b) for a in rows for b in cols):
            one = {key: v[k] for key, v in samples.items()}
            cells.append({rname: a, cname: b, **_mc.outcome(one, conf)})
        table = {
            "rows": {"name": rname, "values": list(rows)},
            "cols": {"name": cname, "values": list(cols)},
            "cells": cells,
        }
        # Theorem 1's claim, measured: does the settled error fall with eps and rise with gamma_d?
        x_r = np.array([c[rname] for c in cells])
        x_c = np.array([c[cname] for c in cells])
        err = np.array([c["final_position_error_mean"] for c in cells])
        table["spearman_final_error"] = {
            rname: _spearman(stats, x_r, err),
            cname: _spearman(stats, x_c, err),
        }
        result[name] = table
        io.save_figure(plots.heatmaps(table), out / f"sweep_{name}.png")
    return result


def _spearman(stats, x, y) -> dict:
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        return {"rho": None, "p_value": None}
    r = stats.spearmanr(x, y)
    return {"rho": float(r.statistic), "p_value": float(r.pvalue)}


def part_baselines(study: Study, out: Path, progress: bool) -> dict:
    from tuning.study import plots

    rows = []
    for f in study.settings.disturbance_scale:
        for law in LAW_LABELS:
            mc = _mc.from_dict(study.law_tables(law, f))
            ev = _mc.Evaluator(mc)
            samples = _sweep(ev, _mc.stack_controllers([mc.cfg.controller]), mc.sampling.n)
            rows.append(
                {
                    "law": law,
                    "disturbance_scale": f,
                    **_mc.outcome({k: v[0] for k, v in samples.items()}, mc.sampling.confidence),
                }
            )
    io.save_figure(plots.baselines(rows, LAW_LABELS), out / "baselines.png")
    return {"rows": rows}


def part_saturation(study: Study, out: Path, progress: bool) -> dict:
    from tuning.study import plots

    mc = _mc.from_dict(study.mc_tables)
    ev = _mc.Evaluator(mc)
    c0 = mc.cfg.controller
    levels = study.settings.torque_max
    n = study.settings.scaled("n_saturation", study.scale)
    samples = _sweep(ev, _mc.stack_controllers([c0._replace(torque_max=(t, t, t)) for t in levels]), n)
    rows = [
        {"torque_max": t, **_mc.outcome({k: v[i] for k, v in samples.items()}, mc.sampling.confidence)}
        for i, t in enumerate(levels)
    ]
    io.save_figure(plots.saturation(rows), out / "saturation.png")
    return {"n_per_level": n, "levels": rows}


PART_FUNCTIONS = {
    "paper": part_paper,
    "mc": part_mc,
    "tune": part_tune,
    "sweeps": part_sweeps,
    "baselines": part_baselines,
    "saturation": part_saturation,
    "sensing": part_sensing,
    "laws": part_laws,
    "robot": part_robot,
}
