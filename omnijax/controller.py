"""The adaptive backstepping controller of the seed paper, built on barrier Lyapunov functions.

Notation (Zheng & Jia, Sect. 3; shapes (3,) unless said):
  z1 = x1 - x1d                          pose tracking error [m, m, rad]
  alpha1 = J^T(theta) (x1d' - K_a z1)    virtual control, the twist wanted [m/s, m/s, rad/s]
  z2 = x2 - alpha1                       twist tracking error
  alpha1' = Jdot^T (x1d' - K_a z1) + J^T (x1d'' - K_a z1'),   z1' = J x2 - x1d',  Jdot = omega dJ/dtheta
  h_i                                    cross terms of (10), cancelling those of (8)
  tau = -B^-1 [K_b z2 + A x2 + a2 S(x2) + d_hat tanh(eps z2) + h - alpha1']          (10)
  d_hat' = sum_i z2i tanh(eps z2i) / (k2i^2 - z2i^2) - gamma_d d_hat                (12)

k1, k2 are the barrier widths of (7) and (9): the law is defined for |z1i| < k1i, |z2i| < k2i.
Beyond them it is evaluated at the errors clipped to the barrier (see `omnijax.barrier`), which only
happens in steps the rollout counts as violations.

Two ablations share the code (`LAWS`, chosen by `SimSettings.law`):
  "quadratic"      the same backstepping with the quadratic Lyapunov function V = |z1|^2/2 + |z2|^2/2:
                   h = J^T z1 and d_hat' = sum_i z2i tanh(eps z2i) - gamma_d d_hat (no barrier terms;
                   the constraints are still checked, the law just does not know them);
  "no_adaptation"  the BLF law (10) with d_hat = 0 and no adaptive law (d_hat' = 0).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax.typing import ArrayLike

from omnijax import barrier as _barrier
from omnijax import robot as _robot
from omnijax import vec3
from omnijax.barrier import Barrier
from omnijax.reference import RefPoint
from omnijax.vec3 import Vec3, Vec3Like

_INF3 = (float("inf"),) * 3
LAWS = ("blf", "quadratic", "no_adaptation")


class Gains(NamedTuple):
    """Controller gains (Sect. 4 defaults). ka, kb shape=(3,); eps, gamma_d shape=()."""

    ka: Vec3Like = (1.5, 1.5, 1.5)  # K_a of alpha1 [1/s]
    kb: Vec3Like = (2.0, 2.0, 2.0)  # K_b of (10) [1/s]
    eps: ArrayLike = 3.0  # slope of tanh(eps z2) in (10) and (12) [s/m]
    gamma_d: ArrayLike = 4.0  # leakage of the adaptive law (12) [1/s]


class Controller(NamedTuple):
    """Everything the designer chooses: the nominal model the law inverts, gains, barrier widths and
    the per-wheel torque limit |tau_i| <= torque_max_i (shape=(3,) [N m]; inf: no limit)."""

    model: _robot.RobotParams = _robot.RobotParams()
    gains: Gains = Gains()
    barrier: Barrier = Barrier()
    torque_max: ArrayLike | Vec3Like = _INF3  # a scalar applies to every wheel


class Errors(NamedTuple):
    """The tracking errors of one state at one time; each a `Vec3`."""

    z1: Vec3
    z2: Vec3
    alpha1: Vec3


def errors(ref: RefPoint, x1, x2, cos_t, sin_t, ka) -> Errors:
    """z1, alpha1 and z2 of Sect. 3 for pose x1, twist x2 and cos/sin of theta = x1[2]."""
    z1 = vec3.of(x1) - ref.pos
    alpha1 = _robot.world_to_body(ref.vel - ka * z1, cos_t, sin_t)
    return Errors(z1, x2 - alpha1, alpha1)


def blf_law(
    coef: _robot.Coefficients,
    gains: Gains,
    barrier: Barrier,
    ref: RefPoint,
    x1,
    x2,
    d_hat: jnp.ndarray,
    cos_t: jnp.ndarray,
    sin_t: jnp.ndarray,
    law: str = "blf",
):
    """Torque (10) and adaptive rate (12) for one state (or one of the ablations of `LAWS`).

    Args:
      coef: the controller's nominal `Coefficients` (not the plant's).
      gains, barrier: see `Gains`, `Barrier`.
      ref: the reference at this time.
      x1, x2: pose and twist, 3-vectors ((3,) arrays or `Vec3`s); d_hat: the disturbance-bound
        estimate, shape=().
      cos_t, sin_t: cos and sin of theta = x1[2], shared with the kinematics by the caller.
      law: "blf" | "quadratic" | "no_adaptation" (static; see the module docstring).

    Returns:
      (tau [N m] `Vec3`, d_hat' shape=(), `Errors` of `Vec3`s, tau_h = -B^-1 h [N m] `Vec3`, the part
      of tau that the cross term h of (10) contributes, through which the barrier widths enter the
      torque; for the quadratic law h = J^T z1). The torque is not yet saturated.
    """
    if law not in LAWS:
        raise ValueError(f"sim.law = {law!r} must be one of {LAWS}")
    ka, kb = gains.ka, gains.kb
    x2 = vec3.of(x2)
    e = errors(ref, x1, x2, cos_t, sin_t, ka)
    if law == "quadratic":  # no barrier in the law: the errors as they are
        z1, z2 = e.z1, e.z2
    else:  # clipped copies feed every barrier term: finite even in a step the rollout will reject
        z1 = vec3.map(_barrier.clip_to_barrier, e.z1, barrier.k1)
        z2 = vec3.map(_barrier.clip_to_barrier, e.z2, barrier.k2)

    # alpha1' with Jdot^T w = omega (-s w0 + c w1, -c w0 - s w1, 0) and z1' = J x2 - x1d'.
    w = ref.vel - ka * z1
    omega = x2.z
    jdot_t_w = Vec3(omega * (-sin_t * w.x + cos_t * w.y), omega * (-cos_t * w.x - sin_t * w.y), 0.0 * w.z)
    z1_dot = _robot.body_to_world(x2, cos_t, sin_t) - ref.vel
    alpha1_dot = jdot_t_w + _robot.world_to_body(ref.acc - ka * z1_dot, cos_t, sin_t)

    tanh_z2 = vec3.map(jnp.tanh, gains.eps * z2)
    if law == "quadratic":
        h = _robot.world_to_body(z1, cos_t, sin_t)  # cancels z1^T J z2 of V1'
        d_hat_dot = (z2 * tanh_z2).sum() - gains.gamma_d * d_hat
    else:
        gap1 = vec3.map(_barrier.gap, z1, barrier.k1)
        gap2 = vec3.map(_barrier.gap, z2, barrier.k2)
        # h of (10): h = (k2^2 - z2^2) * J^T (z1 / (k1^2 - z1^2)), componentwise.
        h = gap2 * _robot.world_to_body(z1 / gap1, cos_t, sin_t)
        d_hat_dot = (z2 * tanh_z2 / gap2).sum() - gains.gamma_d * d_hat  # (12)
    if law == "no_adaptation":
        d_hat, d_hat_dot = jnp.zeros_like(d_hat), jnp.zeros_like(d_hat_dot)
    v = kb * z2 + coef.A * x2 + coef.a2 * _robot.coriolis(x2) + d_hat * tanh_z2 + h - alpha1_dot
    return -vec3.matvec(coef.B_inv, v), d_hat_dot, e, -vec3.matvec(coef.B_inv, h)  # tau of (10), ...


def saturate(tau, torque_max) -> Vec3:
    """Per-wheel limit |tau_i| <= torque_max_i; the identity where torque_max is inf."""
    return vec3.map(lambda t, m: jnp.clip(t, -m, m), tau, torque_max)
