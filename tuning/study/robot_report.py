"""The robot part's front, its tables and its section of the study report (`tuning.study.robot`), from
its result only. `tables` also renders `experiments/tune_robot.py`'s result, which has the same form."""

from __future__ import annotations

from tuning.mc import fmt
from tuning.tune import chance

__all__ = [
    "ACCURACY",
    "CHANCE",
    "PAPER",
    "QUADRATIC",
    "along",
    "cost_of_robustness",
    "front",
    "largest_holding",
    "section",
    "tables",
]

PAPER, QUADRATIC = "paper", "quadratic (paper's gains)"  # the labels of the gain sets every result has
ACCURACY = "accuracy-tuned (study part 3)"
CHANCE = "chance-tuned"  # the prefix of the tuned sets' labels: "chance-tuned, delay 0..D"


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


_KEYS = (("delay_periods", "delay [periods]"), ("pose_noise_std", "pose noise std"))


def tables(result: dict) -> str:
    """The tunings (certified or not, violations, bound, wall time), the front, and per grid P(hold)
    with its interval and the tracking and barrier-term torque of every gain set."""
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
    names = list(result["grid"])
    for key, label in _KEYS:
        levels = [r[key] for r in along(result["grid"][names[0]], key)]
        head = ["| gains | " + " | ".join(f"{v:g}" for v in levels) + " |", "|---|" + "---|" * len(levels)]
        lines += ["", f"P(hold) [Clopper-Pearson 95 %] against the {label}, the other sensors exact:", "", *head]
        for name in names:
            cells = [fmt.p_hold(r["satisfaction"]) for r in along(result["grid"][name], key)]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines += ["", f"Mean RMS position error [m] / mean peak barrier-term torque [N m] against the {label}:", ""]
        lines += head
        for name in names:
            cells = [
                f"{r['rms_position_error_mean']:.4g} / {r['peak_barrier_torque_mean']:.3g}"
                for r in along(result["grid"][name], key)
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _held(v: float, unit: str) -> str:
    return "at no level" if v < 0 else f"up to {v:g}{unit}"


def cost_of_robustness(result: dict) -> list[str]:
    """What robustness costs in accuracy, in words computed from the front: each chance-tuned set's
    tracking with exact sensors (with its predictor, which at zero delay predicts D periods for
    nothing) against the accuracy-tuned set's (else the paper's) without a predictor and, where the
    comparison has it, with the same predictor; and how far each holds P(hold) >= 1 - eps."""
    f = result["front"]
    ref = ACCURACY if ACCURACY in f else PAPER
    base = f[ref]
    out = []
    for name, r in f.items():
        if not name.startswith(CHANCE):
            continue
        h = result["predict"][name]
        same = f.get(f"{ref}, predictor {h}") if h else None
        vs_same = (
            f", {100 * (r['tracking_m'] / same['tracking_m'] - 1):+.0f} % against those gains with the same "
            f"predictor ({same['tracking_m']:.4g} m)"
            if same
            else ""
        )
        out.append(
            f"- {name} (predictor {h}): RMS position error with exact sensors {r['tracking_m']:.4g} m, "
            f"{100 * (r['tracking_m'] / base['tracking_m'] - 1):+.0f} % against the {ref} gains' "
            f"{base['tracking_m']:.4g} m without a predictor{vs_same}; P(hold) >= {1 - result['eps']:g} "
            f"{_held(r['largest_delay_holding'], ' periods')} of delay (those gains: "
            f"{_held(base['largest_delay_holding'], '')}) and {_held(r['largest_noise_holding'], '')} of pose "
            f"noise std (those gains: {_held(base['largest_noise_holding'], '')})."
        )
    return out


def _compared(r: dict) -> str:
    """Which gain sets the grid compares, from the result."""
    labels = list(r["grid"])
    starts = [x for x in (PAPER, ACCURACY) if x in labels]
    names = {PAPER: "the paper's gains", ACCURACY: "the accuracy-tuned gains of part 3"}
    what = " and ".join(names[x] for x in starts)
    both = any(r["predict"].get(n) for n in labels if n.startswith(tuple(starts)))
    return what + (" without and with the largest range's predictor" if both else " without a predictor")


def section(results: dict) -> list:
    """The robot part's section of the study report."""
    r = results["robot"]
    ranges = ", ".join(f"0 .. {d}" for d in r["runs"])
    noise = max(run["noise_std_max"] for run in r["runs"].values())
    out = [
        "## 9. Tuned for the robot as it runs",
        "",
        f"The tune part's problem with the sensing conditions as distributions, once per delay range ({ranges} "
        "control periods, uniform over the integers; `configs/study_robot_D<D>.toml`): "
        + (f"the pose noise's std uniform on [0, {noise:g}] per component, " if noise > 0 else "no pose noise, ")
        + "the controller's predictor over the range's largest delay where it is on (each range's certificate "
        "below gives its horizon; 0: none), and the chance constraint P(any constraint violated) <= eps (a CVaR "
        "surrogate on the training samples, an augmented Lagrangian), certified on fresh samples of the same "
        "distribution. Before its first command arrives a delayed loop applies zero torque (`sensing.delay_start "
        '= "zero"`; `"first_command"` is the other convention). Then every gain set on the sensing part\'s delay '
        f"and pose-noise grids ({r['n_per_point']} samples per point, the same samples and noise as part 7), "
        f"each with the predictor it was tuned with; {_compared(r)}; the quadratic-Lyapunov law without.",
        "",
    ]
    for d, run in r["runs"].items():
        out += [f"Delay 0 .. {d}, predictor {run['predict_periods']}:", "", *chance.statement(run["certificate"]), ""]
    out += [tables(r), "", "![tuned for the robot as it runs](robot/robot.png)", ""]
    out += ["What robustness costs in accuracy:", "", *cost_of_robustness(r), ""]
    out += [f"Note: {n}" for n in r["notes"]] + ([""] if r["notes"] else [])
    return out
