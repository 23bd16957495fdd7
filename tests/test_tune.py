"""Gain tuning: gradients of the full cost, a known optimum, resume, held-out improvement."""

import csv
import itertools
import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import config as OC
from omnijax.controller import Gains
from omnijax.schema import ConfigError
from tests import helpers as H
from tuning import io
from tuning.tune import cost as C
from tuning.tune import tuner as T
from tuning.tune.params import gain_columns
from tuning.tune.report import comparison_table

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


@pytest.mark.slow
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


@pytest.mark.slow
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
    _check_run_folder(a, tmp_path / "full", full, steps=6, val_every=2)
    _check_run_folder(c, tmp_path / "cut", resumed, steps=6, val_every=2)
    assert _log(tmp_path / "cut") == _log(tmp_path / "full")  # the resumed log is the uninterrupted one


GAIN_COLUMNS = ["ka1", "ka2", "ka3", "kb1", "kb2", "kb3", "eps", "gamma_d"]


def _log(folder):
    with open(folder / "log.csv", newline="") as f:
        return list(csv.DictReader(f))


def _gains_of(row):
    return Gains(
        ka=[float(row[f"ka{i}"]) for i in (1, 2, 3)],
        kb=[float(row[f"kb{i}"]) for i in (1, 2, 3)],
        eps=float(row["eps"]),
        gamma_d=float(row["gamma_d"]),
    )


def _check_run_folder(tuner, folder, result, steps, val_every):
    """What a finished run leaves on disk: summary.json is the result, log.csv one row per step with
    the logged columns, gains.toml the best validated gains."""
    assert io.read_json(folder / "summary.json") == json.loads(json.dumps(result))
    rows = _log(folder)
    assert [int(r["step"]) for r in rows] == list(range(1, steps + 1))
    names = list(rows[0])
    assert names[:2] == ["step", "loss"] and names[-9:] == ["grad_norm", *GAIN_COLUMNS]
    assert {"tracking", "barrier", "effort", "violating", "worst_margin"} <= set(names)
    # Validation every val_every steps; the best gains are the logged gains of the best validated
    # step (or the start's, if no step beat it).
    val = result["validation"]
    assert [s for s, _ in val] == list(range(0, steps + 1, val_every))
    best_step, best_val = min(val, key=lambda v: v[1])
    assert result["best_validation_cost"] == best_val
    start = tuner.param.to_gains(tuner.theta0())
    best = gain_columns(_gains_of(rows[best_step - 1]) if best_step else start)
    assert result["best_gains"] == best
    toml = OC.read_toml(folder / "gains.toml")
    assert toml == {
        "gains": {
            "ka": [best["ka1"], best["ka2"], best["ka3"]],
            "kb": [best["kb1"], best["kb2"], best["kb3"]],
            "eps": best["eps"],
            "gamma_d": best["gamma_d"],
        }
    }
    # The logged loss of a step is the training cost at the gains before it, on that step's batch.
    theta = [tuner.theta0()] + [jnp.asarray(tuner.param.from_gains(_gains_of(r))) for r in rows[:-1]]
    for k in (0, steps - 1):
        value, _ = tuner.evaluate(theta[k], tuner.train_indices(k))
        np.testing.assert_allclose(float(rows[k]["loss"]), float(value), rtol=1e-9)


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
    comparison = (tmp_path / "comparison.md").read_text()
    assert "| tuned |" in comparison and comparison == comparison_table(result["test"]) + "\n"
    assert "[gains]" in (tmp_path / "gains.toml").read_text()
    H.assert_png(tmp_path / "learning_curves.png", "learning_curves")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["gradient_mode"] == "reverse"
    assert result["test"]["tuned"]["gains"] == result["best_gains"]
    _check_run_folder(tuner, tmp_path, result, steps=8, val_every=2)


@pytest.mark.slow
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


class _QuadraticTuner:
    """A stand-in `Tuner` for `tuning.tune.baseline.random_search` (duck-typed): theta is the start
    gains themselves, the loss ||theta - star||^2 on any indices; every call of `evaluate` is recorded."""

    dtype = jnp.float64

    def __init__(self, start, star, batch=3, n_train=10):
        self.star, self.batch, self.n_train = np.asarray(star, float), batch, n_train
        self.param = types.SimpleNamespace(from_gains=lambda g: np.asarray(g, float))
        self.mc = types.SimpleNamespace(cfg=types.SimpleNamespace(controller=types.SimpleNamespace(gains=start)))
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    def val_indices(self):
        return np.arange(1000, 1008, dtype=np.int32)

    def train_indices(self, step):
        rng = np.random.default_rng(step)
        return rng.choice(self.n_train, size=self.batch, replace=False).astype(np.int32)

    def cost(self, theta):
        return float(np.sum((np.asarray(theta) - self.star) ** 2))

    def evaluate(self, theta, indices):
        assert isinstance(theta, jax.Array) and theta.dtype == self.dtype
        self.calls.append((np.asarray(theta), np.asarray(indices)))
        return jnp.sum((theta - jnp.asarray(self.star)) ** 2), {}

    def split_calls(self):
        val = self.val_indices()
        training = [(t, i) for t, i in self.calls if not np.array_equal(i, val)]
        validation = [(t, i) for t, i in self.calls if np.array_equal(i, val)]
        return training, validation


@pytest.mark.parametrize("budget", [600, 615, 14])
def test_random_search_spends_at_most_its_budget_and_reports_the_rollouts_it_evaluated(budget):
    from tuning.tune.baseline import random_search

    tuner = _QuadraticTuner(start=[0.0, 0.0], star=[1.0, -0.5])
    r = random_search(tuner, budget, population=4, sigma=0.2, seed=3)
    per_iteration = (4 + 1) * 3  # the incumbent and 4 candidates, on a batch of 3
    training, validation = tuner.split_calls()
    assert len(training) + len(validation) == len(tuner.calls)
    used = sum(len(i) for _, i in training)
    it = r["iterations"]
    assert it == budget // per_iteration and used == it * per_iteration
    assert used <= budget < used + per_iteration  # never over, and no affordable iteration left out
    assert [x for x, _ in r["curve"]] == [k * per_iteration for k in range(it + 1)]  # rollouts: training only
    # Iteration k scores the incumbent first, then its candidates, all on the step's minibatch k.
    for k in range(it):
        calls = training[k * 5 : (k + 1) * 5]
        assert all(np.array_equal(i, tuner.train_indices(k)) for _, i in calls)
        np.testing.assert_array_equal(calls[0][0], validation[k][0])
    # One validation per curve point, at the incumbent, and the incumbent's cost never rises.
    assert len(validation) == it + 1
    costs = [y for _, y in r["curve"]]
    np.testing.assert_allclose(costs, [tuner.cost(t) for t, _ in validation], rtol=1e-14)
    assert all(b <= a for a, b in itertools.pairwise(costs))
    assert r["curve"][0][1] == tuner.cost([0.0, 0.0])
    np.testing.assert_array_equal(r["theta"], validation[-1][0])


def test_random_search_moves_toward_the_known_minimiser_and_is_reproducible():
    from tuning.tune.baseline import random_search

    start, star = np.array([0.0, 0.0]), np.array([1.0, -0.5])
    a = random_search(_QuadraticTuner(start, star), 600, population=4, sigma=0.2, seed=3)
    distance = np.linalg.norm(np.asarray(a["theta"]) - star)
    assert a["iterations"] == 40 and distance < 0.1  # from 1.12 away, by steps of sigma = 0.2 (0.018 here)
    assert a["curve"][-1][1] < 0.01 * a["curve"][0][1]
    b = random_search(_QuadraticTuner(start, star), 600, population=4, sigma=0.2, seed=3)
    c = random_search(_QuadraticTuner(start, star), 600, population=4, sigma=0.2, seed=4)
    assert a["theta"] == b["theta"] and a["curve"] == b["curve"] and a["theta"] != c["theta"]
