"""The JAX rollout against scipy's DOP853 on an independent NumPy statement of the closed loop."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import omnijax as oj
from tests import helpers as H

TOL = dict(method="DOP853", rtol=1e-10, atol=1e-12)


def _state_grid(traj):
    return np.concatenate([traj.pose, traj.twist, np.asarray(traj.dhat)[:, None]], axis=1)


def _reference_solution(f, y0, T, n):
    sol = solve_ivp(f, (0.0, T), y0, t_eval=np.linspace(0.0, T, n + 1), **TOL)
    assert sol.success
    return sol.y.T


# Three scenarios beyond the paper's own: model mismatch with the symmetric B, a non-zero initial
# velocity with other gains and a multi-sine disturbance, and a torque-free-ish heavy plant.
MISMATCH = dict(
    plant=dict(H.PAPER_ROBOT, m=11.0, Iv=9.0, c=2e-4, k=0.9),
    gains=H.PAPER_GAINS,
    dist=(0.1, -0.05, 0.2, 0.3, 0.7, 0.05, 0.0, 1.0, 2.0),
    initial=([-0.3, 0.1, 0.3], [0.0, 0.0, 0.0], 0.0),
    input_matrix="symmetric",
)
VELOCITY = dict(
    plant=H.PAPER_ROBOT,
    gains=dict(ka=[1.0, 2.0, 0.7], kb=[3.0, 1.5, 2.5], eps=1.5, gamma_d=0.5),
    dist=(0.0, 0.0, 0.0, 0.2, 0.15, 0.1, 1.3, 0.4, 2.2),
    initial=([-0.4, 0.15, 0.3], [0.3, -0.2, 0.4], 0.5),
    input_matrix="printed",
)


def _scenario(spec):
    bias_amp = spec["dist"]
    bias, amp, freq = bias_amp[0:3], bias_amp[3:6], bias_amp[6:9]
    pose, twist, dhat = spec["initial"]
    scenario = oj.Scenario(
        plant=oj.RobotParams(**spec["plant"]),
        disturbance=oj.Disturbance(bias=bias, amp=amp, freq=freq, phase=(0.0, 0.5, 1.0)),
        initial=oj.InitialState(pose, twist, dhat),
    )
    controller = oj.Controller(gains=oj.Gains(**spec["gains"]))

    def d(t):
        return np.asarray(bias) + np.asarray(amp) * np.cos(np.asarray(freq) * t + np.array([0.0, 0.5, 1.0]))

    f = H.numpy_closed_loop(
        H.PAPER_ROBOT, spec["plant"], spec["gains"], H.PAPER_BARRIER, d, input_matrix=spec["input_matrix"]
    )
    y0 = np.concatenate([pose, twist, [dhat]])
    return controller, scenario, f, y0


@pytest.mark.slow
def test_paper_scenario_matches_dop853():
    traj, summary = oj.simulate(settings=oj.SimSettings(dt=1e-3))
    f = H.numpy_closed_loop(H.PAPER_ROBOT, H.PAPER_ROBOT, H.PAPER_GAINS, H.PAPER_BARRIER, H.paper_disturbance)
    ref = _reference_solution(f, [-0.5, 0.2, 0.1, 0.0, 0.0, 0.0, 0.2], 45.0, 45000)
    assert np.abs(_state_grid(traj) - ref).max() <= 1e-8
    assert not bool(summary.violated)


@pytest.mark.slow
@pytest.mark.parametrize("spec", [MISMATCH, VELOCITY], ids=["mismatch", "velocity"])
def test_other_scenarios_match_dop853(spec):
    controller, scenario, f, y0 = _scenario(spec)
    settings = oj.SimSettings(dt=1e-3, input_matrix=spec["input_matrix"])
    traj, summary = oj.simulate(controller, scenario, settings=settings)
    ref = _reference_solution(f, y0, 45.0, 45000)
    assert not bool(summary.violated)
    assert np.abs(_state_grid(traj) - ref).max() <= 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("integrator, order", [("rk4", 4.0), ("euler", 1.0)])
def test_observed_order(integrator, order):
    # The transient of the paper's run (first 4 s), where the solution changes fastest.
    controller, scenario, f, y0 = _scenario(VELOCITY)
    T = 4.0
    ref = _reference_solution(f, y0, T, 1)[-1]
    dts = [0.04, 0.02, 0.01, 0.005] if integrator == "rk4" else [0.004, 0.002, 0.001, 0.0005]
    errs = []
    for dt in dts:
        traj, _ = oj.simulate(controller, scenario, settings=oj.SimSettings(T=T, dt=dt, integrator=integrator))
        errs.append(np.abs(_state_grid(traj)[-1] - ref).max())
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - order) <= 0.5, (slope, errs)


@pytest.mark.slow
def test_numpy_helper_is_the_same_loop_on_a_short_grid():
    # A cheap guard that the NumPy statement and the JAX rollout step the same way (RK4, dt = 0.01).
    f = H.numpy_closed_loop(H.PAPER_ROBOT, H.PAPER_ROBOT, H.PAPER_GAINS, H.PAPER_BARRIER, H.paper_disturbance)
    ys = H.rk4_numpy(f, [-0.5, 0.2, 0.1, 0.0, 0.0, 0.0, 0.2], 0.01, 200)
    traj, _ = oj.simulate(settings=oj.SimSettings(T=2.0, dt=0.01))
    np.testing.assert_allclose(_state_grid(traj), ys, rtol=0, atol=1e-12)
    assert math.isclose(float(traj.t[-1]), 2.0)
