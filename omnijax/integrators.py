"""Fixed-step integrators as higher-order functions (trajax style).

`rk4(field)` and `euler(field)` return `step(t, y, dt, dy0) -> y_next` for a vector field
`field(t, y) -> dy` over any pytree y. The caller passes dy0 = field(t, y), which the rollout has
already evaluated to observe the state at t (it is RK4's first stage), so no evaluation is repeated.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.tree_util as jtu

INTEGRATORS = ("rk4", "euler")


def _axpy(y, a, dy):
    return jtu.tree_map(lambda yi, di: yi + a * di, y, dy)


def euler(field: Callable) -> Callable:
    """Explicit Euler, order 1: y + dt f(t, y)."""

    del field  # The first stage is all Euler needs, and the caller supplies it.

    def step(t, y, dt, dy0):
        return _axpy(y, dt, dy0)

    return step


def rk4(field: Callable) -> Callable:
    """The classical fourth-order Runge-Kutta method."""

    def step(t, y, dt, dy0):
        half = 0.5 * dt
        k2 = field(t + half, _axpy(y, half, dy0))
        k3 = field(t + half, _axpy(y, half, k2))
        k4 = field(t + dt, _axpy(y, dt, k3))
        incr = jtu.tree_map(lambda a, b, c, d: (a + 2.0 * (b + c) + d) / 6.0, dy0, k2, k3, k4)
        return _axpy(y, dt, incr)

    return step


def make(name: str, field: Callable) -> Callable:
    """The step function of integrator `name` ("rk4" or "euler") for `field`."""
    if name == "rk4":
        return rk4(field)
    if name == "euler":
        return euler(field)
    raise ValueError(f"integrator must be one of {INTEGRATORS}, got {name!r}")
