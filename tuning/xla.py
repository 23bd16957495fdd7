"""XLA's options, set once when a process starts: the `omnijax` command's entry point
(`tuning.cli`) and the test suite (`tests/conftest.py`) call `enable_multi_output_fusion` before
JAX starts its backend. The library reads no environment variable: what it compiles depends on its
static settings alone (`SimSettings.fusion_boundaries`, off by default, pays where this option is
off; docs/decisions.md#xla-options-at-process-start).

A program of its own, or a notebook, does the same in its first cell, before any JAX computation:

    import os
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_backend_extra_options=xla_cpu_use_multi_output_fusion"
    )

Multi-output fusion lets one fusion of XLA's CPU backend compute several outputs that share their
producers, so that each producer of the time step is computed once (`omnijax.fusion` says why
that matters and what it saves).
"""

from __future__ import annotations

import os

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
