"""How XLA's CPU backend fuses the time step: multi-output fusion, and fusion boundaries where it
is off.

XLA fuses a cheap elementwise producer into every one of its consumers and recomputes it in each.
In a vector field whose seven outputs each feed all seven inputs of the next RK stage, and whose
reverse pass mirrors that, the copies multiply. Two remedies, measured by `python -m benchmarks`:

- **Multi-output fusion**: one fusion computes several outputs that share their producers, so each
  producer is computed once. It is an XLA backend option, read when JAX starts its CPU backend: a
  process sets it when it starts (the command line and the suite do, `tuning.xla`; the README's
  Python example shows the lines for a program of its own), never this library. The forward step of
  the bench's batch: 153 kernels and 2,376 element-ops per sample-step, against 249 and 5,866 with
  boundaries alone.
- **Fusion boundaries** (`boundaries`, `SimSettings.fusion_boundaries = True`), for a CPU backend
  without it: a conditional on a value XLA cannot fold (t < inf holds at every grid time, so the
  other branch never runs) around each vector field's outputs. The CPU backend removes
  `lax.optimization_barrier` before fusion, but keeps a conditional. Without either, the compiled
  reverse-mode step held 114k HLO lines and took 32 s to compile.

Neither changes a value (`tests/test_transforms.py` compares values and gradients). What the
library compiles depends on its static settings only: it reads no environment variable while
tracing, so that the jit cache key holds every choice (docs/decisions.md#xla-options-at-process-start).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from jax import lax

from omnijax import reference as _reference
from omnijax.settings import SimSettings


def boundaries(settings: SimSettings):
    """The function (t, tree) -> tree that holds `tree` behind a boundary XLA's CPU fusion keeps,
    or the identity: `SimSettings.fusion_boundaries` (a static bool, off by default) turns them on.
    They act on the CPU backend only."""
    if not settings.fusion_boundaries or jax.default_backend() != "cpu":
        return lambda t, tree: tree

    def boundary(t, tree):
        return lax.cond(t < jnp.inf, lambda v: v, lambda v: jtu.tree_map(jnp.zeros_like, v), tree)

    return boundary


def reference_at(reference, t, boundary):
    """The reference at time t (unbatched: once per stage for the whole batch), held apart from
    the batched fusions so that they read its nine values instead of recomputing them."""
    return boundary(t, lax.optimization_barrier(_reference.evaluate(reference, t)))
