"""Honest statistics for Monte Carlo outcomes: binomial intervals and a sample-size planner.

Every interval comes from `scipy.stats.binomtest(...).proportion_ci`: "exact" is Clopper-Pearson
(coverage >= nominal for every p, conservative), "wilson" is the Wilson score interval (closer to
nominal on average, may dip below it). One-sided lower bounds use alternative="greater".
"""

from __future__ import annotations

import math

from scipy import stats


def proportion(successes: int, n: int, confidence: float = 0.95) -> dict:
    """Point estimate and intervals of a success probability from `successes` out of `n`.

    Returns a JSON-ready dict: successes, n, p_hat, confidence, clopper_pearson [lo, hi], wilson
    [lo, hi] (two-sided, at `confidence`), and clopper_pearson_lower, wilson_lower (one-sided lower
    bounds at `confidence`: P >= bound with that confidence).
    """
    successes, n = int(successes), int(n)
    if n <= 0:
        raise ValueError(f"n = {n} must be > 0")
    if not 0 <= successes <= n:
        raise ValueError(f"successes = {successes} must lie in [0, n = {n}]")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence = {confidence} must lie in (0, 1)")
    two = stats.binomtest(successes, n)
    one = stats.binomtest(successes, n, alternative="greater")
    cp, wi = two.proportion_ci(confidence, method="exact"), two.proportion_ci(confidence, method="wilson")
    return {
        "successes": successes,
        "n": n,
        "p_hat": successes / n,
        "confidence": confidence,
        "clopper_pearson": [float(cp.low), float(cp.high)],
        "wilson": [float(wi.low), float(wi.high)],
        "clopper_pearson_lower": float(one.proportion_ci(confidence, method="exact").low),
        "wilson_lower": float(one.proportion_ci(confidence, method="wilson").low),
    }


def violation_upper_bound(failures: int, n: int, confidence: float) -> float:
    """One-sided Clopper-Pearson upper bound on P(violation) from `failures` out of `n`."""
    return 1.0 - proportion(n - failures, n, confidence)["clopper_pearson_lower"]


def samples_to_certify(eps: float, beta: float, failures: int = 0) -> int:
    """Smallest N such that `failures` violations out of N certify P(violation) <= eps at
    confidence 1 - beta (one-sided Clopper-Pearson: binom.cdf(failures, N, eps) <= beta).

    With zero failures this is ceil(log(beta) / log(1 - eps)): eps = 1e-3, beta = 1e-6 gives 13,809.
    """
    if not 0.0 < eps < 1.0 or not 0.0 < beta < 1.0:
        raise ValueError(f"eps = {eps} and beta = {beta} must lie in (0, 1)")
    if failures < 0:
        raise ValueError(f"failures = {failures} must be >= 0")

    def certifies(n):
        return stats.binom.cdf(failures, n, eps) <= beta

    lo = failures + 1  # binom.cdf(k, n, eps) = 1 for n <= k
    hi = max(lo, math.ceil(math.log(beta) / math.log1p(-eps)))
    while not certifies(hi):
        hi *= 2
    while lo < hi:  # bisection on an integer: cdf(k, n, eps) decreases in n
        mid = (lo + hi) // 2
        if certifies(mid):
            hi = mid
        else:
            lo = mid + 1
    return lo


def certificate(failures: int, n: int, eps: float, beta: float) -> dict:
    """Whether `failures` violations out of `n` certify P(violation) <= eps at confidence 1 - beta.

    Never says "certified" when n is too small: the verdict is the one-sided Clopper-Pearson bound.
    """
    bound = violation_upper_bound(failures, n, 1.0 - beta)
    return {
        "eps": eps,
        "beta": beta,
        "failures": int(failures),
        "n": int(n),
        "violation_upper_bound": bound,
        "certified": bool(bound <= eps),
        "n_needed_with_these_failures": samples_to_certify(eps, beta, failures),
        "n_needed_with_zero_failures": samples_to_certify(eps, beta, 0),
    }
