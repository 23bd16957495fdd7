"""The README's Performance block of a bench result (`python -m benchmarks --readme README.md`, also from a
saved result with --table): omnijax against the strongest NumPy loop and diffrax on the same batch,
in wall time and per CPU-second, the gradient's cost and memory against diffrax's, the kernels of
a step and every goal."""

from __future__ import annotations

from benchmarks import report
from benchmarks.forward import find
from benchmarks.goals import numpy_row


def _s(r: dict | None, key: str = "run_s") -> str:
    return "-" if r is None or r.get(key) is None else f"{r[key]:.3g}"


def _forward_lines(result: dict) -> list:
    """omnijax, NumPy and diffrax RK4 on the baseline batch, per dtype."""
    n, fwd = result["settings"]["baseline_n"], result["forward"]
    base = result.get("baselines") or []
    dx = ((result.get("diffrax") or {}).get("forward")) or []
    dtypes = [d for d in ("float32", "float64") if find(fwd, d, n)]
    if not dtypes:
        return []
    rows: dict[str, list[str]] = {
        "omnijax, one JAX device, run [s]": [],
        "NumPy loop, the same rounds [s]": [],
        "omnijax / NumPy, wall time": [],
        "omnijax / NumPy, per CPU-second": [],
        "diffrax RK4, the same grid [s]": [],
        "kernels per scan step (element-ops per sample-step)": [],
    }
    for d in dtypes:
        ours = find(fwd, d, n)
        npy = numpy_row(base, d)
        rk4 = next((r for r in dx if r.get("solver", "").startswith("rk4") and r.get("dtype") == d), None)
        k = (ours or {}).get("per_step")
        cells = [
            _s(npy, "omnijax_run_s_same_rounds") if npy else _s(ours),
            _s(npy),
            f"{npy['omnijax_speedup_same_rounds']:.2f}x" if npy else "-",
            f"{npy['omnijax_speedup_per_cpu_second']:.2f}x" if npy and "cpu_s" in npy else "-",
            _s(rk4),
            f"{k['kernels']} ({k['element_ops']})" if k else "-",
        ]
        for key, cell in zip(rows, cells):
            rows[key].append(cell)
    steps = round(result["settings"]["T"] / result["settings"]["dt"])
    lines = [
        f"Forward rollouts, N = {n} scenarios x {steps} RK4 steps (summary only, continuous mode):",
        "",
        "| | " + " | ".join(dtypes) + " |",
        "|---|" + "---|" * len(dtypes),
    ]
    return lines + [f"| {k} | " + " | ".join(v) + " |" for k, v in rows.items()] + [""]


def _gradient_lines(result: dict) -> list:
    """The plain cost's value-and-gradient, omnijax against diffrax, and the tuning cost's."""
    lines = []
    g = ((result.get("diffrax") or {}).get("gradient")) or {}
    if g.get("results"):
        lines += [
            f"Value and gradient of a tracking cost with respect to the gains, {g['batch']} scenarios x "
            f"{g['T']:g} s, {g['dtype']} (peak memory: XLA's compiled memory analysis):",
            "",
            "| | run [s] | vs its forward | compile [s] | peak memory [MiB] |",
            "|---|---|---|---|---|",
        ]
        for name, r in g["results"].items():
            lines.append(
                f"| {name} | {r['run_s']:.3g} | {r['ratio_to_forward']:.2f}x | {r['compile_s']:.3g} "
                f"| {report.mib(r['peak_bytes'])} |"
            )
    return lines + report.gradient_table(result.get("gradient"))


def headline(result: dict) -> str:
    """The README block of a bench result."""
    lines = [report.machine_line(result["machine"], result["load_start"]), ""]
    lines += _forward_lines(result)
    lines += _gradient_lines(result)
    lines += report.cache_table(result.get("cache"))
    lines += ["", "Goals (`benchmarks.goals`):", ""] + report.goals_table(result["goals"])
    return "\n".join(lines) + "\n"
