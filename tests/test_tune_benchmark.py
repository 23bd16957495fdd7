"""The tuning benchmark's bookkeeping (`benchmarks.tune_benchmark`, which experiments/tune_benchmark.py
runs) on cases with known answers, and the README's table as the rendering of the committed
docs/tune_benchmark.json."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from benchmarks import tune_benchmark
from tuning import io

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tb():
    return tune_benchmark


def _points(pairs):
    return [{"rollouts": r, "wall_s": r / 100, "validation": v, "test_cost": c} for r, v, c in pairs]


def test_a_run_is_worth_its_best_validated_iterate_so_far(tb):
    # The third iterate validates worse than the second: stopping there returns the second's gains.
    points = _points([(0, 1.0, 0.9), (10, 0.5, 0.6), (20, 0.7, 0.1), (30, 0.4, 0.5)])
    tb.incumbents(points)
    assert [p["result_test_cost"] for p in points] == [0.9, 0.6, 0.6, 0.5]


def test_the_goals_read_the_first_budget_at_which_lbfgs_reaches_cmas_result(tb):
    def run(method, pairs, rollouts):
        points = _points(pairs)
        tb.incumbents(points)
        return {"method": method, "seed": 0, "factor": 1.0, "points": points, "summary": {"rollouts": rollouts}}

    cma = run("cma", [(0, 1.0, 0.9), (300, 0.6, 0.5), (600, 0.5, 0.4)], 600)
    lbfgs = run("lbfgs", [(0, 1.0, 0.9), (100, 0.7, 0.45), (200, 0.45, 0.39), (600, 0.3, 0.3)], 600)
    result = {"problems": {"p": {"runs": [cma, lbfgs], "paired": {"cma/0/1.0": {"mean": -0.1, "se": 0.01}}}}}
    (goal,) = tb.goals(result)
    assert goal["cma_final_test_cost"] == 0.4
    assert goal["lbfgs_rollouts_to_reach"] == 200 and goal["fraction_of_cma_rollouts"] == pytest.approx(1 / 3)
    assert goal["within_a_third"] and goal["faster_in_wall_time"] and goal["never_worse_1x"]


@pytest.mark.artifacts
def test_the_readme_table_is_the_rendering_of_the_committed_benchmark(tb):
    result = io.read_json(ROOT / "docs" / "tune_benchmark.json")
    table = tb.markdown(result)
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(re.escape(tb.README_BEGIN) + r"\n\n(.*?)\n" + re.escape(tb.README_END), readme, re.S)
    assert block is not None and block.group(1) == table
    assert (ROOT / "docs" / "tune_benchmark.md").read_text(encoding="utf-8") == table


def test_every_row_has_a_label_and_valid_tune_overrides(tb):
    from tuning.tune.tuner import STAGES, TuneSettings

    assert tb.ROWS[: len(tb.METHODS)] == tb.METHODS and set(tb.METHODS) == set(tb.NAMES)
    assert len({tb.label(m) for m in tb.ROWS}) == len(tb.ROWS)  # one name a row
    assert tb.overrides("cma") == {"method": "cma"}
    auto = tb.overrides("cma_fixed_auto")
    assert auto == {"method": "cma", "fresh_batches": STAGES, "sigma": "auto", "sigma_units": "relative"}
    for m in tb.VARIANTS:
        o = tb.overrides(m)
        assert o["method"] in tb.NAMES and set(o) <= {f.name for f in dataclasses.fields(TuneSettings)}
        assert not (o["method"] == "random" and o.get("sigma") == "auto")  # the tuner refuses it
    tb.overrides("cma_fixed")["sigma"] = 1.0  # a copy: the list stays as it is
    assert tb.VARIANTS["cma_fixed"][1]["sigma"] == 0.1


def test_the_spread_the_cost_medians_and_the_cold_table(tb):
    assert tb.spread([0.5, 0.2, 0.3]) == "0.2000-0.5000" and tb.spread([0.5]) == "-"
    assert tb.cost_medians({"8": [3.0, 9.0, 4.0], 32: [5.0]}) == {8: 4.0, 32: 5.0}
    runs = [
        {"method": m, "seed": s, "factor": f, "elapsed_s": 10.0 * s + f}
        for m in ("random_fixed", "lbfgs")
        for s in (0, 1)
        for f in (1.0, 3.0)
    ]
    b = {"runs": runs, "warmup_s": {"lbfgs": 30.0}}
    # in the order of ROWS; the cached run is seed 0 at the smallest budget, the warm-up's own
    assert tb.cold_cached(b) == [("lbfgs", 30.0, 1.0), ("random_fixed", None, 1.0)]


def _made_up_result(fmt: int) -> dict:
    hold = {"successes": 2, "n": 2, "p_hat": 1.0, "confidence": 0.95}
    sat = {"satisfaction": hold, "rms_position_error_mean": 0.01}
    runs, per_sample, test = [], {"initial": np.array([1.0, 1.0])}, {"initial": sat}
    for m, c in (("lbfgs", 0.4), ("cma", 0.5), ("cma_fixed", 0.45)):
        for seed in (0, 1):
            pts = _points([(0, 1.0, 1.0), (50, 0.5, c + 0.1 * seed)])
            tune_benchmark.incumbents(pts)
            runs.append({"method": m, "seed": seed, "factor": 1.0, "points": pts, "elapsed_s": 2.0,
                         "summary": {"rollouts": 50, "wall_s": 2.0}})  # fmt: skip
            per_sample[f"{m}/{seed}/1.0"] = np.array([c + 0.1 * seed] * 2) + np.array([0.0, 0.01])
            test[f"{m}/{seed}/1.0"] = sat
    b = {"budget": 50, "n_test": 2, "test": test, "runs": runs, "warmup_s": {"lbfgs": 9.0, "cma": 8.0},
         "grad_costs": {"lbfgs": [[8, 4.0]]}, "grad_cost_repeats": {"8": [3.5, 4.0, 4.5]},
         "per_sample_mean": {k: float(v.mean()) for k, v in per_sample.items()},
         "paired": tune_benchmark.paired(runs, per_sample)}  # fmt: skip
    result = {"format": fmt, "problems": {"p": b}}
    result["goals"] = tune_benchmark.goals(result)
    return result


def test_a_format_2_result_shows_the_variants_spread_repeats_and_cold_seconds(tb):
    new, old = tb.markdown(_made_up_result(2)), tb.markdown(_made_up_result(1))
    assert "| CMA-ES, fixed sets | 1x |" in new and "| CMA-ES, fixed sets | 1x |" in old  # a row either way
    assert "0.4550-0.5550" in new and "0.4550-0.5550" not in old  # the across-seed range
    assert "the median of 3 measurements (their range: 3.50-4.50 at 8)" in new and "median" not in old
    assert "| L-BFGS | 9.0 | 2.0 |" in new and "| CMA-ES, fixed sets | - | 2.0 |" in new and "cold" not in old
    table = new.split("\n\n")[1].splitlines()  # the problem's table: header, rule, paper's gains, 3 rows
    assert len(table) == 6 and {line.count("|") for line in table} == {9}  # 8 columns in every line


def test_a_budget_too_small_for_one_cma_generation_has_no_fraction(tb):
    def run(method, rollouts):
        points = _points([(0, 1.0, 0.9)])
        tb.incumbents(points)
        return {"method": method, "seed": 0, "factor": 1.0, "points": points, "summary": {"rollouts": rollouts}}

    result = {
        "problems": {"p": {"runs": [run("cma", 0), run("lbfgs", 0)], "paired": {"cma/0/1.0": {"mean": 0.0, "se": 0.0}}}}
    }
    (goal,) = tb.goals(result)
    assert goal["lbfgs_rollouts_to_reach"] == 0 and goal["fraction_of_cma_rollouts"] is None
