"""How much memory a batch of rollouts takes, estimated before anything is allocated.

    line = check_chunk(mc, devices)        # ConfigError if one chunk would not fit; else a summary

A Monte Carlo chunk holds, per sample, the scan's carry and the step's temporaries, the sample's
scenario (its band-limited noise: 9 numbers per Fourier term and channel triple; a piecewise-constant
waveform: 3 per interval) and its `Summary`. `sample_bytes` is a linear estimate of that, fitted
from above to XLA's compiled memory analysis of `tuning.mc.evaluator.at_indices` on the CPU (float64:
about 1.8 kB per sample without noise and 142 B more per noise term); `tests/test_memory.py` holds
it above the compiled program's own figure, so the estimate cannot drift below the truth.

The budget of a chunk is half of one device's memory: `bytes_limit` of a GPU's memory statistics,
or on the CPU the machine's physical memory shared by its JAX devices. A chunk that would not fit
is refused, naming `sampling.chunk_size` and the largest that fits -- not shrunk silently, because
the chunk size fixes which samples each chunk file holds, and a resume on another machine must find
the same files.
"""

from __future__ import annotations

import os

import numpy as np

from omnijax.schema import ConfigError
from omnijax.settings import SimSettings

__all__ = ["budget_bytes", "check_chunk", "check_trajectories", "chunk_rows", "sample_bytes", "trajectory_bytes"]

_SAMPLE_WORDS = 256  # carry, step temporaries, outputs: ~225 float64 words measured, rounded up
_NOISE_WORDS = 18  # per Fourier term: ~17.7 measured
_TRAJECTORY_WORDS = 80  # per saved time point: ~40 channels, and the host copy


def _itemsize(settings: SimSettings) -> int:
    return np.dtype(settings.dtype).itemsize


def sample_bytes(settings: SimSettings, noise_terms: int = 0, pwc_intervals: int = 0, dim: int = 0) -> int:
    """Estimated peak bytes of one sample in a batch that keeps only its `Summary`."""
    words = _SAMPLE_WORDS + _NOISE_WORDS * noise_terms + 6 * pwc_intervals + 2 * dim
    return _itemsize(settings) * words


def trajectory_bytes(settings: SimSettings) -> int:
    """Estimated bytes of one saved trajectory (every time point of the horizon)."""
    return _itemsize(settings) * _TRAJECTORY_WORDS * (settings.n_steps + 1)


def budget_bytes(devices=None) -> int:
    """Memory one batch may take on each device: half of what the device (a GPU's `bytes_limit`)
    or, on the CPU, the machine's physical memory divided among the JAX devices holds."""
    import jax

    devices = list(devices if devices is not None else jax.devices())
    stats = devices[0].memory_stats() if devices and hasattr(devices[0], "memory_stats") else None
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"]) // 2
    physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    cpu_devices = sum(d.platform == "cpu" for d in devices) or 1
    return physical // (2 * cpu_devices)


def chunk_rows(n: int, chunk_size: int) -> int:
    """Samples one chunk evaluates: the chunk size, or n when all n fit in one chunk."""
    return min(n, chunk_size)


def _size(b: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if b < 1000 or unit == "TB":
            return f"{b:.3g} {unit}"
        b /= 1000
    raise AssertionError


def _noise_terms(mc) -> int:
    return max(int(np.shape(mc.cfg.scenario.disturbance.noise_amp)[-1]), mc.space.noise_terms)


def check_chunk(mc, devices=None) -> str:
    """ConfigError if one chunk of the Monte Carlo config `mc` would not fit a device's memory
    (`budget_bytes`), naming `sampling.chunk_size`, its estimate and the largest that fits; else a
    one-line summary of the estimate (what `omnijax mc` prints before it starts)."""
    import jax

    devices = list(devices if devices is not None else jax.devices())
    s, settings = mc.sampling, mc.cfg.settings
    per = sample_bytes(settings, _noise_terms(mc), int(np.shape(mc.cfg.scenario.disturbance.pwc)[-1]), mc.space.dim)
    rows = chunk_rows(s.n, s.chunk_size)
    need = -(-rows // len(devices)) * per
    budget = budget_bytes(devices)
    if need > budget:
        fits = max(1, budget // per) * len(devices)
        raise ConfigError(
            f"sampling.chunk_size = {s.chunk_size} needs about {_size(need)} per device ({_size(per)} per sample, "
            f"estimated), more than the {_size(budget)} a chunk may take here (half of a device's memory): "
            f"use chunk_size <= {fits}"
        )
    check_trajectories(settings, min(s.trajectories, s.n), devices, f"sampling.trajectories = {s.trajectories}")
    n_chunks = -(-s.n // s.chunk_size)
    return (
        f"{s.n} samples in {n_chunks} chunk{'s' * (n_chunks > 1)} of {rows}: about {_size(need)} per device "
        f"and chunk (estimated; {_size(budget)} allowed)"
    )


def check_trajectories(settings: SimSettings, count: int, devices=None, field: str = "trajectories") -> None:
    """ConfigError naming `field` if `count` saved trajectories of `settings`' horizon would not fit
    a device's memory (`budget_bytes`)."""
    import jax

    devices = list(devices if devices is not None else jax.devices())
    per = trajectory_bytes(settings)
    need = -(-count // len(devices)) * per
    budget = budget_bytes(devices)
    if count and need > budget:
        what = "1 saved trajectory" if count == 1 else f"{count} saved trajectories"
        raise ConfigError(
            f"{field}: {what} of sim.T / sim.dt = {settings.n_steps} steps need about {_size(need)} per "
            f"device ({_size(per)} each, estimated), more than the {_size(budget)} allowed here: "
            f"save fewer, or shorten sim.T"
        )
