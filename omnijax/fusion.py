"""Fusion boundaries: a workaround for XLA's CPU fusion, which copies each RK stage into every consumer.

`boundaries(settings)` returns the function (t, tree) -> tree that the rollout places on each vector
field's outputs and on the reference; it changes no value (`tests/test_transforms.py` compares values
and gradients with and without it) and acts only on the CPU backend.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from jax import lax

from omnijax import reference as _reference
from omnijax.settings import SimSettings


def boundaries(settings: SimSettings):
    """The function (t, tree) -> tree that holds `tree` behind a boundary XLA's CPU fusion keeps
    (`SimSettings.fusion_boundaries`; the identity when off or on another backend).

    XLA fuses a cheap elementwise producer into every one of its consumers and recomputes it in
    each. In a vector field whose seven outputs each feed all seven inputs of the next RK stage,
    and whose reverse pass mirrors that, the copies multiply: without boundaries the compiled
    reverse-mode step held 114k HLO lines, took 32 s to compile and ran slower than with them.
    The CPU backend removes `lax.optimization_barrier` before fusion, but keeps a conditional on a
    value it cannot fold: t < inf holds at every grid time, so the other branch never runs.
    Measured by `omnijax bench` (its levers); see the README's Performance section.
    """
    if not settings.fusion_boundaries or jax.default_backend() != "cpu":
        return lambda t, tree: tree

    def boundary(t, tree):
        return lax.cond(t < jnp.inf, lambda v: v, lambda v: jtu.tree_map(jnp.zeros_like, v), tree)

    return boundary


def reference_at(reference, t, boundary):
    """The reference at time t (unbatched: once per stage for the whole batch), held apart from
    the batched fusions so that they read its nine values instead of recomputing them."""
    return boundary(t, _reference.evaluate(reference, t))
