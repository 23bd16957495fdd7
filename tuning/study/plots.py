"""Figures of `omnijax study`: sweep heatmaps, baselines against disturbance size, saturation, sensing,
the laws part, the robot part."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

_NAMES = {
    "eps": r"$\varepsilon$",
    "gamma_d": r"$\gamma_d$",
    "ka_scale": r"$k_a$ / paper's",
    "kb_scale": r"$k_b$ / paper's",
}


def _p_and_errorbars(rows):
    p = np.array([r["satisfaction"]["p_hat"] for r in rows])
    lo = np.array([r["satisfaction"]["clopper_pearson"][0] for r in rows])
    hi = np.array([r["satisfaction"]["clopper_pearson"][1] for r in rows])
    return p, np.stack([p - lo, hi - p])


def heatmaps(table: dict) -> Figure:
    """Mean final position error and P(all constraints hold) over a 2-D grid of gains."""
    rn, cn = table["rows"]["name"], table["cols"]["name"]
    rv, cv = table["rows"]["values"], table["cols"]["values"]
    cells = table["cells"]
    shape = (len(rv), len(cv))
    err = np.array([c["final_position_error_mean"] for c in cells]).reshape(shape)
    p = np.array([c["satisfaction"]["p_hat"] for c in cells]).reshape(shape)
    fig = Figure(figsize=(11, 4.5), layout="tight")
    axes = fig.subplots(1, 2)
    panels: tuple[tuple[np.ndarray, str, str, dict[str, Any]], ...] = (
        (
            err,
            "mean final position error |z1(T)| [m]",
            "viridis",
            dict(norm=LogNorm(vmin=max(err.min(), 1e-6), vmax=max(err.max(), 2e-6))),
        ),
        (p, "P(all constraints hold)", "RdYlGn", dict(vmin=0.0, vmax=1.0)),
    )
    for ax, (z, title, cmap, kw) in zip(axes, panels):
        im = ax.imshow(z, origin="lower", cmap=cmap, aspect="auto", **kw)
        ax.set_xticks(range(len(cv)), [f"{v:g}" for v in cv])
        ax.set_yticks(range(len(rv)), [f"{v:g}" for v in rv])
        ax.set_xlabel(_NAMES.get(cn, cn))
        ax.set_ylabel(_NAMES.get(rn, rn))
        ax.set_title(title, fontsize=10)
        for i in range(shape[0]):
            for j in range(shape[1]):
                ax.text(
                    j, i, f"{z[i, j]:.3g}", ha="center", va="center", fontsize=7, color="white" if z is err else "black"
                )
        fig.colorbar(im, ax=ax, shrink=0.85)
    n = cells[0]["n"]
    what = f"{_NAMES.get(rn, rn)} x {_NAMES.get(cn, cn)}"
    fig.suptitle(f"Sweep over {what}: {len(cells)} gain sets x {n} scenarios, one vmapped batch")
    return fig


def _against_disturbance(lines, title: str, legend: int = 8, log_error: bool = False) -> Figure:
    """P(all constraints hold) with Clopper-Pearson bars and mean RMS position error against the
    factor on the disturbance ranges; lines: (label, rows, spread, line style keywords), each drawn
    at its factors times (1 + spread), side by side."""
    fig = Figure(figsize=(11, 4.2), layout="tight")
    axes = fig.subplots(1, 2)
    for label, mine, spread, style in lines:
        x = np.array([r["disturbance_scale"] for r in mine]) * (1 + spread)  # side by side
        p, bars = _p_and_errorbars(mine)
        axes[0].errorbar(x, p, yerr=bars, marker="o", capsize=3, label=label, **style)
        axes[1].plot(x, [r["rms_position_error_mean"] for r in mine], marker="o", label=label, **style)
    axes[0].set_ylabel("P(all constraints hold), 95 % Clopper-Pearson")
    axes[1].set_ylabel("mean RMS position error [m]")
    if log_error:
        axes[1].set_yscale("log")
    for ax in axes:
        ax.set_xlabel("disturbance bias and amplitude ranges x factor")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=legend)
    fig.suptitle(title)
    return fig


def baselines(rows: list, labels: dict) -> Figure:
    """P(all constraints hold) with Clopper-Pearson bars and RMS tracking error, per control law,
    against the factor on the disturbance ranges."""
    lines: list[tuple[str, list, float, dict]] = [
        (label, [r for r in rows if r["law"] == law], 0.02 * (k - 1), {})
        for k, (law, label) in enumerate(labels.items())
    ]
    return _against_disturbance(lines, "Baselines on the same scenarios")


def saturation(rows: list) -> Figure:
    """P(all constraints hold) and tracking against the per-wheel torque limit (inf drawn at the right)."""
    limits = [float(r["torque_max"]) if r["torque_max"] != "inf" else math.inf for r in rows]
    finite = [t for t in limits if math.isfinite(t)]
    right = 2 * max(finite) if finite else 1.0
    x = np.array([t if math.isfinite(t) else right for t in limits])
    order = np.argsort(x)
    rows = [rows[i] for i in order]
    x = x[order]
    p, bars = _p_and_errorbars(rows)
    fig = Figure(figsize=(11, 4.2), layout="tight")
    axes = fig.subplots(1, 2)
    axes[0].errorbar(x, p, yerr=bars, marker="o", capsize=3)
    axes[0].set_ylabel("P(all constraints hold), 95 % Clopper-Pearson")
    axes[1].plot(x, [r["rms_position_error_mean"] for r in rows], marker="o", label="mean RMS position error [m]")
    axes[1].plot(x, [r["final_position_error_mean"] for r in rows], marker="s", label="mean final position error [m]")
    axes[1].set_yscale("log")
    axes[1].legend(fontsize=8)
    labels = [f"{t:g}" if math.isfinite(t) else "none" for t in (limits[i] for i in order)]
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xticks(x, labels)
        ax.minorticks_off()
        ax.set_xlabel(r"per-wheel torque limit $\tau_{max}$ [N m]")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Input saturation |tau_i| <= tau_max, {rows[0]['n']} scenarios per limit")
    return fig


_SENSING_X = {
    "pose_noise_std": "pose noise std on x, y [m] and theta [rad]",
    "delay_periods": "input delay [control periods]",
    "encoder_counts": "encoder counts per wheel revolution",
}


def _sensing_x(grid: str, levels) -> tuple[np.ndarray, list[str], str]:
    """x positions, tick labels and scale: noise on a log axis with 0 drawn at half the smallest std,
    delay linear, encoder counts on a log axis with none (inf) drawn at twice the largest count."""
    v = [float(a) for a in levels]
    if grid == "delay_periods":
        return np.array(v), [f"{a:g}" for a in v], "linear"
    finite = [a for a in v if math.isfinite(a) and a > 0]
    if grid == "pose_noise_std":
        zero = min(finite) / 2 if finite else 1.0
        return np.array([a if a > 0 else zero for a in v]), [f"{a:g}" for a in v], "log"
    right = 2 * max(finite) if finite else 1.0
    return (
        np.array([a if math.isfinite(a) else right for a in v]),
        [f"{a:g}" if math.isfinite(a) else "none" for a in v],
        "log",
    )


def _sensing_panels(grid: str, levels, lines, third_label: str, title: str) -> Figure:
    """The three panels of a sensing grid: P(all constraints hold) with Clopper-Pearson bars, mean
    RMS position error and a torque (log scale), one line per (label, rows, key of the torque)."""
    x, ticks, scale = _sensing_x(grid, levels)
    fig = Figure(figsize=(14, 4.2), layout="tight")
    axes = fig.subplots(1, 3)
    for k, (label, rows, key) in enumerate(lines):
        xs = x * (1 + 0.03 * (k - 1)) if scale == "log" else x + 0.06 * (k - 1)  # side by side
        p, bars = _p_and_errorbars(rows)
        axes[0].errorbar(xs, p, yerr=bars, marker="o", capsize=3, label=label)
        axes[1].plot(xs, [r["rms_position_error_mean"] for r in rows], marker="o", label=label)
        axes[2].plot(xs, [r[key] for r in rows], marker="o", label=label)
    axes[0].set_ylabel("P(all constraints hold), 95 % Clopper-Pearson")
    axes[1].set_ylabel("mean RMS position error [m]")
    axes[2].set_ylabel(third_label)
    axes[2].set_yscale("log")
    for ax in axes:
        ax.set_xscale(scale)
        ax.set_xticks(x, ticks)
        ax.minorticks_off()
        ax.set_xlabel(_SENSING_X[grid])
        ax.grid(alpha=0.3)
        if grid == "encoder_counts":
            ax.invert_xaxis()
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    return fig


def sensing(grid: str, result: dict) -> Figure:
    """P(all constraints hold) with Clopper-Pearson bars, mean RMS position error and mean peak torque
    of the barrier term against one sensor grid, one line per variant (encoder counts fall to the right)."""
    table = result["grids"][grid]
    lines = [(label, table["rows"][v], "peak_barrier_torque_mean") for v, label in result["variants"].items()]
    title = f"Sensing: {_SENSING_X[grid]}, {result['n_per_point']} scenarios per point, the same at every point"
    return _sensing_panels(grid, table["levels"], lines, "mean peak |barrier-term torque| [N m]", title)


def laws_hold(rows: list, variants: dict) -> Figure:
    """The laws part: P(all constraints hold) with Clopper-Pearson bars and mean RMS position error
    against the factor on the disturbance ranges, one line per variant, on the same test samples."""
    lines = [
        (
            label,
            [r for r in rows if r["variant"] == v],
            0.015 * (k - 3),
            {"linestyle": "-" if v.endswith("tuned") else "--"},
        )
        for k, (v, label) in enumerate(variants.items())
    ]
    return _against_disturbance(lines, "Is the barrier worth it? Each law on the same fresh test samples", 7, True)


def laws_front(rows: list, variants: dict) -> Figure:
    """The laws part: tracking against effort (mean RMS position error against mean RMS torque), one
    point per variant and disturbance factor, the factors of one variant joined."""
    fig = Figure(figsize=(7, 4.5), layout="tight")
    ax = fig.subplots()
    for v, label in variants.items():
        mine = sorted((r for r in rows if r["variant"] == v), key=lambda r: r["disturbance_scale"])
        x = [r["rms_torque_mean"] for r in mine]
        y = [r["rms_position_error_mean"] for r in mine]
        ax.plot(x, y, marker="o", linestyle="-" if v.endswith("tuned") else "--", label=label)
        ax.annotate(f"x{mine[-1]['disturbance_scale']:g}", (x[-1], y[-1]), fontsize=7)
    ax.set_xlabel("mean RMS torque per wheel [N m]")
    ax.set_ylabel("mean RMS position error [m]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Tracking against effort (points: disturbance factors, joined per law)", fontsize=10)
    return fig


def laws_sensing(grid: str, table: dict, labels: dict) -> Figure:
    """The laws part's sensing grids for the tuned laws: P(all constraints hold), mean RMS position
    error and the mean RMS torque of each law's own term (the BLF law's barrier term, the PID's
    integral, the sliding-mode law's switching term: its chattering under noise)."""
    lines = [(f"{labels[law]}, tuned", rows, "rms_term_torque_mean") for law, rows in table["rows"].items()]
    title = f"The tuned laws under sensing: {_SENSING_X[grid]}, the same samples at every point"
    return _sensing_panels(grid, table["levels"], lines, "mean RMS torque of the law's own term [N m]", title)


def robot(result: dict) -> Figure:
    """Tuned for the robot (the robot part, `experiments/tune_robot.py`): P(all constraints hold) with
    Clopper-Pearson bars against the delay and the pose noise for every gain set, and the front:
    tracking with exact sensors against the largest delay at which P(hold) stays at least 1 - eps."""
    from tuning.study.robot_report import CHANCE, along

    fig = Figure(figsize=(15, 4.2))
    axes = fig.subplots(1, 3)
    for name, rows in result["grid"].items():
        for ax, key in zip(axes[:2], ("delay_periods", "pose_noise_std")):
            r = along(rows, key)
            p, bars = _p_and_errorbars(r)
            ax.errorbar([row[key] for row in r], p, yerr=bars, marker="o", capsize=3, label=name)
        f = result["front"][name]
        axes[2].plot(f["largest_delay_holding"], f["tracking_m"], "o", label=name)
    tuned = sorted(
        (f["largest_delay_holding"], f["tracking_m"]) for n, f in result["front"].items() if n.startswith(CHANCE)
    )
    if len(tuned) > 1:  # the chance-tuned sets, joined: tracking bought back by holding a shorter delay
        axes[2].plot(*zip(*tuned), color="0.6", lw=1, zorder=0)
    for ax, label in zip(axes[:2], ("input delay [control periods]", "pose noise std [m, m, rad]")):
        ax.axhline(1 - result["eps"], color="k", lw=0.8, ls="--")
        ax.set(xlabel=label, ylabel="P(all constraints hold)", ylim=(-0.02, 1.02))
    axes[1].set_xscale("symlog", linthresh=0.01)
    axes[1].set_xlim(left=0.0)
    axes[2].set(xlabel=f"largest delay with P(hold) >= {1 - result['eps']:g} [periods]",
                ylabel="mean RMS position error, exact sensors [m]", title="tracking against robustness")  # fmt: skip
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig
