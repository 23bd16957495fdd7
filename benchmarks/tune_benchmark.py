"""The tuning benchmark's bookkeeping and rendering (`experiments/tune_benchmark.py` runs it): what
a run would return if stopped at each validation (`incumbents`), the paired differences against
L-BFGS (`paired`), the issue's goals (`goals`), the README block (`markdown`, `README_BEGIN`,
`README_END`, `update_readme`) and the learning-curve figure (`figure`). Pure functions of the
saved result: `experiments/tune_benchmark.py --render docs/tune_benchmark.json` redraws them.

The rows are the tuner's methods (`METHODS`, named by `tuning.tune.methods.NAMES`) and `VARIANTS`:
a method with `[tune]` overrides, as a careful user would run it (CMA-ES and random search on
L-BFGS's nested fixed training sets, with step sizes relative to the gains, or chosen by the
`sigma = "auto"` pilot). A run's record names its row in "method". A result of `FORMAT` 2 (one with
"format": 2) also gets the across-seed spread of the test cost, the repeats of the measured gradient
costs and the cold and cached seconds; an older result renders as it did.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tuning import readme as readme_blocks
from tuning.mc import fmt
from tuning.tune.methods import NAMES

__all__ = [
    "FORMAT",
    "METHODS",
    "NAMES",
    "README_BEGIN",
    "README_END",
    "ROWS",
    "VARIANTS",
    "cold_cached",
    "cost_medians",
    "figure",
    "goals",
    "incumbents",
    "label",
    "markdown",
    "overrides",
    "p_violation_cell",
    "paired",
    "spread",
    "update_readme",
]

FORMAT = 2  # the result's layout: 2 adds the variants, the spreads, the cost repeats and the cold seconds
METHODS = tuple(NAMES)  # the tuner's own list (`tuning.tune.methods`), in its order
_FIXED = {"fresh_batches": "stages", "sigma_units": "relative"}  # L-BFGS's nested sets, sigma as a fraction
VARIANTS: dict[str, tuple[str, dict]] = {  # row -> (its label, its [tune] overrides)
    "cma_fixed": ("CMA-ES, fixed sets", {"method": "cma", **_FIXED, "sigma": 0.1}),
    "cma_fixed_auto": ("CMA-ES, fixed sets, auto sigma", {"method": "cma", **_FIXED, "sigma": "auto"}),
    "random_fixed": ("random search, fixed sets", {"method": "random", **_FIXED, "sigma": 0.1}),
}
ROWS = (*METHODS, *VARIANTS)  # the order of the tables and the figure's legend
_COLORS = {"lbfgs": "tab:blue", "adam": "tab:orange", "cma": "tab:green", "random": "tab:gray",
           "cma_fixed": "tab:olive", "cma_fixed_auto": "tab:cyan", "random_fixed": "tab:brown"}  # fmt: skip


def label(row: str) -> str:
    """A row's name in the tables: the method's, or the variant's."""
    return NAMES[row] if row in NAMES else VARIANTS[row][0]


def overrides(row: str) -> dict:
    """The `[tune]` keys a row sets: its method, and a variant's other keys."""
    return {"method": row} if row in NAMES else dict(VARIANTS[row][1])


def _rows_of(runs: list) -> list:
    present = {r["method"] for r in runs}
    return [m for m in ROWS if m in present]


def spread(values) -> str:
    """The across-seed range of a row's test costs: "min-max" (one seed: nothing)."""
    v = [float(x) for x in values]
    return "-" if len(v) < 2 else f"{min(v):.4f}-{max(v):.4f}"


def cost_medians(repeats: dict) -> dict:
    """Batch size -> the median of its repeated value-and-gradient / forward ratios."""
    return {int(n): float(np.median(rs)) for n, rs in repeats.items()}


def cold_cached(b: dict) -> list:
    """(row, cold s, cached s): the warm-up run of each row (seed 0 at the smallest budget, compiling
    what the gradient-cost measurement and an earlier row did not) and the timed rerun of the same
    run (every program compiled)."""
    f0 = min(r["factor"] for r in b["runs"])
    out = []
    for m in _rows_of(b["runs"]):
        same = [r for r in b["runs"] if r["method"] == m and r["seed"] == 0 and r["factor"] == f0]
        cached = same[0].get("elapsed_s") if same else None
        out.append((m, b["warmup_s"].get(m), cached))
    return out


def incumbents(points: list) -> None:
    """What the run would return if stopped at each point: the best validated iterate so far, and
    its test cost (`result_test_cost`)."""
    best = points[0]
    for p in points:
        if p["validation"] < best["validation"]:
            best = p
        p["result_test_cost"] = best["test_cost"]


def paired(runs: list, per_sample: dict) -> dict:
    """The default method minus each other method, same seed and budget: mean and paired std error."""
    out = {}
    for r in runs:
        if r["method"] == "lbfgs" or f"lbfgs/{r['seed']}/{r['factor']}" not in per_sample:
            continue
        key = f"{r['method']}/{r['seed']}/{r['factor']}"
        d = per_sample[f"lbfgs/{r['seed']}/{r['factor']}"] - per_sample[key]
        out[key] = {"mean": float(d.mean()), "se": float(d.std(ddof=1) / math.sqrt(len(d)))}
    return out


def goals(result: dict) -> list:
    """The issue's goals, per problem and seed, from the measured curves and test costs."""
    rows = []
    for name, b in result["problems"].items():
        by = {(r["method"], r["seed"], r["factor"]): r for r in b["runs"]}
        seeds = sorted({r["seed"] for r in b["runs"]})
        base = min(r["factor"] for r in b["runs"])  # 1x in the full benchmark
        for seed in seeds:
            if ("cma", seed, base) not in by or ("lbfgs", seed, base) not in by:
                continue  # a selection without one of the two
            cma, lb = by[("cma", seed, base)], by[("lbfgs", seed, base)]
            target = cma["points"][-1]["result_test_cost"]  # CMA-ES's result: its best validated gains
            reach = next((p for p in lb["points"] if p["result_test_cost"] <= target), None)
            cma_rollouts, cma_wall = cma["summary"]["rollouts"], cma["points"][-1]["wall_s"]
            row = {"problem": name, "seed": seed, "cma_final_test_cost": target,
                   "lbfgs_rollouts_to_reach": None if reach is None else reach["rollouts"],
                   "cma_rollouts": cma_rollouts, "lbfgs_wall_s_to_reach": None if reach is None else reach["wall_s"],
                   "cma_wall_s": cma_wall}  # fmt: skip
            frac = None if reach is None or not cma_rollouts else reach["rollouts"] / cma_rollouts  # 0: a tiny budget
            row["fraction_of_cma_rollouts"] = frac
            row["within_a_third"] = reach is not None and reach["rollouts"] <= cma_rollouts / 3
            row["faster_in_wall_time"] = reach is not None and reach["wall_s"] < cma_wall
            for f in sorted({r["factor"] for r in b["runs"]}):
                d = b["paired"][f"cma/{seed}/{f}"]
                row[f"lbfgs_minus_cma_{f:g}x"] = d
                row[f"never_worse_{f:g}x"] = d["mean"] <= 2 * d["se"]
            rows.append(row)
    return rows


def markdown(result: dict) -> str:
    """The tables of the benchmark (the README block)."""
    lines = []
    new = result.get("format", 1) >= FORMAT
    for name, b in result["problems"].items():
        lines += _problem_table(name, b, new) + [""]
        if new:
            lines += _cold_table(b) + [""]
    lines += [
        "| problem | seed | CMA-ES final test cost | L-BFGS reaches it after (rollouts, fraction of CMA-ES's) "
        "| and after [s] (CMA-ES: [s]) |",
        "|---|---|---|---|---|",
    ]
    for g in result["goals"]:
        reach = "never" if g["lbfgs_rollouts_to_reach"] is None else _reach(g)
        wall = "-" if g["lbfgs_wall_s_to_reach"] is None else f"{g['lbfgs_wall_s_to_reach']:.1f}"
        cells = [
            g["problem"],
            str(g["seed"]),
            f"{g['cma_final_test_cost']:.4f}",
            reach,
            f"{wall} ({g['cma_wall_s']:.1f})",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _reach(g: dict) -> str:
    frac = g["fraction_of_cma_rollouts"]
    return f"{g['lbfgs_rollouts_to_reach']:.0f} ({'-' if frac is None else f'{frac:.2f}'})"


def _cold_table(b: dict) -> list:
    lines = [
        "| row | cold [s] (warm-up: seed 0, smallest budget; compiles what the cost measurement and the rows above "
        "did not) | cached [s] (the same run again, compiled) |",
        "|---|---|---|",
    ]
    for m, cold, cached in cold_cached(b):
        c0 = "-" if cold is None else f"{cold:.1f}"
        c1 = "-" if cached is None else f"{cached:.1f}"
        lines.append(f"| {label(m)} | {c0} | {c1} |")
    return lines


def _costs_caption(b: dict, new: bool) -> str:
    costs = "; ".join(
        f"{NAMES[m]}: " + ", ".join(f"{c:.2f} at {n}" for n, c in pairs) for m, pairs in b["grad_costs"].items()
    )
    reps = b.get("grad_cost_repeats") if new else None
    if not reps:
        return f"{costs} rollouts, measured"
    ranges = ", ".join(f"{min(rs):.2f}-{max(rs):.2f} at {n}" for n, rs in reps.items())
    k = min(len(rs) for rs in reps.values())
    return f"{costs} rollouts, the median of {k} measurements (their range: {ranges})"


def _problem_table(name: str, b: dict, new: bool = False) -> list:
    t = b["test"]
    lines = [
        f"**{name}** (budget {b['budget']} training rollouts at 1x; a value-and-gradient row counted as "
        f"{_costs_caption(b, new)}; {b['n_test']} fresh test samples):",
        "",
        "| method | budget | fresh-test cost, mean over seeds (each seed: minus L-BFGS's, ± paired SE) "
        + ("| across seeds (min-max) " if new else "")
        + "| mean RMS position error [m] | violations / n, P(violation) [Clopper-Pearson 95 %], worst seed "
        "| rollouts (measured) | wall [s] |",
        "|---|---|---|---|---|---|---|" + ("---|" if new else ""),
    ]
    init = t["initial"]
    c0, r0 = b["per_sample_mean"]["initial"], init["rms_position_error_mean"]
    gap = " - |" if new else ""
    lines.append(f"| paper's gains | - | {c0:.4f} |{gap} {r0:.4f} | {p_violation_cell(init)} | - | - |")
    for f in sorted({r["factor"] for r in b["runs"]}):
        for m in _rows_of(b["runs"]):
            rs = [r for r in b["runs"] if r["method"] == m and r["factor"] == f]
            if rs:
                lines.append(_row_line(b, m, f, rs, new))
    return lines


def _row_line(b: dict, m: str, f: float, rs: list, new: bool) -> str:
    t = b["test"]
    keys = [f"{m}/{r['seed']}/{f}" for r in rs]
    seed_costs = [b["per_sample_mean"][k] for k in keys]
    pairs = [b["paired"][k] for k in keys if k in b["paired"]]
    se = " (" + ", ".join(f"{-d['mean']:+.5f} ± {d['se']:.5f}" for d in pairs) + ")" if pairs else ""
    worst = min(keys, key=lambda k: t[k]["satisfaction"]["p_hat"])
    cells = [
        label(m),
        f"{f:g}x",
        f"{np.mean(seed_costs):.4f}{se}",
        *([spread(seed_costs)] if new else []),
        f"{np.mean([t[k]['rms_position_error_mean'] for k in keys]):.4f}",
        p_violation_cell(t[worst]),
        f"{np.mean([r['summary']['rollouts'] for r in rs]):.0f}",
        f"{np.mean([r['summary']['wall_s'] for r in rs]):.1f}",
    ]
    return "| " + " | ".join(cells) + " |"


def p_violation_cell(row: dict) -> str:
    s = row["satisfaction"]
    return f"{fmt.count(s)}, {fmt.p_violation(s)}"


def figure(result: dict):
    """Fresh-test cost of the validated iterates against rollouts (left) and seconds (right, equal
    wall time), per problem, at the smallest budget."""
    from matplotlib.figure import Figure

    probs = list(result["problems"])
    fig = Figure(figsize=(12, 4.2 * len(probs)), layout="tight")
    axes = fig.subplots(len(probs), 2, squeeze=False)
    for row, name in zip(axes, probs):
        for r in result["problems"][name]["runs"]:
            if r["factor"] != min(q["factor"] for q in result["problems"][name]["runs"]):
                continue
            name_ = label(r["method"]) if r["seed"] == 0 else None
            style = "o-" if r["method"] in NAMES else "s--"  # a variant: dashed
            for ax, key in zip(row, ("rollouts", "wall_s")):
                ax.plot([p[key] for p in r["points"]], [p["result_test_cost"] for p in r["points"]], style, ms=2.5,
                        lw=1, color=_COLORS[r["method"]], alpha=0.8, label=name_)  # fmt: skip
        row[0].set_xlabel("training rollouts (measured accounting)")
        row[1].set_xlabel("seconds (compiled programs)")
        for ax in row:
            ax.set_ylabel(f"fresh-test cost, {name}")
            ax.set_yscale("log")
            ax.grid(alpha=0.3)
        row[0].legend()
    return fig


README_BEGIN, README_END = readme_blocks.markers("tune-benchmark")


def update_readme(readme: Path, table: str) -> None:
    readme_blocks.replace_block(readme, "tune-benchmark", table)
