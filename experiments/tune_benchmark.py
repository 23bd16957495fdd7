"""The tuning benchmark: every method of `omnijax tune` on the same problems, budgets and test samples.

    python experiments/tune_benchmark.py --out runs/tune_benchmark [--seeds 3] [--budgets 1 3]
        [--readme README.md]     # also rewrite the README's block from the result

Problems: `experiments/configs/tune_paper.toml` (10 s, continuous, float64) and the study's tuning
problem (`tuning.study.config.DEFAULT`: 45 s, sampled at 50 Hz, 4 N m, float32), each with its own
`[tune] budget` (1x) and three times it (3x), seeds 0, 1, 2 (the training samples and the methods'
randomness). Methods: lbfgs, adam, cma, random, all from the paper's gains, with the parameterisation,
validation schedule and test samples of the config.

Budgets are counted by measured cost: before the runs, one value-and-gradient is timed against one
forward evaluation of the same samples (compiled, best of 3) at every batch size a gradient method
uses (L-BFGS's stages, Adam's minibatch), and those ratios are the runs' `Tuner.grad_costs`, so that
a gradient row counts for what it costs on this machine, in the budget and in every reported count.
Every program is compiled by a warm-up run of each method before the timed runs (the situation of a
persistent compilation cache); the warm-up seconds are reported apart.

Results: each run's best validated gains on the config's fresh test samples (the tuning cost with
paired standard errors, P(all constraints hold) with Clopper-Pearson, mean RMS position error), and
learning curves: at every validation, the fresh-test cost (on the first `--curve-n` test samples)
of what the run would return if stopped there (its best validated iterate so far), against the
training rollouts and the seconds spent. Written to `--out`
(tune_benchmark.json, tune_benchmark.md, tune_benchmark.png); the committed copies are in docs/.
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
if __name__ == "__main__":
    jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

from omnijax import config as _config  # noqa: E402
from tuning import io  # noqa: E402
from tuning import readme as readme_blocks  # noqa: E402
from tuning.mc import fmt  # noqa: E402
from tuning.study import config as _study  # noqa: E402
from tuning.tune import objective as _objective  # noqa: E402
from tuning.tune import report as _report  # noqa: E402
from tuning.tune.params import gain_columns, gains_from_columns  # noqa: E402
from tuning.tune.tuner import TEST_OFFSET, Tuner  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("lbfgs", "adam", "cma", "random")
NAMES = {"lbfgs": "L-BFGS", "adam": "Adam", "cma": "CMA-ES", "random": "random search"}


def problems() -> dict:
    """name -> the tables of a tuning config."""
    return {
        "tune_paper": _config.read_toml(ROOT / "experiments" / "configs" / "tune_paper.toml"),
        "study": _study.from_dict(_study.DEFAULT).tune_tables,
    }


def tuner_of(tables: dict, grad_costs: tuple = (), **tune) -> Tuner:
    d = copy.deepcopy(tables)
    d["tune"].update(tune)
    return dataclasses.replace(Tuner.from_dict(d), grad_costs=grad_costs)


def grad_costs(tables: dict) -> dict:
    """The measured cost of a value-and-gradient row at each batch size a gradient method uses:
    method -> ((batch size, ratio), ...)."""
    t = tuner_of(tables)
    sizes = {"lbfgs": t.train_sizes(), "adam": [t.settings.batch]}
    measured = {
        n: t.measure_grad_cost(t.theta0(), t.train_set(n))["grad_cost"] for n in {*sizes["lbfgs"], *sizes["adam"]}
    }
    return {m: tuple((n, measured[n]) for n in ns) for m, ns in sizes.items()}


def _read_rows(folder: Path) -> list:
    if not (folder / "log.csv").exists():  # no iteration ended within the budget
        return []
    with open(folder / "log.csv", newline="") as f:
        return list(csv.DictReader(f))


def run_one(tables: dict, method: str, seed: int, budget: int, costs: tuple) -> dict:
    """One tuning run in a temporary folder: its summary and its validated iterates."""
    t = tuner_of(tables, costs, method=method, seed=seed, budget=budget)
    with tempfile.TemporaryDirectory() as tmp:
        summary = t.run(tmp, progress=False, evaluate_test=False)
        rows = _read_rows(Path(tmp))
    start = {"rollouts": 0.0, "wall_s": 0.0, "validation": summary["initial_validation_cost"], "gains": _start_gains(t)}
    points = [start] + [_point(r) for r in rows if r["validation"]]
    return {"method": method, "seed": seed, "budget": budget, "grad_costs": costs, "summary": summary,
            "points": points}  # fmt: skip


def _point(row: dict) -> dict:
    gains = {k: float(row[k]) for k in _gain_keys()}
    return {"rollouts": float(row["rollouts"]), "wall_s": float(row["wall_s"]), "validation": float(row["validation"]),
            "gains": gains}  # fmt: skip


def _gain_keys():
    return ["ka1", "ka2", "ka3", "kb1", "kb2", "kb3", "eps", "gamma_d"]


def _start_gains(t: Tuner) -> dict:
    return gain_columns(t.mc.cfg.controller.gains)


def test_costs(tuner: Tuner, gains: list, n: int, chunk: int = 8) -> np.ndarray:
    """The tuning cost of each gain set on each of the first n test samples, shape (len(gains), n)."""
    idx = np.arange(TEST_OFFSET, TEST_OFFSET + n, dtype=np.int32)
    thetas = np.stack([tuner.param.from_gains(gains_from_columns(g)) for g in gains])
    out = []
    for k in range(0, len(thetas), chunk):
        block = thetas[k : k + chunk]
        pad = np.concatenate([block, np.repeat(block[-1:], chunk - len(block), axis=0)])  # one compiled shape
        costs = _objective.sample_costs(tuner.objective, pad.astype(tuner.dtype), tuner.problem, idx)
        out.append(np.asarray(costs, np.float64)[: len(block)])
    return np.concatenate(out)


def benchmark(name: str, tables: dict, seeds: int, factors: list, curve_n: int, out: Path, log) -> dict:
    """Every method, seed and budget on one problem. Each run's record is written to `out/runs/` as
    it ends, and a rerun into the same folder reuses the records there (and the measured costs, so
    that every run of a problem counts gradients alike): a killed benchmark resumes."""
    base = tuner_of(tables)
    budget = base.settings.budget
    setup_path = out / "runs" / f"{name}.setup.json"
    if setup_path.exists():
        setup = io.read_json(setup_path)
        costs = {m: tuple(tuple(c) for c in pairs) for m, pairs in setup["grad_costs"].items()}
    else:
        setup = {"grad_costs": grad_costs(tables), "warmup_s": {}}
        costs = setup["grad_costs"]
    log(f"{name}: measured value-and-gradient cost (batch size, ratio) {costs}")
    warmup_s = {}
    for method in METHODS:  # compile every program once (and time it): a warm-up run that reaches each stage
        t0 = time.perf_counter()
        run_one(tables, method, 0, budget, costs.get(method, ()))
        warmup_s[method] = time.perf_counter() - t0
    if not setup["warmup_s"]:  # the first process's warm-up: the one that compiled from nothing
        setup["warmup_s"] = warmup_s
        io.write_json(setup_path, setup)
    runs = []
    for f in factors:
        for seed in range(seeds):
            for method in METHODS:
                path = out / "runs" / f"{name}.{method}.{seed}.{f:g}x.json"
                if path.exists():
                    runs.append(io.read_json(path))
                    continue
                r = run_one(tables, method, seed, int(budget * f), costs.get(method, ()))
                r["factor"] = f
                io.write_json(path, r)
                runs.append(r)
                m = r["summary"]
                log(f"  {name} {f:g}x seed {seed} {method}: {m['rollouts']:.0f} rollouts, {m['wall_s']:.1f} s, "
                    f"stopped by {m['stopped_by']}")  # fmt: skip
    return {"budget": budget, "grad_costs": costs, "warmup_s": setup["warmup_s"], "runs": runs,
            **evaluate(base, runs, curve_n)}  # fmt: skip


def evaluate(base: Tuner, runs: list, curve_n: int) -> dict:
    """Every run's best gains on the full test set (outcomes and paired costs), and its validated
    iterates' test cost on the first curve_n test samples."""
    finals = {f"{r['method']}/{r['seed']}/{r['factor']}": gains_from_columns(r["summary"]["best_gains"]) for r in runs}
    test = _report.compare_on_test_set(base, finals)
    n_test = base.settings.n_test
    labels = ["initial", *finals]
    full = test_costs(base, [_start_gains(base), *(r["summary"]["best_gains"] for r in runs)], n_test)
    per_sample = dict(zip(labels, full))
    points = [p for r in runs for p in r["points"]]
    curve = test_costs(base, [p["gains"] for p in points], curve_n)
    k = 0
    for r in runs:
        for p in r["points"]:
            p["test_cost"] = float(curve[k].mean())
            k += 1
        _incumbents(r["points"])
    return {"test": test, "n_test": n_test, "curve_n": curve_n,
            "per_sample_mean": {k: float(v.mean()) for k, v in per_sample.items()},
            "paired": _paired(runs, per_sample)}  # fmt: skip


def _incumbents(points: list) -> None:
    """What the run would return if stopped at each point: the best validated iterate so far, and
    its test cost (`result_test_cost`)."""
    best = points[0]
    for p in points:
        if p["validation"] < best["validation"]:
            best = p
        p["result_test_cost"] = best["test_cost"]


def _paired(runs: list, per_sample: dict) -> dict:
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
    lines.append(f"| paper's gains | - | {c0:.4f} | {r0:.4f} | {_p(init)} | - | - |")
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
            cells = [NAMES[m], f"{f:g}x", f"{cost:.4f}{se}", f"{rms:.4f}", _p(t[worst]), f"{spent:.0f}", f"{wall:.1f}"]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def _p(row: dict) -> str:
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


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--out", default="runs/tune_benchmark")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--budgets", type=float, nargs="+", default=[1.0, 3.0])
    p.add_argument("--problems", nargs="+", default=list(problems()))
    p.add_argument("--curve-n", type=int, default=500, help="test samples of the learning curves")
    p.add_argument("--readme", help="rewrite the benchmark block of this README")
    p.add_argument("--render", metavar="JSON", help="only render the tables, figure and README block of a result")
    args = p.parse_args(argv)
    if args.render:
        return render(io.read_json(args.render), Path(args.out), args.readme)
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result: dict = {"machine": io.machine_info(), "problems": {}}
    for name in args.problems:
        result["problems"][name] = benchmark(name, problems()[name], args.seeds, args.budgets, args.curve_n, out,
                                             lambda s: print(s, file=sys.stderr, flush=True))  # fmt: skip
        io.write_json(out / "tune_benchmark.partial.json", result)  # what is done so far, if a later step fails
    result["goals"] = goals(result)
    result["wall_s"] = time.perf_counter() - t0
    io.write_json(out / "tune_benchmark.json", result)
    io.write_manifest(out, "experiments/tune_benchmark.py", vars(args), seed=list(range(args.seeds)))
    return render(result, out, args.readme)


def render(result: dict, out: Path, readme: str | None) -> dict:
    """The Markdown tables, the learning-curve figure and (readme) the README block of a result."""
    result["goals"] = goals(result)
    table = markdown(result)
    out.mkdir(parents=True, exist_ok=True)
    io.write_text(out / "tune_benchmark.md", table)
    io.save_figure(figure(result), out / "tune_benchmark.png")
    if readme:
        update_readme(Path(readme), table)
    print(table)
    return result


if __name__ == "__main__":
    main()
