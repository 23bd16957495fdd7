"""The tuning benchmark's bookkeeping (`benchmarks.tune_benchmark`, which experiments/tune_benchmark.py
runs) on cases with known answers, and the README's table as the rendering of the committed
docs/tune_benchmark.json."""

import re
from pathlib import Path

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
