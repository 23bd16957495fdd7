import math

import jax.numpy as jnp
import numpy as np
import pytest

import omnijax as oj
from omnijax import reference as R
from tests import helpers as H


@pytest.mark.parametrize("t", [0.0, 3.7, 22.5, 44.9])
def test_figure_eight_derivatives_by_autodiff_match_hand(t):
    p = R.evaluate(oj.FigureEight(), jnp.asarray(t))
    pos, vel, acc = H.figure_eight(t)
    np.testing.assert_allclose(p.pos, pos, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(p.vel, vel, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(p.acc, acc, rtol=1e-12, atol=1e-15)


def test_circle_has_constant_speed_and_centripetal_acceleration():
    c = oj.Circle(radius=0.8, period=20.0, center_x=0.1, center_y=-0.2, theta_rate=0.05)
    g = R.on_grid(c, jnp.linspace(0.0, 20.0, 101))
    w = 2 * math.pi / 20.0
    np.testing.assert_allclose(np.hypot(g.vel[:, 0], g.vel[:, 1]), 0.8 * w, rtol=1e-12)
    np.testing.assert_allclose(np.hypot(g.acc[:, 0], g.acc[:, 1]), 0.8 * w**2, rtol=1e-12)
    np.testing.assert_allclose(g.vel[:, 2], 0.05)
    np.testing.assert_allclose(np.hypot(g.pos[:, 0] - 0.1, g.pos[:, 1] + 0.2), 0.8, rtol=1e-12)


def test_setpoint_is_constant():
    p = R.evaluate(oj.SetPoint((0.3, -0.1, 0.2)), jnp.asarray(5.0))
    np.testing.assert_allclose(p.pos, [0.3, -0.1, 0.2])
    np.testing.assert_array_equal(p.vel, 0.0)
    np.testing.assert_array_equal(p.acc, 0.0)


def test_user_function_gets_autodiff_derivatives_and_runs():
    def lissajous(t):
        return jnp.stack([0.5 * jnp.sin(0.3 * t), 0.2 * jnp.cos(0.5 * t), 0.1 * t])

    p = R.evaluate(R.as_reference(lissajous), jnp.asarray(2.0))
    np.testing.assert_allclose(p.vel, [0.15 * math.cos(0.6), -0.1 * math.sin(1.0), 0.1], rtol=1e-12)
    np.testing.assert_allclose(p.acc, [-0.045 * math.sin(0.6), -0.05 * math.cos(1.0), 0.0], atol=1e-15)
    init = oj.InitialState(pose=(0.0, 0.25, 0.0))
    traj, s = oj.simulate(scenario=oj.Scenario(initial=init), reference=lissajous, settings=oj.SimSettings(T=5.0))
    assert not bool(s.violated)
    assert float(np.abs(traj.z1[-1]).max()) < float(np.abs(traj.z1[0]).max())


def test_bad_reference_type():
    with pytest.raises(TypeError, match="reference"):
        R.as_reference(3.0)
