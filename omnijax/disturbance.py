"""Disturbance models d(t) on the three channels of eq. (4) [m/s^2, m/s^2, rad/s^2].

One pytree covers every family so that any of its numbers can be sampled or differentiated:

    d(t) = bias + amp * cos(freq * t + phase)                      (the paper's 0.05 cos(t/50) is one)
         + step_size * [t >= step_time]                            (a step)
         + sum_j noise_amp[:, j] * cos(noise_freq[:, j] t + noise_phase[:, j])   (band-limited noise)
         + pwc[:, j]  for  j = min(floor(t / pwc_interval), M - 1)     (piecewise constant, M >= 0)

The band-limited noise is a random-phase Fourier sum drawn from an explicit PRNG key
(`band_limited_noise`): a smooth function of time, so that every integrator stage sees the same
realisation and the fixed-step solvers keep their order. The step is a discontinuity: its gradient
with respect to `step_time` is zero.

The piecewise-constant waveform is a bounded basis for adversarial disturbances (`tuning.falsify`):
M values per channel, each held for `pwc_interval` seconds, the last one held from (M - 1)
pwc_interval on; |d_i(t)| <= max_j |pwc[i, j]| for that term. M = 0 (the default) adds nothing.
Its gradient with respect to the values is exact; with respect to `pwc_interval` it is zero.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jax.typing import ArrayLike

from omnijax import trig as _trig
from omnijax.vec3 import Vec3, Vec3Like

_ZERO3 = (0.0, 0.0, 0.0)


class Disturbance(NamedTuple):
    """Parameters of d(t). Shapes: bias, amp, freq, phase, step_size (3,); step_time ();
    noise_amp, noise_freq, noise_phase (3, K) with K >= 0 terms; pwc (3, M) with M >= 0 intervals of
    pwc_interval () [s] each."""

    bias: Vec3Like = _ZERO3  # [m/s^2, m/s^2, rad/s^2]
    amp: Vec3Like = (0.05, 0.05, 0.05)  # same units as bias
    freq: Vec3Like = (0.02, 0.02, 0.02)  # [rad/s]; the paper's cos(t/50)
    phase: Vec3Like = _ZERO3  # [rad]
    step_time: ArrayLike = 0.0  # [s]
    step_size: Vec3Like = _ZERO3  # same units as bias
    noise_amp: Vec3Like = ((), (), ())
    noise_freq: Vec3Like = ((), (), ())  # [rad/s]
    noise_phase: Vec3Like = ((), (), ())  # [rad]
    pwc: Vec3Like = ((), (), ())  # same units as bias
    pwc_interval: ArrayLike = 1.0  # [s]

    def __call__(self, t: jnp.ndarray) -> jnp.ndarray:
        """d(t), shape=(3,), for one scalar time t."""
        return self.components(t).array()

    def components(self, t: jnp.ndarray) -> Vec3:
        """d(t) for one scalar time t as a `Vec3`, one component per channel.

        Each channel is computed on its own row of the coefficients, so that the rollout can hold
        them as `Vec3`s (`omnijax.vec3.split`) and never slice a batched array inside its loop.
        """
        return Vec3(*(self._channel(i, t) for i in range(3)))

    def _channel(self, i: int, t):
        d = self.bias[i] + self.amp[i] * _trig.cos(self.freq[i] * t + self.phase[i])
        d = d + jnp.where(t >= self.step_time, self.step_size[i], jnp.zeros_like(self.step_size[i]))
        if np.shape(self.noise_amp[i])[-1]:  # static: K = 0 adds nothing
            d = d + jnp.sum(self.noise_amp[i] * _trig.cos(self.noise_freq[i] * t + self.noise_phase[i]))
        m = np.shape(self.pwc[i])[-1]  # static: M = 0 adds nothing (and indexes nothing)
        if m:
            # The clip keeps t < 0 and t past the last interval on the first and the last value.
            j = jnp.clip(jnp.floor(t / self.pwc_interval), 0, m - 1).astype(jnp.int32)
            d = d + self.pwc[i][j]
        return d


class NoiseSpec(NamedTuple):
    """How a config asks for band-limited noise (`band_limited_noise`): its std per channel (3,)
    [m/s^2, m/s^2, rad/s^2], cutoff [rad/s], number of terms K (0: none) and the seed of its key."""

    noise_std: tuple = _ZERO3
    noise_cutoff: float = 1.0
    noise_terms: int = 0
    noise_seed: int = 0


def band_limited_noise(key, std: ArrayLike, cutoff: ArrayLike, n_terms: int, dtype=None):
    """Fourier coefficients of a stationary band-limited random disturbance.

    Each channel i is sum_j a_i cos(w_ij t + phi_ij) with w_ij ~ U(0, cutoff), phi_ij ~ U(0, 2 pi)
    and a_i = std_i sqrt(2 / n_terms), so that its variance is std_i^2.

    Args:
      key: a `jax.random` key; the same key gives the same realisation.
      std: standard deviation per channel, shape=(3,) [m/s^2, m/s^2, rad/s^2].
      cutoff: highest angular frequency [rad/s], > 0.
      n_terms: number of Fourier terms K (static).
      dtype: floating dtype of the result (default: that of `std`).

    Returns:
      (noise_amp, noise_freq, noise_phase), each shape=(3, K), for `Disturbance`.
    """
    std = jnp.asarray(std, dtype=dtype)
    dtype = std.dtype if jnp.issubdtype(std.dtype, jnp.floating) else jnp.result_type(float)
    std = std.astype(dtype)
    k_freq, k_phase = jr.split(key)
    freq = jr.uniform(k_freq, (3, n_terms), dtype=dtype, minval=0.0, maxval=cutoff)
    phase = jr.uniform(k_phase, (3, n_terms), dtype=dtype, minval=0.0, maxval=2.0 * math.pi)
    amp = jnp.broadcast_to((std * math.sqrt(2.0 / max(n_terms, 1)))[:, None], (3, n_terms))
    return amp, freq, phase
