"""The laws part's section of the study report (`tuning.study.laws`), from its result only."""

from __future__ import annotations

from tuning.mc import fmt
from tuning.study.sensing import GRIDS

__all__ = ["section"]

_LAW_NAMES = {"blf": "BLF", "pid": "PID", "smc": "sliding mode"}


def _gains(theta: dict) -> str:
    return "; ".join(
        f"{k} = " + ", ".join(f"{x:.3g}" for x in (v if isinstance(v, list) else [v])) for k, v in theta.items()
    )


def _tuning_table(t: dict) -> list:
    lines = [
        "| law | start | tuned | validation cost: start -> tuned | validation violations: start -> tuned | "
        "kept | evaluations | wall time [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    n_val = t["n_val"]
    for law, r in t["laws"].items():
        lines.append(
            f"| {_LAW_NAMES[law]} | {_gains(r['start'])} | {_gains(r['tuned'])} | "
            f"{r['validation_cost_before']:.4f} -> {r['validation_cost_after']:.4f} | "
            f"{r['validation_violations_before']} / {n_val} -> {r['validation_violations_after']} / {n_val} | "
            f"{r['kept']} | {r['evaluations']} | {r['wall_s']:.1f} |"
        )
    return lines


def _label(r: dict, variants: dict, tuning: dict) -> str:
    law, which = r["variant"].split("_", 1)
    kept = which == "tuned" and tuning["laws"][law]["kept"] == "start"
    return variants[r["variant"]] + (" (its start kept)" if kept else "")


def _outcome_table(rows: list, variants: dict, tuning: dict) -> list:
    lines = [
        "| law | disturbance x | " + "violations / n | P(violation) [95 % Clopper-Pearson] | "
        "violations z1 / pose / twist (/ z2) | mean RMS position error [m] | mean RMS torque [N m] | "
        "mean peak torque [N m] | mean RMS own-term torque [N m] | smallest margin |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cv = r["constraint_violations"]
        families = " / ".join(str(cv[k]) for k in ("z1", "pose", "twist", "z2") if k in cv)
        lines.append(
            f"| {_label(r, variants, tuning)} | {r['disturbance_scale']:g} | {fmt.count(r['satisfaction'])} | "
            f"{fmt.p_violation(r['satisfaction'])} | {families} | {r['rms_position_error_mean']:.4f} | "
            f"{r['rms_torque_mean']:.3f} | {r['peak_torque_mean']:.3f} | {r['rms_term_torque_mean']:.3g} | "
            f"{r['worst_margin_min']:.3f} |"
        )
    labelled = [(f"{_label(r, variants, tuning)}, disturbances x {r['disturbance_scale']:g}", r) for r in rows]
    return lines + fmt.violating_rows(labelled)


def _sensing_table(grid: str, table: dict) -> list:
    levels = table["levels"]
    lines = [
        f"| tuned law \\ {GRIDS[grid]} | " + " | ".join(f"{v:g}" for v in levels) + " |",
        "|---" * (len(levels) + 1) + "|",
    ]
    for law, rows in table["rows"].items():
        cells = [f"{r['satisfaction']['p_hat']:.3f} ({r['rms_term_torque_mean']:.3g} N m)" for r in rows]
        lines.append(f"| {_LAW_NAMES[law]} | " + " | ".join(cells) + " |")
    return lines


def _falsify_table(f: dict) -> list:
    if not f:
        return []
    lines = ["| tuned law | worst margin found | a counterexample | the worst scenario's random components |",
             "|---|---|---|---|"]  # fmt: skip
    for law, r in f.items():
        worst = ", ".join(f"{k} = {v:.3g}" for k, v in r["worst"].items())
        lines.append(f"| {_LAW_NAMES[law]} | {r['worst_margin']:.4f} | {'yes' if r['violated'] else 'no'} | {worst} |")
    return lines


def section(results: dict) -> list:
    r = results["laws"]
    t = r["tuning"]
    lo, hi = r["test_index_range"]
    out = [
        "## 8. Is the barrier worth it? The BLF law against a tuned PID and a tuned sliding-mode law",
        "",
        "The PID (world frame, computed torque, derivative on the measured twist, back-calculation "
        "anti-windup) and the sliding-mode law (s = e' + lam e, tanh boundary layer) of `omnijax.classic` "
        "(docs/laws.md) have the BLF law's model knowledge and run on the same robot, through the system "
        "contract, as the BLF and quadratic-Lyapunov laws do here. Each law is tuned the same way by "
        "`tuning.systems.tune` (what `omnijax tune --system` runs: L-BFGS-B on exact gradients), from "
        f"its start (the paper's gains; the classic laws' textbook starts), on the same {t['n_train']} "
        f"training samples, with the same budget ({t['evaluations_allowed']} objective evaluations: "
        f"{t['budget_rollouts']} training rollouts at {t['grad_cost']:g} rollouts a value-and-gradient "
        f"of one sample), the same cost (tracking {t['cost']['tracking']:g} |x1 - x1d|^2 + effort "
        f"{t['cost']['effort']:g} |tau|^2, plus {t['cost']['barrier']:g} x the relaxed log-barrier of each "
        "constraint margin), judged on the same validation samples; a law whose tuned gains do worse there "
        'than its start keeps its start (the "tuned" variant below is the kept one):',
        "",
        *_tuning_table(t),
        "",
        f"Every variant on the same {r['n_per_point']} fresh test samples (indices {lo} .. {hi - 1}, "
        "never trained or validated on), at each factor on the disturbance ranges. The constraints are "
        "the tracking error inside k1 (z1) and the pose and twist bounds for every law, and for the BLF "
        "laws their own z2 barrier. The own-term torque is the BLF law's barrier term, the PID's integral "
        "and the sliding-mode law's switching term.",
        "",
        *_outcome_table(r["rows"], r["variants"], t),
        "",
        "![P(hold) against disturbance](laws/laws_hold.png)",
        "",
        "![tracking against effort](laws/laws_front.png)",
        "",
        f"The tuned laws under sensing, {r['n_per_sensing_point']} test samples per point, the same at every "
        "point: P(all constraints hold) (mean RMS own-term torque).",
        "",
    ]
    for grid in GRIDS:
        out += [*_sensing_table(grid, r["sensing"][grid]), "", f"![{grid}](laws/sensing_{grid}.png)", ""]
    if r["falsify"]:
        out += ["The falsifier on each tuned law over the support box of the distribution, the same starts and steps:",
                "", *_falsify_table(r["falsify"]), ""]  # fmt: skip
    return out
