"""The rollout's polynomial sin/cos against NumPy's, and its derivative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import trig


@pytest.mark.parametrize("dtype, ulps", [(np.float32, 2.0), (np.float64, 2.0)])
def test_sincos_matches_libm_to_a_few_ulp(dtype, ulps):
    x = np.random.default_rng(0).uniform(-60.0, 60.0, 200_000).astype(dtype)
    s, c = (np.asarray(v) for v in jax.jit(trig.sincos)(jnp.asarray(x)))
    assert s.dtype == dtype
    xs = x.astype(np.float64)
    for got, ref in ((s, np.sin(xs)), (c, np.cos(xs))):
        err = np.abs(got.astype(np.float64) - ref) / np.spacing(
            np.maximum(np.abs(ref), np.finfo(dtype).tiny).astype(dtype)
        ).astype(np.float64)
        assert np.max(err[np.abs(ref) > 1e-3]) <= ulps
        assert np.max(np.abs(got - ref)) <= 4 * np.finfo(dtype).eps


def test_sincos_derivative_and_nonfinite():
    x = jnp.linspace(-7.0, 7.0, 101)
    ds = jax.vmap(jax.grad(lambda v: trig.sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: trig.sincos(v)[1]))(x)
    np.testing.assert_allclose(ds, np.cos(x), atol=1e-15)
    np.testing.assert_allclose(dc, -np.sin(x), atol=1e-15)
    assert np.all(np.isnan(np.asarray(trig.sincos(jnp.array([np.inf, np.nan]))[0])))
