"""The statistics of Monte Carlo outcomes: P(constraints hold) with intervals, by family, the
distributions of tracking error, torque and margins, and the one-row outcome every table uses."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import stats

from omnijax.constraints import FAMILIES
from tuning.mc import stats as _stats

__all__ = ["distributions", "outcome", "report", "satisfaction", "violating_samples"]

MAX_LISTED = 10  # violating samples named in a result (every one is in samples.npz)


def satisfaction(samples: dict, confidence: float) -> dict:
    """P(constraints hold on [0, T]) overall and per family, with intervals (`tuning.stats`).

    A sample with a numerical failure counts as a violation in every family (its outcome is unknown).
    """
    failed = samples["failed"].astype(bool)
    n = len(failed)
    out = {"all": _stats.proportion(int(np.sum(~samples["violated"].astype(bool))), n, confidence)}
    for fam in FAMILIES:
        ok = ~samples[f"family_violated_{fam}"].astype(bool) & ~failed
        out[fam] = _stats.proportion(int(np.sum(ok)), n, confidence)
    return out


def violating_samples(samples: dict, first_index: int = 0, limit: int = MAX_LISTED) -> list[dict]:
    """The first `limit` violating samples: each one's index (`samples["index"]` where there is one,
    else `first_index` + its row), the time of its first violation, each violated family with the
    time of its own first violation, and whether it was a numerical failure."""
    rows = np.flatnonzero(samples["violated"].astype(bool))[:limit]
    index = samples["index"] if "index" in samples else first_index + np.arange(len(samples["violated"]))
    return [
        {
            "index": int(index[i]),
            "first_violation_time": float(samples["first_violation_time"][i]),
            "families": {
                f: float(samples[f"family_first_time_{f}"][i]) for f in FAMILIES if samples[f"family_violated_{f}"][i]
            },
            "numerical_failure": bool(samples["failed"][i]),
        }
        for i in rows
    ]


def _describe(x: np.ndarray, confidence: float) -> dict:
    x = np.asarray(x, float)
    d: dict[str, Any] = {"mean": float(np.mean(x)), "std": float(np.std(x, ddof=1)) if x.size > 1 else 0.0}
    if x.size > 1 and np.ptp(x) > 0:
        d["mean_ci"] = [float(v) for v in stats.ttest_1samp(x, 0.0).confidence_interval(confidence)]
    for q in (0.05, 0.5, 0.95):
        key = f"q{round(q * 100):02d}"
        d[key] = float(np.quantile(x, q))
        if x.size > 1 and np.ptp(x) > 0:
            ci = stats.quantile_test(x, q=d[key], p=q).confidence_interval(confidence)
            # An end that N samples cannot resolve (e.g. the 95 % quantile's upper end at N = 20)
            # comes back as NaN: it is written as null, never as a number.
            d[key + "_ci"] = [float(v) if np.isfinite(v) else None for v in (ci.low, ci.high)]
    d["min"], d["max"] = float(np.min(x)), float(np.max(x))
    return d


def distributions(samples: dict, confidence: float) -> dict:
    """Mean, 5/50/95 % quantiles (with distribution-free intervals), min and max of the outcomes."""
    axes = ("x", "y", "theta")
    out = {}
    for name in ("rms_error", "final_error", "peak_torque", "peak_barrier_torque"):
        for i, a in enumerate(axes if not name.startswith("peak") else ("1", "2", "3")):
            out[f"{name}_{a}"] = _describe(samples[name][:, i], confidence)
    out["worst_margin"] = _describe(samples["worst_margin"], confidence)
    for fam in FAMILIES:
        out[f"min_margin_{fam}"] = _describe(samples[f"min_margin_{fam}"].min(axis=1), confidence)
    return out


def report(samples: dict, confidence: float, certify: tuple[float, float]) -> dict:
    """The statistics of `summary.json`: satisfaction, failures, distributions, and the certificate
    of P(violation) <= eps at confidence 1 - beta, certify = (eps, beta)."""
    sat = satisfaction(samples, confidence)
    n = len(samples["violated"])
    violations = n - sat["all"]["successes"]
    return {
        "n": n,
        "satisfaction": sat,
        "numerical_failures": int(np.sum(samples["failed"])),
        "certificate": _stats.certificate(violations, n, *certify),
        "violating_samples": violating_samples(samples),
        "distributions": distributions(samples, confidence),
    }


def outcome(samples: dict, confidence: float, certify=None, first_index: int = 0) -> dict:
    """The statistics one row of a table needs, from `flatten_summary` arrays of one controller:
    P(all constraints hold) with intervals, violations by family and at t = 0, the first violating
    samples (`violating_samples`; row i is sample `first_index` + i unless `samples` has an index),
    tracking, torque and the barrier term's torque (largest wheel; position errors are the norm of
    the x, y components); certify = (eps,
    beta) adds a certificate."""
    violated = samples["violated"].astype(bool)
    n = int(violated.size)
    pos_rms = np.hypot(samples["rms_error"][:, 0], samples["rms_error"][:, 1])
    pos_final = np.hypot(samples["final_error"][:, 0], samples["final_error"][:, 1])
    peak = samples["peak_torque"].max(axis=1)
    peak_h = samples["peak_barrier_torque"].max(axis=1)
    out = {
        "n": n,
        "satisfaction": _stats.proportion(int(np.sum(~violated)), n, confidence),
        # A start outside a barrier (z2(0) depends on k_a) is infeasible, not a closed-loop failure.
        "violations_at_start": int(np.sum(violated & (samples["first_violation_time"] <= 0.0))),
        "family_violations": {f: int(np.sum(samples[f"family_violated_{f}"])) for f in ("z1", "z2", "pose", "twist")},
        "numerical_failures": int(np.sum(samples["failed"])),
        "violating_samples": violating_samples(samples, first_index),
        "rms_position_error_mean": float(pos_rms.mean()),
        "rms_position_error_p95": float(np.quantile(pos_rms, 0.95)),
        "final_position_error_mean": float(pos_final.mean()),
        "final_heading_error_mean": float(samples["final_error"][:, 2].mean()),
        "peak_torque_mean": float(peak.mean()),
        "peak_torque_p95": float(np.quantile(peak, 0.95)),
        "peak_barrier_torque_mean": float(peak_h.mean()),
        "peak_barrier_torque_p95": float(np.quantile(peak_h, 0.95)),
        "worst_margin_min": float(samples["worst_margin"].min()),
    }
    if certify is not None:
        out["certificate"] = _stats.certificate(int(np.sum(violated)), n, *certify)
    return out
