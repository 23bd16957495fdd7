"""Rare-event estimation: cross-entropy importance sampling of P(violation) in u-space.

Plain Monte Carlo needs about 100 / p samples to estimate a probability p to 10 %; for p = 1e-5 that
is 10^7 rollouts. Every Monte Carlo sample is a function of a standard normal vector u (see
`tuning.mc.scenarios`), so an importance sampler can draw u from a shifted Gaussian q = N(mu, diag s^2)
instead, and reweight by w(u) = phi(u) / q(u):

    p = E_phi[1{violated}] = E_q[1{violated} w(u)].

By default only the mean is adapted (s = 1): mean-shifted Gaussian weights are bounded on a
half-space failure region, so the estimator's variance stays finite; adapting s too
(`adapt_sigma=True`) can shrink the proposal below the tails that matter and understate the error.

The cross-entropy method (Rubinstein & Kroese 2004) finds q: draw a level of samples from the current
q, rank each by its worst margin (< 0: violated) -- ties, common when the worst margin is the
initial error's, broken by the larger RMS tracking error -- keep the fraction rho ranked worst (or
every violating one once at least rho of the level violate), and refit mu, s to those elites,
weighted by w. Once a level reaches the failure region, a final independent batch from q gives the
estimate, its standard error (sample std of 1{violated} w over sqrt(n)) and a normal-approximation
interval. A single Gaussian finds one failure region: where violations can come from two distant
regions, the estimate covers the one found (the result says which way mu moved).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from tuning.mc.config import MonteCarlo, Rare
from tuning.mc.evaluator import Evaluator

FAILED_SCORE = -1.0e3  # a numerical failure counts as a deep violation
_DEFAULT = Rare()  # the `[rare]` table's defaults are `estimate`'s


def _scores(summary) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(worst margin, tie-breaker: minus the summed RMS error, violated) per sample."""
    violated = np.asarray(summary.violated, bool)
    score = np.where(np.asarray(summary.failed, bool), FAILED_SCORE, np.asarray(summary.worst_margin, float))
    return score, -np.asarray(summary.rms_error, float).sum(axis=1), violated


def _refit(elite, mu, sigma, sigma_min):
    """The proposal's new mean (and, sigma_min given, its std, floored there) fitted to the elites
    weighted by phi / q."""
    lw = _log_weight(elite, mu, sigma)
    w = np.exp(lw - lw.max())
    w = w / w.sum()
    mu = w @ elite
    if sigma_min is not None:
        sigma = np.maximum(np.sqrt(w @ (elite - mu) ** 2), sigma_min)
    return mu, sigma


def _log_weight(u, mu, sigma):
    """log phi(u) - log q(u), summed over the dimensions."""
    return np.sum(-0.5 * u**2 + 0.5 * ((u - mu) / sigma) ** 2 + np.log(sigma), axis=1)


def cross_entropy(mc: MonteCarlo, evaluator: Evaluator | None = None, **options) -> dict:
    """Estimate P(any constraint violated) for the scenario distribution of `mc`: `estimate` (with
    its keyword `options`) on the config's sharded evaluator; the result also names the random
    components."""
    if mc.space.dim == 0:
        raise ValueError("cross-entropy needs at least one random component in the config")
    ev = evaluator or Evaluator(mc)
    out = estimate(ev.summaries_at, mc.space.dim, **options)
    out["names"] = mc.space.names
    return out


def estimate(
    evaluate,
    dim: int,
    n_per_level: int = _DEFAULT.n_per_level,
    rho: float = _DEFAULT.rho,
    max_levels: int = _DEFAULT.max_levels,
    n_final: int = _DEFAULT.n_final,
    seed: int = _DEFAULT.seed,
    confidence: float = 0.95,
    adapt_sigma: bool = False,
    sigma_min: float = 0.3,
) -> dict:
    """Cross-entropy importance sampling of P(violated) under u ~ N(0, I_dim).

    evaluate(u (n, dim), noise_seed (n,)) returns a batched summary with the fields violated,
    failed, worst_margin (n,) and rms_error (n, k) (a `Summary`, or anything shaped like one).

    Returns a JSON-ready dict: p_violation, std_error, relative_error, interval (normal
    approximation at `confidence`, clipped at 0), n_rollouts, levels (each level's threshold and
    violating count), the proposal's mu and sigma, and `converged` (a level reached the failure
    region; if not, the estimate is an upper-level guess and says so).
    """
    if not 0 < rho < 1:
        raise ValueError(f"rho = {rho} must lie in (0, 1)")
    rng = np.random.default_rng(seed)
    mu, sigma = np.zeros(dim), np.ones(dim)

    def draw(n):
        u = mu + sigma * rng.standard_normal((n, dim))
        noise_seed = rng.integers(0, 2**31 - 1, size=n)
        score, tie, violated = _scores(evaluate(u, noise_seed))
        return u, score, tie, violated

    n_elite = max(2, math.ceil(rho * n_per_level))
    levels: list[dict] = []
    converged = False
    for _ in range(max_levels):
        u, score, tie, violated = draw(n_per_level)
        converged = int(violated.sum()) >= n_elite
        elite = np.nonzero(violated)[0] if converged else np.lexsort((tie, score))[:n_elite]
        levels.append({"threshold": float(score[elite].max()), "violating": int(violated.sum()), "elites": len(elite)})
        mu, sigma = _refit(u[elite], mu, sigma, sigma_min if adapt_sigma else None)
        if converged:
            break
    u, _, _, violated = draw(n_final)
    out = _weighted_estimate(violated, _log_weight(u, mu, sigma), confidence)
    return {
        **out,
        "n_rollouts": len(levels) * n_per_level + n_final,
        "n_final": n_final,
        "converged": converged,
        "levels": levels,
        "proposal_mu": mu.tolist(),
        "proposal_sigma": sigma.tolist(),
    }


def _weighted_estimate(violated, log_weight, confidence: float) -> dict:
    """p = mean of 1{violated} w, its standard error and normal-approximation interval."""
    terms = violated * np.exp(log_weight)
    p = float(terms.mean())
    se = float(terms.std(ddof=1) / math.sqrt(len(terms)))
    z = stats.norm.ppf(0.5 + confidence / 2)
    return {
        "method": "cross-entropy importance sampling",
        "p_violation": p,
        "std_error": se,
        "relative_error": se / p if p > 0 else None,
        "interval": [max(0.0, p - z * se), p + z * se],
        "confidence": confidence,
        "violating_in_final": int(violated.sum()),
    }
