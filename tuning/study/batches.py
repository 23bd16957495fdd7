"""A grid of G points on the same samples, evaluated in equal blocks: every part's sweep."""

from __future__ import annotations

import jax.tree_util as jtu
import numpy as np

__all__ = ["MAX_BATCH", "sweep"]

MAX_BATCH = 16384  # rollouts per compiled call of a sweep (memory: one Summary each, plus carries)


def sweep(ev, controllers, n: int, start: int = 0, sensing=None) -> dict:
    """`Evaluator.summaries_for` over G controllers (and, where given, G `Sensing`s) on samples
    [start, start + n), in blocks of at most MAX_BATCH rollouts; every block has the same size, so
    the whole sweep compiles once. Returns `flatten_summary` arrays of shape (G, n, ...)."""
    g = int(np.shape(jtu.tree_leaves(controllers)[0])[0])
    block = max(1, min(n, MAX_BATCH // g))
    parts = [ev.summaries_for(controllers, start + k, block, sensing=sensing) for k in range(0, n, block)]
    return {key: np.concatenate([p[key] for p in parts], axis=1)[:, :n] for key in parts[0]}
