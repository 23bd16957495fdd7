"""The tuning benchmark's bookkeeping and rendering (`experiments/tune_benchmark.py` runs it): what
a run would return if stopped at each validation (`incumbents`), the paired differences against
L-BFGS (`paired`), the issue's goals (`goals`), the README block (`markdown`, `README_BEGIN`,
`README_END`, `update_readme`) and the learning-curve figure (`figure`). Pure functions of the
saved result: `experiments/tune_benchmark.py --render docs/tune_benchmark.json` redraws them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tuning import readme as readme_blocks
from tuning.mc import fmt
from tuning.tune.methods import NAMES

__all__ = [
    "METHODS",
    "NAMES",
    "README_BEGIN",
    "README_END",
    "figure",
    "goals",
    "incumbents",
    "markdown",
    "p_violation_cell",
    "paired",
    "update_readme",
]

METHODS = tuple(NAMES)  # the tuner's own list (`tuning.tune.methods`), in its order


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
        if r["method"] == "lbfgs":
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
            cma, lb = by[("cma", seed, base)], by[("lbfgs", seed, base)]
            target = cma["points"][-1]["result_test_cost"]  # CMA-ES's result: its best validated gains
            reach = next((p for p in lb["points"] if p["result_test_cost"] <= target), None)
            cma_rollouts, cma_wall = cma["summary"]["rollouts"], cma["points"][-1]["wall_s"]
            row = {"problem": name, "seed": seed, "cma_final_test_cost": target,
                   "lbfgs_rollouts_to_reach": None if reach is None else reach["rollouts"],
                   "cma_rollouts": cma_rollouts, "lbfgs_wall_s_to_reach": None if reach is None else reach["wall_s"],
                   "cma_wall_s": cma_wall}  # fmt: skip
            row["fraction_of_cma_rollouts"] = None if reach is None else reach["rollouts"] / cma_rollouts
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
    for name, b in result["problems"].items():
        lines += _problem_table(name, b) + [""]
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
    return f"{g['lbfgs_rollouts_to_reach']:.0f} ({g['fraction_of_cma_rollouts']:.2f})"


def _problem_table(name: str, b: dict) -> list:
    t = b["test"]
    costs = "; ".join(
        f"{NAMES[m]}: " + ", ".join(f"{c:.2f} at {n}" for n, c in pairs) for m, pairs in b["grad_costs"].items()
    )
    lines = [
        f"**{name}** (budget {b['budget']} training rollouts at 1x; a value-and-gradient row counted as {costs} "
        f"rollouts, measured; {b['n_test']} fresh test samples):",
        "",
        "| method | budget | fresh-test cost, mean over seeds (each seed: minus L-BFGS's, ± paired SE) "
        "| mean RMS position error [m] | violations / n, P(violation) [Clopper-Pearson 95 %], worst seed "
        "| rollouts (measured) | wall [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    init = t["initial"]
    c0, r0 = b["per_sample_mean"]["initial"], init["rms_position_error_mean"]
    lines.append(f"| paper's gains | - | {c0:.4f} | {r0:.4f} | {p_violation_cell(init)} | - | - |")
    for f in sorted({r["factor"] for r in b["runs"]}):
        for m in METHODS:
            rs = [r for r in b["runs"] if r["method"] == m and r["factor"] == f]
            keys = [f"{m}/{r['seed']}/{f}" for r in rs]
            cost = np.mean([b["per_sample_mean"][k] for k in keys])
            pairs = [b["paired"][k] for k in keys] if m != "lbfgs" else []
            se = " (" + ", ".join(f"{-d['mean']:+.5f} ± {d['se']:.5f}" for d in pairs) + ")" if pairs else ""
            rms = np.mean([t[k]["rms_position_error_mean"] for k in keys])
            worst = min(keys, key=lambda k: t[k]["satisfaction"]["p_hat"])
            spent = np.mean([r["summary"]["rollouts"] for r in rs])
            wall = np.mean([r["summary"]["wall_s"] for r in rs])
            cells = [
                NAMES[m],
                f"{f:g}x",
                f"{cost:.4f}{se}",
                f"{rms:.4f}",
                p_violation_cell(t[worst]),
                f"{spent:.0f}",
                f"{wall:.1f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def p_violation_cell(row: dict) -> str:
    s = row["satisfaction"]
    return f"{fmt.count(s)}, {fmt.p_violation(s)}"


def figure(result: dict):
    """Fresh-test cost of the validated iterates against rollouts and seconds, per problem."""
    from matplotlib.figure import Figure

    probs = list(result["problems"])
    fig = Figure(figsize=(12, 4.2 * len(probs)), layout="tight")
    axes = fig.subplots(len(probs), 2, squeeze=False)
    colors = {"lbfgs": "tab:blue", "adam": "tab:orange", "cma": "tab:green", "random": "tab:gray"}
    for row, name in zip(axes, probs):
        for r in result["problems"][name]["runs"]:
            if r["factor"] != min(q["factor"] for q in result["problems"][name]["runs"]):
                continue
            label = NAMES[r["method"]] if r["seed"] == 0 else None
            for ax, key in zip(row, ("rollouts", "wall_s")):
                ax.plot([p[key] for p in r["points"]], [p["result_test_cost"] for p in r["points"]], "o-", ms=2.5, lw=1,
                        color=colors[r["method"]], alpha=0.8, label=label)  # fmt: skip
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
