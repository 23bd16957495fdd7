"""Barrier crossings are data: flagged at the right time, frozen, never a NaN or inf anywhere."""

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import pytest

import omnijax as oj
from tests import helpers as H

CROSSING = oj.Scenario(disturbance=oj.Disturbance(bias=(5.0, 0.0, 0.0)))  # the example
SETTINGS = oj.SimSettings(T=2.0, dt=0.01)


def _all_finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jtu.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact))


def _numpy_first_exit(dt, n):
    """First grid time at which the NumPy RK4 of the same loop leaves a barrier (or None)."""
    d = lambda t: np.array([5.0, 0.0, 0.0]) + 0.05 * np.cos(t / 50)  # noqa: E731
    f = H.numpy_closed_loop(H.PAPER_ROBOT, H.PAPER_ROBOT, H.PAPER_GAINS, H.PAPER_BARRIER, d)
    y = np.array([-0.5, 0.2, 0.1, 0.0, 0.0, 0.0, 0.2])
    k1, k2 = np.array(H.PAPER_BARRIER["k1"]), np.array(H.PAPER_BARRIER["k2"])
    for i in range(n + 1):
        _, _, z1, z2 = f.control(i * dt, y)
        if np.any(np.abs(z1) > k1) or np.any(np.abs(z2) > k2):
            return i * dt
        y = H.rk4_step(f, i * dt, y, dt)
    return None


@pytest.mark.slow
def test_continuous_loop_stays_inside_but_discrete_loop_crosses():
    _, fine = oj.simulate(scenario=CROSSING, settings=oj.SimSettings(T=2.0, dt=0.001))
    assert not bool(fine.violated)
    _, s = oj.simulate(scenario=CROSSING, settings=SETTINGS)
    assert bool(s.violated) and bool(s.family_violated.z2) and not bool(s.failed)
    expected = _numpy_first_exit(0.01, 200)
    assert expected is not None
    np.testing.assert_allclose(float(s.first_violation_time), expected, atol=1e-9)
    np.testing.assert_allclose(float(s.family_first_time.z2), expected, atol=1e-9)
    assert float(s.worst_margin) < 0 and float(np.min(s.min_margin.z2)) < 0


def test_crossing_sample_is_frozen_with_finite_outputs():
    traj, s = oj.simulate(scenario=CROSSING, settings=SETTINGS)
    assert _all_finite(traj) and _all_finite(s)
    k = round(float(s.first_violation_time) / SETTINGS.dt)
    for name in ("pose", "twist", "dhat", "z1", "z2", "tau"):
        a = np.asarray(getattr(traj, name))
        np.testing.assert_array_equal(a[k:], np.broadcast_to(a[k], a[k:].shape), err_msg=name)
    assert np.min(np.asarray(traj.margins.z2)[k]) < 0 <= np.min(np.asarray(traj.margins.z2)[k - 1])
    assert not bool(np.asarray(traj.t[k - 1]) >= float(s.first_violation_time))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_gradients_finite_for_crossing_sample_and_its_batch_neighbours(dtype):
    settings = oj.SimSettings(T=2.0, dt=0.01, dtype=dtype)
    bias = jnp.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, -8.0, 3.0]])

    def per_sample(gains, b):
        base = oj.as_arrays(oj.Scenario(), jnp.dtype(dtype))
        sc = base._replace(disturbance=base.disturbance._replace(bias=b))
        traj, s = oj.simulate(oj.Controller(gains=gains), sc, settings=settings)
        return jnp.sum(traj.z1**2) * settings.dt + jnp.sum(traj.tau**2) * 1e-3 + s.worst_margin, s

    gains = oj.as_arrays(oj.Gains(), jnp.dtype(dtype))

    # Each sample's gradient through the batched rollout (one reverse pass per row of the batch's
    # Jacobian), with the batch's costs and summaries as its aux: one program, called twice.
    def batch(g, b):
        costs, sums = jax.vmap(per_sample, in_axes=(None, 0))(g, b)
        return costs, (costs, sums)

    jac = jax.jit(jax.jacrev(batch, has_aux=True))
    grads, (costs, sums) = jac(gains, bias)
    assert list(np.asarray(sums.violated)) == [False, True, True]
    assert np.all(np.isfinite(np.asarray(costs)))
    # Finite for the crossing samples, and their sum (the gradient of the batch's total, what a
    # tuner takes) finite too.
    assert _all_finite(grads)
    assert _all_finite(jtu.tree_map(lambda a: a.sum(axis=0), grads))
    # The healthy sample's gradient is untouched by its crossing neighbours: the same program on a
    # batch of the healthy sample alone, repeated.
    alone, (_, alone_sums) = jac(gains, jnp.broadcast_to(bias[0], bias.shape))
    assert not np.any(np.asarray(alone_sums.violated))
    tol = 1e-10 if dtype == "float64" else 1e-4
    jtu.tree_map(lambda a, b: np.testing.assert_allclose(a[0], b[0], rtol=tol), grads, alone)


def test_initial_state_outside_barrier_is_flagged_at_time_zero():
    # The Python API does not refuse it (config.validate does); the rollout reports it as data.
    bad = oj.Scenario(initial=oj.InitialState(pose=(-0.5, 0.2, -0.9)))
    traj, s = oj.simulate(scenario=bad, settings=SETTINGS)
    assert bool(s.family_violated.z1) and float(s.first_violation_time) == 0.0
    assert _all_finite(traj)


def test_never_violated_is_censored_at_the_horizon():
    _, s = oj.simulate(settings=SETTINGS)
    assert not bool(s.violated)
    assert float(s.first_violation_time) == SETTINGS.T
    assert all(float(t) == SETTINGS.T for t in s.family_first_time)


def test_full_state_families_flag_without_freezing():
    tight = oj.StateBounds(pose_max=(10.0, 10.0, 10.0), twist_max=(0.5, 10.0, 10.0))
    traj, s = oj.simulate(bounds=tight, settings=SETTINGS)
    assert bool(s.family_violated.twist) and not bool(s.family_violated.z1) and not bool(s.family_violated.z2)
    t_first = float(s.family_first_time.twist)
    k = round(t_first / SETTINGS.dt)
    assert abs(float(traj.twist[k, 0])) > 0.5 and np.all(np.abs(np.asarray(traj.twist[:k, 0])) <= 0.5)
    assert np.abs(np.diff(np.asarray(traj.pose[k:]), axis=0)).max() > 0  # still moving
    np.testing.assert_allclose(float(s.min_margin.twist[0]), 1 - np.abs(traj.twist[:, 0]).max() / 0.5)
