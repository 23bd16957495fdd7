"""The ablation laws ("quadratic", "no_adaptation") against the independent NumPy closed loop."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import omnijax as oj
from omnijax import config as C
from tests import helpers as H

T, DT = 3.0, 0.01
SCENARIO = oj.Scenario(
    disturbance=oj.Disturbance(bias=(0.3, -0.2, 0.1), amp=(0.2, 0.2, 0.1), freq=(1.0, 0.5, 2.0)),
    initial=oj.InitialState((-0.4, 0.15, 0.3), (0.1, 0.0, -0.1), 0.5),
)


def _numpy_reference(law):
    d = lambda t: np.array([0.3, -0.2, 0.1]) + np.array([0.2, 0.2, 0.1]) * np.cos(np.array([1.0, 0.5, 2.0]) * t)  # noqa: E731
    f = H.numpy_closed_loop(H.PAPER_ROBOT, H.PAPER_ROBOT, H.PAPER_GAINS, H.PAPER_BARRIER, d, law=law)
    y0 = [-0.4, 0.15, 0.3, 0.1, 0.0, -0.1, 0.0 if law == "no_adaptation" else 0.5]
    n = round(T / DT)
    sol = solve_ivp(f, (0.0, T), y0, t_eval=np.linspace(0.0, T, n + 1), method="DOP853", rtol=1e-10, atol=1e-12)
    assert sol.success
    return sol.y.T


# The fast subset keeps the paper's law; each other law compiles its own programs.
@pytest.mark.parametrize(
    "law", [law if law == "blf" else pytest.param(law, marks=pytest.mark.slow) for law in oj.controller.LAWS]
)
def test_each_law_matches_the_numpy_statement(law):
    traj, summary = oj.simulate(scenario=SCENARIO, settings=oj.SimSettings(T=T, dt=DT, law=law))
    ref = _numpy_reference(law)
    got = np.concatenate([traj.pose, traj.twist, np.asarray(traj.dhat)[:, None]], axis=1)
    assert not bool(summary.violated)
    np.testing.assert_allclose(got, ref, atol=1e-7)


@pytest.mark.slow
def test_the_laws_differ_and_no_adaptation_keeps_d_hat_at_zero():
    out = {
        law: oj.simulate(scenario=SCENARIO, settings=oj.SimSettings(T=T, dt=DT, law=law))[0]
        for law in oj.controller.LAWS
    }
    assert np.all(np.asarray(out["no_adaptation"].dhat) == 0.0)
    assert np.max(np.abs(out["blf"].z1 - out["quadratic"].z1)) > 1e-4
    assert np.max(np.abs(out["blf"].z1 - out["no_adaptation"].z1)) > 1e-4


@pytest.mark.slow
def test_sampled_mode_takes_the_law_too():
    s = dict(T=T, dt=DT, mode="sampled", control_period=0.02)
    a = oj.simulate(scenario=SCENARIO, settings=oj.SimSettings(**s))[0]
    b = oj.simulate(scenario=SCENARIO, settings=oj.SimSettings(**s, law="no_adaptation"))[0]
    assert np.all(np.asarray(b.dhat) == 0.0) and np.max(np.abs(a.z1 - b.z1)) > 1e-4


def test_config_reads_and_checks_the_law():
    assert C.from_dict({"sim": {"law": "quadratic"}}).settings.law == "quadratic"
    assert C.from_dict({}).settings.law == "blf"
    with pytest.raises(C.ConfigError, match=r"sim\.law = 'lqr'"):
        C.from_dict({"sim": {"law": "lqr"}})
    with pytest.raises(ValueError, match=r"sim\.law"):
        oj.SimSettings(law="lqr")
