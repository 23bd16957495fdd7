"""The result of `python -m benchmarks` as Markdown tables (`table.md`, what README's Performance
section shows; the goals are `benchmarks.goals`). `markdown` reads a result of any version:
the machine info of `tuning.provenance.machine_info` or the older bench's own keys (cpu_model, jax,
jax_devices)."""

from __future__ import annotations

from benchmarks.forward import find


def _fmt(x, digits=3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def mib(b) -> str:
    return "-" if b is None else f"{b / 2**20:.1f}"


def machine_line(m: dict, load_start) -> str:
    """The caption: CPU, cores, JAX version and devices (`tuning.provenance.machine_info`'s keys, or the
    older bench.json's cpu_model, jax, jax_devices)."""
    cpu = m.get("cpu", m.get("cpu_model"))
    jax_version = m.get("versions", {}).get("jax", m.get("jax"))
    devices = m.get("devices", m.get("jax_devices", []))
    return (
        f"Machine: {cpu}, {m['cpu_count']} cores, JAX {jax_version} ({', '.join(devices)}); "
        f"load average at start {load_start}."
    )


def _rows_table(result: dict) -> list:
    """Every forward and baseline row: throughput, compile and run time, accuracy."""
    lines = [
        "| implementation | dtype | mode | N | devices | sample-steps/s | compile [s] | run [s] | final-state error vs DOP853 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    base = result["baselines"] or []
    for r in result["forward"] + [r for r in base if not r.get("skipped")]:
        run = r.get("run_s", r.get("seconds_per_scenario"))
        name = r["implementation"] + (f" (rtol {r['rtol']:g})" if "rtol" in r else "")
        n = f"{r['n']}" + (" (per scenario, extrapolated)" if r.get("extrapolated") else "")
        lines.append(
            f"| {name} | {r['dtype']} | {r['mode']} | {n} | {r['devices']} | {r['sample_steps_per_s']:.3g} "
            f"| {_fmt(r.get('compile_s'))} | {_fmt(run)} | {_fmt(r.get('final_state_error'), 2)} |"
        )
    lines += [f"| {r['implementation']} | skipped: {r['note']} | | | | | | | |" for r in base if r.get("skipped")]
    return lines + [""]


def _side_by_side(result: dict) -> list:
    """The ratios measured in the same rounds: omnijax vs NumPy, all devices vs one."""
    lines = []
    for r in result["baselines"] or []:
        if "omnijax_run_s_same_rounds" in r:
            cpu = (
                f" (CPU {r['omnijax_cpu_s_same_rounds']:.3g} s against {r['cpu_s']:.3g} s: "
                f"{r['omnijax_speedup_per_cpu_second']:.2f}x per CPU-second)"
                if "cpu_s" in r
                else ""
            )
            lines.append(
                f"- Side by side, {r['rounds']} rounds, {r['dtype']}, N = {r['n']}: omnijax "
                f"{r['omnijax_run_s_same_rounds']:.3g} s, NumPy {r['run_s']:.3g} s: omnijax "
                f"{r['omnijax_speedup_same_rounds']:.2f}x NumPy in wall time{cpu}."
            )
    for r in result["forward"]:
        if "speedup_vs_one_device_same_rounds" in r:
            lines.append(
                f"- Side by side, float32, N = {r['n']}: {r['devices']} devices {r['run_same_rounds_s']:.3g} s, "
                f"one device {r['one_device_run_same_rounds_s']:.3g} s: "
                f"{r['speedup_vs_one_device_same_rounds']:.2f}x."
            )
    return lines


def _kernels_table(result: dict) -> list:
    """Kernels and element-ops per scan step of the one-device forward rows at N = baseline_n
    (`benchmarks.kernels`)."""
    n = result.get("settings", {}).get("baseline_n")
    rows = [r for r in result["forward"] if "per_step" in r and r["n"] == n and r["devices"] == 1]
    if not rows:
        return []
    lines = [
        "",
        f"One scan step of the forward rows at N = {n}, from the compiled HLO (a sampled-mode step is "
        "one control period):",
        "",
        "| dtype | mode | kernels | fusions | copies | conditionals | element-ops per sample-step |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        k = r["per_step"]
        lines.append(
            f"| {r['dtype']} | {r['mode']} | {k['kernels']} | {k['fusions']} | {k['copies']} | "
            f"{k['conditionals']} | {k['element_ops']} |"
        )
    return lines


def _devices(n: int | None) -> str:
    if n is None:  # a result from before the field
        return "devices not recorded"
    return "one device" if n == 1 else f"the batch split over {n} devices"


def gradient_table(g: dict | None) -> list:
    if not g or not g["results"]:
        return []
    lines = [
        "",
        f"Tuning cost, batch {g['batch']} x {g['T']:g} s, {g['dtype']}, {g['parameters']} parameters, "
        f"{_devices(g.get('devices'))} (peak memory: XLA's compiled memory analysis, per device):",
        "",
        "| | run [s] | vs forward | compile [s] | peak memory [MiB] |",
        "|---|---|---|---|---|",
    ]
    for name, r in g["results"].items():
        lines.append(
            f"| {name} | {r['run_s']:.3g} | {r['ratio_to_forward']:.2f}x | {r['compile_s']:.3g} | {mib(r['peak_bytes'])} |"
        )
    return lines


def _diffrax_forward(d: dict, forward: list) -> list:
    """The diffrax forward rows, with the omnijax forward row of the same dtype and N (its own run)."""
    lines = [
        "",
        "diffrax on the same batch and vector field (continuous mode, final state only; omnijax: the forward row "
        "of the same dtype and N, timed in its own runs):",
        "",
        "| solver | dtype | N | steps (max) | run [s] | compile [s] | CPU/wall | sample-steps/s | final-state error vs DOP853 | omnijax run [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in d["forward"]:
        if r.get("skipped"):
            lines.append(f"| {r['implementation']} | skipped: {r['note']} | | | | | | | | |")
            continue
        jx = find(forward, r["dtype"], r["n"])
        lines.append(
            f"| {r['implementation']} | {r['dtype']} | {r['n']} | {r['steps_taken_max']} | {r['run_s']:.3g} "
            f"| {r['compile_s']:.3g} | {r['cpu_per_wall']:.2f} | {r['sample_steps_per_s']:.3g} "
            f"| {_fmt(r['final_state_error'], 2)} | {_fmt(jx['run_s'] if jx else None)} |"
        )
    return lines


def _diffrax_gradient(g: dict | None) -> list:
    if not g:
        return []
    agree = g["gradient_agreement"]["diffrax RK4 vs omnijax"]
    lines = [
        "",
        f"Plain tracking cost (mean of the integral of |z1|^2 over [0, T]) of the gains, batch {g['batch']} x "
        f"{g['T']:g} s, {g['dtype']}, diffrax RK4 (the integral as an 8th state, RecursiveCheckpointAdjoint) "
        "against omnijax (running_cost, trapezoid rule on the grid); forward and value-and-gradient in the same rounds:",
        "",
        "| implementation | value | run [s] | compile [s] | peak memory [MiB] | vs forward |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in g["results"].items():
        lines.append(
            f"| {name} | {r['value']:.6g} | {r['run_s']:.3g} | {r['compile_s']:.3g} | {mib(r['peak_bytes'])} "
            f"| {r['ratio_to_forward']:.2f}x |"
        )
    lines += [
        "",
        f"Gradients, diffrax RK4 against omnijax: relative difference {agree['norm_relative']:.2g} (norm), "
        f"{agree['max_relative']:.2g} (largest component; tolerance {_fmt(g.get('gradient_rtol'))}); "
        f"values {g['value_relative_difference']:.2g}.",
    ]
    return lines


def _diffrax_tables(d: dict | None, forward: list) -> list:
    if not d:
        return []
    return _diffrax_forward(d, forward) + _diffrax_gradient(d.get("gradient"))


def _mc_table(mc: list | None) -> list:
    if not mc:
        return []
    lines = [
        "",
        "`omnijax mc` end to end (mc config, every JAX device; the first N includes compilation):",
        "",
        "| N | T [s] | dtype | mode | wall [s] | rollouts [s] | sample-steps/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in mc:
        lines.append(
            f"| {r['n']} | {r['T']:g} | {r['dtype']} | {r['mode']} | {r['wall_s']:.3g} | {r['evaluate_s']:.3g} "
            f"| {r['sample_steps_per_s']:.3g} |"
        )
    return lines


def _processes_table(p: dict | None) -> list:
    if not p:
        return []
    lines = [
        "",
        f"`omnijax mc` as one process and as one process per core (`omnijax launch --local`), N = {p['n']}, "
        f"chunks of {p['chunk']}, T = {p['T']:g} s; steady = the chunks after the first (which compiles):",
        "",
        "| processes x devices | wall [s] | CPU [s] | first chunk [s] | steady sample-steps/s | over 1 process "
        "| gather per chunk [ms] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in p["rows"]:
        lines.append(
            f"| {r['processes']} x {r['devices_per_process']} | {r['wall_s']:.3g} | {r['cpu_s']:.3g} "
            f"| {r['first_chunk_s']:.3g} | {r['steady_sample_steps_per_s']:.3g} | {r['throughput_ratio']:.2f}x "
            f"| {1e3 * r['gather_s_per_chunk']:.3g} |"
        )
    return lines


def cache_table(rows: list | None) -> list:
    if not rows:
        return []
    lines = [
        "",
        "Each command run twice as a fresh process on one new persistent compilation cache (compile = "
        "XLA's seconds to compile or load from the cache; tracing and lowering are paid on every run):",
        "",
        "| command | first run [s] | first compile [s] | second run [s] | second compile [s] | second run's hits / misses |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        a, b = r["first"], r["second"]
        lines.append(
            f"| `omnijax {r['command']}` | {a['wall_s']:.3g} | {a['compile_s']:.3g} | {b['wall_s']:.3g} "
            f"| {b['compile_s']:.3g} | {b['hits']} / {b['misses']} |"
        )
    return lines


def _forward_lever_lines(lv: dict) -> list:
    lines = [
        f"| scan unroll (forward float32, N={r['n']}) | {r['unroll']} | {r['run_s']:.3g} | {r['compile_s']:.3g} "
        f"| {r['speedup']:.2f}x vs unroll 1 | - |"
        for r in lv["unroll"]
    ]
    lines += [
        f"| fusion boundaries (forward float32, N={r['n']}) | {r['fusion_boundaries']} | {r['run_s']:.3g} "
        f"| {r['compile_s']:.3g} | {r['speedup']:.2f}x vs on | - |"
        for r in lv.get("fusion_boundaries_forward", [])
    ]
    return lines


def _reverse_lever_lines(rows: list, key: str, label: str, base_name: str) -> list:
    """One line per value of a reverse-mode lever, its effect against the row where `key` is on."""
    if not rows:
        return []
    base = next(x for x in rows if x[key])
    return [
        f"| {label} (reverse gradient, batch {r['batch']} x {r['T']:g} s) | {r[key]} | {r['run_s']:.3g} "
        f"| {r['compile_s']:.3g} | {base['run_s'] / r['run_s']:.2f}x vs {base_name} | {mib(r['peak_bytes'])} |"
        for r in rows
    ]


def _levers_table(lv: dict | None) -> list:
    if not lv:
        return []
    lines = [
        "",
        "Levers, each against its default in the same rounds:",
        "",
        "| lever | value | run [s] | compile [s] | effect | peak memory [MiB] |",
        "|---|---|---|---|---|---|",
    ]
    lines += _forward_lever_lines(lv)
    lines += _reverse_lever_lines(
        lv.get("fusion_boundaries_reverse", []), "fusion_boundaries", "fusion boundaries", "on"
    )
    lines += _reverse_lever_lines(lv["checkpoint"], "checkpoint", "two-level jax.checkpoint", "checkpoint")
    return lines


def _scaling_lines(s: dict | None, rc: dict | None) -> list:
    lines = [""]
    if s:
        lines.append(
            f"Scaling (float32, continuous): log-log slope of run time vs N {_fmt(s['vs_n']['slope'])} "
            f"(N = {s['vs_n']['fitted_n']}), vs T {_fmt(s['vs_T']['slope'])} (N = {s['vs_T']['n']}, "
            f"T = {s['vs_T']['T']}); 1 = linear."
        )
    if rc:
        lines.append(
            f"Recompiles after changing gains, disturbances, initial states: {rc['total_recompiles']} ({rc['method']})."
        )
    return lines + [""]


def goals_table(goal_rows: list) -> list:
    lines = ["| goal | measured | target | met |", "|---|---|---|---|"]
    return lines + [
        f"| {r['goal']} | {_fmt(r['value'])} | {r['target']} | {'yes' if r['met'] else 'no'} |" for r in goal_rows
    ]


def markdown(result: dict) -> str:
    """The result as Markdown tables (what README's Performance section shows)."""
    lines = [machine_line(result["machine"], result["load_start"]), ""]
    lines += _rows_table(result)
    lines += _side_by_side(result)
    lines += _kernels_table(result)
    lines += gradient_table(result["gradient"])
    lines += _diffrax_tables(result.get("diffrax"), result["forward"])
    lines += _mc_table(result["mc"])
    lines += _processes_table(result.get("processes"))
    lines += cache_table(result.get("cache"))
    lines += _levers_table(result.get("levers"))
    lines += _scaling_lines(result["scaling"], result["recompiles"])
    lines += goals_table(result["goals"])
    return "\n".join(lines) + "\n"
