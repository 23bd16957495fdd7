"""The tuner's verdict: the start and the tuned gains on the same fresh test samples."""

from __future__ import annotations

import numpy as np

from omnijax.controller import Gains
from tuning import mc as _mc
from tuning.tune.objective import TEST_OFFSET
from tuning.tune.params import gain_columns

__all__ = ["compare_on_test_set", "comparison_table"]


def compare_on_test_set(tuner, tuned: Gains) -> dict:
    """The config's (start) gains and `tuned` on the same n_test samples from TEST_OFFSET on, as one
    compiled, sharded batch: each row `tuning.mc.outcome` with a certificate, and the gains."""
    mc = tuner.mc
    labelled = (("initial", mc.cfg.controller.gains), ("tuned", tuned))
    controllers = [mc.cfg.controller._replace(gains=Gains(*(np.asarray(x, float) for x in g))) for _, g in labelled]
    n_test = tuner.settings.n_test
    batch = _mc.Evaluator(mc).summaries_for(_mc.stack_controllers(controllers), TEST_OFFSET, n_test)
    certify = (mc.sampling.certify_eps, mc.sampling.certify_beta)
    rows: dict = {}
    for i, (label, gains) in enumerate(labelled):
        one = {k: v[i] for k, v in batch.items()}
        rows[label] = {"gains": gain_columns(gains), **_mc.outcome(one, mc.sampling.confidence, certify)}
    rows["test_index_range"] = [TEST_OFFSET, TEST_OFFSET + n_test]
    return rows


def comparison_table(test: dict) -> str:
    """Markdown: initial vs tuned gains on the test set."""
    lines = [
        "| gains | mean RMS position error [m] | p95 RMS position error [m] | mean peak torque [N m] "
        "| P(all constraints hold) | Clopper-Pearson 95 % |",
        "|---|---|---|---|---|---|",
    ]
    for label in ("initial", "tuned"):
        r = test[label]
        sat = r["satisfaction"]
        cp = sat["clopper_pearson"]
        lines.append(
            f"| {label} | {r['rms_position_error_mean']:.4g} | {r['rms_position_error_p95']:.4g} | "
            f"{r['peak_torque_mean']:.3g} | {sat['p_hat']:.4f} ({sat['successes']}/{sat['n']}) "
            f"| [{cp[0]:.4f}, {cp[1]:.4f}] |"
        )
    return "\n".join(lines)
