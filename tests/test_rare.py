"""The rare-event estimator against a probability known in closed form (experiments/rare_validation.py)."""

import sys
from pathlib import Path

from tuning import mc as M

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import rare_validation

sys.path.pop(0)


def test_cross_entropy_recovers_a_known_small_probability_with_few_rollouts():
    result = rare_validation.validate(seed=3)
    p_true, r = result["p_true"], result["estimate"]
    assert 1e-5 < p_true <= 1e-4
    assert r["converged"]
    assert abs(r["p_violation"] - p_true) <= 3 * r["std_error"]
    assert r["relative_error"] < 0.15
    lo, hi = r["interval"]
    assert lo <= r["p_violation"] <= hi
    assert r["n_rollouts"] < 10_000 and result["plain_mc_rollouts_for_same_error"] > 100 * r["n_rollouts"]


def test_rare_table_runs_after_plain_monte_carlo(tmp_path):
    mc = M.from_dict(dict(rare_validation.CONFIG, rare={"enabled": True, "n_per_level": 200, "n_final": 400}))
    result = M.run(mc, tmp_path, progress=False, plots=False)
    r = result["rare_event"]
    assert r["n_rollouts"] >= 600 and r["p_violation"] >= 0 and r["names"] == ["disturbance.bias[0]"]
    assert result["satisfaction"]["all"]["successes"] == 10  # plain MC at n = 10 sees nothing
