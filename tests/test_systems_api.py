"""`tuning.systems` on a system with answers in closed form, the double integrator x'' = u + w
under u = -k1 x - k2 x' (tests/test_system.py): the Monte Carlo probability, the tuned gains and
the falsifier's worst case, each against its exact value."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import omnijax as oj
from omnijax.schema import ConfigError
from tests.test_system import DI, THETA, WORLD, A, B, C, _peak_per_unit_velocity
from tuning import systems as Y


def _velocity_kick(key):
    """x(0) = 0, x'(0) ~ U(0, 2); no push."""
    return jnp.stack([jnp.zeros(()), jax.random.uniform(key, (), jnp.float64, 0.0, 2.0)]), WORLD


def test_monte_carlo_holds_the_closed_form_probability_in_its_interval():
    """P(|x| <= C throughout) = C / (2 peak(1)) for a kick v ~ U(0, 2) (the peak is linear in v):
    inside the 99.9 % Clopper-Pearson interval of 3000 samples, in chunks that do not divide n,
    sharded over the suite's two devices; the draws do not depend on the chunk size."""
    settings = oj.SimSettings(T=6.0, dt=0.01)
    exact = C / (2 * _peak_per_unit_velocity(1.0, 1.5))
    r = Y.monte_carlo(DI, THETA, _velocity_kick, n=3000, settings=settings, confidence=0.999, chunk_size=1001)
    lo, hi = r.p_hold["clopper_pearson"]
    assert lo <= exact <= hi and hi - lo < 0.07 and r.failures == 0
    assert r.per_constraint["x"]["successes"] == 3000 - r.violations
    own = dataclasses.replace(DI, sample=_velocity_kick)  # the system's own distribution, one chunk
    whole = Y.monte_carlo(own, THETA, n=50, settings=settings, chunk_size=4096)
    np.testing.assert_array_equal(whole.summaries.violated, r.summaries.violated[:50])


def test_tune_finds_the_riccati_gain_from_random_initial_states():
    """The LQR gain is optimal for every initial state, so L-BFGS-B on the mean of the integral of
    x^2 + u^2 over 16 random starts must find scipy's Riccati solution, (1, sqrt(2)), within 1e-4
    (the trapezoid rule's O(dt^2) error in the cost moves the optimum by 4e-4 at dt = 0.02, by
    about 2e-5 at dt = 0.005), and lower the cost on fresh validation samples."""
    P = scipy.linalg.solve_continuous_are(A, B, np.diag([1.0, 0.0]), np.eye(1))
    k_star = (B.T @ P).ravel()

    def start(key):
        return jax.random.normal(key, (2,), jnp.float64), WORLD

    settings = oj.SimSettings(T=16.0, dt=0.005)
    r = Y.tune(DI, start, settings, theta0={"k": jnp.asarray([3.0, 0.5])}, n_train=16, n_val=16, barrier=0.0)
    np.testing.assert_allclose(r.theta["k"], k_star, atol=1e-4)
    assert r.validation_after < r.validation_before  # (the constraint is not its cost: barrier = 0)


def test_the_falsifier_finds_the_worst_corner_of_the_box():
    """x(0) in [-0.4, 0.4] x [-1, 1]: x(t) is linear in x(0), so the largest excursion, the worst
    margin, is at a corner; from 4 starts the gradient search ends on it, agreeing with a brute
    force over the corners to 1e-6, and calls it a violation, as it is."""
    settings = oj.SimSettings(T=6.0, dt=0.01)

    def world(v):
        return v, WORLD

    lo, hi = np.array([-0.4, -1.0]), np.array([0.4, 1.0])
    r = Y.falsify(DI, THETA, world, lo, hi, settings, starts=4, steps=150, learning_rate=0.05)
    corners = np.array([[a, b] for a in lo[:1].tolist() + hi[:1].tolist() for b in [lo[1], hi[1]]])
    worst = min(
        float(oj.system_loop.simulate(DI, THETA, jnp.asarray(c), WORLD, settings)[1].worst_margin) for c in corners
    )
    assert r.worst_margin == pytest.approx(worst, abs=1e-6) and r.violated == (worst < 0) is True
    assert np.all(np.isclose(np.abs(r.v), hi))


def test_bad_calls_are_refused_before_anything_runs():
    with pytest.raises(ConfigError, match="system double integrator: no scenario distribution"):
        Y.monte_carlo(DI, THETA, n=10)
    with pytest.raises(ConfigError, match="n = 0"):
        Y.monte_carlo(DI, THETA, _velocity_kick, n=0)
    with pytest.raises(ConfigError, match="system double integrator: theta names 'k2'"):
        Y.monte_carlo(DI, {"k2": 1.0}, _velocity_kick, n=10)
    with pytest.raises(ConfigError, match="falsify's box"):
        Y.falsify(DI, THETA, lambda v: (v, WORLD), [1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ConfigError, match="barrier = -1"):
        Y.tune(DI, _velocity_kick, barrier=-1.0)


def test_tuning_stays_inside_the_feasible_set_and_an_infeasible_theta_is_refused():
    """The Riccati gain k1 = 1 lies outside feasible(theta) = 0.8 - k1 >= 0 (a designer's limit on
    the stiffness): the tuned k1 ends inside, at the limit within the barrier's pull (0.7 < k1 <=
    0.8), and a theta beyond it is refused by name before anything runs."""
    limited = dataclasses.replace(DI, feasible=lambda theta: 0.8 - theta["k"][0])

    def start(key):
        return jax.random.normal(key, (2,), jnp.float64), WORLD

    settings = oj.SimSettings(T=8.0, dt=0.02)
    r = Y.tune(limited, start, settings, theta0={"k": jnp.asarray([0.5, 1.0])}, n_train=8, n_val=8, barrier=1e-3)
    assert 0.7 < float(r.theta["k"][0]) <= 0.8
    assert Y.feasibility(limited, r.theta) >= 0
    with pytest.raises(ConfigError, match=r"theta is not feasible: feasible\(theta\)\[0\] = -0.2"):
        Y.monte_carlo(limited, {"k": jnp.asarray([1.0, 1.0])}, start, n=4, settings=settings)


@pytest.mark.slow
def test_a_chance_constrained_tune_holds_its_constraint_and_its_certificate_counts_the_fresh_samples():
    """A kick v ~ U(0, 2) makes |x| peak at v peak(k), so P(violation) = 1 - C / (2 peak(k)) in closed
    form: 0.45 at the Riccati gain the cost alone finds. Under P(violation) <= 0.1 the tuned gain
    violates on at most 10 % of its training samples, its exact probability is within the
    sampling error of 32 training samples of 0.1, and its certificate counts what a Monte Carlo run
    of the same fresh samples counts."""
    settings = oj.SimSettings(T=8.0, dt=0.02)
    chance = Y.Chance(max_violation=0.1, confidence=0.99, outer_iterations=4)

    def peak(
        k,
    ):  # max_t x(t) of x'' + k2 x' + k1 x = 0 from (0, 1), under- or overdamped: (e^{r1 t} - e^{r2 t}) / (r1 - r2)
        r1, r2 = np.roots([1.0, k[1], k[0]]).astype(complex)
        t = np.linspace(1e-6, 20.0, 200_001)
        return float(np.max(((np.exp(r1 * t) - np.exp(r2 * t)) / (r1 - r2)).real))

    def p_violation(k):
        return max(0.0, 1.0 - C / (2 * peak(np.asarray(k, float))))

    assert peak(np.asarray(THETA["k"])) == pytest.approx(_peak_per_unit_velocity(1.0, 1.5), rel=1e-8)

    assert p_violation(THETA["k"]) > 0.4
    r = Y.tune(DI, _velocity_kick, settings, theta0=THETA, n_train=32, n_val=16, barrier=0.0, chance=chance)
    train = Y.chunk(DI, r.theta, _velocity_kick, 0, 32, 0, settings)
    assert np.sum(train.violated) <= 0.1 * 32
    k = np.asarray(r.theta["k"])
    assert p_violation(k) < 0.1 + 0.1
    cert = r.certificate
    n = cert["rows"][0]["n"]
    assert n == Y.stats.samples_to_certify(0.1, 0.01 / 2) and [row["label"] for row in cert["rows"]] == [
        "tuned",
        "initial",
    ]
    fresh = [Y.chunk(DI, th, _velocity_kick, 48, n, 0, settings) for th in (r.theta, THETA)]
    assert [row["failures"] for row in cert["rows"]] == [int(np.sum(f.violated)) for f in fresh]
    assert cert["rows"][1]["certified"] is False  # the start violates on about 45 % of them
    assert cert["kept"] == ("tuned" if cert["rows"][0]["certified"] else None)
    with pytest.raises(ConfigError, match=r"Chance.max_violation = 1.5 must lie in \(0, 1\)"):
        Y.Chance(max_violation=1.5)
    with pytest.raises(ConfigError, match="does not take batches"):
        Y.tune(DI, settings=settings, theta0=THETA, chance=chance, batches=(start := Y.draw(_velocity_kick, 4), start))
