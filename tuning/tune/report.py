"""The tuner's verdict: the start and the tuned gain sets on the same fresh test samples.

Each gain set gets the outcome of `tuning.mc.outcome` (P(all constraints hold) with intervals and a
certificate, tracking, torque) and its tuning cost on every test sample; since the samples are the
same for every gain set, a difference of costs is judged by the paired standard error (the
standard deviation of the per-sample differences over sqrt(n)).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from omnijax.controller import Gains
from tuning import mc as _mc
from tuning.mc import fmt
from tuning.tune import chance
from tuning.tune import objective as _objective
from tuning.tune.objective import TEST_OFFSET
from tuning.tune.params import gain_columns

__all__ = ["compare_on_test_set", "comparison_table"]


def _mean_se(x: np.ndarray) -> dict:
    return {"mean": float(np.mean(x)), "se": float(np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else 0.0}


def compare_on_test_set(tuner, tuned: dict[str, Gains], n_test: int | None = None) -> dict:
    """The config's (start) gains, "initial", and each labelled gain set of `tuned` on the same
    n_test samples (default `[tune] n_test`) from TEST_OFFSET on, as one compiled, sharded batch
    each for the outcomes and the costs. Every row: the gains, `tuning.mc.outcome` with a
    certificate, the test cost (mean and standard error) and, for the tuned sets, the paired
    difference of cost from the start's. With a chance constraint, "certificate" holds
    `tuning.tune.chance.certify` of the tuned sets and then the start, on these samples."""
    mc = tuner.mc
    labelled = [("initial", mc.cfg.controller.gains), *tuned.items()]
    controllers = [mc.cfg.controller._replace(gains=Gains(*(np.asarray(x, float) for x in g))) for _, g in labelled]
    n_test = n_test or tuner.settings.n_test
    batch = _mc.Evaluator(mc).summaries_for(_mc.stack_controllers(controllers), TEST_OFFSET, n_test)
    thetas = jnp.asarray(np.stack([tuner.param.from_gains(g) for _, g in labelled]), tuner.dtype)
    idx = jnp.arange(TEST_OFFSET, TEST_OFFSET + n_test, dtype=jnp.int32)
    costs = np.asarray(_objective.sample_costs(tuner.objective, thetas, tuner.problem, idx), np.float64)
    certify = (mc.sampling.certify_eps, mc.sampling.certify_beta)
    rows: dict = {}
    for i, (label, gains) in enumerate(labelled):
        one = {k: v[i] for k, v in batch.items()}
        rows[label] = {"gains": gain_columns(gains), **_mc.outcome(one, mc.sampling.confidence, certify, TEST_OFFSET)}
        rows[label]["test_cost"] = _mean_se(costs[i])
        if i:
            rows[label]["test_cost_minus_initial"] = _mean_se(costs[i] - costs[0])
    rows["test_index_range"] = [TEST_OFFSET, TEST_OFFSET + n_test]
    s = tuner.settings
    if s.max_violation is not None:
        order = [*range(1, len(labelled)), 0]  # the tuned sets first, the start last
        outcomes = [(labelled[i][0], batch["violated"][i], batch["worst_margin"][i]) for i in order]
        rows["certificate"] = chance.certify(s.max_violation, s.confidence, outcomes, chance.distribution(mc.space))
    return rows


def comparison_table(test: dict) -> str:
    """Markdown: the start and the tuned gain sets on the test set, one row each."""
    lines = [
        "| gains | mean test cost (± std error) | mean RMS position error [m] | p95 RMS position error [m] "
        "| mean peak torque [N m] | violations / n | P(violation) [Clopper-Pearson 95 %] |",
        "|---|---|---|---|---|---|---|",
    ]
    rows = [(label, r) for label, r in test.items() if label not in ("test_index_range", "certificate")]
    for label, r in rows:
        sat, cost = r["satisfaction"], r["test_cost"]
        lines.append(
            f"| {label} | {cost['mean']:.4g} ± {cost['se']:.2g} | {r['rms_position_error_mean']:.4g} "
            f"| {r['rms_position_error_p95']:.4g} | {r['peak_torque_mean']:.3g} "
            f"| {fmt.count(sat)} | {fmt.p_violation(sat)} |"
        )
    cert = [] if "certificate" not in test else ["", *chance.statement(test["certificate"])]
    return "\n".join(lines + fmt.violating_rows(rows) + cert)
