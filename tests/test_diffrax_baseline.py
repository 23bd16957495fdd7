"""The diffrax section of `python -m benchmarks` (`benchmarks.diffrax_baseline`), on 4 scenarios x 0.5 s.

The suite's strict dtype and rank promotion stay on: diffrax and the section's field run under them.
What can fail: diffrax's RK4 on the section's vector field is omnijax's continuous mode to rounding
(the same tableau on the same grid: the same vector field); the adaptive Tsit5 row is accurate
against the DOP853 reference; the plain cost's gradient with respect to the gains agrees between
diffrax (an 8th state) and omnijax (its running_cost, the trapezoid rule on the grid); without
diffrax the section is rows marked skipped.
"""

import sys

import jax
import numpy as np
import pytest

from benchmarks import batch as _batch
from benchmarks import diffrax_baseline as dfx
from benchmarks import forward as _forward
from benchmarks.report import markdown
from benchmarks.settings import BenchSettings

BS = BenchSettings(T=0.5, repeats=1, baseline_n=4, ivp_scenarios=4, grad_batch=4, grad_T=0.5)


@pytest.fixture(scope="module")
def batch():
    return _batch.draw_batch(4, 0)


@pytest.fixture(scope="module")
def ref(batch):
    return dfx.reference_final(BS, batch)


@pytest.mark.slow  # diffrax compiles its own loop
def test_rk4_on_diffrax_is_omnijax_continuous_mode(batch):
    pytest.importorskip("diffrax")
    args = _batch.jax_inputs(batch, "float64")[:3]
    final, steps, _ = dfx.batched_final("rk4", BS.T, BS.dt, "float64")(*args)
    assert np.all(np.asarray(steps) == 50)
    np.testing.assert_allclose(np.asarray(final).T, _forward.final_states(BS, batch, "float64"), rtol=0, atol=1e-10)


@pytest.mark.slow  # diffrax compiles its own loop
def test_adaptive_tsit5_row_is_accurate(batch, ref):
    pytest.importorskip("diffrax")
    row = dfx.forward_row(BS, batch, "tsit5_adaptive", "float64", ref)
    # rtol 1e-6, atol 1e-9 over 0.5 s: measured 1.1e-7; RK4 at dt = 0.01 is 1e-6 here
    assert row["final_state_error"] < 1e-6
    assert 0 < row["steps_taken_max"] < 50 and row["run_s"] > 0 and row["compile_s"] > 0


@pytest.mark.slow  # two reverse-mode compilations, about 25 s
def test_gradients_of_the_plain_cost_agree(batch):
    """Measured over 0.5 s: relative difference 5e-5 (norm), 4.5e-4 (largest component), the same
    in float32 and float64: the two quadratures of the integral, not rounding."""
    pytest.importorskip("diffrax")
    controller, scenario, reference, _ = _batch.jax_inputs(batch, "float32")
    args = (controller.gains, controller, scenario, reference)
    grads = {}
    for name, cost in (
        ("diffrax", dfx.diffrax_cost(BS.grad_T, BS.dt, "float32")),
        ("omnijax", dfx.omnijax_cost(BS.grad_T, BS.dt, "float32", True)),
    ):
        value, grad = jax.jit(jax.value_and_grad(cost))(*args)
        grads[name] = (float(value), dfx.flat_grad(grad))
    assert abs(grads["diffrax"][0] / grads["omnijax"][0] - 1) < 1e-4
    agree = dfx.agreement(grads["diffrax"][1], grads["omnijax"][1])
    assert agree["norm_relative"] < 5e-4 and agree["max_relative"] < dfx.GRADIENT_RTOL, agree


def test_without_diffrax_the_section_is_skipped_rows(batch, monkeypatch):
    monkeypatch.setitem(sys.modules, "diffrax", None)  # `import diffrax` raises ImportError
    out = dfx.diffrax_section(BS, batch)
    assert out["gradient"] is None and out["forward"][0]["skipped"]
    assert "pip install" in out["forward"][0]["note"]
    result = dict(
        machine=dict(cpu="cpu", cpu_count=2), load_start=[0.0], forward=[], baselines=None, gradient=None,
        diffrax=out, mc=None, scaling=None, recompiles=None, goals=[],
    )  # fmt: skip
    assert "| diffrax | skipped: diffrax is not installed" in markdown(result)
