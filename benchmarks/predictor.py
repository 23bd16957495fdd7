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
    """P(hold) against the delay: a panel per gain set, a line per horizon (one colour per horizon)."""
    import matplotlib.pyplot as plt

    sets = result["sets"]
    fig, axes = plt.subplots(1, len(sets), figsize=(4.2 * len(sets), 3.8), sharey=True, squeeze=False)
    for ax, (label, by_horizon) in zip(axes[0], sets.items()):
        colours = plt.cm.viridis(np.linspace(0.0, 0.85, len(by_horizon)))
        for k, ((h, rows), colour) in enumerate(zip(by_horizon.items(), colours)):
            d = np.array([r["delay_periods"] for r in rows]) + 0.08 * (k - (len(by_horizon) - 1) / 2)
            p = np.array([r["satisfaction"]["p_hat"] for r in rows])
            lo = np.array([r["satisfaction"]["clopper_pearson"][0] for r in rows])
            hi = np.array([r["satisfaction"]["clopper_pearson"][1] for r in rows])
            ax.errorbar(d, p, yerr=[p - lo, hi - p], marker="o", ms=4, capsize=2, color=colour,
                        label="none" if h == "0" else f"{h} periods")  # fmt: skip
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("input delay [control periods of 20 ms]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("P(every constraint holds), 95 % CI")
    axes[0][0].legend(title="predictor horizon", fontsize=8)
    fig.suptitle("BLF law: a predictor over the input delay (the study's sensing samples)")
    fig.tight_layout()
    return fig
