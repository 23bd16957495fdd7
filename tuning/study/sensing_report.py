"""The sensing part's section of the study report: its tables, and what its numbers say, in words
that code computes from them (`tuning.study.sensing`)."""

from __future__ import annotations

import math

from tuning.mc import fmt
from tuning.study.sensing import GRIDS, SIGNIFICANCE, severity_order

__all__ = ["answer", "holds_line", "level_name", "section"]

_TITLES = {
    "pose_noise_std": "Pose-measurement noise",
    "delay_periods": "Input delay",
    "encoder_counts": "Encoder quantisation",
}


def level_name(grid: str, v) -> str:
    """A grid level in words: 'std 0.05', '3 periods', '64 counts/rev' or 'no quantisation'."""
    v = float(v)
    if grid == "pose_noise_std":
        return f"std {v:g}"
    if grid == "delay_periods":
        return f"{v:g} period" + ("" if v == 1 else "s")
    return "no quantisation" if math.isinf(v) else f"{v:g} counts/rev"


def _held(row: dict) -> bool:
    return row["satisfaction"]["successes"] == row["n"]


def _clean_prefix(grid: str, levels, rows) -> tuple[list[int], int | None]:
    """From the mildest level on, the levels without a violation before the first with one (or None)."""
    order = severity_order(grid, levels)
    clean: list[int] = []
    for i in order:
        if not _held(rows[i]):
            return clean, i
        clean.append(i)
    return clean, None


def holds_line(grid: str, levels, rows, label: str) -> str:
    """One variant over one grid: how far it goes without a violation, the first violating level and
    the harshest, and its tracking error and barrier-term torque from the mildest to the harshest."""
    order = severity_order(grid, levels)
    clean, first = _clean_prefix(grid, levels, rows)
    worst = order[-1]

    def at(i):
        return f"{level_name(grid, levels[i])} (P(violation) = {fmt.p_violation(rows[i]['satisfaction'])})"

    if not clean:
        parts = [f"violations already at {at(first)}"]
    elif first is None:
        parts = [f"no violation at any level, up to {at(worst)}"]
    else:
        parts = [f"no violation up to {at(clean[-1])}, the first at {at(first)}"]
    if first is not None and worst != first:
        parts.append(f"at {at(worst)}")
    a, b = rows[order[0]], rows[worst]
    parts.append(
        f"mean RMS position error {a['rms_position_error_mean']:.4f} -> {b['rms_position_error_mean']:.4f} m and mean "
        f"peak barrier-term torque {a['peak_barrier_torque_mean']:.3g} -> {b['peak_barrier_torque_mean']:.3g} N m "
        f"from {level_name(grid, levels[order[0]])} to {level_name(grid, levels[worst])}"
    )
    return f"- {label}: " + "; ".join(parts) + "."


def _furthest(grid: str, table: dict, variants: dict) -> str:
    """Which variants go furthest through the grid without a violation."""
    levels = table["levels"]
    reach = {v: len(_clean_prefix(grid, levels, table["rows"][v])[0]) for v in variants}
    best = max(reach.values())
    if best == 0:
        return f"Every variant violates already at {level_name(grid, levels[severity_order(grid, levels)[0]])}."
    if best == len(levels) and len(set(reach.values())) == 1:
        return "No variant violates at any level of this grid."
    names = "; ".join(variants[v] for v in variants if reach[v] == best)
    top = level_name(grid, levels[severity_order(grid, levels)[best - 1]])
    whole = ", the whole grid" if best == len(levels) else ""
    return f"Furthest without a violation (up to {top}{whole}): {names}."


def answer(grid: str, pairs: list) -> str:
    """Whether the tuned gains lose constraint satisfaction against the paper's on the same samples
    (exact McNemar test per level, uncorrected) and whether they keep their tracking advantage."""
    name = lambda p: level_name(grid, p["level"])  # noqa: E731
    worse = [p for p in pairs if p["tuned_only_violations"] > p["paper_only_violations"]]
    significant = [p for p in worse if p["mcnemar_p_value"] < SIGNIFICANCE]
    counts = ", ".join(f"{name(p)}: {p['tuned_only_violations']} vs {p['paper_only_violations']}" for p in worse)
    if significant:
        first = ", ".join(f"{name(p)} (p = {fmt.number(p['mcnemar_p_value'])[0]})" for p in significant)
        sat = f"Yes, in constraint satisfaction: the tuned gains violate in significantly more samples than the paper's at {first} (samples violated only with the tuned vs only with the paper's gains: {counts})."
    elif worse:
        sat = f"Not measurably: the tuned gains violate in more samples than the paper's at some levels (only with the tuned vs only with the paper's gains: {counts}), but at no level significantly (exact McNemar test at {SIGNIFICANCE:g}, per level)."
    else:
        sat = "No: at no level do the tuned gains violate in more samples than the paper's."
    lower = [
        p for p in pairs if p["rms_position_error_difference_mean"] + 2 * p["rms_position_error_difference_se"] < 0
    ]
    higher = [
        p for p in pairs if p["rms_position_error_difference_mean"] - 2 * p["rms_position_error_difference_se"] > 0
    ]
    track = f"Their mean RMS position error is below the paper's by more than two paired standard errors at {len(lower)} of {len(pairs)} levels"
    track += f" and above it at {', '.join(name(p) for p in higher)}" if higher else ""
    order = severity_order(grid, [p["level"] for p in pairs])
    d0, d1 = pairs[order[0]], pairs[order[-1]]
    track += f" (the difference: {d0['rms_position_error_difference_mean']:+.4f} m at {name(d0)}, {d1['rms_position_error_difference_mean']:+.4f} m at {name(d1)})."
    return f"{sat} {track}"


def _grid_table(grid: str, table: dict, variants: dict) -> list:
    lines = [
        f"| {GRIDS[grid]} | variant | violations / n | P(violation) [95 % Clopper-Pearson] | P(hold) [95 % Clopper-Pearson] | violations z1 / z2 / pose / twist | mean RMS position error [m] | mean peak torque [N m] | mean peak barrier-term torque [N m] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    labelled = []
    for i, level in enumerate(table["levels"]):
        for v, label in variants.items():
            r = table["rows"][v][i]
            fv, sat = r["family_violations"], r["satisfaction"]
            lines.append(
                f"| {level_name(grid, level)} | {label} | {fmt.count(sat)} | {fmt.p_violation(sat)} | {fmt.p_hold(sat)} | {fv['z1']} / {fv['z2']} / {fv['pose']} / {fv['twist']} | "
                f"{r['rms_position_error_mean']:.4f} | {r['peak_torque_mean']:.3f} | {r['peak_barrier_torque_mean']:.4g} |"
            )
            labelled.append((f"{label}, {level_name(grid, level)}", r))
    return lines + fmt.violating_rows(labelled)


def _pairs_table(r: dict) -> list:
    lines = [
        "| grid | level | violated only with the tuned / only with the paper's gains | exact McNemar p | tuned minus paper's mean RMS position error [m] (± paired std error) |",
        "|---|---|---|---|---|",
    ]
    for grid, table in r["grids"].items():
        for p in table["tuned_vs_paper"]:
            lines.append(
                f"| {grid} | {level_name(grid, p['level'])} | {p['tuned_only_violations']} / {p['paper_only_violations']} | "
                f"{fmt.number(p['mcnemar_p_value'])[0]} | {p['rms_position_error_difference_mean']:+.4f} ± {p['rms_position_error_difference_se']:.2g} |"
            )
    return lines


def _tuning_question(r: dict) -> list:
    out = ["### Does tuning for accuracy cost robustness to noise?", ""]
    if "blf_tuned" not in r["variants"]:
        return out + [f"Not answered in this run. {r['notes'][0]}", ""]
    out += [
        "The tuned gains (part 3) against the paper's, on the same samples and the same noise at every level:",
        "",
        *_pairs_table(r),
        "",
        f"**Pose noise.** {answer('pose_noise_std', r['grids']['pose_noise_std']['tuned_vs_paper'])}",
        "",
        f"The same question for the delay: {answer('delay_periods', r['grids']['delay_periods']['tuned_vs_paper'])}",
        "",
        f"And for the encoders: {answer('encoder_counts', r['grids']['encoder_counts']['tuned_vs_paper'])}",
        "",
    ]
    return out


def section(results: dict) -> list:
    """Part 7: one table, figure and summary per sensor grid, then tuned against paper's gains."""
    r = results["sensing"]
    variants = r["variants"]
    out = [
        "## 7. Sensing: measurement noise, input delay, encoder quantisation",
        "",
        f"The controller measures its state once a control period (`omnijax.sensing`). Each grid varies one sensor with the others exact; "
        f"{r['n_per_point']} scenarios per point (samples 0 .. {r['n_per_point'] - 1} of the distribution, see `configs/study_sensing_blf.toml`), "
        "the same scenarios and the same noise realisation, scaled by the std, at every point and for every variant. "
        "The barrier-term torque is the part of the unsaturated torque that the cross term h of (10) asks for, max over time and wheels "
        "(for the quadratic law h = J^T z1): noise near a barrier is amplified there.",
        "",
        *(line for note in r["notes"] for line in (note, "")),
    ]
    for grid, table in r["grids"].items():
        out += [f"### {_TITLES[grid]}", "", f"![{grid}](sensing/{grid}.png)", ""]
        out += [holds_line(grid, table["levels"], table["rows"][v], label) for v, label in variants.items()]
        out += ["", _furthest(grid, table, variants), "", *_grid_table(grid, table, variants), ""]
    return out + _tuning_question(r)
