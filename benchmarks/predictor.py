"""The tables and the figure of `experiments/predictor.py`: P(hold) and tracking of the BLF law against
the input delay, one row (one line) per gain set and horizon of the controller's predictor
(`[sensing] predict_periods`)."""

from __future__ import annotations

import numpy as np

from tuning.mc import fmt

__all__ = ["figure", "report"]


def _rows(result: dict):
    """(label, horizon, per-delay rows) of every evaluated gain set and horizon, in order."""
    for label, by_horizon in result["sets"].items():
        for h, rows in by_horizon.items():
            yield label, h, rows


def report(result: dict) -> str:
    """The P(hold) and the tracking tables: a row per gain set and horizon, a column per delay."""
    delays = result["delays"]
    columns = " | ".join(str(d) for d in delays)
    head = [f"| gains | predictor horizon | {columns} |", "|---|---|" + "---|" * len(delays)]
    lines = [
        f"P(hold) [Clopper-Pearson 95 %] of the BLF law on the study's {result['n']} sensing samples (exact sensors), "
        "against the input delay [control periods] (columns), for each gain set and horizon of the predictor "
        "(rows; horizon 0: none):",
        "",
        *head,
    ]
    for label, h, rows in _rows(result):
        cells = [fmt.interval(r["satisfaction"]["p_hat"], *r["satisfaction"]["clopper_pearson"]) for r in rows]
        lines.append(f"| {label} | {h} | " + " | ".join(cells) + " |")
    lines += ["", "Mean RMS position error [m] on the true state (same rows and columns):", "", *head]
    for label, h, rows in _rows(result):
        lines.append(f"| {label} | {h} | " + " | ".join(f"{r['rms_position_error_mean']:.4g}" for r in rows) + " |")
    return "\n".join(lines)


def figure(result: dict):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.8, 4.2))
    for i, (label, h, rows) in enumerate(_rows(result)):
        d = np.array([r["delay_periods"] for r in rows]) + 0.06 * (i - 2)  # apart, so the bars show
        p = np.array([r["satisfaction"]["p_hat"] for r in rows])
        lo = np.array([r["satisfaction"]["clopper_pearson"][0] for r in rows])
        hi = np.array([r["satisfaction"]["clopper_pearson"][1] for r in rows])
        style = "-" if label == "paper" else "--"
        ax.errorbar(d, p, yerr=[p - lo, hi - p], marker="o", ls=style, capsize=3, label=f"{label}, horizon {h}")
    ax.set_xlabel("input delay [control periods of 20 ms]")
    ax.set_ylabel("P(every constraint holds)")
    ax.set_title("BLF law with a predictor over the delay")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
