"""The memory estimate of a Monte Carlo chunk: above what XLA's compiled program says it takes, and
a refusal whose suggested chunk size is itself accepted."""

import re

import jax
import numpy as np
import pytest

from omnijax.schema import ConfigError
from tuning import mc as M
from tuning.mc import evaluator as E
from tuning.mc import memory

BASE = {"initial": {"pose": [{"uniform": [-0.5, 0.5]}, -0.2, 0.1]}, "sim": {"T": 1.0}}


@pytest.mark.parametrize(
    "extra",
    [
        {},
        {
            "sim": {"T": 1.0, "dtype": "float32"},
            "disturbance": {
                "noise_std": [0.1, 0.1, 0.1],
                "noise_terms": 64,
                "pwc": [[0.1] * 16, [0.0] * 16, [0.0] * 16],
            },
        },
    ],
    ids=["float64", "float32 with noise and a waveform"],
)
@pytest.mark.slow
def test_the_estimate_is_above_the_compiled_programs_memory(extra):
    mc = M.from_dict({**BASE, **extra, "sampling": {"n": 512, "chunk_size": 512}})
    ev = E.Evaluator(mc, jax.devices()[:1])
    n = 512
    compiled = E.at_indices.lower(ev.problem, ev.indices(0, n), seed=0, **ev.static).compile()
    ma = compiled.memory_analysis()
    actual = ma.temp_size_in_bytes + ma.output_size_in_bytes + ma.argument_size_in_bytes
    d = mc.cfg.scenario.disturbance
    terms, intervals = np.shape(d.noise_amp)[-1], np.shape(d.pwc)[-1]
    estimate = n * memory.sample_bytes(mc.cfg.settings, terms, intervals, mc.space.dim)
    assert actual <= estimate <= 3 * actual  # above the truth, and not so far above that it refuses sane chunks


def test_a_chunk_too_large_is_refused_with_a_size_that_is_accepted():
    mc = M.from_dict({**BASE, "sampling": {"n": 10**9, "chunk_size": 10**9}})
    with pytest.raises(
        ConfigError, match=r"sampling\.chunk_size = 1000000000 needs about .* use chunk_size <= (\d+)"
    ) as e:
        memory.check_chunk(mc)
    fits = int(re.search(r"use chunk_size <= (\d+)", str(e.value)).group(1))
    line = memory.check_chunk(M.from_dict({**BASE, "sampling": {"n": 10**9, "chunk_size": fits}}))
    assert f"chunks of {fits}: about" in line
    assert memory.budget_bytes() > 0


def test_the_largest_chunk_that_fits_is_accepted_and_one_more_row_per_device_is_not():
    """What `python -m benchmarks --gpu` chooses its Monte Carlo chunk by (`mc_chunk = 0`)."""
    from benchmarks import command
    from benchmarks.settings import check, mc_chunk, mc_tables

    settings = M.from_dict(BASE).cfg.settings
    per = memory.sample_bytes(settings)
    rows = memory.largest_rows(per)
    assert rows % len(jax.devices()) == 0
    memory.check_rows("chunk", rows, per)
    with pytest.raises(ConfigError, match="use <= " + str(rows)):
        memory.check_rows("chunk", rows + len(jax.devices()), per, advice="use <= {fits}")
    bs = command.settings(command.parser().parse_args(["--gpu"]))
    check(bs)
    assert max(bs.sizes) == 10**6 and bs.mc_sizes == (10**6,) and bs.mc_chunk == 0
    d = mc_tables(bs)
    per_sample = memory.sample_bytes(M.from_dict(d).cfg.settings, **memory.sizes(M.from_dict(d)))
    assert mc_chunk(bs, d, 10**6) == min(10**6, memory.largest_rows(per_sample))
    assert mc_chunk(bs, d, 10) == 10
    with pytest.raises(ConfigError, match="two presets"):
        command.settings(command.parser().parse_args(["--gpu", "--quick"]))


@pytest.mark.slow
def test_the_gradient_estimate_bounds_xla_s_memory_analysis_of_a_checkpointed_gradient():
    """`gradient_bytes` (what the falsifier checks its starts against) is at least what XLA's
    memory analysis reports per sample for a batch's checkpointed reverse-mode gradient over 45 s,
    and not more than 4x that."""
    import jax.numpy as jnp

    import omnijax as oj
    from benchmarks import batch as _batch

    settings = oj.SimSettings(T=45.0, dtype="float32", checkpoint=True)
    n = 64
    controller, scenario, reference, bounds = _batch.jax_inputs(_batch.draw_batch(n, 0), "float32")

    def cost(gains):
        def one(sc):
            _, s = oj.simulate(controller._replace(gains=gains), sc, reference, bounds, settings, False)
            return s.rms_error.sum()

        return jnp.mean(jax.vmap(one, in_axes=(_batch.SCENARIO_AXES,))(scenario))

    m = jax.jit(jax.grad(cost)).lower(controller.gains).compile().memory_analysis()
    per_sample = (m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes) / n
    estimate = memory.gradient_bytes(settings)
    assert per_sample <= estimate <= 4 * per_sample, (per_sample, estimate)
