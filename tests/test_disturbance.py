import jax
import jax.numpy as jnp
import numpy as np
import pytest

import omnijax as oj


def test_paper_disturbance():
    d = oj.as_arrays(oj.Disturbance(), jnp.float64)
    for t in (0.0, 10.0, 40.0):
        np.testing.assert_allclose(d(jnp.asarray(t)), np.full(3, 0.05 * np.cos(t / 50)), rtol=1e-14)


def test_step():
    d = oj.as_arrays(oj.Disturbance(amp=(0.0,) * 3, step_time=2.0, step_size=(1.0, -2.0, 0.5)), jnp.float64)
    np.testing.assert_array_equal(d(jnp.asarray(1.99)), 0.0)
    np.testing.assert_array_equal(d(jnp.asarray(2.0)), [1.0, -2.0, 0.5])


def _noise(seed, std=(0.3, 0.1, 0.0)):
    amp, freq, phase = oj.band_limited_noise(jax.random.PRNGKey(seed), jnp.asarray(std), 2.0, 64)
    return oj.as_arrays(oj.Disturbance(amp=(0.0,) * 3, noise_amp=amp, noise_freq=freq, noise_phase=phase), jnp.float64)


def test_noise_is_reproducible_from_its_key_and_differs_across_keys():
    ts = jnp.linspace(0.0, 50.0, 101)
    a, b, c = (jax.vmap(d)(ts) for d in (_noise(1), _noise(1), _noise(2)))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-2


@pytest.mark.slow
def test_noise_variance_matches_std_on_average_over_keys():
    # Random phases make each channel stationary with variance std^2: average over 400 keys at t = 7.
    vals = np.stack([np.asarray(_noise(s)(jnp.asarray(7.0))) for s in range(400)])
    np.testing.assert_allclose(vals.std(axis=0)[:2], [0.3, 0.1], rtol=0.12)
    np.testing.assert_array_equal(vals[:, 2], 0.0)
    assert np.all(np.asarray(_noise(0).noise_freq) <= 2.0)


def test_piecewise_constant_values_at_known_times_and_bound():
    pwc = ((0.3, -0.2, 0.1), (0.0, 0.25, -0.25), (-0.1, 0.0, 0.3))
    d = oj.as_arrays(oj.Disturbance(amp=(0.0,) * 3, pwc=pwc, pwc_interval=0.5), jnp.float64)
    values = np.asarray(pwc)
    for t, j in ((0.0, 0), (0.49, 0), (0.5, 1), (0.99, 1), (1.0, 2), (7.0, 2)):  # the last value is held
        np.testing.assert_array_equal(d(jnp.asarray(t)), values[:, j])
    ts = jnp.linspace(0.0, 3.0, 301)
    assert float(jnp.max(jnp.abs(jax.vmap(d)(ts)))) <= 0.3


def test_empty_piecewise_constant_term_changes_nothing():
    a = oj.as_arrays(oj.Disturbance(), jnp.float64)
    b = oj.as_arrays(oj.Disturbance(pwc=((), (), ()), pwc_interval=0.1), jnp.float64)
    for t in (0.0, 3.3, 40.0):
        np.testing.assert_array_equal(a(jnp.asarray(t)), b(jnp.asarray(t)))


@pytest.mark.slow
def test_piecewise_constant_term_in_config_reaches_the_rollout():
    from omnijax import config as C

    base = {"sim": {"T": 1.0}, "disturbance": {"amp": [0.0, 0.0, 0.0]}}
    push = {"sim": {"T": 1.0}, "disturbance": {"amp": [0.0, 0.0, 0.0], "pwc": [[2.0, 2.0], [0.0, 0.0], [0.0, 0.0]]}}
    (ta, _), (tb, _) = C.from_dict(base).simulate(), C.from_dict(push).simulate()
    # A constant +2 m/s^2 along the body x axis speeds the robot up along it.
    assert float(tb.twist[-1, 0] - ta.twist[-1, 0]) > 0.05
