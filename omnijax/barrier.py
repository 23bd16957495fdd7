"""The barriers of the BLFs (7) and (9): their widths (`Barrier`), the guarded terms, signed margins.

The barrier Lyapunov function V = (1/2) log(k^2 / (k^2 - z^2)) is defined only for |z| < k: its
derivative carries 1 / (k^2 - z^2), which changes sign at the barrier and is infinite on it. A
continuous-time closed loop never reaches the barrier, but a discrete time step can jump across it,
and one RK stage evaluated there would give inf or NaN -- in the output and, worse, in the gradient of
every sample in a vmapped batch (`jnp.where` evaluates both branches, and 0 * inf = NaN in the
backward pass).

`clip_to_barrier` is the guard: the control law is evaluated at z clipped to
|z| <= (1 - MARGIN_FLOOR) k, so that k^2 - z^2 >= ~2 MARGIN_FLOOR k^2 > 0 and every term and its
derivative stays finite. Inside the barrier up to that floor the clip is the identity and the law is
exactly the paper's; states beyond it are counted as violations by the rollout and never propagated.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from omnijax.vec3 import Vec3Like

# Normalised margin 1 - |z|/k below which barrier terms are evaluated at the clipped error. 1e-6 is
# far below any margin a sane closed loop gets near, and still resolved in float32 (eps ~ 1.2e-7).
MARGIN_FLOOR = 1e-6


class Barrier(NamedTuple):
    """Barrier widths of (7) and (9), shape=(3,) each; the paper's consistent set by default."""

    k1: Vec3Like = (0.6, 0.3, 0.8)  # bounds on |z1| [m, m, rad]
    k2: Vec3Like = (1.2, 1.2, 1.2)  # bounds on |z2| [m/s, m/s, rad/s]


def clip_to_barrier(z: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """z clipped to [-(1 - MARGIN_FLOOR) k, (1 - MARGIN_FLOOR) k]; the identity inside it.

    The gradient with respect to z is 1 inside and 0 outside: finite everywhere.
    """
    bound = (1.0 - MARGIN_FLOOR) * k
    return jnp.clip(z, -bound, bound)


def gap(z: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """k^2 - z^2, written (k - |z|)(k + |z|) to keep its relative accuracy near the barrier.

    Only call it on errors passed through `clip_to_barrier`, where it is >= ~2 MARGIN_FLOOR k^2.
    """
    a = jnp.abs(z)
    return (k - a) * (k + a)


def margin(value: jnp.ndarray, bound: jnp.ndarray) -> jnp.ndarray:
    """Normalised margin 1 - |value| / bound: >= 0 where |value| <= bound, 1 at zero.

    Finite for finite inputs and positive bounds; an infinite bound (no constraint) gives 1.
    """
    return 1.0 - jnp.abs(value) / bound


def relaxed_log_barrier(q: jnp.ndarray, delta: float) -> jnp.ndarray:
    """-log(q) for q >= delta, its C^2 quadratic extension below (Hauser & Saccon 2006).

    The double `where`: log(q) is evaluated only at q >= delta (elsewhere at 1), since `jnp.where`
    differentiates both branches and the gradient of log at q <= 0 is inf or NaN, which 0 * inf in
    the backward pass would turn into a NaN gradient.
    """
    inside = q >= delta
    exact = -jnp.log(jnp.where(inside, q, 1.0))
    extension = -jnp.log(delta) + 0.5 * (((q - 2.0 * delta) / delta) ** 2 - 1.0)
    return jnp.where(inside, exact, extension)
