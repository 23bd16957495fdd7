"""The classic laws of `omnijax.classic` (PID, sliding mode) against a NumPy statement of their own,
their anti-windup and boundary layer on cases with known answers, and their gradients."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import classic
from omnijax import robot_system as rs
from omnijax.controller import Controller
from omnijax.reference import RefPoint
from omnijax.robot import RobotParams
from omnijax.scenario import InitialState, Scenario
from omnijax.settings import SimSettings
from omnijax.system import default_theta
from omnijax.system_loop import simulate
from tests import helpers as H

# A plant 20 % heavier than the controller's model, a start off the reference with a twist, and a
# torque limit the first second saturates: every branch of both laws runs.
TORQUE_MAX = 1.5
CONTROLLER = Controller(torque_max=(TORQUE_MAX,) * 3)
SCENARIO = Scenario(
    plant=RobotParams(m=9.4 * 1.2, Iv=11.25 * 0.9),
    initial=InitialState(pose=(-0.4, 0.15, 0.3), twist=(0.1, -0.05, 0.2)),
)
PID_GAINS = {"kp": [6.0, 5.0, 7.0], "ki": [3.0, 2.5, 3.5], "kd": [4.5, 4.0, 5.0]}
SMC_GAINS = {"lam": [1.5, 1.2, 1.8], "k": [2.0, 2.5, 1.5], "eta": [0.5, 0.6, 0.4]}
PHI = 0.1
T_T = 0.5


# ----------------------------------------------------------------------------------------------------
# The laws again, in NumPy and matrix form, sharing nothing with omnijax.classic.


def numpy_law(name, gains):
    """control(t, x1, x2, q) -> (tau, q') of the PID (q (3,)) or the sliding-mode law (q unused)."""
    A, a2, B = H.coefficients(**H.PAPER_ROBOT)
    g = {k: np.asarray(v, float) for k, v in gains.items()}

    def control(t, x1, x2, q):
        pos, vel, acc = H.figure_eight(t)
        th, w = x1[2], x2[2]
        e = x1 - pos
        e_dot = H.J(th) @ x2 - vel
        jdot_x2 = w * H.dJ_dtheta(th) @ x2
        if name == "pid":
            a = acc - g["kp"] * e - g["kd"] * e_dot - q
        else:
            s = e_dot + g["lam"] * e
            a = acc - g["lam"] * e_dot - g["k"] * s - g["eta"] * np.tanh(s / PHI)
        tau = np.linalg.solve(B, H.J(th).T @ (a - jdot_x2) - A @ x2 - a2 * H.S(x2))
        tau_sat = np.clip(tau, -TORQUE_MAX, TORQUE_MAX)
        q_dot = g["ki"] * e - H.J(th) @ B @ (tau_sat - tau) / T_T if name == "pid" else np.zeros(3)
        return tau_sat, q_dot

    return control


def numpy_plant():
    p = dict(H.PAPER_ROBOT, m=9.4 * 1.2, Iv=11.25 * 0.9)
    A, a2, B = H.coefficients(**p)

    def f(t, x1, x2, tau):
        return H.J(x1[2]) @ x2, A @ x2 + a2 * H.S(x2) + B @ tau + H.paper_disturbance(t)

    return f


def numpy_rollout(name, gains, T, dt, period=None):
    """RK4 at dt; continuous: the law inside every stage, q in the ODE; sampled: the torque held
    over each period, q stepped by Euler once a period. The final (x1, x2, q)."""
    law, plant = numpy_law(name, gains), numpy_plant()
    y = np.concatenate([SCENARIO.initial.pose, SCENARIO.initial.twist, np.zeros(3)]).astype(float)

    def continuous(t, y):
        tau, q_dot = law(t, y[:3], y[3:6], y[6:])
        return np.concatenate([*plant(t, y[:3], y[3:6], tau), q_dot])

    n = round(T / dt)
    if period is None:
        for i in range(n):
            y = H.rk4_step(continuous, i * dt, y, dt)
        return y
    per = round(period / dt)
    tau = q_dot = None
    for i in range(n):
        if i % per == 0:
            tau, q_dot = law(i * dt, y[:3], y[3:6], y[6:])
            q_next = y[6:] + period * q_dot
        x = H.rk4_step(lambda t, x, tau=tau: np.concatenate(plant(t, x[:3], x[3:], tau)), i * dt, y[:6], dt)
        y = np.concatenate([x, y[6:]])
        if (i + 1) % per == 0:
            y[6:] = q_next
    return y


def _system(name, **kw):
    if name == "pid":
        return classic.pid_system(CONTROLLER, gains=PID_GAINS, tracking_time=T_T, **kw)
    return classic.smc_system(CONTROLLER, gains=SMC_GAINS, boundary_layer=PHI, **kw)


@pytest.mark.parametrize("name", ["pid", "smc"])
@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_each_law_is_its_numpy_statement_to_1e_10(name, mode):
    system = _system(name)
    period = 0.02 if mode == "sampled" else None
    settings = SimSettings(T=2.0, dt=0.01, mode=mode, control_period=period)
    x0, p = rs.world_of(SCENARIO)
    traj, summary = simulate(system, default_theta(system), x0, p, settings)
    want = numpy_rollout(name, PID_GAINS if name == "pid" else SMC_GAINS, 2.0, 0.01, period)
    got = np.concatenate([np.asarray(traj.x[0][-1]), np.asarray(traj.x[1][-1])])
    if name == "pid":
        got = np.concatenate([got, np.asarray(traj.z[-1])])
    np.testing.assert_allclose(got, want[: got.size], rtol=0, atol=1e-10)
    # The torque limit was reached, so the saturation (and the PID's back-calculation) ran.
    assert np.max(np.abs(np.asarray(traj.u))) == pytest.approx(TORQUE_MAX)
    assert set(summary.min_margin) == {"z1", "pose", "twist"}


# ----------------------------------------------------------------------------------------------------
# Anti-windup: the robot held still (its dynamics zero) under a constant reference 0.5 m away in x.


def _held(system, target):
    ref = RefPoint(jnp.asarray(target, float), jnp.zeros(3), jnp.zeros(3))
    return dataclasses.replace(
        system,
        dynamics=lambda t, x, u, p: (jnp.zeros_like(x[0]), jnp.zeros_like(x[1])),
        reference=lambda t: jax.tree_util.tree_map(lambda a: a.astype(t.dtype), ref),
    )


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_anti_windup_bounds_the_integrator_that_otherwise_grows_linearly(mode):
    controller = Controller(torque_max=(0.05,) * 3)  # saturated from the start
    target = np.array([0.5, 0.0, 0.0])
    start = Scenario(initial=InitialState(pose=(0.0, 0.0, 0.0)))
    x0, p = rs.world_of(start)
    settings = SimSettings(T=20.0, dt=0.01, mode=mode, control_period=0.02 if mode == "sampled" else None)
    theta = {k: jnp.asarray(v) for k, v in PID_GAINS.items()}
    e = -target  # e = x1 - x1d, held
    runs = {}
    for label, tt in (("off", None), ("on", T_T)):
        system = _held(classic.pid_system(controller, tracking_time=tt), target)
        traj, _ = simulate(system, theta, x0, p, settings)
        runs[label] = (np.asarray(traj.t), np.asarray(traj.z))
        assert np.all(np.abs(np.asarray(traj.u)) <= 0.05 + 1e-15)
        assert np.allclose(np.max(np.abs(np.asarray(traj.u)), axis=1), 0.05)  # saturated all along
    t, q_off = runs["off"]
    # Without anti-windup q = ki e t exactly (at the last period start, in sampled mode): it grows
    # linearly with the time in saturation.
    held = t if mode == "continuous" else 0.02 * np.floor(t / 0.02 + 1e-9)
    np.testing.assert_allclose(q_off, np.outer(held, np.asarray(PID_GAINS["ki"]) * e), rtol=1e-12, atol=1e-12)
    # With it, every component stays inside the stated bound, and settles (the last 5 s move < 1e-6).
    _, q_on = runs["on"]
    c = -np.asarray(PID_GAINS["kp"]) * e
    bound = classic.windup_bound(controller, PID_GAINS, e, c, T_T)
    assert np.all(np.abs(q_on) <= bound + 1e-12), (np.abs(q_on).max(axis=0), bound)
    assert np.all(np.abs(q_on[-1]) < 0.1 * np.abs(q_off[-1][0]) + 1e-9)
    assert np.max(np.abs(q_on[-500:] - q_on[-1])) < 1e-6


# ----------------------------------------------------------------------------------------------------
# The boundary layer: a torque continuous in the state, with a gradient in the switching gain.


def _smc_torque(eta, pose_x):
    system = classic.smc_system(Controller(), gains=SMC_GAINS, boundary_layer=PHI)
    theta = dict(default_theta(system), eta=eta)
    r = system.r(jnp.zeros(()))
    y = (jnp.stack([pose_x, jnp.asarray(0.0), jnp.asarray(0.7854)]), jnp.zeros(3))
    return system.control(jnp.zeros(()), y, (), theta, r)[0]


def test_sliding_mode_torque_is_continuous_across_the_surface_and_its_eta_gradient_is_exact():
    eta = jnp.asarray(SMC_GAINS["eta"])
    # At t = 0, twist zero, the x-surface s_x = e'_x + lam_x e_x = -x1d'_x + lam_x x is zero at
    # x = x1d'_x / lam_x. The torque's step across it shrinks with the step in x (Lipschitz: a
    # hundredth of the step, a hundredth of the jump), as it would not for sign(s).
    x_surface = float(classic.smc_system().r(jnp.zeros(())).vel[0]) / SMC_GAINS["lam"][0]

    def jump(h):
        a, b = (_smc_torque(eta, jnp.asarray(x_surface + d)) for d in (-h, h))
        return float(jnp.max(jnp.abs(a - b)))

    coarse, fine = jump(1e-4), jump(1e-6)
    assert 0 < fine < 0.02 * coarse and coarse < 0.01
    # d tau / d eta: reverse mode against central differences, at a state inside the layer.
    f = lambda v: jnp.sum(_smc_torque(v, jnp.asarray(x_surface + 0.02)) ** 2)  # noqa: E731
    g = np.asarray(jax.grad(f)(eta))
    fd = H.central_differences(jax.jit(f), eta)
    assert np.all(np.abs(g) > 1e-8)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9)  # the differences round off at ~1e-10


def test_the_laws_refuse_bad_designs():
    with pytest.raises(ValueError, match="tracking_time"):
        classic.pid_system(tracking_time=0.0)
    with pytest.raises(ValueError, match="boundary_layer"):
        classic.smc_system(boundary_layer=-1.0)
    with pytest.raises(ValueError, match="unknown gain 'kq'"):
        classic.pid_system(gains={"kq": 1.0})
    s = classic.pid_system()
    assert {k: (p.lower, p.upper) for k, p in s.params.items()} == {"kp": (0.0, 100.0), "ki": (0.0, 200.0),
                                                                     "kd": (0.0, 40.0)}  # fmt: skip
    assert math.isclose(float(s.params["kp"].default[0]), 6.75) and math.isclose(
        float(s.params["ki"].default[0]), 3.375
    )


@pytest.mark.parametrize("name", ["pid", "smc"])
def test_each_law_runs_with_the_sensing_model_and_zero_sensors_change_nothing(name):
    """The robot's sensing (pose and twist noise, encoders, a delay of 2 periods) through the
    contract's observe and delay: finite, different from the true state's rollout; zero-valued
    sensors (std 0, delay 0) give that rollout to rounding (two compiled programs: 1e-12)."""
    from omnijax.sensing import Sensing

    system = _system(name, control_period=0.02)
    settings = SimSettings(T=2.0, dt=0.01, mode="sampled", control_period=0.02, max_delay_periods=3)
    theta = default_theta(system)
    runs = {}
    for label, sensing in (
        ("none", None),
        ("zero", Sensing(pose_noise_std=0.0, twist_noise_std=0.0, delay_periods=0)),
        ("noisy", Sensing(pose_noise_std=0.005, twist_noise_std=0.01, encoder_counts=1024.0, delay_periods=2, seed=3)),
    ):
        x0, p = rs.world_of(SCENARIO._replace(sensing=sensing))
        traj, summary = simulate(system, theta, x0, p, settings)
        runs[label] = np.concatenate([np.asarray(traj.x[0]), np.asarray(traj.x[1])], axis=1)
        assert np.all(np.isfinite(runs[label])) and not bool(summary.failed)
        if label == "noisy":
            np.testing.assert_array_equal(np.asarray(traj.u)[:4], 0.0)  # zero until the first command arrives (4 steps)
    np.testing.assert_allclose(runs["zero"], runs["none"], rtol=1e-12, atol=1e-15)  # two programs: rounding apart
    assert np.max(np.abs(runs["noisy"] - runs["none"])) > 1e-4


def _sample(key):
    """A small scenario distribution: starts around (-0.4, 0.2, 0.3), near the y-error bound of 0.3,
    and biases up to 2 m/s^2 per axis: the textbook starts violate on some samples."""
    from omnijax.disturbance import Disturbance

    k1, k2 = jax.random.split(key)
    pose = jnp.asarray([-0.4, 0.2, 0.3]) + jax.random.uniform(k1, (3,), minval=-0.1, maxval=0.1)
    bias = jax.random.uniform(k2, (3,), minval=-2.0, maxval=2.0)
    return rs.world_of(Scenario(disturbance=Disturbance(bias=bias), initial=InitialState(pose=pose)))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pid", "smc"])
def test_tuning_each_law_lowers_its_fresh_cost_and_violates_no_more_often_than_its_textbook_start(name):
    """`tuning.systems.tune` (what `omnijax tune --system` runs) from the textbook start, on 64
    training samples; judged on 64 fresh ones, the same for the start and the result."""
    from tuning import systems
    from tuning.mc import stats

    build = classic.pid_system if name == "pid" else classic.smc_system
    system = build(Controller(torque_max=(4.0,) * 3), control_period=0.02, cost=rs.tracking_cost())
    settings = SimSettings(T=3.0, dt=0.01, mode="sampled", control_period=0.02)
    r = systems.tune(system, _sample, settings, n_train=64, n_val=64, max_iter=15, barrier=0.1)
    assert r.validation_after < r.validation_before, (r.validation_before, r.validation_after)
    assert r.violations_after <= r.violations_before, (r.violations_before, r.violations_after)
    for k, p in system.params.items():  # inside the parameters' bounds
        assert np.all(r.theta[k] > p.lower) and np.all(r.theta[k] <= p.upper), (k, r.theta[k])
    before, after = (stats.proportion(v, 64) for v in (r.violations_before, r.violations_after))
    assert after["clopper_pearson"][1] <= before["clopper_pearson"][1]


@pytest.mark.parametrize("name", ["blf", "smc"])
def test_outputs_report_the_time_mean_and_peak_of_their_signals_and_change_nothing_else(name):
    """`System.outputs` (here `robot_system.law_outputs`): each sample's time-mean (trapezoid rule
    over the grid) and peak of every signal, as the saved trajectory gives them; the rollout itself
    is the one without outputs."""
    settings = SimSettings(T=1.0, dt=0.01, mode="sampled", control_period=0.02)
    x0, p = rs.world_of(SCENARIO)
    if name == "blf":
        plain, with_outputs = (rs.robot_system(CONTROLLER, outputs=o) for o in (False, True))
    else:
        plain, with_outputs = (_system(name, outputs=o) for o in (False, True))
    theta = default_theta(plain)
    (t0, s0), (t1, s1) = (simulate(s, theta, x0, p, settings) for s in (plain, with_outputs))
    np.testing.assert_array_equal(np.asarray(t1.x[0]), np.asarray(t0.x[0]))
    assert s0.output_mean == {} and set(s1.output_mean) == set(s1.output_peak) == {
        "position_error_sq", "torque_sq", "torque_peak", "law_term_sq"}  # fmt: skip
    t, pose, u = np.asarray(t1.t), np.asarray(t1.x[0]), np.asarray(t1.u)
    ref = np.stack([H.figure_eight(tk)[0] for tk in t])
    err = np.sum((pose[:, :2] - ref[:, :2]) ** 2, axis=1)
    for key, signal in (("position_error_sq", err), ("torque_sq", np.sum(u * u, axis=1)),
                        ("torque_peak", np.max(np.abs(u), axis=1))):  # fmt: skip
        np.testing.assert_allclose(float(s1.output_mean[key]), np.trapezoid(signal, t) / 1.0, rtol=1e-10)
        np.testing.assert_allclose(float(s1.output_peak[key]), signal.max(), rtol=1e-12)
    assert 0 < float(s1.output_mean["law_term_sq"]) <= float(s1.output_peak["law_term_sq"])
