"""Sensing in sampled mode (`omnijax.sensing`): zero sensing is today's sampled mode bit for bit, the
delay shifts the applied torque by whole periods, encoders count the plant's wheels, the noise is
white with the stated moments, gradients through a noisy loop are right, and no NaN escapes.

Most tests share one compiled rollout (`SETTINGS`, f64, three periods of torque queue): the noise,
the encoder, the delay and the plant are all traced, so each is a new value, not a new program.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import pytest
from scipy import stats

import omnijax as oj
from omnijax import sensing as SN
from tests import helpers as H

T_C = 0.02  # the control period [s]
SUB = 2  # plant steps of dt per control period
SAMPLED = dict(T=1.0, dt=0.01, mode="sampled", control_period=T_C)
SETTINGS = oj.SimSettings(**SAMPLED, max_delay_periods=3)
ROWS = round(SETTINGS.T / SETTINGS.dt) + 1  # N + 1
INSTANTS = np.arange(0, ROWS - 1, SUB)  # rows k S of the control instants t_k, k < N / S
POSE_STD = np.array([0.01, 0.02, 0.005])
TWIST_STD = np.array([0.03, 0.01, 0.02])
Z = stats.norm.isf(0.5e-6)  # two-sided bounds at level 1e-6
MODEL = oj.RobotParams()


def run(sensing, plant=MODEL, controller=None):
    """The shared rollout of `SETTINGS` under `sensing`."""
    controller = oj.Controller() if controller is None else controller
    return oj.simulate(controller, oj.Scenario(plant=plant, sensing=sensing), settings=SETTINGS)


def _unequal(a, b) -> dict[str, object]:
    """The leaves of a and b (same structure, dtype and shape) that are not bitwise equal, each with
    the rows (leading indices) where they differ."""
    la, lb = jtu.tree_leaves_with_path(a), jtu.tree_leaves_with_path(b)
    assert [p for p, _ in la] == [p for p, _ in lb]
    out: dict[str, object] = {}
    for (path, x), (_, y) in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, jtu.keystr(path)
        if not np.array_equal(x, y):
            rows = np.nonzero(np.any((x != y).reshape(len(x), -1), axis=1))[0].tolist() if x.ndim else "()"
            out[jtu.keystr(path)] = rows
    return out


# ----------------------------------------------------------------------------------------------------
# 1. Zero sensing is bitwise the sampled mode without sensing.


ZERO = dict(pose_noise_std=0.0, twist_noise_std=(0.0, 0.0, 0.0), encoder_counts=np.inf)  # present, all zero


SLOW = pytest.mark.slow


# The fast subset keeps one case, zero-valued sensors in f64; each other case compiles programs of its own.
@pytest.mark.parametrize("sensors", [pytest.param({}, marks=SLOW), ZERO], ids=["no-sensors", "zero-valued-sensors"])
@pytest.mark.parametrize(
    "dtype, max_delay, seed",
    [
        ("float64", 0, 0),
        pytest.param("float64", 0, 123456789, marks=SLOW),
        pytest.param("float64", 3, 0, marks=SLOW),
        pytest.param("float32", 0, 0, marks=SLOW),
    ],
    ids=["f64", "f64-seed", "f64-queue-of-3", "f32"],
)
def test_zero_sensing_is_bitwise_the_sampled_mode_without_sensing(dtype, max_delay, seed, sensors):
    """Sensing() (no sensor, delay 0) and a Sensing of zero noise, exact encoders and delay 0 (any
    seed, any queue length) measure the true state and apply this period's command: every
    Trajectory and Summary field equals that of sensing=None bit for bit, the final row t = T
    included."""
    today = oj.SimSettings(**SAMPLED, dtype=dtype)
    base_traj, base_sum = oj.simulate(scenario=oj.Scenario(), settings=today)
    settings = oj.SimSettings(**SAMPLED, dtype=dtype, max_delay_periods=max_delay)
    sensing = oj.Sensing(seed=seed, **sensors)
    traj, summary = oj.simulate(scenario=oj.Scenario(sensing=sensing), settings=settings)
    assert base_traj.measured is None and traj.measured is not None
    assert traj.pose.dtype == jnp.dtype(dtype) and traj.tau_barrier.shape == (ROWS, 3)
    assert np.ptp(np.asarray(traj.tau), axis=0).min() > 0.1  # a loop that does something
    diffs = {"Trajectory": _unequal(traj._replace(measured=None), base_traj), "Summary": _unequal(summary, base_sum)}
    assert not any(diffs.values()), f"not bitwise equal (field: rows or components): {diffs}"
    # What it measured is the true state at each sample instant (rows k S, held between), and what
    # it commanded is what was applied.
    every = round(SAMPLED["control_period"] / SAMPLED["dt"])
    held = jtu.tree_map(lambda a: np.asarray(a)[::every], traj.measured)
    assert _unequal(held, oj.Measured(*(np.asarray(a)[::every] for a in (traj.pose, traj.twist, traj.tau)))) == {}


# ----------------------------------------------------------------------------------------------------
# 2. The delay.


@pytest.fixture(scope="module")
def undelayed():
    return run(oj.Sensing(POSE_STD, TWIST_STD, seed=11))


@pytest.mark.parametrize("d", [0, 1, 2, 3])
def test_delay_applies_the_command_of_exactly_d_periods_before(d, undelayed):
    traj, summary = run(oj.Sensing(POSE_STD, TWIST_STD, delay_periods=d, seed=11))
    assert not bool(summary.violated)
    tau, cmd = np.asarray(traj.tau), np.asarray(traj.measured.tau_command)
    # Not a degenerate loop: the commands vary from period to period on every wheel.
    assert all(len(np.unique(cmd[INSTANTS, i])) == len(INSTANTS) for i in range(3))
    # The command is held over its period.
    np.testing.assert_array_equal(cmd[:-1].reshape(-1, SUB, 3), np.repeat(cmd[INSTANTS][:, None], SUB, axis=1))
    lag = d * SUB
    np.testing.assert_array_equal(tau[lag:], cmd[: ROWS - lag])  # the final row too: the command of T - d T_c
    np.testing.assert_array_equal(tau[:lag], np.zeros((lag, 3)))
    # Period 0 sees the same state and the same noise with or without the delay: its command is
    # the undelayed run's first torque, and arrives d periods later.
    first = np.asarray(undelayed[0].tau[0])
    np.testing.assert_array_equal(cmd[0], first)
    np.testing.assert_array_equal(tau[lag], first)
    if d > 0:
        assert not np.array_equal(tau, np.asarray(undelayed[0].tau))


@pytest.mark.slow  # a program of its own (the queue filled at the first period)
def test_a_delayed_loop_can_start_from_its_first_command_instead_of_zero(undelayed):
    """SimSettings.delay_start = "first_command": before the first command arrives, the queue holds it
    (as if known in advance), so the first d periods apply it instead of zero; afterwards the command
    of exactly d periods before, as with the zero start."""
    d, lag = 2, 2 * SUB
    settings = dataclasses.replace(SETTINGS, delay_start="first_command")
    scenario = oj.Scenario(sensing=oj.Sensing(POSE_STD, TWIST_STD, delay_periods=d, seed=11))
    traj, _ = oj.simulate(oj.Controller(), scenario, settings=settings)
    tau, cmd = np.asarray(traj.tau), np.asarray(traj.measured.tau_command)
    first = np.asarray(undelayed[0].tau[0])
    np.testing.assert_array_equal(cmd[0], first)
    np.testing.assert_array_equal(tau[: lag + 1], np.repeat(first[None], lag + 1, axis=0))
    np.testing.assert_array_equal(tau[lag:], cmd[: ROWS - lag])
    with pytest.raises(ValueError, match=r"sensing\.delay_start = 'late' must be one of"):
        dataclasses.replace(SETTINGS, delay_start="late")


def _law_at(traj, controller, settings, reference=None):
    """The BLF law's saturated torque at every recorded row of `traj` (state, reference and d_hat
    of that row), computed apart from the rollout."""
    from omnijax import controller as CT
    from omnijax import reference as RF
    from omnijax import robot as RB

    c = oj.as_arrays(controller, jnp.float64)
    coef = RB.as_components(RB.coefficients(c.model, settings.input_matrix))
    ref = RF.as_reference(oj.FigureEight() if reference is None else reference)

    def one(t, pose, twist, dhat):
        r = RF.evaluate(ref, t)
        tau = CT.blf_law(
            coef, c.gains, c.barrier, r, pose, twist, dhat, jnp.cos(pose[2]), jnp.sin(pose[2]), settings.law
        )[0]
        return jnp.asarray(CT.saturate(tau, c.torque_max))

    return np.asarray(jax.jit(jax.vmap(one))(traj.t, traj.pose, traj.twist, traj.dhat))


def test_a_predictor_over_the_delay_commands_the_state_at_the_instant_the_command_acts():
    """`SimSettings.predict_periods = d` with a delay of d periods, an exact model, no disturbance and
    no noise, on the controller's own step (Euler, one plant step per period): the prediction is the
    state the command meets, so from period d on the torque applied is the law at the true state of
    that instant, to rounding -- where the loop without a predictor applies the law at the state of d
    periods before. What the controller measured is still recorded, not what it predicted."""
    d = 3
    settings = oj.SimSettings(T=0.5, dt=0.01, mode="sampled", control_period=0.01, integrator="euler",
                              law="no_adaptation", max_delay_periods=d, predict_periods=d)  # fmt: skip
    scenario = oj.Scenario(disturbance=oj.Disturbance(amp=(0.0, 0.0, 0.0)), sensing=oj.Sensing(delay_periods=d))
    controller = oj.Controller()
    traj, summary = oj.simulate(controller, scenario, settings=settings)
    law = _law_at(traj, controller, settings)
    tau = np.asarray(traj.tau)
    np.testing.assert_allclose(tau[d:-1], law[d:-1], rtol=1e-12, atol=1e-12)  # the last row is never applied
    assert np.abs(law[d:-1] - law[: -1 - d]).max() > 0.05  # the unpredicted loop's torque: far from it
    np.testing.assert_array_equal(np.asarray(traj.measured.pose), np.asarray(traj.pose))  # the measurement
    assert not bool(summary.violated)
    with pytest.raises(
        ValueError, match=r"sensing\.predict_periods = 4 must be an integer in \[0, sim\.max_delay_periods = 3\]"
    ):
        dataclasses.replace(settings, predict_periods=4)
    with pytest.raises(ValueError, match=r"sensing\.predict_periods = 3: the predictor needs a Scenario with sensing"):
        oj.simulate(controller, oj.Scenario(), settings=settings)


@pytest.mark.slow  # a gradient program of its own
def test_the_gradient_through_a_predicted_delayed_noisy_loop_is_what_central_differences_give():
    settings = dataclasses.replace(SETTINGS, integrator="euler", predict_periods=2)
    scenario = oj.Scenario(sensing=oj.Sensing(POSE_STD, TWIST_STD, delay_periods=2, seed=11))

    def cost(v):
        gains = oj.Gains(ka=v[0:3], kb=v[3:6], eps=v[6], gamma_d=v[7])
        _, s = oj.simulate(oj.Controller(gains=gains), scenario, settings=settings, save_trajectory=False)
        return jnp.sum(s.rms_error) + 1e-3 * jnp.sum(s.peak_torque)

    v = jnp.asarray([1.5, 1.5, 1.5, 2.0, 2.0, 2.0, 3.0, 4.0])
    grad = np.asarray(jax.jit(jax.grad(cost))(v))
    assert np.all(np.isfinite(grad)) and np.abs(grad).max() > 1e-4
    np.testing.assert_allclose(grad, H.central_differences(jax.jit(cost), v), rtol=1e-5, atol=1e-8)


# ----------------------------------------------------------------------------------------------------
# 3. Encoders and the wheel kinematics.


def _wheels(L):
    """The three-wheel layout written out (rolling directions at 120 degrees, arm L): r phi' = M x2."""
    h = math.sqrt(3) / 2
    return np.array([[-0.5, h, L], [-0.5, -h, L], [1.0, 0.0, L]])


def test_wheel_kinematics_closed_form_inverse_and_the_symmetric_input_matrix():
    rng = np.random.default_rng(0)
    for params in (MODEL, oj.RobotParams(L=0.25, r=0.031, m=7.0)):
        L, r = params.L, params.r
        M = np.asarray(SN.wheel_matrix(L))
        np.testing.assert_allclose(M, _wheels(L), rtol=1e-15, atol=1e-16)
        v = rng.normal(size=(3, 20))
        phi = np.stack(SN.wheel_speeds(v, L, r))
        np.testing.assert_allclose(phi, M @ v / r, rtol=1e-13)
        np.testing.assert_allclose(np.stack(SN.twist_of_wheels(phi, L, r)), v, rtol=1e-12, atol=1e-13)
        w = rng.normal(size=(3, 20)) * 30.0
        np.testing.assert_allclose(np.stack(SN.twist_of_wheels(w, L, r)), r * np.linalg.inv(M) @ w, rtol=1e-12)
        coef = oj.coefficients(params, "symmetric")
        b1, b2 = float(coef.b1), float(coef.b2)
        # Column i of B is wheel i's force map: column i of M^T scaled by (2 b1, 2 b1, b2 / L).
        np.testing.assert_allclose(np.asarray(coef.B), np.diag([2 * b1, 2 * b1, b2 / L]) @ M.T, rtol=1e-14)


def test_quantise_rounds_forward_and_passes_the_gradient_straight_through():
    x = jnp.array([-2.5, -1.5, -0.51, -0.2, 0.0, 0.49, 0.5, 0.51, 1.5, 3.7, 1e6 + 0.3])
    np.testing.assert_array_equal(SN.quantise(x), np.round(np.asarray(x)))
    w = jnp.linspace(-1.0, 2.0, x.size)
    np.testing.assert_array_equal(jax.grad(lambda v: jnp.sum(w * SN.quantise(v)))(x), w)
    np.testing.assert_array_equal(jax.vmap(jax.grad(SN.quantise))(x), np.ones(x.size))


OFF_MODEL = oj.RobotParams(L=0.19, r=0.026)


@pytest.mark.slow  # a program of its own (encoders alone); the quantiser's and the kinematics' tests above are fast
@pytest.mark.parametrize("plant", [MODEL, OFF_MODEL], ids=["plant=model", "plant-off-model"])
@pytest.mark.parametrize("counts", [256, 4096])
def test_encoder_reads_integer_counts_of_the_plants_wheels_through_the_model(counts, plant):
    traj, summary = run(oj.Sensing(encoder_counts=counts), plant=plant)
    assert not bool(summary.violated)
    measured, true = np.asarray(traj.measured.twist)[INSTANTS], np.asarray(traj.twist)[INSTANTS]
    per_count = T_C * counts / (2 * math.pi)  # counts per (rad/s of wheel speed)
    read = np.stack(SN.wheel_speeds(measured.T, MODEL.L, MODEL.r), axis=1) * per_count
    np.testing.assert_allclose(read, np.round(read), rtol=0, atol=1e-9)
    want = np.round(true @ _wheels(plant.L).T / plant.r * per_count)
    np.testing.assert_array_equal(np.round(read), want)
    assert np.abs(want).max() >= 5 and not np.allclose(measured, true, rtol=0, atol=1e-12)  # really quantised
    if plant is OFF_MODEL:  # read back with the model's kinematics, not the plant's
        assert not np.array_equal(want, np.round(true @ _wheels(MODEL.L).T / MODEL.r * per_count))
        with_plant = np.stack(SN.wheel_speeds(measured.T, plant.L, plant.r), axis=1) * per_count
        assert np.abs(with_plant - np.round(with_plant)).max() > 1e-3


# ----------------------------------------------------------------------------------------------------
# 4. Noise statistics (and 6., the violations it causes), on one vmapped batch.

BATCH = 128


@pytest.fixture(scope="module")
def batch():
    """(controller, Sensing of leading axis BATCH) -> (Trajectory, Summary) of the batch."""
    return jax.jit(jax.vmap(lambda c, s: run(s, controller=c), in_axes=(None, 0)))


def _sensings(pose_std, twist_std, seeds):
    n = len(seeds)
    return oj.Sensing(
        np.broadcast_to(pose_std, (n, 3)), np.broadcast_to(twist_std, (n, 3)), np.full(n, np.inf), np.zeros(n), seeds
    )


def _corr_bound(a, b, what):
    """|corr(a, b)| within the 1e-6-level bound of independent pairs (r ~ N(0, 1/m))."""
    r = np.corrcoef(a, b)[0, 1]
    assert abs(r) <= Z / math.sqrt(len(a)), (what, r, len(a))


def test_the_noise_of_period_k_is_the_stated_stream_of_the_seed():
    """u_kcj = normal(fold_in(fold_in(fold_in(fold_in(PRNGKey(seed), STREAM), k), c), j)): component
    j of the pose (c = 0) is measured with pose_noise_std[j] * u_k0j and of the twist (c = 1) with
    twist_noise_std[j] * u_k1j, at every period k, the final row's k = N / S included (a seed past
    2^31 too)."""
    seed = 2**32 - 5
    traj, summary = run(oj.Sensing(POSE_STD, TWIST_STD, seed=seed))
    assert not bool(summary.violated)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), SN.STREAM)
    rows = np.r_[INSTANTS, ROWS - 1]
    fold = jax.random.fold_in

    def u_of(k):
        return [
            float(jax.random.normal(fold(fold(fold(key, k), c), j), (), jnp.float64)) for c in (0, 1) for j in range(3)
        ]

    u = np.array([u_of(k) for k in rows // SUB])
    m = traj.measured
    err = np.concatenate([np.asarray(m.pose - traj.pose), np.asarray(m.twist - traj.twist)], axis=1)[rows]
    np.testing.assert_allclose(err, u * np.r_[POSE_STD, TWIST_STD], rtol=1e-9, atol=1e-15)


@pytest.mark.slow  # a batch or a gradient's compilation
def test_measurement_noise_is_white_with_the_stated_moments(batch):
    seeds = np.arange(BATCH, dtype=np.uint32) * 7919 + 5
    traj, summary = batch(oj.Controller(), _sensings(POSE_STD, TWIST_STD, seeds))
    t = np.asarray(traj.t)[0, INSTANTS]
    valid = t[None, :] < np.asarray(summary.first_violation_time)[:, None]  # (BATCH, K): before any freeze
    assert valid.mean() > 0.95
    mp, mt = np.asarray(traj.measured.pose), np.asarray(traj.measured.twist)
    for m in (mp, mt):  # held over each control period
        np.testing.assert_array_equal(m[:, INSTANTS + 1], m[:, INSTANTS])
    e = np.concatenate(
        [(mp - np.asarray(traj.pose))[:, INSTANTS] / POSE_STD, (mt - np.asarray(traj.twist))[:, INSTANTS] / TWIST_STD],
        axis=-1,
    )  # (BATCH, K, 6), each channel standardised by its std
    flat = e[valid]
    n = len(flat)
    lo, hi = stats.chi2.ppf([0.5e-6, 1 - 0.5e-6], n - 1) / (n - 1)
    for c in range(6):
        assert abs(flat[:, c].mean()) <= Z / math.sqrt(n), (c, flat[:, c].mean())
        assert lo <= flat[:, c].var(ddof=1) <= hi, (c, flat[:, c].var(ddof=1), lo, hi)
    both = valid[:, 1:] & valid[:, :-1]  # consecutive periods of one sample
    neighbours = valid[1:] & valid[:-1]  # the same period of consecutive seeds
    for c in range(6):
        _corr_bound(e[:, :-1, c][both], e[:, 1:, c][both], f"channel {c}, periods k and k+1")
        _corr_bound(e[:-1, :, c][neighbours], e[1:, :, c][neighbours], f"channel {c}, seeds i and i+1")
        for c2 in range(c + 1, 6):  # pose-twist pairs and the components within each
            _corr_bound(flat[:, c], flat[:, c2], f"channels {c} and {c2}")


# ----------------------------------------------------------------------------------------------------
# 5. Gradients with the noise on.

V0 = jnp.concatenate([jnp.ravel(x) for x in oj.as_arrays(oj.Gains(), jnp.float64)])  # ka, kb, eps, gamma_d
NOISY = oj.Sensing(POSE_STD, TWIST_STD, seed=3)


def cost(v, sensing):
    """The summed RMS tracking error of the gains v = (ka, kb, eps, gamma_d) under `sensing`."""
    gains = oj.Gains(v[0:3], v[3:6], v[6], v[7])
    return jnp.sum(run(sensing, controller=oj.Controller(gains=gains))[1].rms_error)


grad = jax.grad(cost)


@pytest.mark.slow  # a batch or a gradient's compilation
@pytest.mark.parametrize("d", [0, 1], ids=["no-delay", "delay-1"])
def test_gradient_with_noise_matches_central_differences(d):
    """A fixed seed fixes the noise realisation: the cost is smooth in the gains (no encoder)."""
    sensing = NOISY._replace(delay_periods=d)
    g = np.asarray(grad(V0, sensing))
    assert np.all(np.isfinite(g)) and np.all(np.abs(g) > 1e-7), g  # every gain matters
    np.testing.assert_allclose(g, H.central_differences(lambda v: cost(v, sensing), V0, rel=1e-5), rtol=1e-5)


@pytest.mark.slow  # a batch or a gradient's compilation
def test_forward_mode_agrees_with_reverse_mode_with_noise_on():
    rev = np.asarray(grad(V0, NOISY))
    fwd = [float(jax.jvp(lambda v: cost(v, NOISY), (V0,), (e,))[1]) for e in jnp.eye(V0.size)]
    np.testing.assert_allclose(fwd, rev, rtol=1e-10, atol=1e-16)


@pytest.mark.slow  # a batch or a gradient's compilation
def test_gradient_through_encoders_is_finite_straight_through():
    """With an encoder the loop is piecewise constant in the gains (its counts are rounded), so
    finite differences of it measure jumps, not a derivative: the straight-through gradient (the
    rounding's derivative taken as 1) is checked finite and alive, not against differences."""
    g = np.asarray(grad(V0, NOISY._replace(encoder_counts=4096)))
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 1e-4, g


# ----------------------------------------------------------------------------------------------------
# 6. Noise near a barrier: violations are counted, nothing non-finite escapes.


@pytest.mark.slow  # a batch or a gradient's compilation
def test_noise_across_the_barrier_is_a_counted_violation_and_nothing_non_finite_escapes(batch):
    """Pose noise of 0.05 on every axis, with the initial error 0.1 inside the barrier, makes some
    samples violate; the noiseless samples beside them in the batch do not, and every sample's
    results are its results alone. The batch's gradient is the sum of the samples' (they are
    independent): each violating sample's gradient is finite."""
    pose_std = np.zeros((BATCH, 3))
    pose_std[::2] = 0.05
    sensing = _sensings(pose_std, np.zeros(3), np.arange(BATCH, dtype=np.uint32))
    traj, summary = batch(oj.Controller(), sensing)
    violated = np.asarray(summary.violated)
    assert 0 < violated[::2].sum() < BATCH // 2 and not violated[1::2].any(), violated
    assert np.all(np.asarray(summary.first_violation_time)[violated] < SETTINGS.T)
    for path, leaf in jtu.tree_leaves_with_path((traj, summary)):
        assert np.all(np.isfinite(np.asarray(leaf, float))), jtu.keystr(path)
    # The barrier's torque, which the noise drives, is summarised as recorded.
    np.testing.assert_array_equal(summary.peak_barrier_torque, np.abs(np.asarray(traj.tau_barrier)).max(axis=1))
    bad = np.nonzero(violated)[0]
    for i in (bad[0], bad[-1], 1, BATCH - 1):
        one = jtu.tree_map(lambda a, i=i: a[i], sensing)
        alone = run(one)
        for path, a, b in zip(
            jtu.tree_leaves_with_path(alone), jtu.tree_leaves(alone), jtu.tree_leaves((traj, summary))
        ):
            b = np.asarray(b)[i]
            if np.issubdtype(b.dtype, np.floating):  # XLA vectorises a batch differently: the last bits
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13, err_msg=f"{i}{jtu.keystr(path[0])}")
            else:
                np.testing.assert_array_equal(a, b, err_msg=f"{i}{jtu.keystr(path[0])}")
        if violated[i]:
            assert np.all(np.isfinite(np.asarray(grad(V0, one)))), i
