"""A cart-pole under saturated state feedback, written in omnijax's system contract (docs/systems.md).

A pole of mass m and length 2 l on a cart of mass M, on a rail; a force u pushes the cart, and a
constant force w (a wind, a slope, a cable) disturbs it. The angle theta is measured from the
upright, positive when the pole leans towards +x. The law is linear state feedback, the structure
an LQR design gives,

    u = clip(k_x x + k_v v + k_theta theta + k_omega omega, -U_MAX, U_MAX),

with every gain positive (to catch a pole leaning towards +x the cart first moves towards +x, and
so, to come back to x = 0, it first moves away from it). Its constraints: the cart stays on the
rail (|x| < X_MAX) and the pole within ANGLE_MAX of the upright. The defaults are a hand-placed
start, stable on the nominal plant but slow; `omnijax tune` improves on them.

The commands take the system from this file (`--system experiments/systems/cartpole.py:cartpole`,
or a config's `[system]` table, as `experiments/systems/cartpole_*.toml` do). `push` is the world
of `omnijax falsify`: an initial angle and a disturbance force, the other constants nominal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from omnijax.system import Constraint, Param, System

G = 9.81  # [m/s^2]
X_MAX = 0.9  # the rail's half length [m]
ANGLE_MAX = 0.5  # [rad]
U_MAX = 30.0  # the motor's largest force [N]
NOMINAL = {"M": 1.0, "m": 0.1, "l": 0.5, "w": 0.0}  # [kg], [kg], [m], [N]


def dynamics(t, x, u, p):
    """The cart-pole's equations of motion (frictionless; the pole a uniform rod of half length l)."""
    _, velocity, theta, omega = x
    total = p["M"] + p["m"]
    sin, cos = jnp.sin(theta), jnp.cos(theta)
    push = (u + p["w"] + p["m"] * p["l"] * omega**2 * sin) / total
    alpha = (G * sin - cos * push) / (p["l"] * (4.0 / 3.0 - p["m"] * cos**2 / total))
    accel = push - p["m"] * p["l"] * alpha * cos / total
    return jnp.stack([velocity, accel, omega, alpha])


def control(t, y, z, theta, r):
    """Saturated linear state feedback; no state of its own (z = ())."""
    k = jnp.stack([theta["k_x"], theta["k_v"], theta["k_theta"], theta["k_omega"]])
    return jnp.clip(jnp.dot(k, y), -U_MAX, U_MAX), ()


def cost(t, x, u, z, r):
    """Regulation to the upright at x = 0, and a little effort."""
    return x[0] ** 2 + x[2] ** 2 + 1e-3 * u**2


def sample(key):
    """One scenario: the initial state and the world's constants (pole mass and length, a constant
    disturbance force), uniform over the ranges below."""
    k = jax.random.split(key, 5)
    dtype = jnp.zeros(()).dtype  # float64 under 64-bit JAX

    def uniform(key, lo, hi):
        return jax.random.uniform(key, (), dtype, minval=lo, maxval=hi)

    x0 = jnp.stack([uniform(k[0], -0.3, 0.3), jnp.zeros((), dtype), uniform(k[1], -0.25, 0.25), jnp.zeros((), dtype)])
    p = {
        "M": jnp.asarray(NOMINAL["M"], dtype),
        "m": uniform(k[2], 0.05, 0.2),
        "l": uniform(k[3], 0.4, 0.6),
        "w": uniform(k[4], -2.0, 2.0),
    }
    return x0, p


def push(v):
    """The falsifier's world: v = (initial angle [rad], disturbance force [N]), the rest nominal."""
    x0 = jnp.stack([jnp.zeros_like(v[0]), jnp.zeros_like(v[0]), v[0], jnp.zeros_like(v[0])])
    p = {k: jnp.asarray(value, v.dtype) for k, value in NOMINAL.items()} | {"w": v[1]}
    return x0, p


def cartpole(x_max: float = X_MAX, angle_max: float = ANGLE_MAX) -> System:
    """The cart-pole system; x_max and angle_max tighten or loosen its two constraints."""
    return System(
        dynamics=dynamics,
        control=control,
        params={
            "k_x": Param(2.0, 0.0, 100.0),
            "k_v": Param(4.0, 0.0, 100.0),
            "k_theta": Param(40.0, 0.0, 500.0),
            "k_omega": Param(8.0, 0.0, 100.0),
        },
        constraints=[
            Constraint("rail", lambda t, x, z, theta, r: 1.0 - (x[0] / x_max) ** 2),
            Constraint("angle", lambda t, x, z, theta, r: 1.0 - (x[2] / angle_max) ** 2),
        ],
        cost=cost,
        sample=sample,
        name="cartpole",
    )
