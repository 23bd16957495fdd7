"""Figure of a falsification run: the margin reached by each method against the rollouts spent."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def budget_curves(result: dict) -> Figure:
    """Best exact margin found so far against rollouts (a value-and-gradient counts `grad_cost`)."""
    fig = Figure(figsize=(7, 4), layout="tight")
    ax = fig.subplots()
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
    return fig
