"""The closed-loop system contract (`omnijax.system`) and its rollout (`omnijax.system_loop`): the
paper's robot written through it gives `omnijax.simulate`'s trajectories, a linear plant under linear
feedback gives its closed-form answers, violations are data, bad systems are refused by name."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import omnijax as oj
from omnijax import robot_system as R
from omnijax import system as S
from omnijax import system_loop as L
from omnijax.schema import ConfigError

# The double integrator x'' = u + w under u = -k1 x - k2 x': state (x, v), one constraint |x| <= C.
A = np.array([[0.0, 1.0], [0.0, 0.0]])
B = np.array([[0.0], [1.0]])
C = 0.5


def _double_integrator() -> S.System:
    def dynamics(t, x, u, p):
        return jnp.stack([x[1], u + p["w"]])

    def control(t, y, z, theta, r):
        k = theta["k"]
        return -(k[0] * y[0] + k[1] * y[1]), ()

    return S.System(
        dynamics=dynamics,
        control=control,
        params={"k": S.Param([1.0, 1.5], 0.0, 20.0)},
        constraints=(S.Constraint("x", lambda t, x, z, theta, r: 1.0 - (x[0] / C) ** 2),),
        cost=lambda t, x, u, z, r: x[0] ** 2 + u**2,
        name="double integrator",
    )


DI = _double_integrator()
THETA = {"k": jnp.asarray([1.0, 1.5])}
WORLD = {"w": jnp.asarray(0.0)}


@pytest.mark.parametrize(
    "settings",
    [
        pytest.param(oj.SimSettings(T=3.0), marks=pytest.mark.slow),
        pytest.param(oj.SimSettings(T=3.0, mode="sampled", control_period=0.02), marks=pytest.mark.slow),
        pytest.param(
            oj.SimSettings(T=3.0, mode="sampled", control_period=0.02, max_delay_periods=3), marks=pytest.mark.slow
        ),
    ],
    ids=["continuous", "sampled", "sampled-sensing"],
)
def test_the_paper_robot_through_the_contract_is_omnijax_simulate(settings, request):
    """Continuous and sampled mode, and sampled with the sensing model (pose and twist noise,
    1024-count encoders, a delay of 2 periods in a queue of 3), float64, the paper's scenario with a
    torque limit: every state on the grid, d_hat and the torque agree with `omnijax.simulate` to
    1e-12 (the same functions, in arrays instead of the time loop's structure of arrays), and so do
    the margins' verdicts."""
    controller = oj.Controller(torque_max=3.0)
    sensing = "sensing" in request.node.callspec.id
    scenario = oj.Scenario()
    if sensing:
        s = oj.Sensing(pose_noise_std=[0.002, 0.002, 0.005], twist_noise_std=0.01, encoder_counts=1024.0, seed=7,
                       delay_periods=2)  # fmt: skip
        scenario = scenario._replace(sensing=s)
    system = R.robot_system(controller, control_period=settings.control_period if sensing else None)
    x0, p = R.world_of(scenario)
    theta = R.theta_of(controller.gains)
    ref, summary = oj.simulate(controller, scenario, settings=settings)
    traj, s = L.simulate(system, theta, x0, p, settings)
    np.testing.assert_allclose(traj.x[0], ref.pose, rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.x[1], ref.twist, rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.z, ref.dhat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.u[:-1], ref.tau[:-1], rtol=0, atol=1e-10)
    for name in ("z1", "z2", "pose", "twist"):
        np.testing.assert_allclose(traj.margins[name], getattr(ref.margins, name), rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.min_margin[name], np.min(getattr(summary.min_margin, name)), atol=1e-12)
    assert bool(s.violated) == bool(summary.violated) is False
    if sensing:  # the law saw noisy, quantised signals, which the contract's rollout reproduced
        assert np.max(np.abs(np.asarray(ref.measured.pose) - np.asarray(ref.pose))) > 1e-3


def _peak_per_unit_velocity(k1, k2):
    """max_t |x(t)| of x'' + k2 x' + k1 x = 0 from x = 0, x' = 1 (underdamped): closed form."""
    zeta_w, wd = k2 / 2, math.sqrt(k1 - k2**2 / 4)
    t_peak = math.atan2(wd, zeta_w) / wd
    return math.exp(-zeta_w * t_peak) * math.sin(wd * t_peak) / wd


def test_the_peak_is_linear_in_the_initial_state_and_p_hold_is_its_closed_form():
    """From x = 0, x' = v the peak excursion is v times the closed form's; with v ~ U(0, 2),
    P(|x| <= C throughout) = C / (2 peak(1)). The rollout's count over 4000 samples holds the exact
    value inside its 99.9 % Clopper-Pearson interval."""
    from scipy import stats

    settings = oj.SimSettings(T=6.0, dt=0.01)
    peak1 = _peak_per_unit_velocity(1.0, 1.5)
    run = jax.jit(jax.vmap(lambda x0: L.simulate(DI, THETA, x0, WORLD, settings, save_trajectory=False)[1]))
    a = jnp.linspace(0.2, 1.0, 5)
    s = run(jnp.stack([jnp.zeros_like(a), a], axis=1))
    # min margin 1 - (peak / C)^2: the peak, linear in a (to the grid's resolution of the maximum)
    peaks = C * np.sqrt(1.0 - np.asarray(s.min_margin["x"]))
    np.testing.assert_allclose(peaks, np.asarray(a) * peak1, rtol=1e-4)
    exact = C / (2 * peak1)
    a = jax.random.uniform(jax.random.key(0), (4000,), jnp.float64, 0.0, 2.0)
    s = run(jnp.stack([jnp.zeros_like(a), a], axis=1))
    held = int(np.sum(~np.asarray(s.violated)))
    ci = stats.binomtest(held, 4000).proportion_ci(0.999, method="exact")
    assert ci.low <= exact <= ci.high and 0.4 < exact < 0.9


def test_gradient_descent_on_the_contracts_cost_finds_the_riccati_gain():
    """The integral of x^2 + u^2 from x0 = (1, 0) and (0, 1), minimised over (k1, k2) by plain
    gradient steps through the rollout, lands on the LQR gain of scipy's Riccati solution
    (k = R^-1 B^T P, here (1, sqrt(2))) within 1e-3; reverse and forward mode agree."""
    P = scipy.linalg.solve_continuous_are(A, B, np.diag([1.0, 0.0]), np.eye(1))
    k_star = (B.T @ P).ravel()
    settings = oj.SimSettings(T=16.0, dt=0.02)
    x0s = jnp.eye(2)

    def cost(k):
        return jnp.mean(jax.vmap(lambda x0: L.simulate(DI, {"k": k}, x0, WORLD, settings, False)[1].cost)(x0s))

    grad = jax.jit(jax.grad(cost))
    k = jnp.asarray([2.0, 2.5])
    np.testing.assert_allclose(jax.jacfwd(cost)(k), grad(k), rtol=1e-9)
    for _ in range(300):
        k = k - 0.5 * grad(k)
    np.testing.assert_allclose(k, k_star, atol=1e-3)


def test_a_barrier_crossed_by_a_step_is_a_counted_violation_and_no_nan_escapes():
    """A law with a log barrier at |x| = C, undefined beyond: a sample that crosses it (a large
    push w) is frozen at the crossing with its first time, every output finite; the batch's
    gradient is finite and its safe neighbour's part is unchanged."""

    def control(t, y, z, theta, r):
        q = 1.0 - (y[0] / C) ** 2
        return -theta["k"][0] * y[0] - theta["k"][1] * y[1] + 0.01 * jnp.log(q), ()

    system = dataclasses.replace(DI, control=control, constraints=(DI.constraints[0]._replace(freeze=True),))
    settings = oj.SimSettings(T=4.0, dt=0.05, mode="sampled", control_period=0.1)
    x0 = jnp.asarray([0.0, 0.0])

    def run(theta, w):
        return jax.vmap(lambda wi: L.simulate(system, theta, x0, {"w": wi}, settings)[:2])(w)

    w = jnp.asarray([0.1, 40.0])
    traj, s = run(THETA, w)
    assert np.asarray(s.violated).tolist() == [False, True]
    t_cross = float(s.constraint_first_time["x"][1])
    assert 0 < t_cross < 4.0
    after = np.asarray(traj.t[1]) >= t_cross
    assert np.all(np.asarray(traj.x[1])[after] == np.asarray(traj.x[1])[after][0])  # held there
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves((traj, s)))

    def loss(theta, w):
        return jnp.sum(run(theta, w)[1].cost)

    g = jax.grad(loss)(THETA, w)["k"]  # the batch's gradient, the crossing sample in it
    per_sample = jax.vmap(lambda wi: jax.grad(loss)(THETA, wi[None])["k"])(w)
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.isfinite(np.asarray(per_sample)))
    np.testing.assert_allclose(per_sample[0], jax.grad(loss)(THETA, w[:1])["k"], rtol=1e-12)
    np.testing.assert_allclose(g, per_sample.sum(axis=0), rtol=1e-12)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(dynamics=lambda t, x, u, p: x[:1]), "dynamics(t, x, u, p) must return the shapes of x"),
        (dict(dynamics=lambda t, x, u, p: 1 / 0), "dynamics(t, x, u, p) failed when traced: ZeroDivisionError"),
        (dict(dynamics=lambda t, x, u, p: x if x[0] > 0 else -x), "Python control flow on a traced value"),
        (dict(dynamics=lambda t, x, u, p: jnp.asarray(np.sin(x))), "a NumPy call on a traced value"),
        (dict(control=lambda t, y, z, theta, r: -y[0]), "must return (u, dz/dt)"),
        (dict(cost=lambda t, x, u, z, r: x), "cost(t, x, u, z, r) must return a scalar"),
        (dict(init=lambda theta, y0, r0: jnp.zeros(2)), "dz/dt must return the shapes of z"),
        (dict(control=lambda t, y, z, theta, r: (jnp.log(y[0] - 1.0), ())), "first command is not finite"),
        (dict(constraints=(S.Constraint("x", lambda t, x, z, th, r: x[0] > 0),)), "must return one floating array"),
    ],
)
def test_a_bad_system_is_refused_naming_the_function_and_what_it_returned(change, message):
    fields = dict(dynamics=DI.dynamics, control=DI.control, params=DI.params, constraints=DI.constraints, cost=DI.cost)
    system = S.System(**{**fields, **change}, name="bad")
    with pytest.raises(ConfigError, match="system bad: ") as e:
        S.check(system, THETA, jnp.asarray([0.1, 0.0]), WORLD, jnp.float64)
    assert message in str(e.value)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (dict(constraints=(S.Constraint("", lambda *a: 1.0),)), "every constraint must be a Constraint with a name"),
        (dict(constraints=(S.Constraint("x", lambda *a: 1.0),) * 2), "constraint 'x' is named twice"),
        (dict(constraints=(lambda *a: 1.0,)), "every constraint must be a Constraint with a name"),
        (dict(params={"k": S.Param(-1.0, 0.0)}), "params.k.default = -1.0 must lie inside (0.0, inf)"),
        (dict(params={}), "params must name at least one tunable parameter"),
        (dict(params={"k": 1.0}), "params.k must be a Param(default, lower, upper)"),
        (dict(dynamics="f"), "dynamics must be a function"),
    ],
)
def test_a_malformed_system_is_refused_when_built(fields, message):
    base = dict(dynamics=DI.dynamics, control=DI.control, params=DI.params)
    with pytest.raises(ConfigError) as e:
        S.System(**{**base, **fields})
    assert message in str(e.value)


def test_theta_with_a_name_unknown_to_the_system_is_refused():
    with pytest.raises(ConfigError, match="theta names 'gain', unknown to its params"):
        S.check(DI, {"k": THETA["k"], "gain": 1.0}, jnp.zeros(2), WORLD, jnp.float64)
    S.check(DI, THETA, jnp.asarray([0.1, 0.0]), WORLD, jnp.float64)  # the good one passes


def test_the_paper_robot_s_k_a_limit_is_its_feasible_set():
    """robot_system(ka_max=...) with Theorem 1's exact limit over a box of starts
    (`tuning.mc.start.ka_limits`): a k_a inside it is feasible, one past it on any axis is not, and
    at the limit the box's worst start sits on the z2 barrier (max |z2(0)| = k2 within the
    bisection's tolerance), which is what makes it the limit."""
    from tuning.mc import start

    controller = oj.Controller()
    box = start.start_box([0.1, -0.2, -0.1], [0.3, 0.0, 0.1], [-0.05] * 3, [0.05] * 3, oj.FigureEight())
    k2 = np.asarray(controller.barrier.k2, float)
    ka_max = start.ka_limits(box, k2)
    system = R.robot_system(controller, ka_max=ka_max)
    theta = R.theta_of(controller.gains)
    inside = dict(theta, ka=jnp.asarray(0.5 * ka_max))
    assert np.all(np.asarray(system.feasible(inside)) > 0)
    for axis in range(3):
        past = dict(theta, ka=jnp.asarray(0.5 * ka_max).at[axis].set(1.01 * ka_max[axis]))
        assert np.asarray(system.feasible(past))[axis] < 0
    edge = np.asarray(start.z2_extent(box, ka_max))
    np.testing.assert_allclose(edge[[0, 2]], k2[[0, 2]], rtol=1e-6)


def test_a_delayed_command_arrives_d_periods_late_and_zero_before():
    """x' = u under the constant command u = 1, sampled at 0.1 s with a delay of d periods (traced,
    vmapped over d = 0..3, in a queue of 3): the command is zero until t = 0.1 d, so x(T) = T - 0.1 d
    exactly, and the applied command steps from 0 to 1 at t = 0.1 d."""
    one = S.System(
        dynamics=lambda t, x, u, p: u,
        control=lambda t, y, z, theta, r: (theta["u"] * jnp.ones_like(y), ()),
        params={"u": S.Param(1.0)},
        delay=lambda p: p["d"],
        name="integrator",
    )
    settings = oj.SimSettings(T=1.0, dt=0.05, mode="sampled", control_period=0.1, max_delay_periods=3)
    d = jnp.arange(4.0)
    run = jax.vmap(lambda d: L.simulate(one, {"u": jnp.asarray(1.0)}, jnp.zeros(()), {"d": d}, settings))
    traj, _ = run(d)
    np.testing.assert_allclose(traj.x[:, -1], 1.0 - 0.1 * np.arange(4), rtol=0, atol=1e-12)
    t = np.asarray(traj.t[0])
    for k in range(4):
        np.testing.assert_array_equal(np.asarray(traj.u[k]), (t >= 0.1 * k - 1e-9).astype(float))
    # delay_start = "first_command": the queue starts full of the first command, so u = 1 from t = 0.
    first = dataclasses.replace(settings, delay_start="first_command")
    traj, _ = jax.vmap(lambda d: L.simulate(one, {"u": jnp.asarray(1.0)}, jnp.zeros(()), {"d": d}, first))(d)
    np.testing.assert_allclose(traj.x[:, -1], 1.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(traj.u), 1.0)


def test_float32_runs_in_float32_and_agrees_with_float64():
    """The double integrator in both dtypes: every output of the float32 run is float32 (the strict
    promotion of the suite would refuse a silent mix), and agrees with the float64 run."""
    out = {}
    for dtype in ("float32", "float64"):
        settings = oj.SimSettings(T=4.0, dt=0.01, dtype=dtype)
        out[dtype] = L.simulate(DI, THETA, jnp.asarray([0.2, 0.0]), WORLD, settings)
    traj, s = out["float32"]
    floats = [a for a in jax.tree_util.tree_leaves((traj, s)) if jnp.issubdtype(a.dtype, jnp.floating)]
    assert floats and all(a.dtype == jnp.float32 for a in floats)
    np.testing.assert_allclose(traj.x, out["float64"][0].x, rtol=0, atol=1e-5)
    np.testing.assert_allclose(float(s.cost), float(out["float64"][1].cost), rtol=1e-5)


def test_the_checkpointed_scan_gives_the_plain_gradient():
    """SimSettings.checkpoint (two levels, about sqrt(n) segments) changes what reverse mode stores,
    not what it computes: the cost's gradient with respect to theta is the plain scan's."""
    x0 = jnp.asarray([0.3, -0.1])

    def grad(checkpoint):
        settings = oj.SimSettings(T=5.0, dt=0.01, checkpoint=checkpoint)
        return jax.grad(lambda th: L.simulate(DI, th, x0, WORLD, settings, False)[1].cost)(THETA)["k"]

    np.testing.assert_allclose(grad(True), grad(False), rtol=1e-12, atol=0)
