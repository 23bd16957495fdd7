"""How much memory a batch of rollouts takes, estimated before anything is allocated.

    line = check_chunk(mc, devices)        # ConfigError if one chunk would not fit; else a summary

A Monte Carlo chunk holds, per sample, the scan's carry and the step's temporaries, the sample's
scenario (its band-limited noise: 9 numbers per Fourier term and channel triple; a piecewise-constant
waveform: 3 per interval) and its `Summary`. `sample_bytes` is a linear estimate of that, fitted
from above to XLA's compiled memory analysis of `tuning.mc.evaluator.at_indices` on the CPU (float64:
about 1.8 kB per sample without noise and 142 B more per noise term); `tests/test_memory.py` holds
it above the compiled program's own figure, so the estimate cannot drift below the truth. Saved
trajectories (`trajectory_bytes`: every time point) and the reverse-mode gradients of a falsification
(`gradient_bytes`: the carries reverse mode stores) are checked the same way (`check_rows`).

The budget of a chunk is half of one device's memory: `bytes_limit` of a GPU's memory statistics,
or on the CPU the machine's physical memory shared by its JAX devices. A chunk that would not fit
is refused, naming `sampling.chunk_size` and the largest that fits -- not shrunk silently, because
the chunk size fixes which samples each chunk file holds, and a resume on another machine must find
the same files.
"""

from __future__ import annotations

import os

import numpy as np

from omnijax.rollout import segments
from omnijax.schema import ConfigError
from omnijax.settings import SimSettings

__all__ = [
    "budget_bytes",
    "check_chunk",
    "check_rows",
    "check_trajectories",
    "chunk_rows",
    "gradient_bytes",
    "largest_rows",
    "sample_bytes",
    "sizes",
    "trajectory_bytes",
]

_SAMPLE_WORDS = 256  # carry, step temporaries, outputs: ~225 float64 words measured, rounded up
_NOISE_WORDS = 18  # per Fourier term: ~17.7 measured
_TRAJECTORY_WORDS = 88  # per saved time point: 44 channels (35, and sensing's 9 measured), and the host copy
_GRADIENT_WORDS = 40  # per step of a checkpointed reverse-mode gradient: 29 measured


def _itemsize(settings: SimSettings) -> int:
    return np.dtype(settings.dtype).itemsize


def sample_bytes(settings: SimSettings, noise_terms: int = 0, pwc_intervals: int = 0, dim: int = 0) -> int:
    """Estimated peak bytes of one sample in a batch that keeps only its `Summary` (with a sensing
    delay, the queue of `max_delay_periods` torques in the carry, twice)."""
    words = _SAMPLE_WORDS + _NOISE_WORDS * noise_terms + 6 * pwc_intervals + 2 * dim + 6 * settings.max_delay_periods
    return _itemsize(settings) * words


def trajectory_bytes(settings: SimSettings) -> int:
    """Estimated bytes of one saved trajectory (every time point of the horizon)."""
    return _itemsize(settings) * _TRAJECTORY_WORDS * (settings.n_steps + 1)


def budget_bytes(devices=None) -> int:
    """Memory one batch may take on each device: half of what the device (a GPU's `bytes_limit`)
    or, on the CPU, the machine's physical memory divided among the JAX devices holds. Only this
    process's devices count (the others' are on other hosts, or share this one's memory alike)."""
    import jax

    devices = list(devices if devices is not None else jax.devices())
    devices = [d for d in devices if d.process_index == jax.process_index()] or devices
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


def sizes(mc) -> dict[str, int]:
    """What a sample of the Monte Carlo config `mc` holds besides its carry, as keyword arguments of
    `sample_bytes` and `gradient_bytes`: noise terms (the nominal ones or each sample's own),
    waveform intervals, random components."""
    d = mc.cfg.scenario.disturbance
    return {
        "noise_terms": max(int(np.shape(d.noise_amp)[-1]), mc.space.noise_terms),
        "pwc_intervals": int(np.shape(d.pwc)[-1]),
        "dim": mc.space.dim,
    }


def gradient_bytes(settings: SimSettings, noise_terms: int = 0, pwc_intervals: int = 0, dim: int = 0) -> int:
    """Estimated peak bytes of one sample's reverse-mode gradient (what `omnijax falsify` takes):
    the carries reverse mode stores, above the 29 words per carry that XLA's memory analysis gave
    for 256 samples of 45 s, plus `sample_bytes`. With `settings.checkpoint` (two levels,
    `omnijax.rollout.segments`) that is k + s carries for k segments of s steps, else one per step."""
    n = settings.n_steps + 1
    if settings.checkpoint:
        k, s = segments(n)
        n = k + s
    return _itemsize(settings) * _GRADIENT_WORDS * n + sample_bytes(settings, noise_terms, pwc_intervals, dim)


def largest_rows(per_row: int, devices=None) -> int:
    """The most rows of `per_row` bytes that `check_rows` accepts on `devices`: a whole number per
    device (what a chunk size chosen from the device's memory is)."""
    import jax

    devices = list(devices if devices is not None else jax.devices())
    return max(1, budget_bytes(devices) // per_row) * len(devices)


def check_rows(what: str, rows: int, per_row: int, devices=None, advice: str = "") -> str:
    """ConfigError if `rows` rows of `per_row` bytes, spread over `devices`, exceed a device's
    `budget_bytes`: "<what> needs about X per device (Y per row, estimated), more than the Z ...".
    Else the estimate, as "about X per device (estimated; Z allowed)"."""
    import jax

    devices = list(devices if devices is not None else jax.devices())
    need = -(-rows // len(devices)) * per_row
    budget = budget_bytes(devices)
    if need > budget:
        fits = largest_rows(per_row, devices)
        raise ConfigError(
            f"{what} needs about {_size(need)} per device ({_size(per_row)} each, estimated), more than the "
            f"{_size(budget)} a batch may take here (half of a device's memory): {advice.format(fits=fits)}"
        )
    return f"about {_size(need)} per device (estimated; {_size(budget)} allowed)"


def check_chunk(mc, devices=None) -> str:
    """ConfigError if one chunk of the Monte Carlo config `mc`, or its saved trajectories, would
    not fit a device's memory (`check_rows`), naming the field and the largest value that fits;
    else a one-line summary of the estimate (what `omnijax mc` prints before it starts)."""
    s, settings = mc.sampling, mc.cfg.settings
    per = sample_bytes(settings, **sizes(mc))
    rows = chunk_rows(s.n, s.chunk_size)
    line = check_rows(f"sampling.chunk_size = {s.chunk_size}", rows, per, devices, "use chunk_size <= {fits}")
    check_trajectories(settings, min(s.trajectories, s.n), devices, f"sampling.trajectories = {s.trajectories}")
    n_chunks = -(-s.n // s.chunk_size)
    return f"{s.n} samples in {n_chunks} chunk{'s' * (n_chunks > 1)} of {rows}: {line}"


def check_trajectories(settings: SimSettings, count: int, devices=None, field: str = "trajectories") -> None:
    """ConfigError naming `field` if `count` saved trajectories of `settings`' horizon would not fit
    a device's memory (`check_rows`)."""
    if count:
        what = "1 saved trajectory" if count == 1 else f"{count} saved trajectories"
        what = f"{field}: {what} of sim.T / sim.dt = {settings.n_steps} steps"
        check_rows(what, count, trajectory_bytes(settings), devices, "save fewer, or shorten sim.T")
