import jax
import jax.numpy as jnp
import numpy as np

import omnijax as oj


def test_paper_disturbance():
    d = oj.rollout._as_arrays(oj.Disturbance(), jnp.float64)
    for t in (0.0, 10.0, 40.0):
        np.testing.assert_allclose(d(jnp.asarray(t)), np.full(3, 0.05 * np.cos(t / 50)), rtol=1e-14)


def test_step():
    d = oj.rollout._as_arrays(oj.Disturbance(amp=(0.0,) * 3, step_time=2.0, step_size=(1.0, -2.0, 0.5)), jnp.float64)
    np.testing.assert_array_equal(d(jnp.asarray(1.99)), 0.0)
    np.testing.assert_array_equal(d(jnp.asarray(2.0)), [1.0, -2.0, 0.5])


def _noise(seed, std=(0.3, 0.1, 0.0)):
    amp, freq, phase = oj.band_limited_noise(jax.random.PRNGKey(seed), jnp.asarray(std), 2.0, 64)
    return oj.rollout._as_arrays(
        oj.Disturbance(amp=(0.0,) * 3, noise_amp=amp, noise_freq=freq, noise_phase=phase), jnp.float64
    )


def test_noise_is_reproducible_from_its_key_and_differs_across_keys():
    ts = jnp.linspace(0.0, 50.0, 101)
    a, b, c = (jax.vmap(d)(ts) for d in (_noise(1), _noise(1), _noise(2)))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-2


def test_noise_variance_matches_std_on_average_over_keys():
    # Random phases make each channel stationary with variance std^2: average over 400 keys at t = 7.
    vals = np.stack([np.asarray(_noise(s)(jnp.asarray(7.0))) for s in range(400)])
    np.testing.assert_allclose(vals.std(axis=0)[:2], [0.3, 0.1], rtol=0.12)
    np.testing.assert_array_equal(vals[:, 2], 0.0)
    assert np.all(np.asarray(_noise(0).noise_freq) <= 2.0)
