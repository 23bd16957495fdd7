"""Transforms agree: jit vs eager, vmap vs a loop, float32 vs float64, continuous vs sampled."""

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import pytest

import omnijax as oj

SHORT = oj.SimSettings(T=3.0, dt=0.01)


def _scenarios(n):
    rng = np.random.default_rng(0)
    pose = np.array([-0.5, 0.2, 0.1]) + rng.uniform(-0.05, 0.05, (n, 3))
    amp = rng.uniform(0.0, 0.2, (n, 3))
    base = oj.as_arrays(oj.Scenario(), jnp.float64)
    return base._replace(
        initial=base.initial._replace(pose=jnp.asarray(pose)),
        disturbance=base.disturbance._replace(amp=jnp.asarray(amp)),
    )


def _axes(batched: oj.Scenario):
    axes = jtu.tree_map(lambda _: None, oj.as_arrays(oj.Scenario(), jnp.float64))
    return axes._replace(initial=axes.initial._replace(pose=0), disturbance=axes.disturbance._replace(amp=0))


def _take(batched, i):
    return batched._replace(
        initial=batched.initial._replace(pose=batched.initial.pose[i]),
        disturbance=batched.disturbance._replace(amp=batched.disturbance.amp[i]),
    )


@pytest.mark.slow
def test_jit_equals_eager():
    traj_jit, s_jit = oj.simulate(settings=oj.SimSettings(T=0.1))
    with jax.disable_jit():
        traj_eager, s_eager = oj.simulate(settings=oj.SimSettings(T=0.1))
    jtu.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14), traj_jit, traj_eager)
    jtu.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14), s_jit, s_eager)


@pytest.mark.slow
def test_vmap_equals_loop_of_single_runs():
    batch = _scenarios(5)
    run = jax.vmap(lambda s: oj.simulate(scenario=s, settings=SHORT), in_axes=(_axes(batch),))
    trajs, sums = run(batch)
    for i in range(5):
        traj, s = oj.simulate(scenario=_take(batch, i), settings=SHORT)
        jtu.tree_map(lambda a, b, i=i: np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-14), trajs, traj)
        jtu.tree_map(lambda a, b, i=i: np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-14), sums, s)


@pytest.mark.slow
def test_summary_alone_equals_summary_with_trajectory():
    batch = _scenarios(3)
    f = jax.vmap(lambda s: oj.simulate(scenario=s, settings=SHORT, save_trajectory=False)[1], in_axes=(_axes(batch),))
    g = jax.vmap(lambda s: oj.simulate(scenario=s, settings=SHORT)[1], in_axes=(_axes(batch),))
    jtu.tree_map(np.testing.assert_array_equal, f(batch), g(batch))


@pytest.mark.slow
def test_float32_agrees_with_float64():
    # float32 (explicitly): the whole 45 s paper run agrees with float64 to 1e-4 in every state.
    t64, s64 = oj.simulate(settings=oj.SimSettings(dtype="float64"))
    t32, s32 = oj.simulate(settings=oj.SimSettings(dtype="float32"))
    assert t32.pose.dtype == jnp.float32 and s32.worst_margin.dtype == jnp.float32
    for name in ("pose", "twist", "dhat", "z1", "z2"):
        np.testing.assert_allclose(getattr(t32, name), getattr(t64, name), rtol=0, atol=1e-4, err_msg=name)
    np.testing.assert_allclose(t32.tau, t64.tau, rtol=0, atol=1e-3)
    assert bool(s32.violated) == bool(s64.violated) is False


@pytest.mark.slow
def test_sampled_mode_converges_to_continuous_at_first_order():
    ref, _ = oj.simulate(settings=oj.SimSettings(T=5.0, dt=0.001))
    errs = []
    for period in (0.004, 0.002):
        traj, s = oj.simulate(settings=oj.SimSettings(T=5.0, dt=0.001, mode="sampled", control_period=period))
        assert not bool(s.violated)
        errs.append(np.abs(np.asarray(traj.pose) - np.asarray(ref.pose)).max())
    assert errs[0] < 5e-3
    # Zero-order hold is first order in the period: halving it halves the gap.
    assert 1.6 < errs[0] / errs[1] < 2.4, errs


def test_sampled_mode_holds_torque_over_each_period():
    traj, _ = oj.simulate(settings=oj.SimSettings(T=1.0, dt=0.01, mode="sampled", control_period=0.05))
    tau = np.asarray(traj.tau)[:-1].reshape(20, 5, 3)
    np.testing.assert_array_equal(tau, np.broadcast_to(tau[:, :1], tau.shape))
    assert np.abs(np.diff(tau[:, 0], axis=0)).max() > 0


@pytest.mark.parametrize("mode", ["continuous", pytest.param("sampled", marks=pytest.mark.slow)])
def test_torque_limit_is_respected(mode):
    limit = 1.0
    traj, s = oj.simulate(
        oj.Controller(torque_max=(limit,) * 3),
        settings=oj.SimSettings(T=10.0, mode=mode, control_period=0.02),
    )
    assert np.abs(np.asarray(traj.tau)).max() <= limit + 1e-12
    assert np.isclose(np.asarray(s.peak_torque).max(), limit)
    assert np.all(np.isfinite(np.asarray(traj.pose)))


@pytest.mark.slow
def test_fusion_boundaries_change_no_result_or_gradient():
    """`SimSettings.fusion_boundaries` only changes how XLA fuses the step: the same trajectory and
    summary (to rounding) with and without, under vmap and in both modes, and the same gradient. On
    the Euler step: the law and the plant are fused the same way in RK4's stages, at a third of the
    compile (docs/testing.md, "Which step a test compiles")."""
    sc = _scenarios(3)
    for mode, period in (("continuous", None), ("sampled", 0.02)):
        out = {}
        for fb in (True, False):
            s = oj.SimSettings(T=0.5, mode=mode, control_period=period, fusion_boundaries=fb, integrator="euler")
            out[fb] = jax.vmap(lambda x, s=s: oj.simulate(scenario=x, settings=s), in_axes=(_axes(sc),))(sc)
        for a, b in zip(jtu.tree_leaves(out[True]), jtu.tree_leaves(out[False])):
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-10, atol=1e-12)

    def cost(ka, fb):
        s = oj.SimSettings(T=0.5, fusion_boundaries=fb, integrator="euler")
        _, summ = oj.simulate(oj.Controller(gains=oj.Gains(ka=ka)), settings=s, save_trajectory=False)
        return jnp.sum(summ.rms_error)

    ka = jnp.array([1.5, 1.4, 1.6])
    np.testing.assert_allclose(jax.grad(cost)(ka, True), jax.grad(cost)(ka, False), rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match=r"sim\.fusion_boundaries"):
        oj.SimSettings(fusion_boundaries=1)


_PROGRAM = """
import sys
from tuning import xla
if sys.argv[2] == "on":
    xla.enable_multi_output_fusion()
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import omnijax as oj

assert xla.multi_output_fusion() == (sys.argv[2] == "on")
# Without the option, the fusion boundaries, as docs/decisions.md advises such a process (and as the
# library chose by itself before): the reverse-mode step compiles in seconds, not half a minute.
boundaries = sys.argv[2] == "off"
out = {}
for mode, period in (("continuous", None), ("sampled", 0.02)):
    s = oj.SimSettings(T=2.0, mode=mode, control_period=period, fusion_boundaries=boundaries, integrator="euler")
    traj, summ = oj.simulate(settings=s)
    out[mode + "_pose"], out[mode + "_tau"] = np.asarray(traj.pose), np.asarray(traj.tau)
    out[mode + "_margin"] = np.asarray(summ.worst_margin)

def cost(ka):
    s = oj.SimSettings(T=2.0, checkpoint=True, fusion_boundaries=boundaries, integrator="euler")
    _, summ = oj.simulate(oj.Controller(gains=oj.Gains(ka=ka)), settings=s, save_trajectory=False)
    return jnp.sum(summ.rms_error)

out["grad"] = np.asarray(jax.grad(cost)(jnp.array([1.5, 1.4, 1.6])))
np.savez(sys.argv[1], **out)
"""


@pytest.mark.slow
def test_multi_output_fusion_changes_no_result_or_gradient(tmp_path):
    """XLA's multi-output fusion (on for the command line and this suite) changes how the step is
    fused, not what it computes: float64 trajectories, summaries and a checkpointed gradient are
    those of a process without it (which runs with the fusion boundaries instead), to 1e-10. Each
    run is its own process, the option being read when JAX starts its backend. On the Euler step, as
    the fusion boundaries' test."""
    import os
    import subprocess
    import sys

    script = tmp_path / "run.py"
    script.write_text(_PROGRAM)
    results = {}
    for on in ("on", "off"):
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # the script decides
        path = tmp_path / f"{on}.npz"
        subprocess.run([sys.executable, str(script), str(path), on], env=env, check=True, timeout=300)
        results[on] = np.load(path)
    assert set(results["on"].files) == set(results["off"].files)
    for k in results["on"].files:
        np.testing.assert_allclose(results["on"][k], results["off"][k], rtol=1e-10, atol=1e-12, err_msg=k)
