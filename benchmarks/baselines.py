"""The baselines section of `python -m benchmarks`: the hand-vectorised NumPy RK4 loop against omnijax's
rollout of the same batch (timed in the same rounds), scipy's `solve_ivp` and python-control one
scenario at a time, and each row's accuracy against a float64 DOP853 reference."""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks import forward as _forward
from benchmarks import ivp as _ivp
from benchmarks.batch import row_head, size, sub_batch
from benchmarks.numpy_loop import numpy_rollout
from benchmarks.settings import BenchSettings
from tuning.timing import load_average, rounds

REFERENCE: dict[str, Any] = dict(method="DOP853", rtol=1e-10, atol=1e-12)  # the accuracy reference
# solve_ivp rows: scipy's default tolerances, and tolerances near RK4's accuracy
IVP_SETTINGS: tuple[dict[str, Any], ...] = (
    dict(method="RK45", rtol=1e-3, atol=1e-6),
    dict(method="RK45", rtol=1e-6, atol=1e-9),
)
CONTROL = "python-control input_output_response"


def _n_steps(bs: BenchSettings) -> int:
    return round(bs.T / bs.dt)


def _max_abs_diffs(r: dict, s) -> dict:
    """Max abs differences of the NumPy loop's summary `r` from omnijax's summary `s`."""
    f64 = lambda a: np.asarray(a, np.float64)  # noqa: E731
    return dict(
        final_error=float(np.max(np.abs(f64(r["final_error"].T) - f64(s.final_error)))),
        min_margin=float(
            max(
                np.max(np.abs(f64(r["min_margin_z1"].T) - f64(s.min_margin.z1))),
                np.max(np.abs(f64(r["min_margin_z2"].T) - f64(s.min_margin.z2))),
            )
        ),
        rms_error=float(np.max(np.abs(f64(r["rms_error"].T) - f64(s.rms_error)))),
    )


def numpy_row(bs: BenchSettings, batch: dict, dtype: str, jax_row: dict) -> dict:
    """The hand-vectorised NumPy RK4 loop on `batch`, timed in the same rounds as omnijax's
    rollout of the same batch in the same dtype (`interleaved`, so that both see the same load),
    and its max abs differences from omnijax's summary."""
    n_steps = _n_steps(bs)
    numpy_rollout(batch, np.dtype(dtype), min(n_steps, 10), bs.dt)  # warm-up: allocator, imports
    out = {}

    def numpy_call():
        out["result"] = numpy_rollout(batch, np.dtype(dtype), n_steps, bs.dt)

    timed = rounds({"omnijax": jax_row["call"], "numpy": numpy_call}, bs.repeats)
    best = {k: v["best_s"] for k, v in timed.items()}
    cpu = {k: v["cpu_s"] for k, v in timed.items()}
    n = size(batch)
    return dict(
        **row_head("numpy (hand-vectorised RK4)", dtype, n, bs.T, n_steps),
        run_s=best["numpy"],
        sample_steps_per_s=n * n_steps / best["numpy"],
        omnijax_run_s_same_rounds=best["omnijax"],
        omnijax_speedup_same_rounds=best["numpy"] / best["omnijax"],
        # process CPU seconds of the best runs: XLA keeps every core busy, NumPy one
        cpu_s=cpu["numpy"],
        omnijax_cpu_s_same_rounds=cpu["omnijax"],
        omnijax_speedup_per_cpu_second=cpu["numpy"] / cpu["omnijax"],
        rounds=bs.repeats,
        max_abs_diff_vs_omnijax=_max_abs_diffs(out["result"], jax_row["summary"]),
        load=load_average(),
        final_state=out["result"]["final_state"],
    )


def per_scenario_row(name: str, solved: dict, bs: BenchSettings, settings: dict) -> dict:
    """A one-scenario-at-a-time row: the mean seconds per scenario, extrapolated to sample-steps/s
    at the grid's dt (n_steps / seconds per scenario)."""
    n_steps = _n_steps(bs)
    per = float(np.mean(solved["seconds"]))
    row = dict(
        implementation=name,
        dtype="float64",
        mode="continuous",
        n=len(solved["seconds"]),
        T=bs.T,
        n_steps=n_steps,
        devices=1,
        seconds_per_scenario=per,
        times_s=[float(x) for x in solved["seconds"]],
        sample_steps_per_s=n_steps / per,
        extrapolated=True,
        load=load_average(),
        **settings,
    )
    if "nfev" in solved:
        row["mean_rhs_evaluations"] = float(np.mean(solved["nfev"]))
    return row


def _numpy_rows(bs: BenchSettings, batch: dict, forward: list, err, progress) -> list:
    """Per dtype: the NumPy row, and the accuracy of the omnijax row it was timed against (set on
    that forward row)."""
    rows = []
    first = sub_batch(batch, slice(0, bs.ivp_scenarios))
    for dtype in bs.dtypes:
        row = _forward.find(forward, dtype, size(batch))
        assert row is not None  # `forward.rows` measures every dtype at N = baseline_n, this batch's N
        row["final_state_error"] = err(_forward.final_states(bs, first, dtype))
        npy = numpy_row(bs, batch, dtype, row)
        npy["final_state_error"] = err(npy.pop("final_state"))
        rows.append(npy)
        progress(f"numpy {dtype}")
    return rows


def _ivp_rows(bs: BenchSettings, batch: dict, err, progress) -> list:
    """solve_ivp at each of `IVP_SETTINGS`, on the first `ivp_scenarios` scenarios."""
    rows = []
    for s in IVP_SETTINGS:
        solved = _ivp.solve_ivp_final(batch, range(bs.ivp_scenarios), bs.T, **s)
        rows.append(
            per_scenario_row(f"solve_ivp {s['method']}", solved, bs, s)
            | {"final_state_error": err(solved["final_state"])}
        )
        progress(f"solve_ivp {s['rtol']:g}")
    return rows


def _control_row(bs: BenchSettings, batch: dict, err) -> dict:
    """python-control at the tighter solve_ivp tolerances, or a skipped row if it is not installed."""
    tol = IVP_SETTINGS[-1]
    solved = _ivp.control_final(batch, range(bs.ivp_scenarios), bs.T, tol["rtol"], tol["atol"])
    if solved is None:
        return dict(
            implementation=CONTROL, skipped=True, note="python-control is not installed (pip install 'omnijax[bench]')"
        )
    import control

    row = per_scenario_row(CONTROL, solved, bs, dict(method="RK45", rtol=tol["rtol"], atol=tol["atol"]))
    return row | {"final_state_error": err(solved["final_state"]), "control_version": control.__version__}


def baselines(bs: BenchSettings, batch: dict, forward: list, progress) -> tuple[list, dict]:
    """Every baseline row, and the float64 DOP853 reference of the first `ivp_scenarios` scenarios.

    Accuracy of each row (`final_state_error`): the max abs difference of the final state (all 7
    components) from the reference, over the first `ivp_scenarios` scenarios of the batch.
    `progress(label)` is called after each part.
    """
    k = bs.ivp_scenarios
    ref = _ivp.solve_ivp_final(batch, range(k), bs.T, **REFERENCE)
    progress("reference")
    err = lambda fs: float(np.max(np.abs(np.asarray(fs, np.float64)[:, :k] - ref["final_state"])))  # noqa: E731
    rows = [per_scenario_row("solve_ivp DOP853 (the accuracy reference)", ref, bs, REFERENCE)]
    rows += _numpy_rows(bs, batch, forward, err, progress)
    rows += _ivp_rows(bs, batch, err, progress)
    rows.append(_control_row(bs, batch, err))
    progress("python-control")
    return rows, ref
