"""Learning curves of a tuning run: cost terms and gains against the step."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tuning.cost import TERMS  # noqa: E402


def learning_curves(history: list, val_history: list, path: Path) -> Path:
    steps = np.array([r["step"] for r in history])
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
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
    ax.set_xlabel("step"), ax.set_ylabel("mean term (unweighted)"), ax.set_yscale("log"), ax.legend(), ax.grid(alpha=0.3)
    ax = axes[2]
    gain_keys = [k for k in history[0] if k[:2] in ("ka", "kb") or k in ("eps", "gamma_d")]
    for k in gain_keys:
        ax.plot(steps, [r[k] for r in history], lw=1.1, label=k)
    ax.set_xlabel("step"), ax.set_ylabel("gain"), ax.legend(fontsize=7, ncol=2), ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
