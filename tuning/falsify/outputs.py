"""The files of a falsification run: the worst scenario as a config, result.json, figures."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from tuning import io
from tuning.falsify.search import Falsifier

__all__ = ["jsonable_best", "write"]


def jsonable_best(f: Falsifier, best: dict) -> dict:
    out = {"margin": best["margin"], "noise_seed": best.get("noise_seed")}
    if "x" in best:
        out["x"] = dict(zip(f.mc.space.names, np.asarray(best["x"], float).tolist()))
        if f.n_pwc:
            out["pwc"] = np.asarray(best["pwc"], float).tolist()
    return out


def _method_json(r: dict) -> dict:
    """One search's entry of result.json: best margin, rollouts, wall time, best-so-far curve."""
    out = {
        "best_margin": r["best"]["margin"],
        "rollouts": r["rollouts"],
        "wall_s": r["wall_s"],
        "curve": [[int(a), float(b)] for a, b in r["curve"]],
    }
    for k in ("all_gradients_finite", "starts_that_violated", "samples_that_violated"):
        if k in r:
            out[k] = r[k]
    return out


def result_json(f: Falsifier, result: dict, margin: float, summary, bisection: dict | None) -> dict:
    """The content of result.json: the run's settings, the worst scenario re-simulated, each method."""
    s, worst, box = f.settings, result["worst"], f.objective.box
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
        "search_space": {n: [float(a), float(b)] for n, a, b in zip(f.mc.space.names, box.lo, box.hi)},
        "worst": {
            **jsonable_best(f, worst),
            "method": worst["method"],
            "resimulated_margin": margin,
            "violated": bool(summary.violated),
            "min_margin": {k: float(np.min(v)) for k, v in summary.min_margin._asdict().items()},
            "config": "worst.toml",
        },
    }
    js.update({name: _method_json(result[name]) for name in ("gradient", "random") if name in result})
    if "measured_grad_cost" in result:
        js["measured_grad_cost"] = result["measured_grad_cost"]
    if bisection is not None:
        js["bisection"] = {k: v for k, v in bisection.items() if k != "best"}
    return js


def write(f: Falsifier, result: dict, out, plots: bool = True, bisection: dict | None = None) -> dict:
    """worst.toml, result.json, manifest.json and (plots=True) worst_errors.png, worst_margins.png,
    budget.png into `out`; returns the JSON written to result.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    worst = result["worst"]
    d = f.scenario_config(worst)
    io.write_toml(out / "worst.toml", d)
    margin, traj, summary = f.margin_of_config(d)
    js = result_json(f, result, margin, summary, bisection)
    io.write_json(out / "result.json", js)
    resolved = f.mc.resolved()
    resolved["falsify"] = dataclasses.asdict(f.settings)
    io.write_manifest(out, "falsify", resolved, seed=f.settings.seed)
    if plots:
        from tuning import plots as _plots
        from tuning.falsify import plots as _falsify_plots

        b = f.mc.cfg.controller.barrier
        title = f"Worst scenario found ({worst['method']}): margin {margin:.4f}"
        fig = _plots.fig2_errors(traj, np.asarray(b.k1), np.asarray(b.k2), title=title)
        io.save_figure(fig, out / "worst_errors.png")
        io.save_figure(_plots.margins_plot(traj), out / "worst_margins.png")
        io.save_figure(_falsify_plots.budget_curves(js), out / "budget.png")
    return js
