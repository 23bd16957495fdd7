"""Figures of a Monte Carlo run: envelopes, margin histograms, the estimate against N."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from omnijax.constraints import FAMILIES
from tuning.mc import stats as _stats


def envelopes(traj, barrier, percentiles=(5, 50, 95)) -> Figure:
    """5/50/95 % envelopes of z1 and z2 over the sampled trajectories, with the barrier lines."""
    t = np.asarray(traj.t)[0]
    n = np.asarray(traj.z1).shape[0]
    fig = Figure(figsize=(12, 5.5), layout="tight")
    axes = fig.subplots(2, 3, sharex=True)
    for row, (z, k, name) in enumerate(((traj.z1, barrier.k1, "z_{1%d}"), (traj.z2, barrier.k2, "z_{2%d}"))):
        lo, mid, hi = np.percentile(np.asarray(z), percentiles, axis=0)
        for i in range(3):
            ax = axes[row, i]
            ax.fill_between(t, lo[:, i], hi[:, i], alpha=0.3, label=f"{percentiles[0]}-{percentiles[2]} %")
            ax.plot(t, mid[:, i], lw=1.2, label="median")
            for s in (1, -1):
                ax.axhline(s * float(np.asarray(k)[i]), color="tab:red", ls="--", lw=1)
            ax.set_ylabel(f"${name % (i + 1)}$")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"Envelopes of z1, z2 over {n} sampled scenarios (barriers dashed)")
    return fig


def margin_histograms(samples: dict) -> Figure:
    """Histograms of each family's minimum margin over the horizon (< 0: violated)."""
    fig = Figure(figsize=(13, 3.4), layout="tight")
    axes = fig.subplots(1, len(FAMILIES))
    for ax, fam in zip(axes, FAMILIES):
        m = samples[f"min_margin_{fam}"].min(axis=1)
        ax.hist(m, bins=40, color="tab:blue", alpha=0.8)
        ax.axvline(0.0, color="tab:red", ls="--", lw=1)
        ax.set_title(f"{fam}: {np.mean(m < 0) * 100:.2f} % < 0", fontsize=10)
        ax.set_xlabel("min margin")
    axes[0].set_ylabel("samples")
    return fig


def estimate_vs_n(samples: dict, confidence: float) -> Figure:
    """P(all constraints hold) and its Clopper-Pearson interval on the first N samples, against N."""
    ok = ~samples["violated"].astype(bool)
    total = len(ok)
    ns = np.unique(np.geomspace(10, total, num=min(40, total)).astype(int)) if total >= 10 else np.arange(1, total + 1)
    cum = np.cumsum(ok)
    rows = [_stats.proportion(int(cum[n - 1]), int(n), confidence) for n in ns]
    fig = Figure(figsize=(7, 4), layout="tight")
    ax = fig.subplots()
    ax.fill_between(
        ns,
        [r["clopper_pearson"][0] for r in rows],
        [r["clopper_pearson"][1] for r in rows],
        alpha=0.3,
        label=f"Clopper-Pearson {confidence:.0%}",
    )
    ax.plot(ns, [r["p_hat"] for r in rows], lw=1.3, label="estimate")
    ax.set_xscale("log")
    ax.set_xlabel("N samples")
    ax.set_ylabel("P(all constraints hold)")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig


def worst_margin_histogram(worst_margin, name: str = "system") -> Figure:
    """Histogram of each sample's worst margin over the horizon (< 0: violated)."""
    m = np.asarray(worst_margin, float)
    m = m[np.isfinite(m)]
    fig = Figure(figsize=(7, 4), layout="tight")
    ax = fig.subplots()
    ax.hist(m, bins=40)
    ax.axvline(0.0, color="tab:red", ls="--", lw=1)
    ax.set_xlabel("worst margin over the horizon (< 0: violated)")
    ax.set_ylabel("samples")
    ax.set_title(f"{name}: {np.sum(m < 0)} of {len(m)} finite samples violated")
    return fig
