"""optax's update under the project's dtype rules.

The test suite runs with `jax_numpy_dtype_promotion = "strict"`, so that the simulator's float32
runs cannot silently mix in float64. optax's Adam computes its bias correction from an int32 step
count and Python floats, which strict promotion refuses; its update runs under standard promotion,
which changes nothing outside strict mode.
"""

from __future__ import annotations

import jax
import optax


def update(optimizer: optax.GradientTransformation, grads, state, params):
    """(updates, new state) of `optimizer.update`, under standard dtype promotion."""
    with jax.numpy_dtype_promotion("standard"):
        return optimizer.update(grads, state, params)
