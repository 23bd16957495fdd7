"""Where the test suite's time goes: a pytest plugin that records, per test, its wall time, the
process's CPU time and its child processes', and JAX's own compile-time events
(`jax.monitoring`: tracing, lowering to StableHLO, XLA's backend compilation), and the seconds
Python's garbage collector ran (`gc.callbacks`), one JSON file per pytest-xdist worker; and a
summary of those files.

    OMNIJAX_SUITE_PROFILE=DIR python -m pytest -p benchmarks.suite_profile [pytest options]
    python -m benchmarks.suite_profile DIR [--top 25] [--programs 0]

The seconds of the compile-time events are wall time inside the worker, so a test measured while
another worker ran beside it shows its share, not its cost on a quiet machine.
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import os
import resource
import sys
import time
from pathlib import Path

import pytest

EVENTS = ("jaxpr_trace_duration", "jaxpr_to_mlir_module_duration", "backend_compile_duration")
GC = "gc"
_totals: collections.defaultdict[str, float] = collections.defaultdict(float)
_rows: list[dict] = []
_gc_start: list[float] = []
_programs: list[list] = []  # [fun_name, seconds] of each backend compilation (or cache read) in the current test


def _listener(event: str, duration_secs: float, **kwargs: str | int) -> None:
    name = event.rsplit("/", 1)[-1]
    if name in EVENTS:
        _totals[name] += duration_secs
    if name == "backend_compile_duration":
        _programs.append([str(kwargs.get("fun_name", "?")), duration_secs])


def _gc_callback(phase: str, info: dict) -> None:
    if phase == "start":
        _gc_start[:] = [time.perf_counter()]
    elif _gc_start:
        _totals[GC] += time.perf_counter() - _gc_start.pop()


def _cpu(who) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def pytest_configure(config) -> None:
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_listener)
    gc.callbacks.append(_gc_callback)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    before = dict(_totals)
    _programs.clear()
    cpu, child, wall = _cpu(resource.RUSAGE_SELF), _cpu(resource.RUSAGE_CHILDREN), time.perf_counter()
    yield
    row = {
        "id": item.nodeid,
        "slow": item.get_closest_marker("slow") is not None,
        "wall": time.perf_counter() - wall,
        "cpu": _cpu(resource.RUSAGE_SELF) - cpu,
        "child_cpu": _cpu(resource.RUSAGE_CHILDREN) - child,
    }
    row.update({k: _totals[k] - before.get(k, 0.0) for k in (*EVENTS, GC)})
    row["programs"] = list(_programs)
    _rows.append(row)


def pytest_unconfigure(config) -> None:
    folder = os.environ.get("OMNIJAX_SUITE_PROFILE")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        (Path(folder) / f"rows_{worker}.json").write_text(json.dumps(_rows))


def summary(folder, top: int = 25, programs: int = 0) -> str:
    """The totals over every worker's rows, the `top` tests by wall time, and the `programs` jitted
    functions that took the most backend-compile seconds (compilations, seconds, test files)."""
    rows = [r for f in sorted(Path(folder).glob("rows_*.json")) for r in json.loads(f.read_text())]
    keys = ("wall", "cpu", "child_cpu", *EVENTS, GC)
    for r in rows:
        r.setdefault(GC, 0.0)  # rows written before the collector was timed
    head = f"{'wall':>7} {'cpu':>7} {'child':>7} {'trace':>7} {'lower':>7} {'compile':>7} {'gc':>7}  test"
    lines = [f"{len(rows)} tests", head]
    lines.append(" ".join(f"{sum(r[k] for r in rows):7.0f}" for k in keys) + "  (all)")
    for r in sorted(rows, key=lambda r: -r["wall"])[:top]:
        lines.append(" ".join(f"{r[k]:7.1f}" for k in keys) + f"  {r['id']}")
    by: dict[str, list] = collections.defaultdict(lambda: [0, 0.0, set()])
    for r in rows:
        for name, seconds in r.get("programs", []):
            by[name][0] += 1
            by[name][1] += seconds
            by[name][2].add(r["id"].split("::")[0])
    if programs:
        lines.append(f"{'compiles':>8} {'seconds':>7} {'files':>5}  jitted function")
    for name, (count, seconds, files) in sorted(by.items(), key=lambda kv: -kv[1][1])[:programs]:
        lines.append(f"{count:8d} {seconds:7.1f} {len(files):5d}  {name}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.suite_profile", description=__doc__.splitlines()[0])
    p.add_argument("folder")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--programs", type=int, default=0, help="also the N jitted functions that compiled longest")
    args = p.parse_args(argv)
    print(summary(args.folder, args.top, args.programs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
