"""`tuning.timing`, the one timing module of the tuner, the falsifier, the benchmarks and the
experiments: what each helper returns, on functions whose cost is known."""

import time

import jax
import jax.numpy as jnp
import pytest

from tuning import compile_cache, timing


def _counting(seconds):
    """A function of nothing that sleeps seconds[k] on its k-th call and returns k."""
    calls = []

    def fn():
        k = len(calls)
        calls.append(k)
        time.sleep(seconds[min(k, len(seconds) - 1)])
        return jnp.asarray(k)

    return fn, calls


def test_best_seconds_times_the_calls_after_the_first_and_keeps_the_best():
    fn, calls = _counting([0.3, 0.1, 0.02, 0.1])
    best = timing.best_seconds(fn, 3)
    assert len(calls) == 4  # one untimed call (it compiles), then 3 timed
    assert 0.02 <= best < 0.1


def test_mean_seconds_is_the_mean_of_the_calls_after_the_first():
    fn, calls = _counting([0.3, 0.02, 0.06])
    mean = timing.mean_seconds(fn, 2)
    assert len(calls) == 3 and 0.04 <= mean < 0.12  # with the first call, it would be 0.127


def test_best_of_stops_repeating_a_long_run_and_rounds_alternate():
    fn, calls = _counting([0.02])
    t = timing.best_of(fn, 5, long_s=0.01)  # the first run already took longer than long_s
    assert len(calls) == 1 and t["times_s"] == [t["best_s"]] and int(t["result"]) == 0
    order = []
    best = timing.rounds({"a": lambda: order.append("a"), "b": lambda: order.append("b")}, 2)
    assert order == ["a", "b", "a", "b"] and set(best) == {"a", "b"}
    assert all(v["best_s"] >= 0 and v["cpu_s"] >= 0 for v in best.values())


def test_timed_returns_the_result_and_the_seconds():
    out, s = timing.timed(lambda: time.sleep(0.01) or 7)
    assert out == 7 and s >= 0.01


def test_the_compile_counter_is_the_compile_caches_listener():
    counter = timing.CompileCounter()
    assert counter.EVENT == compile_cache.COMPILE_EVENT
    before = counter.count
    jax.jit(lambda x: jnp.cos(x) + 3.0)(jnp.ones(5)).block_until_ready()
    assert counter.count - before >= 1 and compile_cache.compilations() == counter.count


@pytest.mark.parametrize("repeats", [1, 2])
def test_aot_and_compiled_call_report_compile_time_and_memory(repeats):
    fn = jax.jit(lambda x: x * 2.0)
    row, call, out = timing.compiled_call(fn, (jnp.ones(4),))
    assert row["compile_s"] > 0 and float(out[0]) == 2.0
    assert row["peak_bytes"] is None or row["peak_bytes"] > 0
    for _ in range(repeats):
        assert float(call()[1]) == 2.0
