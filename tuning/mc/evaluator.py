"""The batched evaluation of a Monte Carlo config: samples by index, vmapped once and sharded.

`at_indices`, `at_draws` and `for_controllers` are the jitted, vmapped forms of
`tuning.mc.sample.rollout`: their traced inputs are a `Problem` and the per-sample indices or
draws, their static ones the `ScenarioSpace`, the `SimSettings` and the seed, so that every
Evaluator of the same config shares one compiled program. `Evaluator` lays a batch out over a
`Mesh` of the devices (the sample axis sharded, the problem replicated) and returns NumPy arrays.
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple, cast

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import omnijax
from tuning import cluster
from tuning.mc import sample as _sample
from tuning.mc.config import MonteCarlo
from tuning.mc.sample import Problem

__all__ = ["Evaluator", "at_draws", "at_indices", "flatten_summary", "for_controllers", "stack_controllers"]


def _dtype(settings):
    return jnp.dtype(settings.dtype)


@functools.partial(jax.jit, static_argnames=("space", "settings", "seed", "save"))
def at_indices(problem: Problem, indices, *, space, settings, seed: int, save: bool = False):
    """Samples `indices` (n,) of (space, seed): (u, x, noise_seed, Summary) batched, or with
    save=True their `Trajectory`s."""

    def one(index):
        u, noise_seed = _sample.draw(seed, index, space.dim, _dtype(settings))
        x = _sample.values(space, u)
        traj, summary = _sample.rollout(problem, space, settings, x, noise_seed, save=save)
        return traj if save else (u, x, noise_seed, summary)

    return jax.vmap(one)(indices)


@functools.partial(jax.jit, static_argnames=("space", "settings"))
def at_draws(problem: Problem, u, noise_seed, *, space, settings):
    """The batched `Summary` of the scenarios of standard normal draws u (n, dim), noise_seed (n,)."""

    def one(u, noise_seed):
        return _sample.rollout(problem, space, settings, _sample.values(space, u), noise_seed)[1]

    return jax.vmap(one)(u, noise_seed)


@functools.partial(jax.jit, static_argnames=("space", "settings", "seed"))
def for_controllers(problem: Problem, controllers, indices, sensing=None, *, space, settings, seed: int):
    """The batched `Summary` of pairs (controllers[i], sample indices[i]) (leading axis n on both),
    with sensing (a `Sensing` of leading axis n) the sensors sensing[i] in place of the problem's."""

    def one(controller, index, sensing):
        u, noise_seed = _sample.draw(seed, index, space.dim, _dtype(settings))
        x = _sample.values(space, u)
        return _sample.rollout(problem, space, settings, x, noise_seed, controller=controller, sensing=sensing)[1]

    return jax.vmap(one)(controllers, indices, sensing)


def flatten_summary(summary) -> dict[str, np.ndarray]:
    """A batched `Summary` as flat NumPy arrays: e.g. `min_margin_z1` (n, 3), `family_violated_pose` (n,)."""
    out = {}
    for name, value in cluster.fetch(summary)._asdict().items():  # NumPy already: a copy-free no-op
        if isinstance(value, tuple) and hasattr(value, "_fields"):
            for fam, v in cast(NamedTuple, value)._asdict().items():
                out[f"{name}_{fam}"] = v
        else:
            out[name] = value
    return out


def stack_controllers(controllers) -> omnijax.Controller:
    """A list of `Controller`s (or of any NamedTuples of numbers, such as `Sensing`s; None fields
    stay None) as one with a leading axis on every leaf (for `summaries_for`)."""

    def as_numpy(tree):  # tuples inside the NamedTuples are values ((3,) gains), not pytree nodes
        if isinstance(tree, tuple) and hasattr(tree, "_fields"):
            return type(tree)(*(as_numpy(v) for v in tree))
        return None if tree is None else np.asarray(tree, float)

    return jtu.tree_map(lambda *xs: np.stack(xs), *(as_numpy(c) for c in controllers))


class Evaluator:
    """The samples of one Monte Carlo config on a `Mesh` of `devices` (default: every device of every
    process, `tuning.cluster`): the sample axis sharded, the `Problem` replicated; every method
    returns NumPy arrays, the same on every process."""

    def __init__(self, mc: MonteCarlo, devices=None):
        self.mc = mc
        self.devices = list(devices if devices is not None else jax.devices())
        self.mesh = Mesh(np.array(self.devices), ("samples",))
        self.sharding = NamedSharding(self.mesh, PartitionSpec("samples"))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())
        self.dtype = jnp.dtype(mc.cfg.settings.dtype)
        self.problem = cluster.put(Problem.of(mc.cfg), self.replicated)
        self.static = dict(space=mc.space, settings=mc.cfg.settings)
        self.gathers_s: list[float] = []  # seconds each `summaries` spent bringing its results to the host(s)
        self.chunk_s: list[float] = []  # seconds of each chunk (`tuning.mc.runner` records them)

    def padded(self, size: int) -> int:
        """`size` rounded up to a multiple of the device count (every device gets equal work)."""
        k = len(self.devices)
        return -(-size // k) * k

    def put(self, a):
        """`a` (leading axis a multiple of the device count) with its leading axis sharded."""
        return cluster.put(a, self.sharding)

    def indices(self, start: int, size: int) -> np.ndarray:
        """Sample indices [start, start + size), padded to `padded(size)` by repeating the last (so
        that no index passes start + size - 1, which may be the largest int32)."""
        idx = np.minimum(np.arange(start, start + self.padded(size), dtype=np.int64), start + size - 1)
        return idx.astype(np.int32)

    def summaries(self, start: int, size: int) -> dict[str, np.ndarray]:
        """Per-sample outcomes of samples [start, start + size): index, u, x, noise_seed, Summary."""
        idx = self.indices(start, size)
        batch = jax.block_until_ready(
            at_indices(self.problem, self.put(idx), seed=self.mc.sampling.seed, **self.static)
        )
        t0 = time.perf_counter()
        u, x, noise_seed, summary = cluster.fetch(batch)
        out = {"index": idx, "u": u, "x": x, "noise_seed": noise_seed, **flatten_summary(summary)}
        self.gathers_s.append(time.perf_counter() - t0)
        return {k: v[:size] for k, v in out.items()}

    def summaries_for(self, controllers, start: int, size: int, sensing=None) -> dict[str, np.ndarray]:
        """Per-sample outcomes of G controllers on the same samples [start, start + size).

        controllers: a `Controller` whose leaves have a leading axis G (`stack_controllers`); gains,
        barrier widths, torque limits and the nominal model are all traced, so a sweep over any of
        them is one compiled program. sensing: None, or a `Sensing` of leading axis G (stacked the
        same way), the sensors of each of the G points (noise, counts and delay are traced too; the
        delay at most the config's `SimSettings.max_delay_periods`). The G * size rollouts are one
        flattened batch, evaluated in blocks of `[sampling] chunk_size` rows (one compiled shape, the
        last block padded), each sharded like `summaries`. Returns `flatten_summary` arrays of shape
        (G, size, ...).
        """
        controllers = omnijax.as_arrays(controllers, self.dtype)
        sensing = None if sensing is None else omnijax.as_arrays(sensing, self.dtype)
        g = int(jtu.tree_leaves(controllers)[0].shape[0])
        total = g * size
        block = self.padded(min(total, self.mc.sampling.chunk_size))
        parts = []
        for lo in range(0, total, block):
            rows = np.minimum(np.arange(lo, lo + block), total - 1)  # the last block repeats its last row
            which, index = rows // size, (start + rows % size).astype(np.int32)
            flat, flat_sensing = jtu.tree_map(lambda a, w=which: self.put(np.asarray(a)[w]), (controllers, sensing))
            summary = for_controllers(
                self.problem, flat, self.put(index), flat_sensing, seed=self.mc.sampling.seed, **self.static
            )
            parts.append(flatten_summary(summary))
        out = {k: np.concatenate([p[k] for p in parts])[:total] for k in parts[0]}
        return {k: v.reshape((g, size) + v.shape[1:]) for k, v in out.items()}

    def summaries_at(self, u, noise_seed):
        """`Summary` (NumPy, batched) of the scenarios given by standard normal draws u (n, dim)
        and noise seeds (n,): what an importance sampler evaluates."""
        u = np.asarray(u, self.dtype)
        size = len(u)
        n = self.padded(size)

        def pad(a):
            return np.concatenate([a, np.repeat(a[-1:], n - size, axis=0)])

        seeds = pad(np.asarray(noise_seed, np.int32))
        summary = at_draws(self.problem, self.put(pad(u)), self.put(seeds), **self.static)
        return jtu.tree_map(lambda a: a[:size], cluster.fetch(summary))

    def trajectories(self, indices) -> omnijax.Trajectory:
        """Full trajectories of the given samples (a small subset: memory grows with the horizon)."""
        indices = np.asarray(indices, dtype=np.int32)
        n = self.padded(len(indices))
        fill = indices[-1] if len(indices) else 0
        idx = np.concatenate([indices, np.full(n - len(indices), fill, np.int32)])
        traj = at_indices(self.problem, self.put(idx), seed=self.mc.sampling.seed, save=True, **self.static)
        return jtu.tree_map(lambda a: a[: len(indices)], cluster.fetch(traj))
