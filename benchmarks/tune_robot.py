"""The tables, the front and the figure of `experiments/tune_robot.py` (chance-constrained gains over
ranges of input delay, on the study's sensing grids), kept apart from the script so that the
artifact tests check the README's block against the saved JSON without running it."""

from __future__ import annotations

import numpy as np

from tuning.mc import fmt

__all__ = ["along", "figure", "front", "largest_holding", "report"]


def along(rows: list, key: str) -> list:
    """The rows of the grid `key` ("delay_periods" or "pose_noise_std"), the other sensor exact, ascending."""
    other = "pose_noise_std" if key == "delay_periods" else "delay_periods"
    return sorted((r for r in rows if r[other] == 0), key=lambda r: r[key])


def largest_holding(rows: list, eps: float, key: str) -> float:
    """The largest level of the grid `key` up to which P(hold) >= 1 - eps (-1: not even the first)."""
    best = -1.0
    for r in along(rows, key):
        if r["satisfaction"]["p_hat"] < 1 - eps:
            break
        best = r[key]
    return best


def front(grid: dict, eps: float) -> dict:
    """Per gain set: its tracking with exact sensors and the largest delay and pose noise at which
    P(hold) stays at least 1 - eps."""
    out = {}
    for name, rows in grid.items():
        exact = next(r for r in rows if r["delay_periods"] == 0 and r["pose_noise_std"] == 0)
        out[name] = {
            "tracking_m": exact["rms_position_error_mean"],
            "largest_delay_holding": largest_holding(rows, eps, "delay_periods"),
            "largest_noise_holding": largest_holding(rows, eps, "pose_noise_std"),
        }
    return out


def report(result: dict) -> str:
    lines = ["| delay range | pose noise std up to | certified | violations / n (test) | bound | tune wall [s] |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for d, r in result["runs"].items():
        rows = r["certificate"]["rows"]
        row = next((x for x in rows if x["label"] == r["kept"]), rows[0])  # the kept candidate's, else the tuned
        lines.append(
            f"| 0 .. {d} | {r['noise_std_max']:g} | {'yes' if r['certified'] else 'no'} | "
            f"{row['failures']} / {row['n']} | {row['violation_upper_bound']:.3g} | {r['wall_s']:.0f} |"
        )
    lines += ["", "| gains | RMS position error, exact sensors [m] | largest delay with P(hold) >= 1 - eps "
              "| largest pose noise std with P(hold) >= 1 - eps |", "|---|---|---|---|"]  # fmt: skip
    for name, f in result["front"].items():
        lines.append(
            f"| {name} | {f['tracking_m']:.4g} | {f['largest_delay_holding']:g} | {f['largest_noise_holding']:g} |"
        )
    for key, label in (("delay_periods", "delay [periods]"), ("pose_noise_std", "pose noise std")):
        lines += ["", f"P(hold) [Clopper-Pearson 95 %] against the {label}, the other sensors exact:", ""]
        names = list(result["grid"])
        levels = [r[key] for r in along(result["grid"][names[0]], key)]
        lines += ["| gains | " + " | ".join(f"{v:g}" for v in levels) + " |", "|---|" + "---|" * len(levels)]
        for name in names:
            cells = [fmt.p_hold(r["satisfaction"]) for r in along(result["grid"][name], key)]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(result: dict):
    """P(hold) against the delay and the noise for every gain set, and the front."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 4.2))
    axes = fig.subplots(1, 3)
    for name, rows in result["grid"].items():
        for ax, key in zip(axes[:2], ("delay_periods", "pose_noise_std")):
            r = along(rows, key)
            x = [row[key] for row in r]
            p = np.array([row["satisfaction"]["p_hat"] for row in r])
            lo, hi = (np.array([row["satisfaction"]["clopper_pearson"][i] for row in r]) for i in (0, 1))
            ax.errorbar(x, p, yerr=[p - lo, hi - p], marker="o", capsize=3, label=name)
        f = result["front"][name]
        axes[2].plot(f["largest_delay_holding"], f["tracking_m"], "o", label=name)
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
