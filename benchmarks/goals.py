"""The goals of `python -m benchmarks` against the measurement: each goal's measured value, its target and
whether it is met. Goals whose section was not run are left out."""

from __future__ import annotations

from benchmarks.forward import find


def _goal(goal: str, value, target: str, met, note: str = "") -> dict:
    return dict(goal=goal, value=value, target=target, met=bool(met), note=note)


def numpy_row(baselines: list | None, dtype: str) -> dict | None:
    """The NumPy loop's baseline row of `dtype`, or None."""
    return next(
        (r for r in baselines or [] if r.get("implementation", "").startswith("numpy") and r.get("dtype") == dtype),
        None,
    )


def _forward_goals(result: dict) -> list:
    """omnijax float32 at N = baseline_n against the NumPy loop (wall time and per CPU-second, in
    the same rounds) and each solve_ivp row; its kernels per scan step."""
    base = result["baselines"] or []
    n = result["settings"]["baseline_n"]
    jx = find(result["forward"], "float32", n)
    npy = numpy_row(base, "float32")
    out = []
    if jx and "per_step" in jx:
        k = jx["per_step"]["kernels"]
        label = f"kernels per scan step, forward float32 N={n}"
        out.append(_goal(label, k, "<= 100", k <= 100, "from the compiled HLO"))
    if not (jx and npy):
        return out
    same = f"timed in the same {npy['rounds']} rounds, best of each"
    ratio = npy["omnijax_speedup_same_rounds"]
    out.append(_goal(f"forward float32 N={n} vs NumPy, wall time", ratio, ">= 3", ratio >= 3, same))
    if "omnijax_speedup_per_cpu_second" in npy:
        ratio = npy["omnijax_speedup_per_cpu_second"]
        out.append(
            _goal(f"forward float32 N={n} vs NumPy, per CPU-second", ratio, ">= 1.5", ratio >= 1.5, "process CPU time")
        )
    for r in (r for r in base if r.get("implementation", "").startswith("solve_ivp RK45")):
        # omnijax at its time in the NumPy rounds (the latest load)
        ratio = (n * npy["n_steps"] / npy["omnijax_run_s_same_rounds"]) / r["sample_steps_per_s"]
        out.append(
            _goal(
                f"forward float32 N={n} vs per-scenario solve_ivp RK45 rtol {r['rtol']:g}",
                ratio,
                ">= 1000",
                ratio >= 1000,
                "solve_ivp per-scenario cost extrapolated from a few scenarios",
            )
        )
    return out


def _gradient_goals(grad: dict | None) -> list:
    """The best gradient mode against one forward evaluation, and the reverse mode's peak memory."""
    if not grad:
        return []
    g = grad["results"]
    best = min(g["reverse_value_and_grad"]["ratio_to_forward"], g["forward_mode_value_and_grad"]["ratio_to_forward"])
    out = [_goal("one value-and-gradient / one forward (best mode)", best, "<= 3", best <= 3)]
    mem = g["reverse_value_and_grad"]["peak_bytes"]
    if mem is not None:
        label = f"peak memory of a {grad['batch']} x {grad['T']:g} s reverse-mode gradient [bytes]"
        out.append(_goal(label, mem, "< 1e9", mem < 1e9))
    return out


def _diffrax_goals(dx: dict | None) -> list:
    """omnijax's value-and-gradient of the plain cost (its default, checkpointed) against
    diffrax's RK4 on the same cost, batch and horizon: peak memory within 2x, compile time no
    longer (`benchmarks.diffrax_baseline`)."""
    rows = ((dx or {}).get("gradient") or {}).get("results", {})
    ours, theirs = rows.get("omnijax checkpoint=True value_and_grad"), rows.get("diffrax RK4 value_and_grad")
    if not (ours and theirs) or ours.get("peak_bytes") is None or theirs.get("peak_bytes") is None:
        return []
    mem = ours["peak_bytes"] / theirs["peak_bytes"]
    comp = ours["compile_s"] / theirs["compile_s"]
    note = "value-and-gradient of the plain cost, same batch and horizon"
    return [
        _goal("value-and-gradient peak memory, omnijax / diffrax", mem, "<= 2", mem <= 2, note),
        _goal("value-and-gradient compile time, omnijax / diffrax", comp, "<= 1", comp <= 1, note),
    ]


def _cache_goals(rows: list | None) -> list:
    tune = next((r for r in rows or [] if r["command"] == "tune"), None)
    if tune is None:
        return []
    c = tune["second"]["compile_s"]
    return [_goal("omnijax tune, second run: compile [s]", c, "<= 2", c <= 2, "persistent compilation cache")]


def goals(result: dict) -> list:
    """Each goal of the benchmark issues: the measured value, the target, met or not."""
    out = _forward_goals(result) + _gradient_goals(result["gradient"]) + _diffrax_goals(result.get("diffrax"))
    if result["mc"]:
        last = result["mc"][-1]
        ex = last["extrapolated_1e6_s"]
        note = "wall time per scenario of the largest N times 10^6"
        label = f"10^6 scenarios with omnijax mc [s], extrapolated from N={last['n']}"
        out.append(_goal(label, ex, "< 300", ex < 300, note))
    worst = max(result["compile_s"].values())
    out.append(_goal("compile time of any entry point [s]", worst, "< 10", worst < 10))
    out += _cache_goals(result.get("cache"))
    if result["recompiles"]:
        rc = result["recompiles"]["total_recompiles"]
        out.append(_goal("recompiles when only gains, disturbances, initial states change", rc, "0", rc == 0))
    return out
