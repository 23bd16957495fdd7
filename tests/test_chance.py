"""The chance constraint of `[tune] max_violation` (tuning.tune.chance): the CVaR surrogate and what it
implies, the augmented Lagrangian on a one-gain problem whose constrained optimum a dense grid finds,
the certificate on known counts, a run that does not certify, gradients through a sampled loop with
delay and noise, and sampled delays."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

from tuning import cli, io
from tuning.mc import scenarios as S
from tuning.mc import stats
from tuning.tune import chance
from tuning.tune import tuner as T
from tuning.tune.oracle import Oracle


def _cvar_by_minimisation(x, eps):
    """Rockafellar-Uryasev: CVaR_{1-eps}(x) = min_t t + E[(x - t)+] / eps, the minimum at a sample (exact)."""
    return min(t + np.mean(np.maximum(x - t, 0.0)) / eps for t in x)


def test_the_surrogate_is_the_exact_cvar_and_bounds_the_violations_it_counts():
    rng = np.random.default_rng(0)
    for n, eps in [(10, 0.25), (16, 0.1), (7, 0.5), (40, 0.01), (128, 0.05)]:
        for _ in range(20):
            x = rng.normal(size=n)
            got = float(chance.tail_cvar(jnp.asarray(x), eps))
            want = _cvar_by_minimisation(x, max(eps, 1.0 / n))  # eps n < 1: the largest value alone
            assert got == pytest.approx(want, abs=1e-12)
            # <= 0 implies that at most eps n samples are positive, on these samples.
            shifted = x - got - 1e-12  # the largest shift of x whose CVaR is <= 0
            assert float(chance.tail_cvar(jnp.asarray(shifted), eps)) <= 0.0
            assert np.sum(shifted > 0) <= eps * n
    # A tail of two and a half samples: the boundary sample weighs a half.
    x = jnp.asarray([5.0, 3.0, 1.0, -1.0, -2.0, -3.0, -4.0, -5.0, -6.0, -7.0])
    assert float(chance.tail_cvar(x, 0.25)) == pytest.approx((5.0 + 3.0 + 0.5 * 1.0) / 2.5)
    # Its gradient is the tail's weights.
    g = jax.grad(lambda v: chance.tail_cvar(v, 0.25))(x)
    np.testing.assert_allclose(g, [0.4, 0.4, 0.2] + [0.0] * 7, atol=1e-15)
    # The surrogate of margins: CVaR of -m plus the target.
    m = -x
    assert float(chance.surrogate(m, 0.25, 0.1)) == pytest.approx(float(chance.tail_cvar(x, 0.25)) + 0.1)


def test_the_augmented_lagrangian_term_is_c1_and_its_slope_is_the_multiplier_update():
    for lam, rho in [(0.0, 10.0), (0.7, 3.0)]:
        m = jnp.asarray([lam, rho])
        d = jax.grad(lambda g, m=m: chance.lagrangian_term(g, m))
        for g in (-1.0, -lam / rho, 0.0, 0.3):
            assert float(d(g)) == pytest.approx(max(0.0, lam + rho * g), abs=1e-12)  # the updated multiplier
        edge = -lam / rho
        assert float(chance.lagrangian_term(jnp.asarray(edge - 1e-9), m)) == pytest.approx(-(lam**2) / (2 * rho))
    assert chance.update(0.0, 10.0, 0.2, None) == (2.0, 100.0)  # violated, no earlier value: rho grows
    assert chance.update(2.0, 100.0, 0.01, 0.2) == (3.0, 100.0)  # fell by more than 3/4: rho stays
    assert chance.update(3.0, 100.0, -0.05, 0.01) == (0.0, 100.0)  # satisfied: the multiplier decays
    assert chance.update(3.0, 100.0, math.nan, 0.01) == (3.0, 1000.0)  # not finite: kept, the penalty grown


def test_a_violated_sample_counts_as_one_whatever_its_frozen_margin():
    """A failed rollout is frozen with the margin of its last finite state (>= 0, or not finite):
    the surrogate counts it as violated, with a margin of at most -VIOLATED and no gradient."""
    m = jnp.asarray([0.5, -0.2, 0.3, jnp.nan])
    violated = jnp.asarray([False, True, True, True])
    np.testing.assert_array_equal(chance.counted_margin(m, violated), [0.5, -0.2, -chance.VIOLATED, -chance.VIOLATED])
    g = jax.grad(lambda m: chance.surrogate(chance.counted_margin(m, violated), 0.5, 0.0))(m)
    assert np.all(np.isfinite(g)) and float(g[2]) == 0.0 and float(g[3]) == 0.0


def test_the_certificate_on_known_counts():
    assert stats.samples_to_certify(1e-3, 1e-6) == 13_809
    yes, no = stats.certificate(0, 13_809, 1e-3, 1e-6), stats.certificate(0, 13_808, 1e-3, 1e-6)
    assert yes["certified"] and not no["certified"]
    assert yes["violation_upper_bound"] <= 1e-3 < no["violation_upper_bound"]
    assert chance.certificate_size(1e-3, 1 - 1e-6, 1) == 13_809
    assert chance.certificate_size(1e-3, 1 - 1e-6, 2) == stats.samples_to_certify(1e-3, 5e-7) > 13_809
    assert chance.certificate_size(1e-3, 1 - 1e-6, 2, n_certify=500) == 500
    dist = {"summary": "a test distribution"}

    def cert(n, violations, margins=None, candidates=1):
        violated = np.arange(n) < violations
        m = np.where(violated, -0.2, 0.5) if margins is None else margins
        return chance.certify(1e-3, 1 - 1e-6, [("tuned", violated, m)] * candidates, dist)

    assert cert(13_809, 0)["certified"] and cert(13_809, 0)["kept"] == "tuned"
    c = cert(13_808, 0)
    assert not c["certified"] and c["kept"] is None and math.isinf(c["rows"][0]["margin_shortfall"])
    # Two candidates: each at beta / 2, so 13,809 fresh samples no longer certify either.
    assert not cert(13_809, 0, candidates=2)["certified"]
    # One failure in 13,809: not certified; every margin 0.2 higher would have made it zero failures.
    c = cert(13_809, 1)
    assert not c["certified"] and c["rows"][0]["margin_shortfall"] == pytest.approx(0.2)
    assert c["rows"][0]["n_needed_with_these_failures"] == stats.samples_to_certify(1e-3, 1e-6, 1)
    # Enough samples for the failures found: the one failure allowed costs no margin.
    n = stats.samples_to_certify(1e-3, 1e-6, 1)
    c = cert(n, 1)
    assert c["certified"] and c["rows"][0]["margin_shortfall"] == 0.0
    # The statement says which distribution, how many samples, eps, beta, the violations and the bound.
    text = "\n".join(chance.statement(cert(13_808, 0)))
    for part in ("<= 0.001", "confidence 0.999999", "beta = 1e-06", "a test distribution", "0 violations in 13808",
                 "NOT certified", "13809 samples"):  # fmt: skip
        assert part in text, part


def test_a_sampled_delay_draws_every_integer_of_its_range_equally_often():
    sim = {"mode": "sampled", "control_period": 0.02, "T": 1.0}
    d = {"sim": sim, "sensing": {"delay_periods": {"integers": [0, 6]}}}
    cfg, space = S.from_config(d)
    assert cfg.settings.max_delay_periods == 6  # the queue is sized by the largest delay
    assert cfg.scenario.sensing.delay_periods == 6  # the nominal scenario's delay
    (component,) = space.sampled
    assert (component.name, component.kind, component.support()) == ("sensing.delay_periods", "integers", (0.0, 6.0))
    u = jax.vmap(lambda i: S.draw_u(3, i, 1, jnp.float64)[0])(jnp.arange(7000))
    x = np.asarray(jax.vmap(lambda v: S.values(space, v))(u))[:, 0]
    assert np.all(x == np.round(x)) and x.min() == 0 and x.max() == 6
    counts = np.bincount(x.astype(int), minlength=7)
    assert sps.chisquare(counts).pvalue > 1e-3, counts
    sc = S.scenario_of(space, cfg.scenario, jnp.asarray([4.0]), jnp.asarray(9, jnp.int32))
    assert float(sc.sensing.delay_periods) == 4.0 and int(sc.sensing.seed) == 9
    exported = S.sample_config(cfg.resolved, space, np.asarray([4.0]), 9)
    assert exported["sensing"]["delay_periods"] == 4 and isinstance(exported["sensing"]["delay_periods"], int)
    # The start of the delayed loop, a static setting of the scenario's [sensing].
    d["sensing"]["delay_start"] = "first_command"
    cfg, _ = S.from_config(d)
    assert cfg.settings.delay_start == "first_command" and cfg.resolved["sensing"]["delay_start"] == "first_command"
    assert cfg.scenario.sensing.delay_periods == 6
    # The certificate names it among the distribution its fresh samples come from.
    assert "sensing.delay_periods ~ integers[0.0, 6.0]" in chance.distribution(space)["summary"]


# A one-gain problem (k_b tied over the axes) where the cost (effort) wants a smaller gain than the
# constraint allows: on its 16 training samples, a dense grid finds the boundary of the surrogate.
ONE_GAIN = {
    "initial": {"pose": [{"uniform": [-0.5, -0.3]}, 0.1, 0.3]},
    "disturbance": {"bias": [{"uniform": [0.0, 4.0]}, 0.0, 0.0]},
    "sim": {"T": 3.0, "integrator": "euler"},
    "sampling": {"n": 10},
    "cost": {"tracking": 0.0, "barrier": 0.0, "effort": 1.0},
    "tune": {"params": ["kb"], "tie_axes": True, "n_train": 16, "n_train_max": 16, "n_val": 16, "budget": 100_000,
             "max_violation": 0.1, "margin_target": 0.165, "outer_iterations": 6, "inner_iterations": 15},
}  # fmt: skip


@pytest.mark.slow
def test_the_constrained_tuner_lands_on_the_boundary_a_dense_grid_finds():
    tuner = T.Tuner.from_dict(ONE_GAIN)
    idx = jnp.asarray(tuner.train_set())
    problem = tuner.problem
    aux_of = jax.jit(jax.vmap(lambda t: T._objective.loss(tuner.objective, t, problem, idx)[1]))
    grid = np.linspace(np.log(2.3), np.log(3.0), 36)
    aux = aux_of(jnp.asarray(grid)[:, None])
    g, f = np.asarray(aux["constraint"]), np.asarray(aux["objective"])
    # The cost alone would take an infeasible gain; the feasible set is the gains above one boundary.
    assert g[np.argmin(f)] > 0
    feasible = g <= 0
    first = int(np.argmax(feasible))
    assert first > 0 and np.all(feasible[first:]) and not np.any(feasible[:first])
    # The boundary: g is smooth there, so linear between the two grid points around it (2 % apart).
    lo, hi = grid[first - 1], grid[first]
    boundary = math.exp(lo + (hi - lo) * g[first - 1] / (g[first - 1] - g[first]))
    # g <= 0 implies P(margin < target) <= eps on these samples, at every grid point.
    from tuning.tune import objective as O

    margins = np.asarray(
        jax.vmap(lambda t: O.Objective.rows(tuner.objective, problem, tuner.param.to_gains(t), idx)[2])(
            jnp.asarray(grid[feasible])[:, None]
        )
    )
    assert np.all(np.mean(margins < ONE_GAIN["tune"]["margin_target"], axis=1) <= 0.1)
    # The augmented Lagrangian's last iterate: on the boundary, on its feasible side up to 1e-6 of margin.
    iterates = []
    oracle = Oracle(tuner, on_iterate=lambda theta, value, extra: iterates.append((theta, extra)))
    chance.augmented_lagrangian(oracle, tuner, np.asarray(tuner.theta0()))
    theta, extra = iterates[-1]
    assert extra["constraint"] <= 1e-6
    assert math.exp(theta[0]) == pytest.approx(boundary, rel=3e-3)
    assert extra["multiplier"] > 0  # an active constraint, its multiplier learned
    assert [e["outer"] for _, e in iterates] == sorted(e["outer"] for _, e in iterates)


SAMPLED = {
    "initial": {"pose": [{"uniform": [-0.5, -0.3]}, 0.1, 0.3]},
    "sim": {"T": 1.0, "mode": "sampled", "control_period": 0.02, "integrator": "euler"},
    "sensing": {"pose_noise_std": [{"uniform": [0.0, 0.02]}, 0.01, 0.01], "delay_periods": {"integers": [0, 3]}},
    "sampling": {"n": 10},
    "cost": {"tracking": 1.0, "barrier": 0.01, "effort": 1e-3},
    "tune": {"params": ["ka", "kb"], "tie_axes": True, "max_violation": 0.1, "margin_target": 0.3},
}


@pytest.mark.slow
def test_the_gradient_through_a_delayed_noisy_loop_is_what_central_differences_give():
    tuner = T.Tuner.from_dict(SAMPLED)
    idx = np.arange(8, dtype=np.int32)
    theta = jnp.asarray(tuner.theta0())
    multipliers = (0.5, 10.0)  # the augmented Lagrangian's loss, constraint term active
    value, aux, g_fwd = tuner.value_and_grad(theta, idx, "forward", multipliers)  # the tuner's default mode
    assert float(aux["constraint"]) > -multipliers[0] / multipliers[1]  # lam + rho g > 0: the term is active
    m = jnp.asarray(multipliers)
    f = jax.jit(lambda t: T._objective.loss(tuner.objective, t, tuner.problem, jnp.asarray(idx), None, None, m)[0])
    assert float(f(theta)) == pytest.approx(float(value), rel=1e-12)
    for i in range(theta.size):  # the slice along each parameter
        h = 1e-6
        e = jnp.zeros_like(theta).at[i].set(h)
        fd = (float(f(theta + e)) - float(f(theta - e))) / (2 * h)
        assert float(g_fwd[i]) == pytest.approx(fd, rel=1e-5, abs=1e-9)


@pytest.mark.slow
def test_a_run_that_does_not_certify_says_so_exits_0_and_marks_it_false(tmp_path, capsys):
    d = json.loads(json.dumps({k: v for k, v in ONE_GAIN.items() if k != "disturbance"}))
    d["sim"]["T"] = 1.0
    d["tune"].update(max_violation=0.001, confidence=0.99, n_certify=64, n_train=4, n_train_max=4, n_val=8,
                     n_test=16, budget=200, outer_iterations=1, inner_iterations=2)  # fmt: skip
    cfg = tmp_path / "c.toml"
    io.write_toml(cfg, d)
    rc = cli.main(["tune", "--config", str(cfg), "--out", str(tmp_path / "out"), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0
    summary = io.read_json(tmp_path / "out" / "summary.json")
    assert summary["certified"] is False and summary["kept"] is None
    cert = summary["test"]["certificate"]
    assert cert["certified"] is False and cert["eps"] == 0.001 and cert["beta"] == pytest.approx(0.01)
    assert [r["n"] for r in cert["rows"]] == [64, 64] and summary["test"]["tuned"]["satisfaction"]["n"] == 64
    assert cert["distribution"] == chance.distribution(T.Tuner.from_dict(d).mc.space)
    for text in (out, (tmp_path / "out" / "comparison.md").read_text()):
        assert "NOT certified" in text and "kept: none certified" in text
        assert "0 violations in 64 fresh samples" in text or "violations in 64 fresh samples" in text
