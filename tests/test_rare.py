"""The rare-event estimator against a probability known in closed form (experiments/rare_validation.py),
and on stand-in evaluators without the simulator."""

import itertools
import math
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from tuning import io
from tuning import mc as M
from tuning.mc import rare

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import rare_validation

sys.path.pop(0)

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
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


@pytest.mark.slow
def test_rare_table_runs_after_plain_monte_carlo(tmp_path):
    mc = M.from_dict(dict(rare_validation.CONFIG, rare={"enabled": True, "n_per_level": 200, "n_final": 400}))
    result = M.run(mc, tmp_path, progress=False, plots=False)
    r = result["rare_event"]
    assert r["names"] == ["disturbance.bias[0]"]
    assert result["satisfaction"]["all"]["successes"] == 10  # plain MC at n = 10 sees nothing
    # The [rare] table's counts, exactly: every level of 200 plus the final batch of 400.
    assert r["n_final"] == 400 and r["n_rollouts"] == len(r["levels"]) * 200 + 400
    assert r["converged"] and 0 < r["violating_in_final"] <= 400
    elites = math.ceil(0.1 * 200)  # the default rho
    *climb, last = r["levels"]
    assert all(lv["elites"] == elites and lv["violating"] < elites for lv in climb)
    assert last["elites"] == last["violating"] >= elites and last["threshold"] < 0
    assert all(a["threshold"] > b["threshold"] for a, b in itertools.pairwise(r["levels"]))
    # The interval: the estimate +- z std errors at the sampling confidence.
    lo, hi = r["interval"]
    z = stats.norm.ppf(0.975)
    assert r["confidence"] == 0.95 and 0 <= lo <= r["p_violation"] <= hi
    assert hi - r["p_violation"] == pytest.approx(z * r["std_error"], rel=1e-12)
    assert r["p_violation"] - lo == pytest.approx(z * r["std_error"], rel=1e-12)
    assert r["relative_error"] == pytest.approx(r["std_error"] / r["p_violation"], rel=1e-12)
    # The probability found by bisection in docs/rare_validation.json (7.3e-5), within 4 std errors.
    p_true = io.read_json(ROOT / "docs" / "rare_validation.json")["p_true"]
    assert abs(r["p_violation"] - p_true) <= 4 * r["std_error"]
    # The mean moved out along the bias, to the upper threshold (4.6 in bias, (4.6 - 1) / 0.95 in u).
    assert r["proposal_mu"][0] == pytest.approx(3.8, abs=0.4) and r["proposal_sigma"] == [1.0]
    assert io.read_json(tmp_path / "summary.json")["rare_event"] == r


class _HalfSpace:
    """A stand-in for the simulator: violated iff u[:, 0] > c, margin c - u[:, 0], so that
    P(violated) = sf(c) under u ~ N(0, I); `never` makes nothing fail. Counts the rows evaluated."""

    def __init__(self, c, never=False):
        self.c, self.never, self.calls = c, never, []

    def __call__(self, u, noise_seed):
        n = len(u)
        assert u.ndim == 2 and noise_seed.shape == (n,)
        self.calls.append(n)
        violated = np.zeros(n, bool) if self.never else u[:, 0] > self.c
        return types.SimpleNamespace(
            violated=violated, failed=np.zeros(n, bool), worst_margin=self.c - u[:, 0], rms_error=np.zeros((n, 1))
        )


def test_estimator_recovers_a_half_space_probability_with_far_fewer_rollouts_than_plain_monte_carlo():
    c = 4.0
    p = stats.norm.sf(c)  # 3.17e-5
    ev = _HalfSpace(c)
    r = rare.estimate(ev, 2, n_per_level=500, rho=0.1, max_levels=12, n_final=2000, seed=0, confidence=0.9)
    assert r["converged"]
    assert abs(r["p_violation"] - p) <= 3 * r["std_error"]
    assert abs(r["p_violation"] - p) / p < 0.15 and r["relative_error"] < 0.15
    lo, hi = r["interval"]
    assert lo <= p <= hi and r["confidence"] == 0.9
    # What was evaluated is what is reported: one batch per level, then the final batch.
    assert ev.calls == [500] * len(r["levels"]) + [2000]
    assert r["n_rollouts"] == sum(ev.calls) == 500 * len(r["levels"]) + 2000 < 5000
    # Plain Monte Carlo needs (1 - p) / (p rel^2) samples for the same relative error: > 10^7.
    assert (1 - p) / (p * r["relative_error"] ** 2) > 1000 * r["n_rollouts"]
    # The proposal moved along the failing direction only (to about E[u0 | u0 > c] = 4.22).
    mu = r["proposal_mu"]
    assert 3.8 < mu[0] < 4.7 and abs(mu[1]) < 0.5 and r["proposal_sigma"] == [1.0, 1.0]
    # The same seed gives the same estimate.
    again = rare.estimate(_HalfSpace(c), 2, n_per_level=500, rho=0.1, max_levels=12, n_final=2000, seed=0)
    assert again["p_violation"] == r["p_violation"]


def test_estimator_where_nothing_fails_reports_zero_and_does_not_converge():
    ev = _HalfSpace(2.0, never=True)
    r = rare.estimate(ev, 1, n_per_level=100, rho=0.1, max_levels=3, n_final=200, seed=0)
    assert not r["converged"] and len(r["levels"]) == 3
    assert ev.calls == [100, 100, 100, 200] and r["n_rollouts"] == 500
    assert r["p_violation"] == 0.0 and r["std_error"] == 0.0 and r["relative_error"] is None
    assert r["interval"] == [0.0, 0.0] and r["violating_in_final"] == 0
    assert all(lv["violating"] == 0 and lv["elites"] == 10 for lv in r["levels"])


def test_estimator_refuses_a_rho_outside_the_unit_interval():
    with pytest.raises(ValueError, match=r"rho = 1\.0 must lie in"):
        rare.estimate(_HalfSpace(1.0), 1, rho=1.0)
