"""Figure of a falsification run: the margin reached by each method against the rollouts spent."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def budget_curves(result: dict, path: Path) -> Path:
    """Best exact margin found so far against rollouts (a value-and-gradient counts `grad_cost`)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, label in (("gradient", "projected gradient (Adam)"), ("random", "random search")):
        if name in result:
            c = np.asarray(result[name]["curve"], float)
            ax.step(c[:, 0], c[:, 1], where="post", lw=1.5, label=label)
    ax.axhline(0.0, color="tab:red", ls="--", lw=1)
    ax.set_xlabel(f"rollouts spent (one gradient = {result['grad_cost']} rollouts)")
    ax.set_ylabel("smallest margin found")
    ax.set_title(f"Falsification, family {result['family']}: budget {result['budget_rollouts']} rollouts")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
