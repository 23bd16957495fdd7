"""`benchmarks.kernels`: kernels and element-ops per scan step, counted from the compiled HLO."""

import jax
import jax.numpy as jnp
import pytest
from jax import lax

import omnijax as oj
from benchmarks import batch as _batch
from benchmarks import kernels


def test_a_known_loop_body_is_counted_exactly():
    """sin(c) * 2 + 1 in a scan: one fusion of three element-ops, and the loop counter's add."""

    def f(x):
        return lax.scan(lambda c, _: (jnp.sin(c) * 2.0 + 1.0, None), x, None, length=5)[0]

    k = kernels.per_step(jax.jit(f).lower(jnp.ones(8, jnp.float32)).compile().as_text())
    assert (k["kernels"], k["fusions"], k["copies"], k["conditionals"]) == (2, 2, 0, 0)
    assert k["element_ops"] == 3 + 1


def test_conditionals_count_their_costlier_branch_and_nested_loops_their_trips():
    hlo = """
%f (p: f32[4]) -> f32[4] {
  %p = f32[4]{0} parameter(0)
  %a = f32[4]{0} add(%p, %p)
  ROOT %m = f32[4]{0} multiply(%a, %a)
}

%cheap (t: (f32[4])) -> (f32[4]) {
  %t = (f32[4]{0}) parameter(0)
  %g = f32[4]{0} get-tuple-element(%t), index=0
  %c = f32[4]{0} copy(%g)
  ROOT %r = (f32[4]{0}) tuple(%c)
}

%dear (t: (f32[4])) -> (f32[4]) {
  %t = (f32[4]{0}) parameter(0)
  %g = f32[4]{0} get-tuple-element(%t), index=0
  %x = f32[4]{0} fusion(%g), kind=kLoop, calls=%f
  %c = f32[4]{0} copy(%x)
  ROOT %r = (f32[4]{0}) tuple(%c)
}

%inner (t: (s32[], f32[4])) -> (s32[], f32[4]) {
  %t = (s32[], f32[4]{0}) parameter(0)
  %g = f32[4]{0} get-tuple-element(%t), index=1
  %x = f32[4]{0} fusion(%g), kind=kLoop, calls=%f
  ROOT %r = (s32[], f32[4]{0}) tuple(%g, %x)
}

%outer (t: (s32[], f32[4])) -> (s32[], f32[4]) {
  %t = (s32[], f32[4]{0}) parameter(0)
  %k = (f32[4]{0}) conditional(%t, %t, %t), branch_computations={%cheap, %dear}
  %w = (s32[], f32[4]{0}) while(%t), condition=%c, body=%inner, backend_config={"known_trip_count":{"n":"3"}}
  ROOT %r = (s32[], f32[4]{0}) tuple(%t, %t)
}

ENTRY %main (p: (s32[], f32[4])) -> (s32[], f32[4]) {
  %p = (s32[], f32[4]{0}) parameter(0)
  ROOT %w = (s32[], f32[4]{0}) while(%p), condition=%c, body=%outer, backend_config={"known_trip_count":{"n":"100"}}
}
"""
    k = kernels.per_step(hlo)
    # conditional 1 + its dear branch (fusion + copy) 2 + the inner loop 1 + 3 trips of 1 fusion
    assert k == dict(kernels=1 + 2 + 1 + 3, fusions=1 + 3, copies=1, conditionals=1, element_ops=2 * 4, other=1)


@pytest.mark.slow  # four float32 rollouts compiled, two of them with the boundaries (the slow programs)
@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_fusion_boundaries_are_the_steps_conditionals(mode):
    """Forced on, each vector field's outputs and each reference evaluation sit behind one
    conditional: continuous, 4 RK stages x (field, reference) = 8; sampled, one control period of
    2 substeps: the law and its reference, and per substep the record, its reference and 4 plant
    stages, 2 + 2 x 6 = 14. Off, the step has none."""
    args = _batch.jax_inputs(_batch.draw_batch(16, 0), "float32")
    counts = {}
    for on in (True, False):
        s = oj.SimSettings(T=0.1, dtype="float32", mode=mode, control_period=0.02, fusion_boundaries=on)
        hlo = _batch.batched_simulate(s).lower(*args).compile().as_text()
        counts[on] = kernels.per_step(hlo)
    assert counts[False]["conditionals"] == 0
    assert counts[True]["conditionals"] == (8 if mode == "continuous" else 14)
    assert counts[True]["kernels"] > counts[True]["fusions"] + counts[True]["copies"]


def test_a_program_without_a_loop_is_refused():
    hlo = jax.jit(jnp.sin).lower(jnp.ones(3)).compile().as_text()
    with pytest.raises(ValueError, match="no while loop"):
        kernels.per_step(hlo)
