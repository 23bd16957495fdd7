"""The three-wheel omnidirectional robot of the seed paper, eqs. (1)-(4).

Notation (Zheng & Jia, Sect. 2): x1 = (x, y, theta) is the pose in the world frame [m, m, rad],
x2 = (v_x, v_y, omega) the twist in the body frame [m/s, m/s, rad/s], tau the three wheel torques
[N m]. The motion is

    x1' = J(theta) x2                                            (1), (3)
    x2' = A x2 + a2 S(x2) + B tau + d(x, t)                        (2), (4)

with A = diag(a1, a1, a3), S(x2) = (omega v_y, -omega v_x, 0) and the coefficients a1, a2, a3, b1, b2
derived from the physical parameters below. The model's errors Delta A, Delta a2, Delta B of the paper
enter by giving the plant and the controller different `RobotParams`.

The functions of the motion take 3-vectors as (3,) arrays or `omnijax.vec3.Vec3`s and return `Vec3`s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax.typing import ArrayLike

from omnijax import vec3
from omnijax.vec3 import Vec3

SQRT3 = 3.0**0.5

INPUT_MATRICES = ("printed", "symmetric")


class RobotParams(NamedTuple):
    """Physical parameters of the robot (Sect. 4 defaults, SI units). All leaves shape=()."""

    Iv: ArrayLike = 11.25  # moment of inertia of the body about its centre [kg m^2]
    Iw: ArrayLike = 0.02108  # moment of inertia of one wheel [kg m^2]
    m: ArrayLike = 9.4  # mass [kg]
    c: ArrayLike = 5.983e-6  # viscous friction factor of a wheel [kg m^2 / s]
    k: ArrayLike = 1.0  # gain factor of a driving wheel [-]
    L: ArrayLike = 0.178  # distance from the centre to a wheel [m]
    r: ArrayLike = 0.0245  # wheel radius [m]


class Coefficients(NamedTuple):
    """The coefficients of eq. (3), with B's inverse precomputed.

    a1, a2, a3, b1, b2: shape=(); A: shape=(3,) (the diagonal of A); B, B_inv: shape=(3, 3). In the
    rollout's time loop A is a `Vec3` and B, B_inv `Vec3`s of rows (`as_components`).
    """

    a1: jnp.ndarray
    a2: jnp.ndarray
    a3: jnp.ndarray
    b1: jnp.ndarray
    b2: jnp.ndarray
    A: jnp.ndarray | Vec3
    B: jnp.ndarray | Vec3
    B_inv: jnp.ndarray | Vec3


def coefficients(params: RobotParams, input_matrix: str = "printed") -> Coefficients:
    """The coefficients a1, a2, a3, b1, b2, A, B of eq. (3) from the physical parameters.

    Args:
      params: physical parameters, every leaf shape=().
      input_matrix: "printed" takes B's first row as the paper prints it, (-b1, -b1, 2 b2);
        "symmetric" takes (-b1, -b1, 2 b1), what a symmetric three-wheel layout gives (see
        docs/decisions.md). In a nominal loop the choice cancels; under model
        mismatch it does not. Static.

    Returns:
      The `Coefficients`, with B_inv = inv(B) computed here so that a rollout inverts B once,
      outside its time loop.
    """
    if input_matrix not in INPUT_MATRICES:
        raise ValueError(f"input_matrix must be one of {INPUT_MATRICES}, got {input_matrix!r}")
    Iv, Iw, m, c, k, L, r = (jnp.asarray(v) for v in params)
    den_t = 3.0 * Iw + 2.0 * m * r**2
    den_r = 3.0 * Iw * L**2 + Iv * r**2
    a1 = -3.0 * c / den_t
    a2 = 2.0 * m * r**2 / den_t
    a3 = -3.0 * c * L**2 / den_r
    b1 = k * r / den_t
    b2 = k * r * L / den_r
    b13 = 2.0 * b2 if input_matrix == "printed" else 2.0 * b1
    zero = jnp.zeros_like(b1)
    B = jnp.stack(
        [
            jnp.stack([-b1, -b1, b13]),
            jnp.stack([SQRT3 * b1, -SQRT3 * b1, zero]),
            jnp.stack([b2, b2, b2]),
        ]
    )
    A = jnp.stack([a1, a1, a3])
    return Coefficients(a1, a2, a3, b1, b2, A, B, jnp.linalg.inv(B))


def rotation(cos_t: jnp.ndarray, sin_t: jnp.ndarray) -> jnp.ndarray:
    """J(theta) of eq. (1) from cos(theta), sin(theta); shape=(3, 3)."""
    one, zero = jnp.ones_like(cos_t), jnp.zeros_like(cos_t)
    return jnp.stack(
        [
            jnp.stack([cos_t, -sin_t, zero]),
            jnp.stack([sin_t, cos_t, zero]),
            jnp.stack([zero, zero, one]),
        ]
    )


def coriolis(x2) -> Vec3:
    """S(x2) = (omega v_y, -omega v_x, 0) of eq. (3)."""
    vx, vy, w = vec3.of(x2)
    return Vec3(w * vy, -w * vx, jnp.zeros_like(w))


def body_to_world(x2, cos_t, sin_t) -> Vec3:
    """J(theta) x2 written out (no 3x3 matrix product in the hot loop)."""
    vx, vy, w = vec3.of(x2)
    return Vec3(cos_t * vx - sin_t * vy, sin_t * vx + cos_t * vy, w)


def world_to_body(v, cos_t, sin_t) -> Vec3:
    """J(theta)^T v written out."""
    v0, v1, v2 = vec3.of(v)
    return Vec3(cos_t * v0 + sin_t * v1, -sin_t * v0 + cos_t * v1, v2)


def acceleration(coef: Coefficients, x2, tau, d) -> Vec3:
    """x2' of eq. (4): A x2 + a2 S(x2) + B tau + d; x2, tau, d and the result are 3-vectors."""
    return coef.A * vec3.of(x2) + coef.a2 * coriolis(x2) + vec3.matvec(coef.B, tau) + d


def as_components(coef: Coefficients) -> Coefficients:
    """The coefficients with A as a `Vec3` and B, B_inv as `Vec3`s of rows, the layout of the
    rollout's time loop (see `omnijax.vec3`); `acceleration` and the controller accept both."""
    return coef._replace(A=vec3.of(coef.A), B=vec3.matrix(coef.B), B_inv=vec3.matrix(coef.B_inv))
