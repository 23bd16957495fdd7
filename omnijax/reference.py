"""Reference trajectories t -> x1d(t) = (x_d, y_d, theta_d), with derivatives by automatic differentiation.

The controller needs x1d, its rate x1d' and its acceleration x1d'' (alpha1 and alpha1' of Sect. 3).
Every reference here is a pytree with a `pose(t)` method for one scalar time; `evaluate` derives the
rest with `jax.jvp`, so a user-supplied reference needs no hand-written derivatives. A reference
depends on time only: under `vmap` over scenarios it stays unbatched, so it is computed once per time
step for the whole batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from jax.typing import ArrayLike

from omnijax.vec3 import Vec3Like


class RefPoint(NamedTuple):
    """The reference at one time: pos = x1d, vel = x1d', acc = x1d''; each shape=(3,)."""

    pos: jnp.ndarray  # [m, m, rad]
    vel: jnp.ndarray  # [m/s, m/s, rad/s]
    acc: jnp.ndarray  # [m/s^2, m/s^2, rad/s^2]


class FigureEight(NamedTuple):
    """x_d = x_amp sin(2 pi t / x_period), y_d = y_amp sin(2 pi t / y_period),
    theta_d = theta_amp cos(2 pi t / theta_period). Defaults are the paper's Sect. 4 reference:
    x_d = 0.75 sin(2 pi t/45), y_d = sin(4 pi t/45), theta_d = (pi/4) cos(pi t/16). Leaves shape=()."""

    x_amp: ArrayLike = 0.75  # [m]
    x_period: ArrayLike = 45.0  # [s]
    y_amp: ArrayLike = 1.0  # [m]
    y_period: ArrayLike = 22.5  # [s]
    theta_amp: ArrayLike = math.pi / 4  # [rad]
    theta_period: ArrayLike = 32.0  # [s]

    def pose(self, t):
        two_pi = 2.0 * math.pi
        return jnp.stack(
            [
                self.x_amp * jnp.sin(two_pi * t / self.x_period),
                self.y_amp * jnp.sin(two_pi * t / self.y_period),
                self.theta_amp * jnp.cos(two_pi * t / self.theta_period),
            ]
        )


class Circle(NamedTuple):
    """A circle of `radius` about (center_x, center_y) run once per `period`, starting at angle
    `phase`; the heading is theta0 + theta_rate t. Leaves shape=()."""

    radius: ArrayLike = 0.5  # [m]
    period: ArrayLike = 30.0  # [s]
    center_x: ArrayLike = 0.0  # [m]
    center_y: ArrayLike = 0.0  # [m]
    phase: ArrayLike = 0.0  # [rad]
    theta0: ArrayLike = 0.0  # [rad]
    theta_rate: ArrayLike = 0.0  # [rad/s]

    def pose(self, t):
        angle = 2.0 * math.pi * t / self.period + self.phase
        return jnp.stack(
            [
                self.center_x + self.radius * jnp.cos(angle),
                self.center_y + self.radius * jnp.sin(angle),
                self.theta0 + self.theta_rate * t,
            ]
        )


class SetPoint(NamedTuple):
    """A constant pose x1d = target, shape=(3,) [m, m, rad]."""

    target: Vec3Like = (0.0, 0.0, 0.0)

    def pose(self, t):
        return jnp.asarray(self.target) + jnp.zeros_like(t)


@jtu.register_pytree_node_class
class Custom:
    """A user-supplied pure function t -> (x_d, y_d, theta_d).

    The function is static (part of the compiled program, compared by identity), so it must be
    pure and traceable by JAX; it has no differentiable parameters. For tunable or batched
    reference parameters, write a NamedTuple with a `pose(t)` method like `Circle`.
    """

    def __init__(self, fn: Callable):
        self.fn = fn

    def pose(self, t):
        return jnp.asarray(self.fn(t))

    def tree_flatten(self):
        return (), self.fn

    @classmethod
    def tree_unflatten(cls, fn, children):
        return cls(fn)

    def __repr__(self):
        return f"Custom({self.fn!r})"


def as_reference(reference):
    """A reference pytree: references pass through, a bare callable is wrapped in `Custom`."""
    if hasattr(reference, "pose"):
        return reference
    if callable(reference):
        return Custom(reference)
    raise TypeError(f"reference must have a pose(t) method or be callable, got {type(reference)}")


def evaluate(reference, t: jnp.ndarray) -> RefPoint:
    """x1d(t), x1d'(t), x1d''(t) for one scalar time t, by forward-mode autodiff of `reference.pose`."""
    one = jnp.ones_like(t)

    def pos_vel(s):
        return jax.jvp(reference.pose, (s,), (one,))

    (pos, vel), (_, acc) = jax.jvp(pos_vel, (t,), (one,))
    return RefPoint(pos, vel, acc)


def on_grid(reference, ts: ArrayLike) -> RefPoint:
    """`evaluate` at every time of `ts`, shape=(n,); each field of the result shape=(n, 3)."""
    reference = as_reference(reference)
    return jax.vmap(lambda t: evaluate(reference, t))(jnp.asarray(ts))
