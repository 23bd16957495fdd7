"""3-vectors as components: arithmetic, conversions, and the layout of the compiled time loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core as jcore

import omnijax as oj
from omnijax import vec3
from omnijax.vec3 import Vec3

N = 7


def test_arithmetic_is_componentwise_with_scalars_and_arrays_on_either_side():
    a, b = np.array([1.0, -2.0, 3.0]), np.array([0.5, 4.0, -1.5])
    va = vec3.of(jnp.asarray(a))
    cases = {
        "add": (va + b, a + b),
        "radd": (jnp.asarray(b) + va, a + b),
        "sub": (va - 2.0, a - 2.0),
        "rsub": (2.0 - va, 2.0 - a),
        "mul": (va * vec3.of(b), a * b),
        "rmul": (b * va, a * b),
        "div": (va / b, a / b),
        "rdiv": (1.0 / va, 1.0 / a),
        "pow": (va**2, a**2),
        "neg": (-va, -a),
        "abs": (abs(va), np.abs(a)),
        "map": (vec3.map(jnp.maximum, va, 0.0), np.maximum(a, 0.0)),
    }
    for name, (got, want) in cases.items():
        assert isinstance(got, Vec3), name
        np.testing.assert_allclose(np.asarray(got), want, err_msg=name)
    assert float(va.sum()) == a.sum() and float(va.min()) == a.min() and float(va.max()) == a.max()


def test_matvec_split_stack_and_refusals():
    rng = np.random.default_rng(0)
    m, v = rng.normal(size=(3, 3)), rng.normal(size=3)
    for mm in (jnp.asarray(m), vec3.matrix(jnp.asarray(m))):
        np.testing.assert_allclose(np.asarray(vec3.matvec(mm, v)), m @ v, rtol=1e-12)
    tree = oj.Disturbance(amp=jnp.ones(3), noise_amp=jnp.ones((3, 5)), step_time=jnp.asarray(2.0))
    split = vec3.split(tree)
    assert isinstance(split.amp, Vec3) and split.noise_amp.x.shape == (5,) and split.step_time.shape == ()
    assert vec3.split(split) == split  # a Vec3 is not split again
    back = vec3.stack(split, axis=0)
    np.testing.assert_array_equal(back.noise_amp, np.ones((3, 5)))
    with pytest.raises(ValueError, match="leading dimension of 3"):
        vec3.of(jnp.ones(4))
    with pytest.raises(TypeError, match="no ordering"):
        _ = vec3.of(jnp.ones(3)) < 0  # a tuple would compare lexicographically


def _eqns(jaxpr):
    for e in jaxpr.eqns:
        yield e
        for p in e.params.values():
            for q in p if isinstance(p, (list, tuple)) else [p]:
                if isinstance(q, jcore.ClosedJaxpr):
                    yield from _eqns(q.jaxpr)
                elif isinstance(q, jcore.Jaxpr):
                    yield from _eqns(q)


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_the_vmapped_time_loop_holds_no_batch_of_3_vectors(mode):
    """Inside the scan no value has shape (N, 3): every 3-vector of every sample is three (N,)
    arrays (the layout that made the forward rollout 2.5x faster on the CPU, `omnijax.vec3`)."""
    base = oj.as_arrays(oj.Scenario(), jnp.float64)
    s = oj.SimSettings(T=0.1, mode=mode, control_period=0.02 if mode == "sampled" else None)

    def run(pose, amp):
        sc = base._replace(initial=base.initial._replace(pose=pose), disturbance=base.disturbance._replace(amp=amp))
        return oj.simulate(scenario=sc, settings=s, save_trajectory=False)[1]

    jaxpr = jax.make_jaxpr(jax.vmap(run))(jnp.tile(jnp.array([-0.5, 0.2, 0.1]), (N, 1)), jnp.full((N, 3), 0.05))
    scans = [e for e in _eqns(jaxpr.jaxpr) if e.primitive.name == "scan"]
    assert scans
    shapes = {v.aval.shape for sc in scans for e in _eqns(sc.params["jaxpr"].jaxpr) for v in e.outvars}
    assert (N,) in shapes  # the batch is there, as (N,) components
    assert not any(len(sh) >= 2 and sh[0] == N and sh[-1] == 3 for sh in shapes), sorted(shapes)
