"""The time loop's `lax.scan`, with the two-level checkpointing of `SimSettings.checkpoint`."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from jax import lax

from omnijax.settings import SimSettings

__all__ = ["scan", "segments"]


def segments(n: int) -> tuple[int, int]:
    """(k, s): the two-level checkpointing's k segments of s steps, k s >= n.

    s is the divisor of n nearest √n where it stores few carries (k + s <= 2.5 √n): no step is
    padded. Otherwise (n prime, or 4,501 = 7 x 643) s = ⌈√n⌉ and the last k s - n steps are padding
    that changes nothing (`scan`).
    """
    divisors = [d for d in range(1, math.isqrt(n) + 1) if n % d == 0]
    s = min(divisors + [n // d for d in divisors], key=lambda d: (abs(d - math.sqrt(n)), -d))
    if n // s + s <= 2.5 * math.sqrt(n):
        return n // s, s
    s = math.isqrt(n - 1) + 1
    return -(-n // s), s


def scan(body, carry, xs, settings: SimSettings):
    """`lax.scan(body, carry, xs)`; with `settings.checkpoint`, checkpointed on two levels.

    xs: a pytree of arrays with a common leading axis n. The n steps are scanned as k segments of
    s steps (`segments`, k, s ≈ √n), each segment and each step under `jax.checkpoint`: reverse
    mode stores the k carries between segments, then recomputes one segment at a time storing its
    s carries, O(√n) in all instead of the n of a checkpoint per step. The forward values are the
    same operations in the same order. Padded steps (k s > n) repeat the last input and keep their
    carry (a select), their outputs dropped.
    """
    if not settings.checkpoint:
        return lax.scan(body, carry, xs, unroll=settings.unroll)
    n = jtu.tree_leaves(xs)[0].shape[0]
    k, s = segments(n)
    if k * s == n:
        step = jax.checkpoint(body)
        xs_k = xs
    else:

        @jax.checkpoint
        def step(c, x_valid):
            x, valid = x_valid
            new, y = body(c, x)
            return jtu.tree_map(lambda a, b: jnp.where(valid, a, b), new, c), y

        def pad(a):
            return jnp.concatenate([a, jnp.broadcast_to(a[-1:], (k * s - n,) + a.shape[1:])])

        xs_k = (jtu.tree_map(pad, xs), jnp.arange(k * s) < n)

    @jax.checkpoint
    def segment(c, x):
        return lax.scan(step, c, x, unroll=settings.unroll)

    split = jtu.tree_map(lambda a: a.reshape((k, s) + a.shape[1:]), xs_k)
    carry, ys = lax.scan(segment, carry, split)
    return carry, jtu.tree_map(lambda a: a.reshape((k * s,) + a.shape[2:])[:n], ys)
