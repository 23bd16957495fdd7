"""The batches every `tuning.systems` entry point runs: samples drawn from a system's scenario
distribution, a system checked once on its first sample, a parameter vector's feasibility, and
the sharded batch of per-sample summaries (`tuning.systems` re-exports the public names).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from omnijax.schema import ConfigError
from omnijax.settings import SimSettings
from omnijax.system import System, check, default_theta
from omnijax.system_loop import SystemSummary, cast, simulate
from tuning import cluster
from tuning.mc import start as _start

__all__ = [
    "checked",
    "chunk",
    "constant_sample",
    "draw",
    "feasibility",
    "first_of",
    "last_feasible",
    "sampler",
    "summaries",
]


def draw(sample, n: int, seed: int = 0, start: int = 0):
    """Samples start .. start + n - 1 of sample(key) -> (x0, p), batched (a leading axis n): sample
    i is drawn from `jax.random.fold_in(key(seed), i)`, so it does not depend on n or on chunks."""
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(start, start + n))
    return jax.vmap(sample)(keys)


def first_of(tree):
    """The first sample of a batched tree."""
    return jax.tree_util.tree_map(lambda a: a[0], tree)


def constant_sample(sample, key):
    """sample(key) of a given sample: the check's one sample where the batches are given."""
    return sample


def sampler(system: System, sample):
    """The scenario distribution: the one given, else the system's own (`System.sample`)."""
    sample = system.sample if sample is None else sample
    if not callable(sample):
        raise ConfigError(
            f"system {system.name}: no scenario distribution: give sample(key) -> (x0, p), or System.sample"
        )
    return sample


def checked(system: System, theta, sample, settings: SimSettings, seed: int):
    """theta (default: the params' defaults) cast to the settings' dtype, once `system` has been
    checked on the first sample of `sample` (`omnijax.system.check`: a ConfigError naming the
    function)."""
    if not isinstance(system, System):
        raise ConfigError(f"system must be an omnijax.system.System, got {type(system).__name__}")
    dtype = jnp.dtype(settings.dtype)
    theta = cast(default_theta(system, dtype) if theta is None else theta, dtype)
    x0, p = cast(draw(sample, 1, seed), dtype)
    check(system, theta, first_of(x0), first_of(p), dtype)
    m = feasibility(system, theta)
    if m is not None and not np.all(m >= 0):
        k = int(np.argmin(m))
        raise ConfigError(
            f"system {system.name}: theta is not feasible: feasible(theta)[{k}] = {m[k]:.6g} < 0 "
            f"(theta = { {n: np.asarray(v).tolist() for n, v in theta.items()} })"
        )
    return theta


def feasibility(system: System, theta) -> np.ndarray | None:
    """`System.feasible`'s margins at theta, flattened (>= 0: admissible); None without one."""
    if system.feasible is None:
        return None
    return np.atleast_1d(np.asarray(system.feasible(theta), np.float64)).ravel()


def last_feasible(system: System, start: np.ndarray, end: np.ndarray, unravel, iterations: int = 50) -> np.ndarray:
    """end if feasible; else the last feasible point of the segment from the feasible start to end
    (bisection on the fraction of the way)."""

    def ok(s):
        m = feasibility(system, unravel(jnp.asarray(start + s * (end - start))))
        return m is None or bool(np.all(m >= 0))

    s = _start.largest(ok, 0.0, 1.0, iterations)
    return end if s == 1.0 else start + s * (end - start)


def summaries(system, theta, x0, p, settings, delta=0.05) -> SystemSummary:
    """The batch's summaries, the batch sharded over every device of every process (padded to a
    multiple of their number by repeating its last sample, the padding dropped; every process
    passes the same batch and gets the whole result, `tuning.cluster`)."""
    n = jax.tree_util.tree_leaves(x0)[0].shape[0]
    devices = jax.devices()
    pad = -n % len(devices)
    x0, p = jax.tree_util.tree_map(lambda a: np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]), (x0, p))
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    x0, p = cluster.put((x0, p), jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch")))
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    theta = cluster.put(cast(theta, jnp.dtype(settings.dtype)), replicated)
    s = cluster.fetch(_batched(system, settings, delta)(theta, x0, p))
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], s)


@functools.lru_cache(maxsize=32)
def _batched(system: System, settings: SimSettings, delta: float):
    """The jitted batch of summaries, one per (system, settings, delta): chunks compile once."""
    return jax.jit(
        jax.vmap(lambda theta, x0, p: simulate(system, theta, x0, p, settings, False, delta)[1], (None, 0, 0))
    )


def chunk(system: System, theta, sample, start: int, n: int, seed: int, settings: SimSettings) -> SystemSummary:
    """The summaries (NumPy) of samples start .. start + n - 1 of `sample` under a checked theta
    (`checked`): one compiled batch per (system, settings, n), sharded over every device."""
    x0, p = cast(draw(sample, n, seed, start), jnp.dtype(settings.dtype))
    return summaries(system, theta, x0, p, settings)
