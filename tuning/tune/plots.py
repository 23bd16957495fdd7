"""Learning curves of a tuning run: cost terms and gains against the step."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from tuning.tune.cost import TERMS


def learning_curves(history: list, val_history: list) -> Figure:
    steps = np.array([r["step"] for r in history])
    fig = Figure(figsize=(14, 4), layout="tight")
    axes = fig.subplots(1, 3)
    ax = axes[0]
    ax.plot(steps, [r["loss"] for r in history], lw=1.2, label="training loss")
    vs, vv = zip(*val_history) if val_history else ((), ())
    ax.plot(vs, vv, "o-", lw=1.2, label="validation cost")
    ax.set_xlabel("step"), ax.set_ylabel("cost"), ax.set_yscale("log"), ax.legend(), ax.grid(alpha=0.3)
    ax = axes[1]
    for t in TERMS:
        vals = np.array([r[t] for r in history])
        if np.any(vals > 0):
            ax.plot(steps, vals, lw=1.1, label=t)
    (
        ax.set_xlabel("step"),
        ax.set_ylabel("mean term (unweighted)"),
        ax.set_yscale("log"),
        ax.legend(),
        ax.grid(alpha=0.3),
    )
    ax = axes[2]
    gain_keys = [k for k in history[0] if k[:2] in ("ka", "kb") or k in ("eps", "gamma_d")]
    for k in gain_keys:
        ax.plot(steps, [r[k] for r in history], lw=1.1, label=k)
    ax.set_xlabel("step"), ax.set_ylabel("gain"), ax.legend(fontsize=7, ncol=2), ax.grid(alpha=0.3)
    return fig
