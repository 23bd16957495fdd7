"""The processes section of `python -m benchmarks`: the same `omnijax mc` run as 1 process holding every
core's device, as one process per core with one device each, and as one process per core with
every core's device each (`omnijax launch --local`, JAX's multi-process runtime over gloo); same
config, same N, one after the other in this run.

Each layout is a fresh command (its own compilation), so the row reports the whole command's wall
and CPU seconds, and the steady throughput of the chunks after the first (the first compiles). The
gather seconds (of the chunks after the first, whose gather compiles) are what
`tuning.mc.evaluator.Evaluator.summaries` spends bringing a finished chunk to the host: a
device-to-host copy in one process; in several, the compiled all-gather (`tuning.cluster.fetch`)
that gives every process the whole chunk.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.settings import BenchSettings, mc_chunk, mc_tables
from tuning import io
from tuning.timing import load_average

__all__ = ["layouts", "processes"]


def layouts(cores: int) -> list[tuple[int, int]]:
    """(processes, devices per process) of the section: one process with every core's device, one
    process per core with one device, and one process per core with every core's device (nothing to
    compare on one core)."""
    return [(1, cores), (cores, 1), (cores, cores)] if cores > 1 else []


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _row(config: Path, out: Path, procs: int, devices: int, n_steps: int) -> dict:
    command = ["mc", "--config", str(config), "--out", str(out), "--cpu-devices", str(devices), "--quiet", "--no-plots"]
    argv = [sys.executable, "-m", "tuning", *(["launch", "--local", str(procs), "--"] if procs > 1 else []), *command]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # --cpu-devices decides
    cpu0, t0 = _children_cpu_s(), time.perf_counter()
    r = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu_s() - cpu0
    if r.returncode != 0:
        raise RuntimeError(f"bench processes: {' '.join(argv)} failed ({r.returncode}): {r.stderr[-2000:]}")
    timing = io.read_json(out / "summary.json")["timing"]
    chunks = timing["chunks_s"]
    rows = io.read_json(out / "manifest.json")["config"]["sampling"]["chunk_size"]
    steady = chunks[1:] or chunks
    return dict(
        processes=procs,
        devices_per_process=devices,
        wall_s=wall,
        cpu_s=cpu,
        evaluate_s=timing["evaluate_s"],
        chunks=len(chunks),
        first_chunk_s=chunks[0],
        steady_sample_steps_per_s=rows * n_steps * len(steady) / sum(steady),
        gather_s_per_chunk=sum(timing["gathers_s"][1:] or timing["gathers_s"]) / max(1, len(chunks) - 1),
        load=load_average(),
    )


def processes(bs: BenchSettings) -> dict | None:
    """The rows of `layouts(os.cpu_count())` on N = `process_n` samples of the mc config, in chunks
    of `mc_chunk`, each with its steady throughput over the first row's; None on one core."""
    from tuning import mc

    todo = layouts(os.cpu_count() or 1)
    if not todo or bs.process_n < 1:
        return None
    d = mc_tables(bs)
    d["sampling"] = {**d.get("sampling", {}), "n": bs.process_n, "chunk_size": mc_chunk(bs, d, bs.process_n)}
    d["sampling"]["trajectories"] = 0
    n_steps = mc.from_dict(d).cfg.settings.n_steps
    with tempfile.TemporaryDirectory(prefix="omnijax_bench_processes_") as tmp:
        config = Path(tmp) / "mc.toml"
        io.write_toml(config, d)
        rows = [_row(config, Path(tmp) / f"p{p}x{k}", p, k, n_steps) for p, k in todo]
    for r in rows:
        r["throughput_ratio"] = r["steady_sample_steps_per_s"] / rows[0]["steady_sample_steps_per_s"]
    return dict(n=bs.process_n, chunk=d["sampling"]["chunk_size"], T=bs.T, rows=rows)
