"""The paper's robot under its BLF law, written as an `omnijax.system.System`: the contract's first
user, and the check that it can state the flagship (tests/test_system.py runs it against
`omnijax.simulate`).

  x = (pose (3,), twist (3,)); z = d_hat (); u = the wheel torques (3,), saturated;
  p = {"plant": RobotParams, "disturbance": Disturbance} (the true plant and d(t));
  theta = {"ka": (3,), "kb": (3,), "eps": (), "gamma_d": ()}, the gains of (10) and (12);
  constraints: z1 and z2 (the BLFs' barriers: freeze), pose and twist (the state bounds),
  each as `omnijax.constraints`' normalised margins 1 - |value| / bound.

The controller's nominal model, barrier widths, torque limit, reference and initial estimate
d_hat(0) are the designer's, closed over by `robot_system`. Its hooks: `law` (the paper's BLF law,
or the quadratic-Lyapunov and no-adaptation variants of `omnijax.controller`); `ka_max`, the
exact limit on k_a that keeps every start of a box inside the z2 barrier (Theorem 1's
precondition; `tuning.mc.start.ka_limits` computes it from a config's box), which becomes the
system's `feasible`; `sample`, a scenario distribution; `control_period`, the sensing model's
measurement (noise, encoders) as the system's `observe` and its input delay as its `delay`. A
start outside a barrier is a violation at t = 0, as data (z1 and z2 are freezing constraints).
"""

from __future__ import annotations

import jax.numpy as jnp

from omnijax import barrier as _barrier
from omnijax import controller as _controller
from omnijax import reference as _reference
from omnijax import robot as _robot
from omnijax import sensing as _sensing
from omnijax import trig as _trig
from omnijax import vec3
from omnijax.constraints import StateBounds
from omnijax.controller import Controller, Gains
from omnijax.rollout import as_arrays as _cast
from omnijax.system import Constraint, Param, System

__all__ = ["law_outputs", "robot_system", "state_constraints", "theta_of", "tracking_cost", "world_of"]


def theta_of(gains: Gains) -> dict:
    """A `Gains` as the system's theta."""
    return {k: jnp.asarray(getattr(gains, k)) for k in ("ka", "kb", "eps", "gamma_d")}


def world_of(scenario) -> tuple:
    """(x0, p) of an `omnijax.Scenario` (its initial d_hat is the controller's: `robot_system`);
    p["sensing"] its `Sensing`, where it has one."""
    x0 = (jnp.asarray(scenario.initial.pose), jnp.asarray(scenario.initial.twist))
    dtype = x0[0].dtype
    p = {"plant": _cast(scenario.plant, dtype), "disturbance": _cast(scenario.disturbance, dtype)}
    if getattr(scenario, "sensing", None) is not None:
        p["sensing"] = scenario.sensing.as_arrays(dtype)
    return x0, p


def _constraints(k1, k2, bounds: StateBounds) -> tuple[Constraint, ...]:
    """The BLFs' barriers on z1 and z2 (freeze) and the state bounds, as normalised margins."""

    def errors(x, theta, r):
        pose, twist = x
        sin_t, cos_t = _trig.sincos(pose[2])
        return _controller.errors(r, pose, twist, cos_t, sin_t, jnp.asarray(theta["ka"]))

    def margin_of(field, bound):
        return lambda t, x, z, theta, r: vec3.map(
            _barrier.margin, field(x, theta, r), vec3.of(_cast(bound, x[0].dtype))
        ).array()

    return (
        Constraint("z1", margin_of(lambda x, th, r: errors(x, th, r).z1, k1), freeze=True),
        Constraint("z2", margin_of(lambda x, th, r: errors(x, th, r).z2, k2), freeze=True),
        Constraint("pose", margin_of(lambda x, th, r: vec3.of(x[0]), bounds.pose_max)),
        Constraint("twist", margin_of(lambda x, th, r: vec3.of(x[1]), bounds.twist_max)),
    )


def state_constraints(k1, bounds: StateBounds) -> tuple[Constraint, ...]:
    """The constraints any law on the robot is judged by, none freezing: the tracking error inside
    the BLF law's first barrier, |x1 - x1d| < k1 ("z1"), and the pose and twist bounds, as the
    normalised margins of `_constraints` (which adds the BLF law's own z2 barrier and freezes on
    both, its law being undefined beyond them)."""

    def z1(t, x, z, theta, r):
        return vec3.map(_barrier.margin, vec3.of(x[0]) - r.pos, vec3.of(_cast(k1, x[0].dtype))).array()

    blf = _constraints(k1, k1, bounds)
    return (Constraint("z1", z1), blf[2], blf[3])


def tracking_cost(tracking: float = 1.0, effort: float = 1e-3):
    """cost(t, x, u, z, r) = tracking |x1 - x1d|^2 + effort |u|^2, the tuning cost's tracking and
    effort terms (`tuning.tune.cost`'s defaults) for any law on the robot; the contract's tuner adds
    the relaxed log-barrier of every constraint margin."""

    def cost(t, x, u, z, r):
        e = x[0] - r.pos
        return tracking * jnp.sum(e * e) + effort * jnp.sum(u * u)

    return cost


def law_outputs(law_term):
    """outputs(t, x, u, z, theta, r) of a law on the robot (`System.outputs`), at the true state:
    position_error_sq |x1 - x1d|^2 over x and y [m^2], torque_sq |u|^2 [N^2 m^2], torque_peak
    max_i |u_i| [N m], and law_term_sq |tau_term|^2 of the law's own term, law_term(t, x, z, theta,
    r) -> (3,) torques (the BLF law's barrier term, a sliding-mode law's switching term, a PID's
    integral). A sample's time-means give RMS values (sqrt of the mean), its peaks the largest."""

    def outputs(t, x, u, z, theta, r):
        e = x[0][:2] - r.pos[:2]
        term = law_term(t, x, z, theta, r)
        return {"position_error_sq": jnp.sum(e * e), "torque_sq": jnp.sum(u * u),
                "torque_peak": jnp.max(jnp.abs(u)), "law_term_sq": jnp.sum(term * term)}  # fmt: skip

    return outputs


def _blf_term(controller: Controller, input_matrix: str, law: str):
    """law_term(t, x, z, theta, r): the BLF law's barrier-term torque -B^-1 h at the state x."""

    def term(t, x, z, theta, r):
        pose, twist = x
        sin_t, cos_t = _trig.sincos(pose[2])
        c = _cast(controller, pose.dtype)  # the designer's constants in the rollout's dtype
        coef = _robot.coefficients(c.model, input_matrix)
        out = _controller.blf_law(coef, _gains(theta), c.barrier, r, pose, twist, z, cos_t, sin_t, law)
        return out[3].array()

    return term


def _identity(t, x, p):
    return x


def _gains(theta) -> Gains:
    return Gains(theta["ka"], theta["kb"], theta["eps"], theta["gamma_d"])


def _zero_cost(t, x, u, z, r):
    return jnp.zeros((), x[0].dtype)


def _measured(controller: Controller, period: float):
    """observe(t, x, p): the pose and twist the sampled law measures at t (`omnijax.sensing`), or
    the state where the world has no p["sensing"]."""

    def observe(t, x, p):
        if "sensing" not in p:
            return x
        s = p["sensing"]
        k = jnp.round(t / period).astype(jnp.uint32)  # the control period t starts
        model = _robot.RobotParams(*(jnp.asarray(v, t.dtype) for v in controller.model))
        pose, twist = _sensing.measure(s, _sensing.base_key(s), k, x[0], x[1], period, p["plant"], model)
        return pose.array(), twist.array()

    return observe


def _sensing_delay(p):
    """The world's `Sensing` delay in control periods (none without one)."""
    return p["sensing"].delay_periods if "sensing" in p else jnp.zeros((), jnp.int32)


def _ka_limit(ka_max):
    """feasible(theta): (ka_max - k_a) / ka_max per axis (>= 0: inside Theorem 1's limit)."""
    limit = jnp.asarray(ka_max)

    def feasible(theta):
        return (limit.astype(theta["ka"].dtype) - theta["ka"]) / limit.astype(theta["ka"].dtype)

    return feasible


def robot_system(
    controller: Controller = Controller(),
    reference=_reference.FigureEight(),
    bounds: StateBounds = StateBounds(),
    d_hat0: float = 0.2,
    law: str = "blf",
    input_matrix: str = "printed",
    ka_max=None,
    sample=None,
    control_period: float | None = None,
    cost=None,
    outputs: bool = False,
) -> System:
    """The paper's closed loop as a `System` (see the module docstring). ka_max (3,): feasible k_a
    lie in (0, ka_max], the margins (ka_max - k_a) / ka_max; None: no limit. control_period:
    the sampled controller's period [s], where the world carries a `Sensing` (p["sensing"], as
    `world_of` gives it): the law then measures through `omnijax.sensing.measure` (pose and twist
    noise of period k = t / control_period, wheel encoders) and its torque arrives delay_periods
    later (the system's `delay`), as the fast path's. cost: `tracking_cost` (None: zero); outputs:
    report `law_outputs`, the law's term the barrier term -B^-1 h of (10)."""
    reference = _reference.as_reference(reference)

    def dynamics(t, x, u, p):
        pose, twist = x
        sin_t, cos_t = _trig.sincos(pose[2])
        coef = _robot.coefficients(p["plant"], input_matrix)
        dpose = _robot.body_to_world(twist, cos_t, sin_t).array()
        dtwist = _robot.acceleration(coef, twist, u, p["disturbance"](t)).array()
        return dpose, dtwist

    def control(t, y, z, theta, r):
        pose, twist = y
        sin_t, cos_t = _trig.sincos(pose[2])
        c = _cast(controller, pose.dtype)  # the designer's constants in the rollout's dtype
        coef = _robot.coefficients(c.model, input_matrix)
        tau, d_hat_dot, _, _ = _controller.blf_law(coef, _gains(theta), c.barrier, r, pose, twist, z, cos_t, sin_t, law)
        return _controller.saturate(tau, jnp.broadcast_to(jnp.asarray(c.torque_max), (3,))).array(), d_hat_dot

    g = controller.gains
    return System(
        dynamics=dynamics,
        control=control,
        params={
            "ka": Param(g.ka, 0.0),
            "kb": Param(g.kb, 0.0),
            "eps": Param(g.eps, 0.0),
            "gamma_d": Param(g.gamma_d, 0.0),
        },
        constraints=_constraints(controller.barrier.k1, controller.barrier.k2, bounds),
        cost=_zero_cost if cost is None else cost,
        init=lambda theta, y0, r0: jnp.asarray(d_hat0, y0[0].dtype),
        observe=_identity if control_period is None else _measured(controller, control_period),
        reference=lambda t: _reference.evaluate(_cast(reference, t.dtype), t),
        feasible=None if ka_max is None else _ka_limit(ka_max),
        sample=sample,
        delay=None if control_period is None else _sensing_delay,
        outputs=law_outputs(_blf_term(controller, input_matrix, law)) if outputs else None,
        name="paper robot",
    )
