"""The mc section of `python -m benchmarks`: `omnijax mc` end to end (`tuning.mc.run`, no plots, no
progress bar) on the Monte Carlo config (`settings.mc_tables`) at each N of `mc_sizes`, and the time
10^6 scenarios would take at the largest N's throughput."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import jax

from benchmarks.settings import BenchSettings, mc_chunk, mc_tables
from tuning.timing import aot, load_average

MC_EXTRAPOLATE_TO = 1_000_000


def chunk_compile_s(d: dict, chunk: int) -> float:
    """Seconds to compile one chunk of `chunk` samples of the config `d` ahead of time
    (`tuning.mc.evaluator.at_indices`, sharded as `omnijax mc` shards it)."""
    from tuning import mc
    from tuning.mc.evaluator import at_indices

    ev = mc.Evaluator(mc.from_dict(d, n=chunk, chunk_size=chunk))
    _, seconds = aot(at_indices, ev.problem, ev.put(ev.indices(0, chunk)), seed=ev.mc.sampling.seed, **ev.static)
    return seconds


def _timed_run(config) -> tuple[dict, float]:
    """(summary, wall seconds) of `tuning.mc.run` in a temporary folder, removed afterwards."""
    from tuning import mc

    out = Path(tempfile.mkdtemp(prefix="omnijax_bench_mc_"))
    try:
        t0 = time.perf_counter()
        result = mc.run(config, out, progress=False, plots=False)
        return result, time.perf_counter() - t0
    finally:
        shutil.rmtree(out, ignore_errors=True)


def monte_carlo(bs: BenchSettings) -> list:
    """`omnijax mc` at each N of mc_sizes, on every JAX device; the first N includes compilation.
    No sizes: no rows."""
    from tuning import mc

    if not bs.mc_sizes:
        return []
    d = mc_tables(bs)
    compile_s = chunk_compile_s(d, mc_chunk(bs, d, max(bs.mc_sizes)))
    rows = []
    for n in bs.mc_sizes:
        config = mc.from_dict(d, n=n, chunk_size=mc_chunk(bs, d, n), trajectories=min(8, n))
        result, wall = _timed_run(config)
        t, s = result["timing"], config.cfg.settings
        rows.append(
            dict(
                n=n,
                T=s.T,
                dt=s.dt,
                dtype=s.dtype,
                mode=s.mode,
                devices=len(jax.devices()),
                wall_s=wall,
                evaluate_s=t["evaluate_s"],
                statistics_s=t["statistics_s"],
                sample_steps_per_s=n * s.n_steps / t["evaluate_s"],
                chunk=mc_chunk(bs, d, n),
                chunk_compile_s=compile_s,
                load=load_average(),
            )
        )
    rows[-1]["extrapolated_1e6_s"] = rows[-1]["wall_s"] / rows[-1]["n"] * MC_EXTRAPOLATE_TO
    return rows
