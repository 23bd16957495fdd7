"""Gain tuning: gradients of the full cost, a known optimum, resume, held-out improvement."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax.schema import ConfigError
from tuning.tune import cost as C
from tuning.tune import tuner as T

CROSSING = {
    "disturbance": {"bias": [{"uniform": [0.0, 8.0]}, 0.0, 0.0]},
    "initial": {"pose": [{"uniform": [-0.55, -0.45]}, 0.2, 0.1]},
    "sim": {"T": 2.0},
    "sampling": {"n": 10},
    "cost": {"tracking": 1.0, "barrier": 0.05, "effort": 1e-3},
}


def test_relaxed_log_barrier_is_exact_inside_and_c2_at_delta():
    d = 0.05
    q = jnp.array([1.0, 0.5, 0.06])
    np.testing.assert_allclose(C.relaxed_log_barrier(q, d), -np.log(q))
    f = lambda x: C.relaxed_log_barrier(x, d)  # noqa: E731
    for g in (f, jax.grad(f), jax.grad(jax.grad(f))):
        np.testing.assert_allclose(g(d - 1e-9), g(d + 1e-9), rtol=1e-6)
    bad = jnp.array([0.0, -3.0])
    assert np.all(np.isfinite(f(bad))) and np.all(np.isfinite(jax.vmap(jax.grad(f))(bad)))


def test_cvar_is_the_mean_of_the_worst_tail():
    x = jnp.arange(10.0)
    assert float(C.cvar(x, 0.8)) == 8.5 and float(C.cvar(x, 0.0)) == 4.5


def test_tuning_cost_gradient_matches_differences_and_forward_mode_with_crossing_samples():
    tuner = T.Tuner.from_dict(CROSSING)
    idx = np.arange(8, dtype=np.int32)
    theta = jnp.asarray(tuner.param.from_gains(tuner.mc.cfg.controller.gains))
    value, aux, g_rev = tuner.value_and_grad(theta, idx, "reverse")
    assert 0 < int(aux["violating"]) < 8  # the batch holds barrier-crossing scenarios
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(g_rev)))
    _, _, g_fwd = tuner.value_and_grad(theta, idx, "forward")
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-9, atol=1e-12)
    f = jax.jit(lambda t: tuner.evaluate(t, idx)[0])
    fd = np.zeros(theta.size)
    for i in range(theta.size):
        h = 1e-6
        e = jnp.zeros_like(theta).at[i].set(h)
        fd[i] = (float(f(theta + e)) - float(f(theta - e))) / (2 * h)
    np.testing.assert_allclose(g_rev, fd, rtol=1e-5, atol=1e-9)


def _one_gain_problem(**tune):
    d = {
        "initial": {"pose": [{"uniform": [-0.5, -0.3]}, 0.1, 0.3]},
        "sim": {"T": 3.0},
        "sampling": {"n": 10},
        "cost": {"tracking": 1.0, "barrier": 0.0, "effort": 0.02},
        "tune": {
            "params": ["kb"],
            "tie_axes": True,
            "fresh_batches": False,
            "n_train": 4,
            "batch": 4,
            "n_val": 4,
            "patience": 100,
            "schedule": "constant",
            **tune,
        },
    }
    return T.Tuner.from_dict(d)


def test_tuner_finds_a_known_optimum_of_one_gain(tmp_path):
    tuner = _one_gain_problem(steps=60, learning_rate=0.1, val_every=60)
    idx = tuner.train_indices(0)
    # Dense 1-D sweep of log(kb): the optimum the tuner must find.
    grid = np.linspace(np.log(0.3), np.log(8.0), 81)
    sweep = jax.vmap(lambda t: tuner.evaluate(t[None], idx)[0])(jnp.asarray(grid))
    k = int(np.argmin(np.asarray(sweep)))
    assert 0 < k < len(grid) - 1  # an interior optimum
    result = tuner.run(tmp_path, progress=False, evaluate_test=False)
    found = np.log(result["best_gains"]["kb1"])
    assert abs(found - grid[k]) <= 2 * (grid[1] - grid[0])
    assert result["best_gains"]["kb1"] == result["best_gains"]["kb2"] == result["best_gains"]["kb3"]


def test_interrupted_run_resumes_to_the_same_gains(tmp_path):
    a = _one_gain_problem(steps=6, learning_rate=0.2, val_every=2)
    full = a.run(tmp_path / "full", progress=False, evaluate_test=False)
    b = _one_gain_problem(steps=6, learning_rate=0.2, val_every=2)
    part = b.run(tmp_path / "cut", progress=False, stop_after=3, evaluate_test=False)
    assert not part["finished"] and part["steps"] == 3
    c = _one_gain_problem(steps=6, learning_rate=0.2, val_every=2)
    resumed = c.run(tmp_path / "cut", progress=False, evaluate_test=False)
    assert resumed["finished"] and resumed["best_gains"] == full["best_gains"]
    assert resumed["validation"] == full["validation"]
    assert (tmp_path / "cut" / "gains.toml").read_text() == (tmp_path / "full" / "gains.toml").read_text()


@pytest.mark.slow
def test_tuning_from_paper_gains_lowers_held_out_cost_and_certifies_on_fresh_samples(tmp_path):
    # The shipped tuning config (experiments/configs/tune_paper.toml), at a small scale.
    import tomllib
    from pathlib import Path

    with open(Path(__file__).parents[1] / "experiments" / "configs" / "tune_paper.toml", "rb") as f:
        d = tomllib.load(f)
    d["sim"]["T"] = 5.0
    d["tune"].update(steps=8, batch=16, n_val=32, val_every=2, n_test=64, learning_rate=0.05)
    tuner = T.Tuner.from_dict(d)
    result = tuner.run(tmp_path, progress=False)
    assert result["finished"] and result["best_validation_cost"] < result["initial_validation_cost"]
    train_end = result["train_index_range"][1]
    val_lo, val_hi = result["validation_index_range"]
    test_lo, test_hi = result["test"]["test_index_range"]
    assert train_end <= val_lo < val_hi <= test_lo < test_hi  # disjoint: never the training samples
    for label in ("initial", "tuned"):
        s = result["test"][label]["satisfaction"]
        assert s["n"] == 64 and s["clopper_pearson"][0] <= s["p_hat"] <= s["clopper_pearson"][1]
    assert "| tuned |" in (tmp_path / "comparison.md").read_text()
    assert "[gains]" in (tmp_path / "gains.toml").read_text()
    assert (tmp_path / "learning_curves.png").stat().st_size > 10_000
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["gradient_mode"] == "reverse"


def test_bounds_and_risk_options():
    d = dict(
        CROSSING,
        tune={
            "params": ["kb", "eps"],
            "tie_axes": True,
            "bounds": {"kb": [0.5, 10.0]},
            "risk": "cvar_cost",
            "alpha": 0.5,
        },
    )
    tuner = T.Tuner.from_dict(d)
    theta = jnp.asarray(tuner.param.from_gains(tuner.mc.cfg.controller.gains))
    assert theta.shape == (2,)
    gains = tuner.param.to_gains(theta)
    np.testing.assert_allclose(gains.kb, [2.0, 2.0, 2.0])
    np.testing.assert_allclose(gains.eps, 3.0)
    far = tuner.param.to_gains(jnp.array([50.0, 0.0]))
    assert float(far.kb[0]) <= 10.0  # the sigmoid keeps kb inside its bounds
    idx = np.arange(8, dtype=np.int32)
    cvar, _ = tuner.evaluate(theta, idx)
    mean_tuner = T.Tuner.from_dict(dict(d, tune=dict(d["tune"], risk="mean")))
    mean, _ = mean_tuner.evaluate(theta, idx)
    assert float(cvar) > float(mean)  # the worst half costs more than the average
    with pytest.raises(ConfigError, match=r"tune\.bounds\.kb"):
        T.Tuner.from_dict(dict(d, tune=dict(d["tune"], bounds={"kb": [3.0, 10.0]})))  # start outside
