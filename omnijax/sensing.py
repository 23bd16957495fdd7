"""The controller as it runs on a robot: what it measures, and when its torque arrives.

In sampled mode (`SimSettings.mode = "sampled"`) the law runs every control period T_c. With a
`Sensing` in the `Scenario` it sees measured signals instead of the true state:

  pose     x1_m = x1 + n_p                       n_p ~ N(0, diag(pose_noise_std^2)), white at 1/T_c
  twist    x2_m = Q(x2 + n_v)                    n_v ~ N(0, diag(twist_noise_std^2))
  encoder  Q(v) = r_c M_c^-1 (2 pi / (N T_c)) round(M v T_c N / (2 pi r))      (N counts per revolution)
  delay    the torque computed from the measurement at t_k is applied from t_{k+d} (before t_d: zero,
           or with `SimSettings.delay_start = "first_command"` the first command)

M is the wheel kinematics of the three-wheel layout (`wheel_matrix`): wheel i's rolling speed is
r phi_i' = (M x2)_i. An encoder of N counts per revolution, read once a period, counts
round(phi_i' T_c N / (2 pi)) in it; the controller turns the counts back into a twist with its own
model's r_c and M_c (`wheel_speeds`, `twist_of_wheels`), so a plant off the model is also read
through the wrong kinematics. N = inf: no quantisation. The derivative of the rounding is taken as
1 (a straight-through estimator, `quantise`): the gradient through a quantised loop is the smooth
loop's, which is what a tuner needs; the forward values are exactly quantised.

The adaptive law (12) runs on the measured signals too, as a digital controller's would. Margins and
every recorded error stay on the true state: the constraint is physical.

Which sensors there are is static: a field left None is no sensor (nothing is drawn or computed
for it, so `Sensing()` is exactly the true state). Their values -- the noise standard deviations,
the counts (inf: exact), the delay -- are traced: a sweep over them is one vmapped batch. The
delay's largest value, the length of the torque queue, is static (`SimSettings.max_delay_periods`).
Component j of channel c (0: pose, 1: twist) in period k is the standard normal drawn from
`fold_in(fold_in(fold_in(key, k), c), j)` of the sample's own key (`noise`), so a realisation
depends on the seed alone, not on the batch, its chunking or the devices, and a channel's noise is
the same whether or not the other channel is on.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.random as jr
from jax.typing import ArrayLike

from omnijax import robot as _robot
from omnijax import vec3
from omnijax.vec3 import Vec3, Vec3Like

__all__ = ["Measured", "Sensing", "noise", "quantise", "twist_of_wheels", "wheel_matrix", "wheel_speeds"]

STREAM = 0x53454E53
"""Folded into the seed's key before the periods' (`noise`): the sensing noise is a stream of
its own, apart from the band-limited disturbance noise drawn from the same seed in Monte Carlo."""


class Sensing(NamedTuple):
    """The controller's sensors (values traced; None: no such sensor, static). The defaults measure
    the true state exactly and apply the torque at once.

    pose_noise_std (3,) [m, m, rad], twist_noise_std (3,) [m/s, m/s, rad/s] (a scalar: every
    component): std of white measurement noise at the control rate; encoder_counts () [counts per
    wheel revolution], inf: exact; delay_periods (): the input delay d in control periods, an
    integer in [0, SimSettings.max_delay_periods]; seed (): the noise realisation (uint32).
    """

    pose_noise_std: Vec3Like | None = None
    twist_noise_std: Vec3Like | None = None
    encoder_counts: ArrayLike | None = None
    delay_periods: ArrayLike = 0
    seed: ArrayLike = 0

    def as_arrays(self, dtype) -> Sensing:
        """Every value as an array of `dtype` (None kept), the seed as uint32 (a float32 seed would
        lose bits)."""

        def cast(v):
            return None if v is None else jnp.asarray(v, dtype)

        return Sensing(
            cast(self.pose_noise_std),
            cast(self.twist_noise_std),
            cast(self.encoder_counts),
            jnp.asarray(self.delay_periods, dtype),
            jnp.asarray(self.seed, jnp.uint32),
        )


class Measured(NamedTuple):
    """What the controller saw and commanded at its last sample (held over the period); `Vec3`s in
    the time loop, (N+1, 3) arrays in a `Trajectory`. tau_command is the saturated torque it
    computed then, applied delay_periods later."""

    pose: Vec3
    twist: Vec3
    tau_command: Vec3


def wheel_matrix(L) -> jnp.ndarray:
    """M (3, 3): wheel i's rolling speed r phi_i' = (M x2)_i for the body twist x2 = (v_x, v_y, omega).

    The three wheels at 120 degrees roll along (-1/2, sqrt(3)/2), (-1/2, -sqrt(3)/2) and (1, 0) at
    distance L from the centre: the layout whose force map is the symmetric B of eq. (3), whose
    columns are those of M^T (see docs/decisions.md)."""
    one = jnp.ones_like(jnp.asarray(L))
    h = 0.5 * _robot.SQRT3 * one
    rows = ([-0.5 * one, h, L * one], [-0.5 * one, -h, L * one], [one, 0.0 * one, L * one])
    return jnp.stack([jnp.stack(row) for row in rows])


def wheel_speeds(x2, L, r) -> Vec3:
    """phi' [rad/s] of the three wheels for the body twist x2."""
    return vec3.matvec(wheel_matrix(L), x2) / r


def twist_of_wheels(phi_dot, L, r) -> Vec3:
    """The body twist of wheel speeds phi' [rad/s]: x2 = r M^-1 phi', M^-1 in closed form
    ((-1/3, -1/3, 2/3), (1/sqrt3, -1/sqrt3, 0), (1, 1, 1) / (3 L))."""
    p0, p1, p2 = vec3.of(phi_dot)
    s = 1.0 / _robot.SQRT3
    return Vec3(r * (2.0 * p2 - p0 - p1) / 3.0, r * s * (p0 - p1), r * (p0 + p1 + p2) / (3.0 * L))


@jax.custom_jvp
def quantise(x):
    """round(x) with derivative 1: exact values forward, the straight-through gradient backward."""
    return jnp.round(x)


@quantise.defjvp
def _quantise_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return jnp.round(x), dx


def encoder_twist(x2, counts, period, plant: _robot.RobotParams, model: _robot.RobotParams) -> Vec3:
    """The twist the controller reads from encoders of `counts` per revolution over one `period`:
    the true wheel speeds (plant's L, r) counted, and the counts turned back with the model's."""
    finite = jnp.isfinite(counts)
    per_count = 2.0 * math.pi / (jnp.where(finite, counts, 1.0) * period)  # wheel speed of one count
    n = vec3.map(quantise, wheel_speeds(x2, plant.L, plant.r) / per_count)
    read = twist_of_wheels(n * per_count, model.L, model.r)
    return vec3.map(lambda a, b: jnp.where(finite, a, b), read, vec3.of(x2))


def base_key(sensing: Sensing):
    """The sample's key of the sensing stream (once per rollout, outside the time loop)."""
    return jr.fold_in(jr.PRNGKey(sensing.seed), STREAM)


def noise(key, k, channel: int, dtype) -> Vec3:
    """The standard normal 3-vector of `channel` (0: pose, 1: twist) in control period k.

    Three scalar draws: under `vmap` each is one (N,) array, where one draw of shape (3,) would be
    an (N, 3) array that XLA's CPU backend vectorises poorly (measured: 1.5x slower)."""
    kc = jr.fold_in(jr.fold_in(key, k), channel)
    return Vec3(*(jr.normal(jr.fold_in(kc, j), (), dtype) for j in range(3)))


def measure(sensing: Sensing, key, k, x1, x2, period, plant, model) -> tuple[Vec3, Vec3]:
    """The pose and twist the controller measures at the start of control period k."""
    pose, twist = vec3.of(x1), vec3.of(x2)
    dtype = jnp.result_type(pose.x)
    if sensing.pose_noise_std is not None:
        pose = pose + noise(key, k, 0, dtype) * sensing.pose_noise_std  # a scalar std: every component
    if sensing.twist_noise_std is not None:
        twist = twist + noise(key, k, 1, dtype) * sensing.twist_noise_std
    if sensing.encoder_counts is not None:
        twist = encoder_twist(twist, sensing.encoder_counts, period, plant, model)
    return pose, twist


def delayed(queue: tuple, command: Vec3, delay) -> tuple[Vec3, tuple]:
    """The torque applied now and the queue after this period.

    queue: the commands of the last D periods, newest first (D = `SimSettings.max_delay_periods`,
    zeros before the first); delay: d in [0, D]. The torque applied is the command of d periods ago
    (this period's for d = 0)."""
    applied = command
    for j, q in enumerate(queue, start=1):
        applied = vec3.map(lambda a, b, j=j: jnp.where(delay == j, a, b), q, applied)
    return applied, ((command,) + queue[:-1]) if queue else ()
