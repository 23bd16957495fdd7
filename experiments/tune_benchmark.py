"""The tuning benchmark: every method of `omnijax tune` on the same problems, budgets and test samples.

    python experiments/tune_benchmark.py --out runs/tune_benchmark [--seeds 3] [--budgets 1 3]
        [--problems tune_paper study] [--methods lbfgs adam cma random] [--variants cma_fixed ...]
        [--cost-repeats 3] [--readme README.md]     # also rewrite the README's block from the result

Problems: `experiments/configs/tune_paper.toml` (10 s, continuous, float64) and the study's tuning
problem (`tuning.study.config.DEFAULT`: 45 s, sampled at 50 Hz, 4 N m, float32), each with its own
`[tune] budget` (1x) and three times it (3x), seeds 0, 1, 2 (the training samples and the methods'
randomness). Methods: lbfgs, adam, cma, random, and the variants of `benchmarks.tune_benchmark.VARIANTS`
(a method with `[tune]` overrides: CMA-ES and random search on L-BFGS's nested fixed sets with relative
or "auto" step sizes), all from the paper's gains, with the parameterisation, validation schedule and
test samples of the config. `--problems`, `--methods` and `--variants` select a subset (the JSON's
"selection" records what ran).

Budgets are counted by measured cost: before the runs, one value-and-gradient is timed against one
forward evaluation of the same samples (compiled, best of 3) at every batch size a gradient method
uses (L-BFGS's stages, Adam's minibatch), `--cost-repeats` times, and the medians are the runs'
`Tuner.grad_costs`, so that a gradient row counts for what it costs on this machine, in the budget and
in every reported count (all the repeats are in the JSON, their range in the table's caption).
Every program is compiled by a warm-up run of each row (seed 0 at the smallest budget) before the
timed runs (the situation of a persistent compilation cache); its seconds are the row's "cold" ones,
beside the "cached" ones of the same run timed again.

Results: each run's best validated gains on the config's fresh test samples (the tuning cost with
paired standard errors, P(all constraints hold) with Clopper-Pearson, mean RMS position error), and
learning curves: at every validation, the fresh-test cost (on the first `--curve-n` test samples)
of what the run would return if stopped there (its best validated iterate so far), against the
training rollouts and the seconds spent. Written to `--out`
(tune_benchmark.json, tune_benchmark.md, tune_benchmark.png); the committed copies are in docs/.
The bookkeeping, the goals, the tables and the figure are `benchmarks.tune_benchmark`'s.
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import jax

if __name__ == "__main__":  # the script's JAX, before any array; importing the module changes nothing
    from tuning import xla

    xla.enable_multi_output_fusion()  # as the command line runs: before JAX starts its backend
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_num_cpu_devices", 2)

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the clone's root: `benchmarks` is not installed

from benchmarks.tune_benchmark import (
    FORMAT,
    METHODS,
    ROWS,
    VARIANTS,
    cost_medians,
    figure,
    goals,
    incumbents,
    markdown,
    overrides,
    paired,
    update_readme,
)
from omnijax import config as _config
from tuning import io, provenance
from tuning.study import config as _study
from tuning.tune import objective as _objective
from tuning.tune import report as _report
from tuning.tune.params import gain_columns, gains_from_columns
from tuning.tune.tuner import TEST_OFFSET, Tuner

ROOT = Path(__file__).resolve().parents[1]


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


def grad_costs(tables: dict, methods=("lbfgs", "adam"), repeats: int = 3) -> tuple[dict, dict]:
    """The measured cost of a value-and-gradient row at each batch size the gradient methods among
    `methods` use, measured `repeats` times: method -> ((batch size, median ratio), ...), and batch
    size -> the ratios."""
    t = tuner_of(tables)
    sizes = {m: ns for m, ns in {"lbfgs": t.train_sizes(), "adam": [t.settings.batch]}.items() if m in methods}
    reps = {
        n: [t.measure_grad_cost(t.theta0(), t.train_set(n))["grad_cost"] for _ in range(repeats)]
        for n in sorted({n for ns in sizes.values() for n in ns})
    }
    med = cost_medians(reps)
    return {m: tuple((n, med[n]) for n in ns) for m, ns in sizes.items()}, {str(n): r for n, r in reps.items()}


def _read_rows(folder: Path) -> list:
    if not (folder / "log.csv").exists():  # no iteration ended within the budget
        return []
    with open(folder / "log.csv", newline="") as f:
        return list(csv.DictReader(f))


def run_one(tables: dict, method: str, seed: int, budget: int, costs: tuple) -> dict:
    """One tuning run of a row (a method or a variant) in a temporary folder: its summary, its
    validated iterates and its seconds from the tuner's construction to the end (`elapsed_s`)."""
    t0 = time.perf_counter()
    tune = overrides(method)
    t = tuner_of(tables, costs, **tune, seed=seed, budget=budget)
    with tempfile.TemporaryDirectory() as tmp:
        summary = t.run(tmp, progress=False, evaluate_test=False)
        rows = _read_rows(Path(tmp))
    start = {"rollouts": 0.0, "wall_s": 0.0, "validation": summary["initial_validation_cost"], "gains": _start_gains(t)}
    points = [start] + [_point(r) for r in rows if r["validation"]]
    return {"method": method, "tune": tune, "seed": seed, "budget": budget, "grad_costs": costs, "summary": summary,
            "points": points, "elapsed_s": time.perf_counter() - t0}  # fmt: skip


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


def _setup(tables: dict, path: Path, rows: list, repeats: int) -> dict:
    """The measured gradient costs of a problem's gradient rows: those a killed run's folder holds,
    and the missing ones measured."""
    setup = io.read_json(path) if path.exists() else {"grad_costs": {}, "grad_cost_repeats": {}, "warmup_s": {}}
    setup["grad_costs"] = {m: tuple(tuple(c) for c in pairs) for m, pairs in setup["grad_costs"].items()}
    missing = ({overrides(m)["method"] for m in rows} & {"lbfgs", "adam"}) - set(setup["grad_costs"])
    if missing:
        costs, reps = grad_costs(tables, missing, repeats)
        setup["grad_costs"].update(costs)
        setup.setdefault("grad_cost_repeats", {}).update(reps)
    return setup


def benchmark(name: str, tables: dict, rows: list, seeds: int, factors: list, curve_n: int, out: Path, log,
              repeats: int = 3) -> dict:  # fmt: skip
    """Every row (method or variant), seed and budget on one problem. Each run's record is written
    to `out/runs/` as it ends, and a rerun into the same folder reuses the records there (and the
    measured costs, so that every run of a problem counts gradients alike): a killed benchmark resumes."""
    base = tuner_of(tables)
    budget = base.settings.budget
    setup_path = out / "runs" / f"{name}.setup.json"
    setup = _setup(tables, setup_path, rows, repeats)
    costs = setup["grad_costs"]
    log(f"{name}: measured value-and-gradient cost (batch size, median ratio) {costs}")
    cost_of = {m: costs.get(overrides(m)["method"], ()) for m in rows}
    warmup_s = {}
    for m in rows:  # compile every program once (and time it): a warm-up run that reaches each stage
        warmup_s[m] = run_one(tables, m, 0, int(budget * min(factors)), cost_of[m])["elapsed_s"]
    # the warm-up of the process that compiled a row from nothing (a resumed one keeps the first's)
    setup["warmup_s"] = {**warmup_s, **setup["warmup_s"]}
    io.write_json(setup_path, setup)
    runs = []
    for f in factors:
        for seed in range(seeds):
            for m in rows:
                path = out / "runs" / f"{name}.{m}.{seed}.{f:g}x.json"
                if path.exists():
                    runs.append(io.read_json(path))
                    continue
                r = run_one(tables, m, seed, int(budget * f), cost_of[m])
                r["factor"] = f
                io.write_json(path, r)
                runs.append(r)
                s = r["summary"]
                log(f"  {name} {f:g}x seed {seed} {m}: {s['rollouts']:.0f} rollouts, {s['wall_s']:.1f} s, "
                    f"stopped by {s['stopped_by']}")  # fmt: skip
    return {"budget": budget, "grad_costs": costs, "grad_cost_repeats": setup.get("grad_cost_repeats", {}),
            "warmup_s": {m: setup["warmup_s"][m] for m in rows}, "runs": runs,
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
        incumbents(r["points"])
    return {"test": test, "n_test": n_test, "curve_n": curve_n,
            "per_sample_mean": {k: float(v.mean()) for k, v in per_sample.items()},
            "paired": paired(runs, per_sample)}  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--out", default="runs/tune_benchmark")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--budgets", type=float, nargs="+", default=[1.0, 3.0])
    p.add_argument("--problems", nargs="+", default=list(problems()), choices=list(problems()))
    p.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--cost-repeats", type=int, default=3, help="measurements of each gradient cost ratio")
    p.add_argument("--curve-n", type=int, default=500, help="test samples of the learning curves")
    p.add_argument("--readme", help="rewrite the benchmark block of this README")
    p.add_argument("--render", metavar="JSON", help="only render the tables, figure and README block of a result")
    args = p.parse_args(argv)
    if args.render:
        return render(io.read_json(args.render), Path(args.out), args.readme)
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = [m for m in ROWS if m in {*args.methods, *args.variants}]
    selection = {"problems": args.problems, "rows": rows, "budgets": args.budgets, "seeds": args.seeds,
                 "cost_repeats": args.cost_repeats}  # fmt: skip
    result: dict = {"format": FORMAT, "machine": provenance.machine_info(), "selection": selection, "problems": {}}
    for name in args.problems:
        result["problems"][name] = benchmark(name, problems()[name], rows, args.seeds, args.budgets, args.curve_n,
                                             out, lambda s: print(s, file=sys.stderr, flush=True),
                                             args.cost_repeats)  # fmt: skip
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
