"""Gradients of a rollout cost: central finite differences, forward vs reverse, grad of vmap."""

import dataclasses

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import pytest

import omnijax as oj
from tests import helpers as H

SETTINGS = oj.SimSettings(T=10.0, dt=0.01)
GAINS = oj.as_arrays(oj.Gains(), jnp.float64)


def cost_of(traj, dt):
    """Tracking + effort + final adaptive state: smooth in every parameter."""
    track = jnp.sum(traj.z1**2) * dt
    effort = 1e-2 * jnp.sum(traj.tau**2) * dt
    return track + effort + traj.dhat[-1] + 0.1 * jnp.sum(traj.z2[-1] ** 2)


def gain_cost(gains, scenario=None, settings=SETTINGS):
    scenario = oj.Scenario() if scenario is None else scenario
    traj, _ = oj.simulate(oj.Controller(gains=gains), scenario, settings=settings)
    return cost_of(traj, settings.dt)


def _flat(gains):
    return jnp.concatenate([jnp.ravel(x) for x in gains])


def _unflat(v):
    return oj.Gains(v[0:3], v[3:6], v[6], v[7])


def _flat_cost(v, settings=SETTINGS):
    return gain_cost(_unflat(v), settings=settings)


# One compiled value and one compiled reverse-mode gradient of the 10 s cost, shared by the tests
# below (each program costs seconds to compile).
_COST = jax.jit(_flat_cost)
_GRAD = jax.jit(jax.grad(_flat_cost), static_argnums=1)


@pytest.mark.slow
def test_gradient_wrt_every_gain_matches_central_differences():
    v = _flat(GAINS)
    grad = np.asarray(_GRAD(v))
    fd = H.central_differences(_COST, v)
    assert np.all(np.abs(grad) > 1e-8), grad  # every gain matters to this cost
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


@pytest.mark.slow
def test_forward_mode_equals_reverse_mode():
    v = _flat(GAINS)
    rev = _GRAD(v)
    fwd = jax.jit(jax.jacfwd(_flat_cost))(v)
    np.testing.assert_allclose(fwd, rev, rtol=1e-10, atol=1e-14)


@pytest.mark.slow
def test_checkpointed_gradient_equals_plain():
    v = _flat(GAINS)
    plain = _GRAD(v)
    ckpt = _GRAD(v, dataclasses.replace(SETTINGS, checkpoint=True))
    np.testing.assert_allclose(ckpt, plain, rtol=1e-12)


@pytest.mark.slow
def test_two_level_checkpointing_keeps_the_gradient_and_stores_square_root_many_carries():
    """`SimSettings.checkpoint`: the sampled mode's gradient equals the plain one too, and the
    reverse pass's memory grows like the square root of the horizon: 9x the steps took 1.6x the
    temporaries (a checkpoint per step took 6.4x), on a cost of the summary alone (a saved
    trajectory grows with the horizon whatever the checkpointing)."""
    v = _flat(GAINS)

    def grad_fn(settings):
        return jax.jit(jax.grad(lambda v: gain_cost(_unflat(v), settings=settings)))

    sampled = dict(mode="sampled", control_period=0.02, integrator="euler")  # the checkpointing is under test
    plain = grad_fn(oj.SimSettings(T=3.0, **sampled))(v)
    ckpt = grad_fn(oj.SimSettings(T=3.0, checkpoint=True, **sampled))(v)
    np.testing.assert_allclose(ckpt, plain, rtol=1e-12)

    def temp_bytes(T):
        settings = oj.SimSettings(T=T, checkpoint=True, integrator="euler")

        def cost(v):
            _, summary = oj.simulate(oj.Controller(gains=_unflat(v)), settings=settings, save_trajectory=False)
            return jnp.sum(summary.rms_error)

        return jax.jit(jax.grad(cost)).lower(v).compile().memory_analysis().temp_size_in_bytes

    short, long = temp_bytes(4.0), temp_bytes(36.0)
    assert long < 3.0 * short, (short, long)  # sqrt(9) = 3 at most; linear growth would be ~9


@pytest.mark.slow
def test_gradient_wrt_scenario_and_initial_state_matches_differences():
    def f(v):
        base = oj.as_arrays(oj.Scenario(), jnp.float64)
        scenario = base._replace(
            plant=base.plant._replace(m=v[0]),
            disturbance=base.disturbance._replace(amp=v[1:4]),
            initial=base.initial._replace(pose=v[4:7]),
        )
        return gain_cost(GAINS, scenario)

    v = jnp.array([9.4, 0.05, 0.1, 0.02, -0.5, 0.2, 0.1])
    grad = np.asarray(jax.grad(f)(v))
    fd = H.central_differences(jax.jit(f), v)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-9)


@pytest.mark.slow
def test_grad_of_vmap_equals_vmap_of_grad():
    amps = jnp.array([[0.05, 0.05, 0.05], [0.2, 0.0, 0.1], [0.0, 0.15, 0.3]])
    settings = oj.SimSettings(T=2.0, integrator="euler")  # the transformations are under test

    def one(gains, amp):
        base = oj.as_arrays(oj.Scenario(), jnp.float64)
        return gain_cost(gains, base._replace(disturbance=base.disturbance._replace(amp=amp)), settings)

    total = jax.grad(lambda g: jnp.sum(jax.vmap(one, in_axes=(None, 0))(g, amps)))(GAINS)
    per = jax.vmap(jax.grad(one), in_axes=(None, 0))(GAINS, amps)
    jtu.tree_map(lambda a, b: np.testing.assert_allclose(a, jnp.sum(b, axis=0), rtol=1e-12), total, per)
