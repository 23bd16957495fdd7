"""Two classic laws on the paper's robot, a PID and a sliding-mode law, written only with the public
system contract (`omnijax.system`): the alternatives the paper's introduction names, to be tuned,
certified and falsified by the same tools as the BLF law (docs/laws.md).

Each is the paper's robot of `omnijax.robot_system.robot_system` (its plant, sensing, delay and
sampling) with its control law, parameters and controller state replaced (`dataclasses.replace`,
as a user outside the project would do it), and the constraints every law is judged by
(`omnijax.robot_system.state_constraints`: the tracking error inside the BLF law's barrier
|z1| < k1, and the pose and twist bounds; counted, never freezing, as these laws are defined
everywhere).

Model knowledge: the BLF law's. Both are computed-torque laws: they ask for a world-frame
acceleration a (3,) of the pose and command the torque that gives it on the controller's nominal
model (the kinematics J(theta), the nominal A, a2 and B^-1), with the reference's velocity and
acceleration as feedforward,

    tau = B^-1 ( J^T (a - Jdot x2) - A x2 - a2 S(x2) ),   Jdot x2 = omega (-s vx - c vy, c vx - s vy, 0),

saturated per wheel at the controller's torque_max. Neither estimates the disturbance (the BLF
law's d_hat): the PID's integral rejects its constant part, the sliding-mode law's switching term
dominates it.

PID (`pid_system`), in the world frame, on the pose error e = x1 - x1d, with the derivative on the
measurement (e' = J x2 - x1d' from the measured twist: no derivative of a noisy pose) and the
integral as the controller's state q (3,), in acceleration units:

    a  = x1d'' - kp e - kd e' - q
    q' = ki e - J B (tau_sat - tau) / T_t        back-calculation anti-windup, T_t = tracking_time

J B (tau_sat - tau) is the acceleration the saturation took away (a_sat - a on the nominal model);
tracking_time = None turns the anti-windup off (q' = ki e). With the robot held still and the
torque saturated, q then grows as ki e t, while with it |q_i| stays below
ki_i |e_i| T_t + |c_i| + A_i (c = x1d'' - kp e - kd e', A_i the largest |(J B tau)_i| over the
torque box; `windup_bound`).

Sliding mode (`smc_system`), on the surface s = e' + lam e:

    a = x1d'' - lam e' - k s - eta tanh(s / phi)

eta the switching gain, phi the boundary layer (the designer's, fixed: tanh makes the torque smooth
in the state, so it does not chatter at the integrator's step and has a gradient); no controller
state.

The parameters are positive and bounded (`Param`); the defaults are the textbook starts the study
tunes from (docs/laws.md): the PID's three closed-loop poles at -omega, omega = 1.5 rad/s (the BLF
law's k_a): kd = 3 omega, kp = 3 omega^2, ki = omega^3; the sliding surface at lam = 1.5 (k_a), the
reaching gain k = 2 (the BLF law's k_b), the switching gain eta = 0.5 m/s^2 (the study's
disturbance bound: a bias of 0.2 plus an amplitude of 0.3 per axis).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from omnijax import reference as _reference
from omnijax import robot, vec3
from omnijax.constraints import StateBounds
from omnijax.controller import Controller, saturate
from omnijax.robot_system import law_outputs, robot_system, state_constraints
from omnijax.rollout import as_arrays
from omnijax.system import Param, System

__all__ = ["PID_DEFAULTS", "SMC_DEFAULTS", "computed_torque", "pid_system", "smc_system", "windup_bound"]

_OMEGA = 1.5
PID_DEFAULTS = {"kp": 3 * _OMEGA**2, "ki": _OMEGA**3, "kd": 3 * _OMEGA}
SMC_DEFAULTS = {"lam": 1.5, "k": 2.0, "eta": 0.5}
# Upper bounds: beyond them the 50 Hz sampled loop is unstable or the torque saturates everywhere.
_PID_UPPER = {"kp": 100.0, "ki": 200.0, "kd": 40.0}
_SMC_UPPER = {"lam": 20.0, "k": 40.0, "eta": 20.0}


def _rates(pose, twist, r):
    """cos, sin of the heading, the pose error e, its rate e' = J x2 - x1d' and Jdot x2."""
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    e = vec3.of(pose) - vec3.of(r.pos)
    e_dot = robot.body_to_world(twist, c, s) - vec3.of(r.vel)
    vx, vy, w = vec3.of(twist)
    jdot_x2 = vec3.Vec3(w * (-s * vx - c * vy), w * (c * vx - s * vy), jnp.zeros_like(w))
    return c, s, e, e_dot, jdot_x2


def computed_torque(coef: robot.Coefficients, a, twist, jdot_x2, c, s) -> vec3.Vec3:
    """The torque whose pose acceleration on the nominal model is a (world frame):
    B^-1 (J^T (a - Jdot x2) - A x2 - a2 S(x2))."""
    x2_dot = robot.world_to_body(vec3.of(a) - jdot_x2, c, s)
    return vec3.matvec(coef.B_inv, x2_dot - coef.A * vec3.of(twist) - coef.a2 * robot.coriolis(twist))


def _nominal(controller: Controller, input_matrix: str, dtype):
    """The controller's nominal coefficients (`robot.as_components`) and torque limit (3,), in the
    rollout's dtype."""
    c = as_arrays(controller, dtype)
    coef = robot.as_components(robot.coefficients(c.model, input_matrix))
    return coef, jnp.broadcast_to(jnp.asarray(c.torque_max), (3,))


def _base(controller, reference, bounds, input_matrix, sample, control_period, cost, name, control, params, init,
          term=None):  # fmt: skip
    base = robot_system(controller, reference, bounds, input_matrix=input_matrix, sample=sample,
                        control_period=control_period, cost=cost)  # fmt: skip
    return dataclasses.replace(
        base,
        control=control,
        params=params,
        init=init,
        constraints=state_constraints(controller.barrier.k1, bounds),
        feasible=None,
        outputs=None if term is None else law_outputs(term),
        name=name,
    )


def _params(defaults: dict, upper: dict, given: dict | None) -> dict:
    values = {**defaults, **(given or {})}
    unknown = sorted(set(values) - set(defaults))
    if unknown:
        raise ValueError(f"unknown gain {unknown[0]!r}: the gains are {sorted(defaults)}")
    return {k: Param(np.broadcast_to(np.asarray(v, float), (3,)).copy(), 0.0, upper[k]) for k, v in values.items()}


def pid_system(
    controller: Controller = Controller(),
    reference=_reference.FigureEight(),
    bounds: StateBounds = StateBounds(),
    gains: dict | None = None,
    tracking_time: float | None = 1.0,
    input_matrix: str = "printed",
    sample=None,
    control_period: float | None = None,
    cost=None,
    outputs: bool = False,
) -> System:
    """The PID law of the module docstring on the paper's robot. theta = {"kp", "ki", "kd"}, each
    (3,) (defaults `PID_DEFAULTS`, or `gains`); z = q (3,), zero at t = 0; tracking_time: T_t [s]
    of the back-calculation, None for no anti-windup. controller: the nominal model, the torque
    limit and (its barrier's k1) the tracking-error constraint; its gains are the BLF law's and
    unused. cost: the running cost (`robot_system.tracking_cost`; None: zero). outputs: report
    `robot_system.law_outputs`, the law's term being the integral's torque B^-1 J^T (-q). The rest
    as `robot_system`."""
    if tracking_time is not None and not (np.isfinite(tracking_time) and tracking_time > 0):
        raise ValueError(f"tracking_time = {tracking_time!r} must be a positive number of seconds, or None")

    def control(t, y, z, theta, r):
        pose, twist = y
        coef, torque_max = _nominal(controller, input_matrix, t.dtype)
        c, s, e, e_dot, jdot_x2 = _rates(pose, twist, r)
        q = vec3.of(z)
        kp, ki, kd = (vec3.of(theta[k]) for k in ("kp", "ki", "kd"))
        a = vec3.of(r.acc) - kp * e - kd * e_dot - q
        tau = computed_torque(coef, a, twist, jdot_x2, c, s)
        tau_sat = saturate(tau, torque_max)
        q_dot = ki * e
        if tracking_time is not None:
            lost = robot.body_to_world(vec3.matvec(coef.B, tau_sat - tau), c, s)
            q_dot = q_dot - lost * (1.0 / tracking_time)
        return tau_sat.array(), q_dot.array()

    def integral(t, x, z, theta, r):
        coef, _ = _nominal(controller, input_matrix, t.dtype)
        c, s = jnp.cos(x[0][2]), jnp.sin(x[0][2])
        return vec3.matvec(coef.B_inv, robot.world_to_body(-vec3.of(z), c, s)).array()

    return _base(controller, reference, bounds, input_matrix, sample, control_period, cost, "PID", control,
                 _params(PID_DEFAULTS, _PID_UPPER, gains), lambda theta, y0, r0: jnp.zeros((3,), y0[0].dtype),
                 integral if outputs else None)  # fmt: skip


def smc_system(
    controller: Controller = Controller(),
    reference=_reference.FigureEight(),
    bounds: StateBounds = StateBounds(),
    gains: dict | None = None,
    boundary_layer=0.1,
    input_matrix: str = "printed",
    sample=None,
    control_period: float | None = None,
    cost=None,
    outputs: bool = False,
) -> System:
    """The sliding-mode law of the module docstring on the paper's robot. theta = {"lam", "k",
    "eta"}, each (3,) (defaults `SMC_DEFAULTS`, or `gains`); boundary_layer: phi (a number or
    (3,), > 0) [m/s, m/s, rad/s]; no controller state. outputs: the law's term is the switching
    torque B^-1 J^T (-eta tanh(s / phi)). The rest as `pid_system`."""
    phi = np.broadcast_to(np.asarray(boundary_layer, float), (3,))
    if not (np.all(np.isfinite(phi)) and np.all(phi > 0)):
        raise ValueError(f"boundary_layer = {boundary_layer!r} must be positive and finite")

    def switching(c, s, e, e_dot, theta, dtype):
        """The surface s and the switching acceleration eta tanh(s / phi)."""
        surface = e_dot + vec3.of(theta["lam"]) * e
        return surface, vec3.of(theta["eta"]) * vec3.map(jnp.tanh, surface * (1.0 / jnp.asarray(phi, dtype)))

    def control(t, y, z, theta, r):
        pose, twist = y
        coef, torque_max = _nominal(controller, input_matrix, t.dtype)
        c, s, e, e_dot, jdot_x2 = _rates(pose, twist, r)
        surface, switch = switching(c, s, e, e_dot, theta, t.dtype)
        a = vec3.of(r.acc) - vec3.of(theta["lam"]) * e_dot - vec3.of(theta["k"]) * surface - switch
        return saturate(computed_torque(coef, a, twist, jdot_x2, c, s), torque_max).array(), ()

    def switching_torque(t, x, z, theta, r):
        coef, _ = _nominal(controller, input_matrix, t.dtype)
        c, s, e, e_dot, _ = _rates(x[0], x[1], r)
        return vec3.matvec(coef.B_inv, robot.world_to_body(-switching(c, s, e, e_dot, theta, t.dtype)[1], c, s)).array()

    return _base(controller, reference, bounds, input_matrix, sample, control_period, cost, "sliding mode", control,
                 _params(SMC_DEFAULTS, _SMC_UPPER, gains), lambda theta, y0, r0: (),
                 switching_torque if outputs else None)  # fmt: skip


def windup_bound(controller: Controller, theta: dict, e, c, tracking_time: float, input_matrix: str = "printed"):
    """The bound (3,) on the PID's |q_i| of a held robot (twist zero, heading 0) whose torque
    saturates: ki_i |e_i| T_t + |c_i| + A_i, A_i = sum_j |(B)_ij| torque_max_j the largest
    acceleration the torque box gives axis i (module docstring)."""
    B = np.asarray(robot.coefficients(controller.model, input_matrix).B)
    box = np.abs(B) @ np.broadcast_to(np.asarray(controller.torque_max, float), (3,))
    return np.asarray(theta["ki"]) * np.abs(e) * tracking_time + np.abs(c) + box
