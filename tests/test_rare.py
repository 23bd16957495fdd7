"""The rare-event estimator against a probability known in closed form."""

import numpy as np
from scipy import stats

from tuning import montecarlo as M
from tuning import rare

MEAN, STD = 1.0, 0.95
CONFIG = {
    "disturbance": {"bias": [{"normal": [MEAN, STD]}, 0.0, 0.0]},
    "sim": {"T": 2.0},
    "sampling": {"n": 10, "trajectories": 0},
}


def _threshold(ev, sign, lo, hi):
    """Bisection for the bias magnitude beyond which the rollout violates, on the side `sign`
    (violated at sign * hi, not at sign * lo)."""

    def violated(magnitude):
        b = sign * magnitude
        return bool(ev.summaries_at(np.array([[(b - MEAN) / STD]]), np.zeros(1, int)).violated[0])

    assert violated(hi) and not violated(lo)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if violated(mid) else (mid, hi)
    return sign * hi


def test_cross_entropy_recovers_a_known_small_probability_with_few_rollouts():
    mc = M.from_dict(CONFIG)
    ev = M.Evaluator(mc)
    # The constant bias on v_x violates beyond a threshold on each side: P is two normal tails.
    b_plus, b_minus = _threshold(ev, +1, 3.0, 6.0), _threshold(ev, -1, 3.0, 8.0)
    p_true = stats.norm.sf((b_plus - MEAN) / STD) + stats.norm.cdf((b_minus - MEAN) / STD)
    assert 1e-5 < p_true <= 1e-4
    r = rare.cross_entropy(mc, n_per_level=500, n_final=2000, seed=3, evaluator=ev)
    assert r["converged"]
    assert abs(r["p_violation"] - p_true) <= 3 * r["std_error"]
    assert r["relative_error"] < 0.15
    lo, hi = r["interval"]
    assert lo <= r["p_violation"] <= hi
    # Plain Monte Carlo needs (1 - p) / (p rel^2) samples for the same relative error.
    plain = (1 - p_true) / (p_true * r["relative_error"] ** 2)
    assert r["n_rollouts"] < 10_000 and plain > 100 * r["n_rollouts"]


def test_rare_table_runs_after_plain_monte_carlo(tmp_path):
    mc = M.from_dict(dict(CONFIG, rare={"enabled": True, "n_per_level": 200, "n_final": 400}))
    result = M.run(mc, tmp_path, progress=False, plots=False)
    r = result["rare_event"]
    assert r["n_rollouts"] >= 600 and r["p_violation"] >= 0 and r["names"] == ["disturbance.bias[0]"]
    assert result["satisfaction"]["all"]["successes"] == 10  # plain MC at n = 10 sees nothing
