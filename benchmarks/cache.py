"""The compile-cache section of `python -m benchmarks`: `omnijax simulate`, `mc` and `tune` each run twice
as fresh processes on one new, empty persistent compilation cache (`tuning.compile_cache`), the
second run finding every program the first compiled.

Per run: the command's wall seconds, and from its manifest the seconds XLA spent compiling
(`compile_s`, JAX's backend-compile events) and the cache's hits and misses. Tracing and lowering
are paid on every run; only the XLA compilation is cached.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.settings import BenchSettings, mc_chunk, mc_tables, tune_tables
from tuning import io

__all__ = ["COMMANDS", "second_runs"]

COMMANDS = ("simulate", "mc", "tune")


def _configs(bs: BenchSettings, folder: Path) -> dict[str, list[str]]:
    """The command line of each command, its config written into `folder`: the paper's scenario
    over the bench's T; the mc config on one chunk; the tuning config on one training set of
    `grad_batch` scenarios, three gradient evaluations of budget."""
    mc = mc_tables(bs)
    chunk = mc_chunk(bs, mc, bs.mc_chunk or 4096)
    mc["sampling"] = {**mc.get("sampling", {}), "n": chunk, "chunk_size": chunk, "trajectories": 0}
    tune = tune_tables(bs)
    b = bs.grad_batch
    tune["tune"] = {**tune.get("tune", {}), "method": "lbfgs", "n_train": b, "n_train_max": b, "n_val": b}
    tune["tune"].update(n_test=b, budget=3 * 5 * b, grad_cost=5.0, validations=1)
    tables = {"simulate": {"sim": {"T": bs.T, "dt": bs.dt}}, "mc": mc, "tune": tune}
    argv = {}
    for name, d in tables.items():
        io.write_toml(folder / f"{name}.toml", d)
        argv[name] = [name, "--config", str(folder / f"{name}.toml")]
    argv["mc"] += ["--no-plots", "--quiet"]
    argv["tune"] += ["--quiet"]
    return argv


def _run(argv: list[str], out: Path, cache: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")}
    full = [sys.executable, "-m", "tuning", *argv, "--out", str(out), "--compile-cache", str(cache)]
    t0 = time.perf_counter()
    r = subprocess.run(full, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"bench cache: {' '.join(full)} failed ({r.returncode}): {r.stderr[-2000:]}")
    c = io.read_json(out / "manifest.json")["compile_cache"]
    return {"wall_s": wall, "compile_s": c["compile_s"], "hits": c["hits"], "misses": c["misses"]}


def second_runs(bs: BenchSettings) -> list:
    """One row per command of `COMMANDS`: its first and second run on one fresh cache."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="omnijax_bench_cache_") as tmp:
        folder = Path(tmp)
        cache = folder / "cache"
        for name, argv in _configs(bs, folder).items():
            first, second = (_run(argv, folder / f"{name}_{k}", cache) for k in (1, 2))
            rows.append({"command": name, "first": first, "second": second})
    return rows
