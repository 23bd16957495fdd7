"""Learning curves of a tuning run: losses, cost terms and gains against the training rollouts."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from tuning.tune.cost import TERMS


def learning_curves(rows: list, validation: list, method: str = "") -> Figure:
    """Training loss and validation cost, the cost terms (where logged) and the gains, each against
    the training rollouts spent; rows: the run's log.csv rows; validation: (rollouts, cost) pairs."""
    x = np.array([r["rollouts"] for r in rows])
    fig = Figure(figsize=(14, 4), layout="tight")
    axes = fig.subplots(1, 3)
    ax = axes[0]
    ax.plot(x, [r["loss"] for r in rows], lw=1.2, label="training loss")
    vs, vv = zip(*validation) if validation else ((), ())
    ax.plot(vs, vv, "o-", lw=1.2, label="validation cost")
    ax.set_ylabel("cost")
    ax.set_yscale("log")
    ax.set_title(f"method: {method}" if method else "")
    ax.legend()
    ax = axes[1]
    for t in TERMS:
        vals = np.array([r.get(t, np.nan) for r in rows], float)
        if np.any(vals > 0):
            ax.plot(x, vals, lw=1.1, label=t)
    ax.set_ylabel("mean term (unweighted)")
    ax.set_yscale("log")
    if ax.lines:
        ax.legend()
    ax = axes[2]
    gain_keys = [k for k in (rows[0] if rows else {}) if k[:2] in ("ka", "kb") or k in ("eps", "gamma_d")]
    for k in gain_keys:
        ax.plot(x, [r[k] for r in rows], lw=1.1, label=k)
    ax.set_ylabel("gain")
    ax.set_yscale("log")
    ax.legend(fontsize=7, ncol=2)
    for ax in axes:
        ax.set_xlabel("training rollouts")
        ax.grid(alpha=0.3)
    return fig


def validation_curves(runs: dict) -> Figure:
    """The validation cost of each run (method -> its summary.json) against the training rollouts,
    every method on the same axes, and a table of each run's rollouts, seconds and best cost."""
    fig = Figure(figsize=(11, 4), layout="tight")
    axes = fig.subplots(1, 2)
    for method, r in runs.items():
        x, y = zip(*r["validation"])
        axes[0].plot(x, y, "o-", lw=1.2, ms=3, label=method)
    axes[0].set_xlabel("training rollouts")
    for ax in axes[:1]:
        ax.set_ylabel("validation cost")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
    axes[1].axis("off")
    rows = [
        [m, f"{r['rollouts']:.0f}", f"{r['wall_s']:.1f}", f"{r['best_validation_cost']:.4g}"] for m, r in runs.items()
    ]
    axes[1].table(cellText=rows, colLabels=["method", "rollouts", "wall [s]", "best validation"], loc="center")
    return fig
