"""Where the test suite's time goes: a pytest plugin that records, per test, its wall time, the
process's CPU time and its child processes', and JAX's own compile-time events
(`jax.monitoring`: tracing, lowering to StableHLO, XLA's backend compilation), and the seconds
Python's garbage collector ran (`gc.callbacks`), one JSON file per pytest-xdist worker; and a
summary of those files.

    OMNIJAX_SUITE_PROFILE=DIR python -m pytest -p benchmarks.suite_profile [pytest options]
    python -m benchmarks.suite_profile DIR [--top 25] [--programs 0] [--census]

The seconds of the compile-time events are wall time inside the worker, so a test measured while
another worker ran beside it shows its share, not its cost on a quiet machine.

With OMNIJAX_SUITE_PROFILE_CENSUS=1 each compilation also records two hashes of the StableHLO module
it compiled: of its text, and of its text with the shapes and the constants taken out. `--census`
then says how many seconds went into compiling a program that had been compiled before (the same
text), and how many into programs that are one program but for their shapes and constants (what
tests sharing their problem sizes could save). It wraps `jax._src.compiler.compile_or_get_cached`,
a JAX internal, so it is a diagnosis, off by default.
"""

from __future__ import annotations

import argparse
import collections
import gc
import hashlib
import json
import os
import re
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
_programs: list[list] = []  # [fun_name, seconds(, text hash, shapeless hash)] of each compilation (or cache read)
_module_hashes: list[str] = []  # the census's hashes of the module being compiled


def _listener(event: str, duration_secs: float, **kwargs: str | int) -> None:
    name = event.rsplit("/", 1)[-1]
    if name in EVENTS:
        _totals[name] += duration_secs
    if name == "backend_compile_duration":
        _programs.append([str(kwargs.get("fun_name", "?")), duration_secs, *_module_hashes])
        _module_hashes.clear()


def _hashes(module) -> list[str]:
    """The census's two hashes of a StableHLO module: of its text, and of its text without shapes and
    constants."""
    text = str(module)
    shapeless = re.sub(r"dense<[^>]*>", "dense<>", re.sub(r"tensor<[0-9x]*", "tensor<", text))
    return [hashlib.sha1(t.encode()).hexdigest()[:16] for t in (text, shapeless)]


def _census() -> None:
    from jax._src import compiler

    compile_or_get_cached = compiler.compile_or_get_cached

    def hashed(backend, computation, *args, **kwargs):
        _module_hashes[:] = _hashes(computation)
        return compile_or_get_cached(backend, computation, *args, **kwargs)

    compiler.compile_or_get_cached = hashed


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
    if os.environ.get("OMNIJAX_SUITE_PROFILE_CENSUS") == "1":
        _census()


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


def summary(folder, top: int = 25, programs: int = 0, census: bool = False) -> str:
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
    if programs:
        lines.extend(_program_lines(rows, programs))
    if census:
        lines.extend(_census_lines(rows))
    return "\n".join(lines)


def _program_lines(rows, n: int) -> list[str]:
    """The n jitted functions that took the most backend-compile seconds: compilations, seconds,
    test files."""
    by: dict[str, list] = collections.defaultdict(lambda: [0, 0.0, set()])
    for r in rows:
        for name, seconds, *_ in r.get("programs", []):
            by[name][0] += 1
            by[name][1] += seconds
            by[name][2].add(r["id"].split("::")[0])
    lines = [f"{'compiles':>8} {'seconds':>7} {'files':>5}  jitted function"]
    for name, (count, seconds, files) in sorted(by.items(), key=lambda kv: -kv[1][1])[:n]:
        lines.append(f"{count:8d} {seconds:7.1f} {len(files):5d}  {name}")
    return lines


def _census_lines(rows) -> list[str]:
    """The census: seconds spent compiling a text compiled before, and in programs that differ from
    one another only in their shapes and constants (beyond the costliest text of each)."""
    hashed = [p for r in rows for p in r.get("programs", []) if len(p) == 4]
    if not hashed:
        return ["no census: run the suite with OMNIJAX_SUITE_PROFILE_CENSUS=1"]
    seen: set[str] = set()
    again = 0.0
    groups: dict[str, dict[str, float]] = collections.defaultdict(dict)
    for _, seconds, text, shapeless in hashed:
        again += seconds if text in seen else 0.0
        seen.add(text)
        groups[shapeless][text] = groups[shapeless].get(text, 0.0) + seconds
    variants = [g for g in groups.values() if len(g) > 1]
    beyond = sum(sum(g.values()) - max(g.values()) for g in variants)
    total = sum(p[1] for p in hashed)
    return [
        f"census: {len(hashed)} compilations, {total:.0f} s, {len(seen)} distinct programs",
        f"  compiling a program compiled before: {again:.0f} s",
        f"  {len(variants)} programs compiled at several shapes or constants: {beyond:.0f} s beyond the costliest",
    ]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.suite_profile", description=__doc__.splitlines()[0])
    p.add_argument("folder")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--programs", type=int, default=0, help="also the N jitted functions that compiled longest")
    p.add_argument("--census", action="store_true", help="also the census (OMNIJAX_SUITE_PROFILE_CENSUS=1)")
    args = p.parse_args(argv)
    print(summary(args.folder, args.top, args.programs, args.census))
    return 0


if __name__ == "__main__":
    sys.exit(main())
