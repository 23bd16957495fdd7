"""Binomial intervals and the sample-size planner on cases with known answers."""

import math

import numpy as np
import pytest
from scipy import stats

from tuning.mc import stats as S


@pytest.mark.parametrize("p", [0.5, 0.01, 0.999])
@pytest.mark.parametrize("n", [50, 400])
def test_clopper_pearson_covers_at_least_nominally(p, n):
    # Empirical coverage over 4000 repetitions of n Bernoulli(p) trials, at 95 %.
    rng = np.random.default_rng(1234)
    counts = rng.binomial(n, p, size=4000)
    # Every count with a probability above 1e-15 (the rest add < n 1e-15 to the exact coverage), once.
    ks = [k for k in range(n + 1) if stats.binom.pmf(k, n, p) > 1e-15 or k in set(counts.tolist())]
    bounds = {k: S.proportion(k, n, 0.95) for k in ks}
    covered = np.array([bounds[k]["clopper_pearson"][0] <= p <= bounds[k]["clopper_pearson"][1] for k in counts])
    lower = np.array([bounds[k]["clopper_pearson_lower"] <= p for k in counts])
    mc_err = 3 * math.sqrt(0.95 * 0.05 / len(counts))
    assert covered.mean() >= 0.95 - mc_err
    assert lower.mean() >= 0.95 - mc_err
    # Exact coverage (a sum over every count) is >= nominal for Clopper-Pearson, by construction.
    exact = sum(
        stats.binom.pmf(k, n, p) for k in ks if bounds[k]["clopper_pearson"][0] <= p <= bounds[k]["clopper_pearson"][1]
    )
    assert exact >= 0.95 - 1e-12


@pytest.mark.parametrize("p", [0.5, 0.01, 0.999])
def test_wilson_coverage_near_nominal(p):
    # Wilson is not exact: its coverage oscillates around the nominal level. At n = 400 it stays
    # within 2.5 points of 95 % for these p; averaged over p it is at least nominal (Agresti-Coull 1998).
    n = 400
    rng = np.random.default_rng(99)
    counts = rng.binomial(n, p, size=4000)
    cache = {k: S.proportion(k, n, 0.95)["wilson"] for k in np.unique(counts)}
    covered = np.mean([cache[k][0] <= p <= cache[k][1] for k in counts])
    assert covered >= 0.925


def test_proportion_fields_and_ordering():
    r = S.proportion(97, 100, 0.95)
    assert r["p_hat"] == 0.97 and r["n"] == 100 and r["successes"] == 97
    lo, hi = r["clopper_pearson"]
    assert lo < r["wilson"][0] < r["p_hat"] < r["wilson"][1] < hi
    assert lo < r["clopper_pearson_lower"] < r["p_hat"]  # a one-sided bound is tighter
    all_ok = S.proportion(100, 100, 0.95)
    assert all_ok["clopper_pearson"][1] == 1.0
    np.testing.assert_allclose(all_ok["clopper_pearson_lower"], 0.05 ** (1 / 100))  # (1 - lo)^... closed form
    with pytest.raises(ValueError, match="successes"):
        S.proportion(11, 10)


def test_samples_to_certify_known_values():
    assert S.samples_to_certify(1e-3, 1e-6) == 13809  # the example
    assert S.samples_to_certify(1e-2, 0.05) == math.ceil(math.log(0.05) / math.log(0.99))
    n1 = S.samples_to_certify(1e-3, 1e-6, failures=1)
    assert stats.binom.cdf(1, n1, 1e-3) <= 1e-6 < stats.binom.cdf(1, n1 - 1, 1e-3)


def test_certificate_never_claims_with_too_few_samples():
    assert S.certificate(0, 13809, 1e-3, 1e-6)["certified"]
    assert not S.certificate(0, 13808, 1e-3, 1e-6)["certified"]
    assert not S.certificate(1, 13809, 1e-3, 1e-6)["certified"]
    c = S.certificate(0, 100, 1e-3, 1e-6)
    assert not c["certified"] and c["n_needed_with_zero_failures"] == 13809
