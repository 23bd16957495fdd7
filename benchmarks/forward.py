"""The forward rows of `python -m benchmarks`: `jit(vmap(simulate))` of a batch, summary only, on one JAX
device or sharded over all of them; and the scaling of their run time with N and T."""

from __future__ import annotations

import jax
import jax.tree_util as jtu
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from benchmarks import batch as _batch
from benchmarks import kernels as _kernels
from benchmarks.settings import BenchSettings, sim_settings
from tuning.timing import aot, first_then_best, interleaved, load_average


def find(rows: list, dtype: str, n: int, mode: str = "continuous", devices: int = 1) -> dict | None:
    """The forward row of (dtype, mode, N, devices), or None."""
    return next(
        (r for r in rows if r["dtype"] == dtype and r["mode"] == mode and r["n"] == n and r["devices"] == devices), None
    )


def _shard_batch(args, devices):
    """Put (controller, scenario, reference, bounds) on `devices`: the scenario's batched leaves
    split along the sample axis, everything else replicated."""
    mesh = Mesh(np.array(devices), ("samples",))
    split, repl = NamedSharding(mesh, PartitionSpec("samples")), NamedSharding(mesh, PartitionSpec())
    controller, scenario, reference, bounds = args
    scenario = jtu.tree_map(
        lambda ax, x: jax.device_put(x, repl if ax is None else split),
        _batch.SCENARIO_AXES,
        scenario,
        is_leaf=lambda a: a is None,
    )
    return (jax.device_put(controller, repl), scenario, jax.device_put(reference, repl), jax.device_put(bounds, repl))


def forward_row(bs: BenchSettings, batch: dict, dtype: str, mode: str, devices, T: float | None = None, **kw) -> dict:
    """One forward measurement: compile, a warm-up call, then `best_of` (`first_then_best`). The row keeps the summary
    and the timed call (`summary`, `call`) for the baselines; `run` drops them before saving."""
    settings = sim_settings(bs, dtype, mode, T, **kw)
    args = _shard_batch(_batch.jax_inputs(batch, dtype), devices)
    compiled, compile_s = aot(_batch.batched_simulate(settings), *args)
    call = lambda: jax.block_until_ready(compiled(*args))  # noqa: E731
    t = first_then_best(call, bs.repeats)
    n = _batch.size(batch)
    _, summary = t["result"]
    return dict(
        _batch.row_head("omnijax", dtype, n, settings.T, settings.n_steps, mode),
        devices=len(devices),
        compile_s=compile_s,
        run_s=t["best_s"],
        times_s=t["times_s"],
        cpu_per_wall=t["cpu_per_wall"],
        sample_steps_per_s=n * settings.n_steps / t["best_s"],
        violated=int(np.sum(np.asarray(summary.violated))),
        per_step=_kernels.per_step(compiled.as_text()),  # kernels and element-ops of one scan step
        load=load_average(),
        **kw,
        summary=summary,
        call=call,
    )


def final_states(bs: BenchSettings, batch: dict, dtype: str) -> np.ndarray:
    """Final states (7, k) of the k scenarios of `batch`, continuous mode, via a trajectory."""
    settings = sim_settings(bs, dtype, "continuous")
    traj, _ = _batch.batched_simulate(settings, save_trajectory=True)(*_batch.jax_inputs(batch, dtype))
    return _batch.final_state(traj)


def devices_row(bs: BenchSettings, batch: dict, one_device_row: dict) -> list:
    """float32 continuous at N = baseline_n sharded over every JAX device, if there are several,
    timed in the same rounds as the one-device rollout of the same batch (`interleaved`)."""
    devs = jax.devices()
    if len(devs) < 2 or _batch.size(batch) % len(devs):
        return []
    row = forward_row(bs, batch, "float32", "continuous", devs)
    best = interleaved({1: one_device_row["call"], len(devs): row["call"]}, bs.repeats)
    row.update(
        run_same_rounds_s=best[len(devs)],
        one_device_run_same_rounds_s=best[1],
        speedup_vs_one_device_same_rounds=best[1] / best[len(devs)],
    )
    return [row]


def rows(bs: BenchSettings, batch: dict, bar) -> list:
    """The forward section: every dtype x mode x N of `bs` on one device; the continuous rows at
    N = baseline_n that the baselines and goals compare against, if `sizes` lacks them; and the
    multi-device row (`devices_row`). `bar` is the tqdm progress bar (one update per plan row,
    one for the rest)."""
    one = [jax.devices()[0]]
    forward = []
    for dtype in bs.dtypes:
        for mode in bs.modes:
            for n in bs.sizes:
                bar.set_postfix_str(f"forward {dtype} {mode} N={n}")
                forward.append(forward_row(bs, _batch.sub_batch(batch, slice(0, n)), dtype, mode, one))
                bar.update(1)
    base_batch = _batch.sub_batch(batch, slice(0, bs.baseline_n))
    for dtype in bs.dtypes:  # the baselines' and the goals' comparison rows
        if find(forward, dtype, bs.baseline_n) is None:
            forward.append(forward_row(bs, base_batch, dtype, "continuous", one))
    one_f32 = find(forward, "float32", bs.baseline_n) if "float32" in bs.dtypes else None
    forward += devices_row(bs, base_batch, one_f32) if one_f32 else []
    bar.update(1)
    return forward


# --------------------------------------------------------------------------------------------------
# scaling
# --------------------------------------------------------------------------------------------------


def loglog_slope(x, y) -> float | None:
    """Least-squares slope of log y against log x (1 for linear growth); None with < 2 points."""
    x, y = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    if len(x) < 2:
        return None
    return float(np.polyfit(x, y, 1)[0])


def scaling(bs: BenchSettings, forward: list, batch: dict) -> dict:
    """Run time against N (float32, continuous, one device, from the forward rows; N >= 256 when
    there are two such sizes, below that fixed costs dominate) and against T (at N = scaling_n)."""
    rows_n = sorted(
        (r for r in forward if r["dtype"] == "float32" and r["mode"] == "continuous" and r["devices"] == 1),
        key=lambda r: r["n"],
    )
    big = [r for r in rows_n if r["n"] >= 256]
    fit = big if len(big) >= 2 else rows_n
    vs_n = dict(
        n=[r["n"] for r in rows_n],
        run_s=[r["run_s"] for r in rows_n],
        slope=loglog_slope([r["n"] for r in fit], [r["run_s"] for r in fit]),
        fitted_n=[r["n"] for r in fit],
    )
    sub = _batch.sub_batch(batch, slice(0, bs.scaling_n))
    t_rows = []
    for f in bs.scaling_T:
        T = max(1, round(bs.T * f / bs.dt)) * bs.dt
        r = forward_row(bs, sub, "float32", "continuous", [jax.devices()[0]], T=T)
        t_rows.append(dict(T=T, run_s=r["run_s"], compile_s=r["compile_s"]))
    vs_t = dict(
        n=bs.scaling_n,
        T=[r["T"] for r in t_rows],
        run_s=[r["run_s"] for r in t_rows],
        slope=loglog_slope([r["T"] for r in t_rows], [r["run_s"] for r in t_rows]),
    )
    return dict(vs_n=vs_n, vs_T=vs_t)
