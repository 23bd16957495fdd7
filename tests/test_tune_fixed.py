"""The careful user's options of the population methods and L-BFGS: CMA-ES and random search on
L-BFGS's nested fixed training sets (`fresh_batches = "stages"`), sigma per coordinate (in theta or
as fractions of the gains), and one padded gradient program for every L-BFGS stage (`pad_stages`)."""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax.schema import ConfigError
from tests import helpers as H
from tuning.tune import methods as M
from tuning.tune import objective as O
from tuning.tune import tuner as T
from tuning.tune.oracle import Budget, Oracle

PROBLEM = {
    "initial": {"pose": [{"uniform": [-0.5, -0.3]}, 0.1, 0.3]},
    "sim": {"T": 1.0, "integrator": "euler"},
    "sampling": {"n": 10},
    "tune": {"params": ["ka", "kb", "eps"], "n_train": 4, "n_train_max": 16, "n_val": 4, "population": 4},
}


def _tuner(**tune):
    d = json.loads(json.dumps(PROBLEM))
    d["tune"].update(tune)
    return T.Tuner.from_dict(d)


def _record(monkeypatch, tuner) -> list:
    """Stands in for the tuner's compiled population loss (a quadratic: nothing compiles) and
    records every batch of candidates and indices a method asks for: [(thetas, indices), ...]."""
    calls: list[tuple[np.ndarray, np.ndarray]] = []

    def evaluate_many(self, thetas, indices):
        calls.append((np.asarray(thetas), np.asarray(indices)))
        return np.sum((np.asarray(thetas) - 1.0) ** 2, axis=1)

    monkeypatch.setattr(type(tuner), "evaluate_many", evaluate_many)
    return calls


def _run_method(method, tuner) -> None:
    with pytest.raises(Budget):  # the population methods run until the budget stops them
        M.METHODS[method](Oracle(tuner), tuner, np.asarray(tuner.theta0(), np.float64))


@pytest.mark.parametrize("method", ["cma", "random"])
def test_population_methods_on_stages_evaluate_exactly_the_stage_sets_by_budget_share(monkeypatch, method):
    tuner = _tuner(method=method, fresh_batches="stages", budget=640)
    calls = _record(monkeypatch, tuner)
    _run_method(method, tuner)
    rows = 4 + (method == "random")  # (the incumbent and) 4 candidates
    assert tuner.train_sizes() == [4, 16]
    # Stage 0 (the first 4 samples) until half the budget (320 rollouts), then stage 1 (the first 16).
    sets = [tuple(idx.tolist()) for _, idx in calls]
    first = -(-320 // (rows * 4))  # generations that start below 320 rollouts
    assert sets[:first] == [tuple(range(4))] * first
    assert set(sets[first:]) == {tuple(range(16))}
    assert len(sets) == first + (640 - first * rows * 4) // (rows * 16)


def test_a_replayed_run_on_stages_retraces_the_logged_one(monkeypatch):
    tuner = _tuner(method="cma", fresh_batches="stages", budget=640, sigma={"ka": 0.1})
    calls = _record(monkeypatch, tuner)
    theta0 = np.asarray(tuner.theta0(), np.float64)
    first = Oracle(tuner)
    with pytest.raises(Budget):
        M.cma_es(first, tuner, theta0)
    n = len(calls)
    replay = Oracle(tuner, log=first.log[:10])  # a run killed after 10 generations, resumed
    with pytest.raises(Budget):
        M.cma_es(replay, tuner, theta0)
    assert len(calls) == 2 * n - 10 and replay.log == first.log and replay.spent == first.spent


def test_fresh_batches_stays_what_it_was():
    tuner = _tuner(method="cma")
    assert list(tuner.train_indices(1, spent=1e9)) == list(range(32, 64))  # fresh: the step's, not the stage's
    sub = _tuner(method="cma", fresh_batches=False, batch=3).train_indices(0)
    assert len(sub) == 3 and set(sub) <= set(range(4))


@pytest.mark.parametrize("method", ["cma", "random"])
def test_sigma_per_coordinate_reaches_the_first_generation(monkeypatch, method):
    sigma = {"ka": [0.05, 0.2, 0.8], "kb": 1.5}  # eps left out: 0.3
    tuner = _tuner(method=method, sigma=sigma, population=4000, batch=4, budget=4001 * 4)  # one generation
    calls = _record(monkeypatch, tuner)
    _run_method(method, tuner)
    expected = [0.05, 0.2, 0.8, 1.5, 1.5, 1.5, 0.3]
    np.testing.assert_array_equal(tuner.sigmas(), expected)
    thetas = calls[0][0][method == "random" :]  # random search: the incumbent first
    spread = np.std(thetas - np.asarray(tuner.theta0()), axis=0)
    np.testing.assert_allclose(spread, expected, rtol=0.05)


def test_auto_sigma_pilots_three_step_sizes_on_common_samples_and_goes_on_from_the_best(monkeypatch):
    tuner = _tuner(method="cma", sigma="auto", batch=4, budget=2000)
    calls = _record(monkeypatch, tuner)
    made: list = []
    real = M._cma
    monkeypatch.setattr(M, "_cma", lambda *a: made.append(real(*a)) or made[-1])
    oracle = Oracle(tuner)
    theta0 = np.asarray(tuner.theta0(), np.float64)
    with pytest.raises(Budget):
        M.cma_es(oracle, tuner, theta0)
    g = M.PILOT_GENERATIONS
    for k in range(g):  # every pilot's generation k on step k's samples
        for i in range(3):
            assert list(calls[3 * k + i][1]) == list(tuner.train_indices(k))
    first = [c[0] - theta0 for c in calls[:3]]  # generation 0: the same draws at 1/3, 1 and 3 times the base
    np.testing.assert_allclose(3 * first[0], first[1], rtol=1e-12)
    np.testing.assert_allclose(first[2], 3 * first[1], rtol=1e-12)
    means, val = calls[3 * g]
    assert list(val) == list(tuner.val_indices()) and means.shape[0] == 3  # the pilots' means, validated
    assert list(calls[3 * g + 1][1]) == list(tuner.train_indices(g))  # then the run goes on from step g
    best = int(np.argmin(np.sum((means - 1.0) ** 2, axis=1)))
    assert [es.countiter > g for es in made] == [i == best for i in range(3)]  # ... with the best pilot
    assert oracle.spent == sum(t.shape[0] * len(i) for t, i in calls)  # the validation rows counted too


def test_relative_sigma_moves_each_gain_by_that_fraction():
    tuner = _tuner(method="cma", sigma={"ka": 0.01, "kb": 0.02}, sigma_units="relative")
    theta0, sigmas = np.asarray(tuner.theta0(), float), tuner.sigmas()
    assert np.all(sigmas[:3] > 0.01)  # k_a is sigmoid-bounded below its feasibility limit: steps grow
    np.testing.assert_allclose(sigmas[3:], [0.02, 0.02, 0.02, 0.3], rtol=1e-15)  # log gains: as given
    g0 = np.concatenate([np.asarray(v, float).ravel() for v in tuner.param.to_gains(jnp.asarray(theta0))[:3]])
    moved = []
    for i in range(theta0.size):
        g = tuner.param.to_gains(jnp.asarray(theta0 + np.eye(theta0.size)[i] * sigmas[i]))
        moved.append((np.concatenate([np.asarray(v, float).ravel() for v in g[:3]]) / g0 - 1.0)[i])
    np.testing.assert_allclose(moved[:6], [0.01] * 3 + [0.02] * 3, rtol=0.05)  # to first order
    assert _tuner(method="cma").isotropic_sigma() and not tuner.isotropic_sigma()


@pytest.mark.parametrize(
    "tune, message",
    [
        ({"sigma": -1}, "tune.sigma = -1 must be > 0"),
        ({"sigma": "wide"}, "tune.sigma = 'wide' must be a number > 0, \"auto\" or a table"),
        ({"sigma": "auto", "method": "random"}, "tune.sigma = 'auto' is for method = 'cma'"),
        ({"sigma": {"kx": 0.1}}, "tune.sigma.kx = 0.1 names no gain"),
        ({"sigma": {"ka": 0}}, "tune.sigma.ka = 0 must be > 0"),
        ({"sigma": {"ka": [0.1, 0.2]}}, "tune.sigma.ka = [0.1, 0.2] must have exactly 3 entries"),
        ({"sigma": {"eps": [0.1, 0.2, 0.3]}}, "tune.sigma.eps = [0.1, 0.2, 0.3] must be one number > 0"),
        ({"sigma": {"kb": [0.1, 0.2, 0.3]}, "tie_axes": True}, "tune.sigma.kb = [0.1, 0.2, 0.3] must be one number"),
        ({"sigma_units": "gain"}, "tune.sigma_units = 'gain' must be one of 'theta', 'relative'"),
        ({"fresh_batches": "stage"}, "tune.fresh_batches = 'stage' must be true, false or 'stages'"),
        ({"fresh_batches": "stages", "method": "adam"}, "tune.fresh_batches = 'stages' is for method = 'cma'"),
        ({"pad_stages": True, "risk": "cvar_cost"}, "tune.pad_stages = true needs risk = 'mean'"),
    ],
)
def test_bad_sampling_and_step_size_options_are_refused_naming_the_field(tune, message):
    with pytest.raises(ConfigError) as e:
        _tuner(**tune)
    assert message in str(e.value)


# Stages 3, 7: a padded stage of odd size over two devices.
CROSSING = {**H.CROSSING_TUNE, "tune": {"n_train": 3, "n_train_max": 7}}


def _log(folder):
    with open(folder / "log.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_padded_stages_give_the_unpadded_values_gradients_and_lbfgs_run_from_one_program(tmp_path):
    """Value, aux and gradient in both modes on a set with a crossing sample, then a whole L-BFGS run
    over both stages: the padded tuner's, from its one gradient program, are the unpadded tuner's,
    which compiles a program per stage size. One problem for all of it, so that the runs reuse the
    programs the direct checks compiled."""
    d = json.loads(json.dumps(CROSSING))
    d["tune"].update(method="lbfgs", tie_axes=True, budget=600, n_val=7, validations=2, patience=100)
    plain = T.Tuner.from_dict(d)
    d["tune"]["pad_stages"] = True
    padded = T.Tuner.from_dict(d)
    assert jax.device_count() == 2 and plain.train_sizes() == [3, 7] and padded.padded_size(3) == 7
    theta = jnp.asarray(plain.theta0())
    # A set whose first sample crosses the barrier: the padding copies it, and it holds no NaN.
    rows = jax.jit(plain.objective.rows)
    _, violated, _ = rows(plain.problem, plain.param.to_gains(theta), jnp.arange(16, dtype=jnp.int32))
    crossing, safe = np.flatnonzero(np.asarray(violated)), np.flatnonzero(~np.asarray(violated))
    assert crossing.size and safe.size >= 2
    idx = np.asarray([crossing[0], *safe[:2]], np.int32)
    for mode in ("forward", "reverse"):
        v0, aux0, g0 = plain.value_and_grad(theta, idx, mode)
        v1, aux1, g1 = padded.value_and_grad(theta, idx, mode)
        assert int(aux0["violating"]) == int(aux1["violating"]) == 1
        assert np.isfinite(float(v1)) and np.all(np.isfinite(np.asarray(g1)))
        np.testing.assert_allclose(float(v1), float(v0), rtol=1e-12, atol=0)
        np.testing.assert_allclose(np.asarray(g1), np.asarray(g0), rtol=1e-12, atol=1e-14)
        for k in aux0:
            np.testing.assert_allclose(float(aux1[k]), float(aux0[k]), rtol=1e-12, atol=0)
    # Every stage of the run through the one padded program: no gradient compiled for either stage,
    # while the unpadded run compiles one for its stage of 7.
    with H.compiled() as names:
        padded_result = padded.run(tmp_path / "padded", progress=False, evaluate_test=False)
    assert not [n for n in names if "value_and_grad" in n], names
    with H.compiled() as names:
        plain_result = plain.run(tmp_path / "plain", progress=False, evaluate_test=False)
    assert [n for n in names if "value_and_grad" in n], names
    log, padded_log = _log(tmp_path / "plain"), _log(tmp_path / "padded")
    assert [r["n_train"] for r in log] == [r["n_train"] for r in padded_log]
    assert {r["n_train"] for r in log} == {"3", "7"}
    np.testing.assert_allclose([float(r["loss"]) for r in padded_log], [float(r["loss"]) for r in log], rtol=1e-10)
    for name, value in plain_result["last_gains"].items():
        np.testing.assert_allclose(padded_result["last_gains"][name], value, rtol=1e-8)
    assert padded_result["gradient_rows_by_batch"] == plain_result["gradient_rows_by_batch"]  # real rows counted
    v7, _, g7 = padded.value_and_grad(theta, padded.train_set(7), "forward")
    w7, _, h7 = plain.value_and_grad(theta, plain.train_set(7), "forward")
    np.testing.assert_allclose(float(v7), float(w7), rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.asarray(g7), np.asarray(h7), rtol=1e-12, atol=1e-14)


def test_the_padded_mean_is_the_mean_of_the_counted_samples_only():
    mean, total, lowest, b = O._reducers(5, jnp.asarray(3, jnp.int32), jnp.float64)
    x = jnp.asarray([1.0, 2.0, 4.0, jnp.nan, jnp.inf])  # the padding may hold anything
    assert float(mean(x)) == 7.0 / 3 and float(total(x)) == 7.0 and float(lowest(x)) == 1.0 and float(b) == 3.0
    grad = jax.grad(lambda y: mean(y * y))(jnp.asarray([1.0, 2.0, 4.0, 1e308, 1.0]))
    np.testing.assert_allclose(grad, [2 / 3, 4 / 3, 8 / 3, 0.0, 0.0], rtol=1e-15, atol=0)


@pytest.mark.slow
def test_cma_runs_on_the_stages_with_relative_per_gain_steps(tmp_path):
    tuner = _tuner(method="cma", fresh_batches="stages", sigma={"ka": 0.1, "kb": 0.2}, sigma_units="relative",
                   budget=640, validations=2, patience=100)  # fmt: skip
    result = tuner.run(tmp_path, progress=False, evaluate_test=False)
    stages = [int(r["n_train"]) for r in _log(tmp_path)]
    assert stages == [4] * 20 + [16] * 5  # 320 rollouts on each stage's set, 16 and 64 a generation
    assert result["stopped_by"] == "budget" and result["best_validation_cost"] <= result["initial_validation_cost"]


@pytest.mark.slow
def test_cma_with_the_auto_pilot_runs_on_the_stages_end_to_end(tmp_path):
    tuner = _tuner(method="cma", fresh_batches="stages", sigma="auto", sigma_units="relative", budget=640,
                   validations=2, patience=100)  # fmt: skip
    result = tuner.run(tmp_path, progress=False, evaluate_test=False)
    # The pilot: 3 x 3 generations of 4 x 4 rows and 3 x 4 validation rows (156 rollouts), then stage 0
    # until 320 rollouts and stage 1 (64 a generation) until the budget.
    assert [int(r["n_train"]) for r in _log(tmp_path)] == [4] * 11 + [16] * 4
    assert result["rollouts"] == 156 + 11 * 16 + 4 * 64 and result["forward_rows"] == result["rollouts"]
