"""How the project times and counts: best-of runs, side-by-side rounds, ahead-of-time compilation,
XLA's peak memory, the XLA compilation counter and the load average.

One module for every measurement: the benchmarks (`benchmarks/`), the tuner's measured gradient
cost (`tuning.tune.tuner.Tuner.measure_grad_cost`, `best_seconds`), the falsifier's
(`tuning.falsify.search`, `mean_seconds`) and the experiments' scripts (`timed`, `rounds`). The
repeated timings (`best_of`, `rounds`, `best_seconds`, `mean_seconds`) run with Python's garbage
collector off, as `timeit` runs them, with no collection before (in a process holding many traced
programs, as a test worker does, one full collection takes seconds); wall time is
`time.perf_counter`, CPU time the process's (user + system, every thread).
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import resource
import time

import jax

from tuning import compile_cache

LONG_RUN_S = 20.0  # a timed run longer than this is not repeated (the 65536 x 45 s rows)


def load_average() -> list:
    """The 1, 5 and 15 minute load averages, rounded (recorded with every section)."""
    return [round(x, 2) for x in os.getloadavg()]


def cpu_s() -> float:
    """This process's CPU seconds so far (user + system, every thread)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


@contextlib.contextmanager
def _collector_off():
    """Python's garbage collector off inside, as `timeit` times (no collection first), and back
    to what it was after."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def best_of(fn, repeats: int, long_s: float = LONG_RUN_S) -> dict:
    """Time fn() up to `repeats` times (once more only while the runs so far took < long_s each),
    with the garbage collector off. Returns dict(result, best_s, times_s, cpu_per_wall): the last
    result, the best wall time, every wall time, and CPU seconds / wall seconds of the best run
    (how many cores the process kept busy)."""
    times: list[float] = []
    load, out = 0.0, None
    with _collector_off():
        while len(times) < repeats and (not times or max(times) < long_s):
            c0, t0 = cpu_s(), time.perf_counter()
            out = fn()
            wall, cpu = time.perf_counter() - t0, cpu_s() - c0
            if not times or wall < min(times):
                load = cpu / wall
            times.append(wall)
    return dict(result=out, best_s=min(times), times_s=times, cpu_per_wall=load)


def rounds(fns: dict, repeats: int) -> dict:
    """Each fn() run `repeats` times, the fns in turn within each round, so that a change of the
    machine's load hits every variant alike. Returns {key: dict(best_s, cpu_s)}: the best wall
    time of each, and the process CPU time (user + system, every thread) of that best run."""
    best = {k: dict(best_s=math.inf, cpu_s=math.nan) for k in fns}
    with _collector_off():
        for _ in range(repeats):
            for k, fn in fns.items():
                c0, t0 = cpu_s(), time.perf_counter()
                fn()
                wall, cpu = time.perf_counter() - t0, cpu_s() - c0
                if wall < best[k]["best_s"]:
                    best[k] = dict(best_s=wall, cpu_s=cpu)
    return best


def first_then_best(call, repeats: int) -> dict:
    """`best_of` `repeats` runs of call() after a first one (allocations, warm-up), or that first
    run alone when it took over LONG_RUN_S (the N = 65536 rows)."""
    t = best_of(call, 1)
    return best_of(call, repeats) if t["best_s"] < LONG_RUN_S else t


def interleaved(fns: dict, repeats: int) -> dict:
    """Best wall time of each fn() over `repeats` rounds (`rounds`)."""
    return {k: v["best_s"] for k, v in rounds(fns, repeats).items()}


def aot(fn, *args, **kwargs):
    """(compiled, seconds): the jitted `fn` traced, lowered and compiled ahead of time for `args`
    and `kwargs` (static arguments included); call the result with the non-static arguments."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args, **kwargs).compile()
    return compiled, time.perf_counter() - t0


def compiled_call(fn, args):
    """(row, call, output): `fn` compiled ahead of time for args and run once; the row holds
    compile_s and peak_bytes, call() runs it again."""
    compiled, compile_s = aot(fn, *args)
    out = jax.block_until_ready(compiled(*args))
    call = lambda: jax.block_until_ready(compiled(*args))  # noqa: E731
    return dict(compile_s=compile_s, peak_bytes=peak_bytes(compiled)), call, out


def peak_bytes(compiled) -> int | None:
    """Arguments + outputs + temporaries of a compiled program (XLA's memory analysis)."""
    mem = compiled.memory_analysis()
    if mem is None:
        return None
    return int(mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes)


def timed(fn) -> tuple:
    """(fn(), seconds): one call, timed (a first call: what compiling and running cost)."""
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def best_seconds(fn, repeats: int) -> float:
    """The best wall time of `repeats` calls of fn (a jax computation, waited for), after one call
    that compiles it; every call is timed in full, however long (`best_of` with no LONG_RUN_S)."""
    jax.block_until_ready(fn())
    return best_of(lambda: jax.block_until_ready(fn()), repeats, long_s=math.inf)["best_s"]


def mean_seconds(fn, repeats: int) -> float:
    """The mean wall time of `repeats` back-to-back calls of fn (a jax computation, waited for),
    after one call that compiles it."""
    jax.block_until_ready(fn())
    with _collector_off():
        t0 = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(fn())
        return (time.perf_counter() - t0) / repeats


class CompileCounter:
    """Counts XLA backend compilations, from `jax.monitoring`'s duration events (`EVENT`): the one
    listener of `tuning.compile_cache`, whose running total every counter reads."""

    EVENT = compile_cache.COMPILE_EVENT

    def __init__(self):
        compile_cache.listen()

    @property
    def count(self) -> int:
        return compile_cache.compilations()
