"""A derivative-free baseline for the tuner: random search over the same parameterisation.

Each iteration draws `population` candidates theta_best + sigma * N(0, I), scores them and the
incumbent on the same minibatch as the gradient tuner's step of that index, and keeps the best.
It uses the tuner's cost, minibatches and validation set, so that rollouts (and seconds) needed
to reach a validation cost can be compared with gradient descent at the same budget.
"""

from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from tuning.tune.tuner import Tuner


def random_search(tuner: Tuner, budget: int, population: int = 4, sigma: float = 0.2, seed: int = 0) -> dict:
    """Random search with at most `budget` training rollouts; returns the validation curve
    [(rollouts used, validation cost), ...], the best theta and the wall time."""
    rng = np.random.default_rng(seed)
    theta = jnp.asarray(tuner.param.from_gains(tuner.mc.cfg.controller.gains), tuner.dtype)
    val_idx = tuner.val_indices()
    curve = [(0, float(tuner.evaluate(theta, val_idx)[0]))]
    used, it, t0 = 0, 0, time.perf_counter()
    batch = len(tuner.train_indices(0))
    while used + (population + 1) * batch <= budget:
        idx = tuner.train_indices(it)
        cands = [theta] + [
            theta + sigma * jnp.asarray(rng.standard_normal(theta.shape), tuner.dtype) for _ in range(population)
        ]
        losses = [float(tuner.evaluate(c, idx)[0]) for c in cands]
        theta = cands[int(np.argmin(losses))]
        used += (population + 1) * batch
        it += 1
        curve.append((used, float(tuner.evaluate(theta, val_idx)[0])))
    return {"curve": curve, "theta": np.asarray(theta).tolist(), "wall_s": time.perf_counter() - t0, "iterations": it}
