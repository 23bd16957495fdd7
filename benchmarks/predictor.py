"""The tables and the figure of `experiments/predictor.py`: P(hold) of the BLF law against the input
delay, one row (one line) per horizon of the controller's predictor (`[sensing] predict_periods`)."""

from __future__ import annotations

import numpy as np

from tuning.mc import fmt

__all__ = ["figure", "report"]


def report(result: dict) -> str:
    """The P(hold) table: a row per predictor horizon, a column per delay."""
    delays = result["delays"]
    lines = [
        f"P(hold) [Clopper-Pearson 95 %] of the BLF law, paper's gains, on the study's {result['n']} sensing samples, "
        "against the input delay [control periods] (columns), for each horizon of the predictor (rows; 0: none):",
        "",
        "| predictor horizon | " + " | ".join(str(d) for d in delays) + " |",
        "|---|" + "---|" * len(delays),
    ]
    for h, rows in result["horizons"].items():
        cells = []
        for r in rows:
            s = r["satisfaction"]
            cells.append(fmt.interval(s["p_hat"], *s["clopper_pearson"]))
        lines.append(f"| {h} | " + " | ".join(cells) + " |")
    lines += ["", "Mean RMS position error [m] (same rows and columns):", ""]
    lines += ["| predictor horizon | " + " | ".join(str(d) for d in delays) + " |", "|---|" + "---|" * len(delays)]
    for h, rows in result["horizons"].items():
        lines.append(f"| {h} | " + " | ".join(f"{r['rms_position_error_mean']:.4g}" for r in rows) + " |")
    return "\n".join(lines)


def figure(result: dict):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for h, rows in result["horizons"].items():
        d = [r["delay_periods"] for r in rows]
        p = np.array([r["satisfaction"]["p_hat"] for r in rows])
        lo = np.array([r["satisfaction"]["clopper_pearson"][0] for r in rows])
        hi = np.array([r["satisfaction"]["clopper_pearson"][1] for r in rows])
        ax.errorbar(d, p, yerr=[p - lo, hi - p], marker="o", capsize=3, label=f"predictor {h}" if int(h) else "none")
    ax.set_xlabel("input delay [control periods of 20 ms]")
    ax.set_ylabel("P(every constraint holds)")
    ax.set_title("BLF law, paper's gains: a predictor over the delay")
    ax.legend(title="horizon [periods]")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
