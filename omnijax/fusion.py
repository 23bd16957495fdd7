"""How XLA's CPU backend fuses the time step: multi-output fusion, and fusion boundaries where it
is off.

XLA fuses a cheap elementwise producer into every one of its consumers and recomputes it in each.
In a vector field whose seven outputs each feed all seven inputs of the next RK stage, and whose
reverse pass mirrors that, the copies multiply. Two remedies, measured by `python -m benchmarks`:

- **Multi-output fusion** (`enable_multi_output_fusion`): one fusion computes several outputs that
  share their producers, so each producer is computed once. It is an XLA backend option, read when
  JAX starts its CPU backend; the command line turns it on, and so can a program before its first
  JAX computation. The forward step of the bench's batch: 153 kernels and 2,376 element-ops per
  sample-step, against 249 and 5,866 with boundaries alone.
- **Fusion boundaries** (`boundaries`), for a CPU backend without it: a conditional on a value XLA
  cannot fold (t < inf holds at every grid time, so the other branch never runs) around each
  vector field's outputs. The CPU backend removes `lax.optimization_barrier` before fusion, but
  keeps a conditional. Without either, the compiled reverse-mode step held 114k HLO lines and took
  32 s to compile.

Neither changes a value (`tests/test_transforms.py` compares values and gradients).
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from jax import lax

from omnijax import reference as _reference
from omnijax.settings import SimSettings

MULTI_OUTPUT_FUSION = "xla_cpu_use_multi_output_fusion"
"""XLA's CPU backend option (an `--xla_backend_extra_options` entry) for multi-output fusion."""


def multi_output_fusion() -> bool:
    """Whether XLA_FLAGS asks the CPU backend for multi-output fusion."""
    return MULTI_OUTPUT_FUSION in os.environ.get("XLA_FLAGS", "")


def enable_multi_output_fusion() -> bool:
    """Ask XLA's CPU backend for multi-output fusion, through XLA_FLAGS. It takes effect only if
    called before JAX starts its backend (the first computation); returns whether the flag is set.
    A program that already passes other `--xla_backend_extra_options` is left alone."""
    flags = os.environ.get("XLA_FLAGS", "")
    if MULTI_OUTPUT_FUSION not in flags and "xla_backend_extra_options" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={MULTI_OUTPUT_FUSION}".strip()
    return multi_output_fusion()


def boundaries(settings: SimSettings):
    """The function (t, tree) -> tree that holds `tree` behind a boundary XLA's CPU fusion keeps,
    or the identity: `SimSettings.fusion_boundaries` True or False forces them on or off; None
    (the default) puts them where they pay, on a CPU backend without multi-output fusion. They act
    on the CPU backend only."""
    on = settings.fusion_boundaries
    if on is None:
        on = not multi_output_fusion()
    if not on or jax.default_backend() != "cpu":
        return lambda t, tree: tree

    def boundary(t, tree):
        return lax.cond(t < jnp.inf, lambda v: v, lambda v: jtu.tree_map(jnp.zeros_like, v), tree)

    return boundary


def reference_at(reference, t, boundary):
    """The reference at time t (unbatched: once per stage for the whole batch), held apart from
    the batched fusions so that they read its nine values instead of recomputing them."""
    return boundary(t, lax.optimization_barrier(_reference.evaluate(reference, t)))
