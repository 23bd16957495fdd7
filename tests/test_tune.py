"""Gain tuning: gradients of the full cost, every method on a known optimum, equal budgets counted
by a wrapper, resume after a kill, held-out improvement on the shipped config."""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import config as OC
from omnijax.schema import ConfigError
from tests import helpers as H
from tuning import io
from tuning.tune import cost as C
from tuning.tune import tuner as T
from tuning.tune.params import gain_columns, gains_from_columns, read_gains_toml
from tuning.tune.report import comparison_table

CROSSING = H.CROSSING_TUNE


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
    theta = jnp.asarray(tuner.theta0())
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
    # The population form scores several parameter vectors at once, each as the single form does.
    many = tuner.evaluate_many(jnp.stack([theta, theta + 0.1]), idx)
    np.testing.assert_allclose(many, [float(f(theta)), float(f(theta + 0.1))], rtol=1e-12)


# A one-gain problem (k_b tied over the axes) on four scenarios that every method sees at every
# evaluation: its minimiser is found by a dense grid of the same cost.
ONE_GAIN = {
    "initial": {"pose": [{"uniform": [-0.5, -0.3]}, 0.1, 0.3]},
    "sim": {"T": 3.0, "integrator": "euler"},
    "sampling": {"n": 10},
    "cost": {"tracking": 1.0, "barrier": 0.0, "effort": 0.02},
    "tune": {"params": ["kb"], "tie_axes": True, "fresh_batches": False, "n_train": 4, "n_train_max": 4, "batch": 4,
             "n_val": 4,
             "patience": 100, "schedule": "constant", "grad_cost": 5.0},
}  # fmt: skip


def _one_gain(**tune):
    d = json.loads(json.dumps(ONE_GAIN))
    d["tune"].update(tune)
    return T.Tuner.from_dict(d)


@pytest.fixture(scope="module")
def one_gain_optimum():
    tuner = _one_gain(method="lbfgs")
    grid = np.linspace(np.log(0.3), np.log(8.0), 161)
    sweep = np.asarray(tuner.evaluate_many(jnp.asarray(grid)[:, None], tuner.train_set()))
    k = int(np.argmin(sweep))
    assert 0 < k < len(grid) - 1  # an interior optimum
    return grid, sweep, k


def _last_log_kb(result):
    return np.log(result["last_gains"]["kb1"])


@pytest.mark.slow
@pytest.mark.parametrize(
    "method, tune",
    [("lbfgs", {"budget": 1500}), ("adam", {"budget": 1500, "learning_rate": 0.1})],
)
def test_each_gradient_method_lands_on_the_known_optimum(tmp_path, one_gain_optimum, method, tune):
    grid, _, k = one_gain_optimum
    tuner = _one_gain(method=method, **tune)
    result = tuner.run(tmp_path, progress=False, evaluate_test=False)
    step = grid[1] - grid[0]
    tolerance = {"lbfgs": 1, "adam": 3}[method] * step  # L-BFGS converges; Adam's constant step dithers
    assert abs(_last_log_kb(result) - grid[k]) <= tolerance
    assert result["last_gains"]["kb1"] == result["last_gains"]["kb2"] == result["last_gains"]["kb3"]


@pytest.mark.slow
def test_lbfgs_stages_end_on_the_optimum_of_the_largest_training_set(tmp_path):
    tuner = _one_gain(method="lbfgs", budget=3000, n_train_max=16)
    assert tuner.train_sizes() == [4, 16]
    assert set(tuner.train_set(4)) <= set(tuner.train_set(16))  # nested sets
    grid = np.linspace(np.log(0.3), np.log(8.0), 161)
    sweep = np.asarray(tuner.evaluate_many(jnp.asarray(grid)[:, None], tuner.train_set(16)))
    result = tuner.run(tmp_path, progress=False, evaluate_test=False)
    assert abs(_last_log_kb(result) - grid[int(np.argmin(sweep))]) <= grid[1] - grid[0]
    batches = dict(result["gradient_rows_by_batch"])
    assert set(batches) == {4, 16} and batches[16] > 0
    assert [m["batch"] for m in result["measurement"]] == [4, 16]  # a measured ratio per stage


@pytest.mark.slow
@pytest.mark.parametrize("method", ["cma", "random"])
def test_the_derivative_free_methods_run_and_improve_on_the_start(tmp_path, one_gain_optimum, method):
    _, sweep, k = one_gain_optimum
    tuner = _one_gain(method=method, budget=400, population=4, sigma=0.5)
    start = float(tuner.evaluate(tuner.theta0(), tuner.train_set())[0])
    result = tuner.run(tmp_path, progress=False, evaluate_test=False)
    last = float(tuner.evaluate(jnp.asarray([_last_log_kb(result)]), tuner.train_set())[0])
    # Better than the start by at least half of what the grid's optimum gains on it.
    assert start - last >= 0.5 * (start - sweep[k]) > 0
    per_iteration = (4 + (method == "random")) * 4  # (the incumbent and) 4 candidates on 4 rows
    assert result["iterations"] == 400 // per_iteration


class _Counting:
    """Counts every row the tuner's compiled functions evaluate (the test's own wrapper)."""

    def __init__(self, tuner, monkeypatch):
        self.forward = self.gradient = self.validation = 0
        val = tuner.val_indices()
        for name in ("evaluate", "evaluate_many", "value_and_grad"):
            monkeypatch.setattr(T.Tuner, name, self._wrap(getattr(T.Tuner, name), name, val))

    def _wrap(self, fn, name, val):
        def wrapper(tuner, theta, indices, *args):
            n = len(indices)
            if name == "value_and_grad":
                self.gradient += n
            elif name == "evaluate_many":
                self.forward += n * np.shape(theta)[0]
            else:  # validation, and the forward half of the cost measurement
                self.validation += n
            return fn(tuner, theta, indices, *args)

        return wrapper


@pytest.mark.slow
@pytest.mark.parametrize("method", ["lbfgs", "adam", "cma", "random"])
def test_the_rollouts_each_method_reports_are_what_it_ran(tmp_path, monkeypatch, method):
    tuner = _one_gain(method=method, budget=300, population=3, validations=3)
    count = _Counting(tuner, monkeypatch)
    result = tuner.run(tmp_path, progress=False, evaluate_test=False)
    # What the method ran, plus what measuring the value-and-gradient's cost ran (reported apart).
    extra = {k: sum(m[k] for m in result["measurement"]) for k in ("forward_rows", "gradient_rows")}
    assert result["gradient_rows"] + extra["gradient_rows"] == count.gradient
    assert result["forward_rows"] == count.forward
    assert result["validation_rows"] + extra["forward_rows"] == count.validation
    assert result["rollouts"] == count.forward + 5.0 * (count.gradient - extra["gradient_rows"]) <= 300
    assert sum(rows for _, rows in result["gradient_rows_by_batch"]) == result["gradient_rows"]
    if result["stopped_by"] == "budget":  # spent up to what one more evaluation would pass
        per_evaluation = {"lbfgs": 5 * 4, "adam": 5 * 4, "cma": 3 * 4, "random": 4 * 4}[method]
        assert result["rollouts"] > 300 - per_evaluation
    else:  # only L-BFGS stops by itself, converged on this one-gain problem
        assert (method, result["stopped_by"]) == ("lbfgs", "converged")


@pytest.mark.slow
@pytest.mark.parametrize("method", ["lbfgs", "cma"])
def test_a_killed_run_resumes_to_the_same_gains(tmp_path, method):
    def tuner():  # L-BFGS in two stages (4, then 16 scenarios): the resumed run crosses from one to the next
        return _one_gain(method=method, budget=500, population=4, validations=4, n_train_max=16)

    full = tuner().run(tmp_path / "full", progress=False, evaluate_test=False)
    part = tuner().run(tmp_path / "cut", progress=False, stop_after=3, evaluate_test=False)
    assert not part["finished"] and part["iterations"] == 3
    resumed = tuner().run(tmp_path / "cut", progress=False, evaluate_test=False)
    assert resumed["finished"] and resumed["best_gains"] == full["best_gains"]
    assert resumed["last_gains"] == full["last_gains"] and resumed["validation"] == full["validation"]
    assert (resumed["forward_rows"], resumed["gradient_rows"]) == (full["forward_rows"], full["gradient_rows"])
    assert (tmp_path / "cut" / "gains.toml").read_text() == (tmp_path / "full" / "gains.toml").read_text()
    drop = ("wall_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in _log(tmp_path / "cut")] == [
        {k: v for k, v in r.items() if k not in drop} for r in _log(tmp_path / "full")
    ]
    _check_run_folder(tmp_path / "full", full)
    if method == "lbfgs":
        stages = [r["n_train"] for r in _log(tmp_path / "full")]
        assert set(stages) == {"4", "16"} and stages[2] == "16"  # killed in the second stage: the replay crosses both
    # Another config in the same folder is refused, naming the key.
    with pytest.raises(ConfigError, match=r"tune\.budget = 500 there, 600 now"):
        _one_gain(method=method, budget=600, population=4, validations=4, n_train_max=16).run(
            tmp_path / "full", progress=False
        )


# The chance constraint (tuning.tune.chance) with an active constraint: its multipliers are in the log.
CHANCE = {"max_violation": 0.25, "margin_target": 0.9, "outer_iterations": 2, "inner_iterations": 1, "budget": 160}


@pytest.mark.slow
@pytest.mark.parametrize("chance", [{}, CHANCE], ids=["unconstrained", "chance-constrained"])
def test_a_run_killed_between_any_two_writes_resumes_to_the_same_gains(tmp_path, monkeypatch, chance):
    """Fault injection: the checkpoint is one file, so a kill at any write leaves the state of the
    last finished iteration, and the resumed run replays its log to the uninterrupted result."""
    folders = []

    def run(out):
        folders.append(out)
        tuner = _one_gain(**{"method": "lbfgs", "budget": 90, "validations": 2, **chance})
        return tuner.run(out, progress=False, evaluate_test=False)

    def same(resumed, full):
        for key in (
            "finished",
            "best_gains",
            "last_gains",
            "validation",
            "forward_rows",
            "gradient_rows",
            "iterations",
        ):
            assert resumed[key] == full[key], key
        assert (folders[-1] / "gains.toml").read_text() == (tmp_path / "reference" / "gains.toml").read_text()
        drop = ("wall_s",)
        assert [{k: v for k, v in r.items() if k not in drop} for r in _log(folders[-1])] == [
            {k: v for k, v in r.items() if k not in drop} for r in _log(tmp_path / "reference")
        ]

    written = H.kill_between_every_write(monkeypatch, run, lambda k: tmp_path / str(k), same)
    names = [w.rsplit("/", 1)[-1] for w in written]
    assert names[0] == "tune_state.json" and names.count("checkpoint.npz") >= 3
    assert names[-4:] == ["log.csv", "gains.toml", "summary.json", "manifest.json"]
    if chance:  # the constraint was active: the multiplier and the penalty grew, and the resumed run retraced them
        rows = _log(tmp_path / "reference")
        assert {r["outer"] for r in rows} == {"0", "1"} and float(rows[-1]["multiplier"]) > 0


def _log(folder):
    with open(folder / "log.csv", newline="") as f:
        return list(csv.DictReader(f))


def _check_run_folder(folder, result):
    """What a finished run leaves on disk: summary.json is the result, log.csv one row per iteration
    with its rollouts, gains.toml the best validated gains, which are a logged iterate's."""
    assert io.read_json(folder / "summary.json") == json.loads(json.dumps(result))
    rows = _log(folder)
    assert [int(r["iteration"]) for r in rows] == list(range(1, result["iterations"] + 1))
    spent = [float(r["rollouts"]) for r in rows]
    assert spent == sorted(spent) and spent[-1] == result["rollouts"]
    validated = [(float(r["rollouts"]), float(r["validation"])) for r in rows if r["validation"]]
    assert validated == [tuple(v) for v in result["validation"][1:]]
    best = result["best_gains"]
    if result["best_validation_cost"] < result["initial_validation_cost"]:
        logged = [{k: float(r[k]) for k in best} for r in rows if r["validation"]]
        assert best in logged
    toml = OC.read_toml(folder / "gains.toml")["gains"]
    assert gain_columns(gains_from_columns(best)) == best
    assert toml == {k: (list(v) if isinstance(v, tuple) else v) for k, v in gains_from_columns(best)._asdict().items()}
    assert read_gains_toml(folder / "gains.toml") == gains_from_columns(best)  # what the file gives back


@pytest.mark.slow
def test_tuning_from_paper_gains_lowers_held_out_cost_and_certifies_on_fresh_samples(tmp_path):
    # The shipped tuning config (experiments/configs/tune_paper.toml), at a small scale.
    import tomllib
    from pathlib import Path

    with open(Path(__file__).parents[1] / "experiments" / "configs" / "tune_paper.toml", "rb") as f:
        d = tomllib.load(f)
    d["sim"].update(T=5.0, integrator="euler")
    # One training set of 8 (the stages have tests of their own): one gradient program to compile, and
    # a validation set of 8, so that the validation's loss is the line search's program.
    d["tune"].update(budget=600, n_train=8, n_train_max=8, n_val=8, validations=3, n_test=64)
    tuner = T.Tuner.from_dict(d)
    result = tuner.run(tmp_path, progress=False)
    assert result["method"] == "lbfgs" and result["finished"]
    assert result["best_validation_cost"] < result["initial_validation_cost"]
    assert max(tuner.train_set()) < result["validation_index_range"][0]  # never a validation sample
    test = result["test"]
    assert test["test_index_range"][0] >= result["validation_index_range"][1]
    for label in ("initial", "tuned"):
        s = test[label]["satisfaction"]
        assert s["n"] == 64 and s["clopper_pearson"][0] <= s["p_hat"] <= s["clopper_pearson"][1]
    # The paired difference is the difference of the two means (the same samples).
    diff = test["tuned"]["test_cost_minus_initial"]["mean"]
    assert diff == pytest.approx(test["tuned"]["test_cost"]["mean"] - test["initial"]["test_cost"]["mean"], abs=1e-12)
    assert (tmp_path / "comparison.md").read_text() == comparison_table(test) + "\n"
    assert result["measured_grad_cost"] > 1.0 and result["rollouts_measured"] > 0
    assert np.all(np.asarray(list(result["best_gains"].values())[:3]) < np.asarray(result["ka_limits"]))


@pytest.mark.slow
def test_bounds_and_risk_options():
    d = dict(CROSSING, tune={"params": ["kb", "eps"], "tie_axes": True, "bounds": {"kb": [0.5, 10.0]},
                             "risk": "cvar_cost", "alpha": 0.5})  # fmt: skip
    tuner = T.Tuner.from_dict(d)
    theta = jnp.asarray(tuner.theta0())
    assert theta.shape == (2,)
    gains = tuner.param.to_gains(theta)
    np.testing.assert_allclose(gains.kb, [2.0, 2.0, 2.0])
    np.testing.assert_allclose(gains.eps, 3.0)
    far = tuner.param.to_gains(jnp.array([50.0, 0.0]))
    assert float(far.kb[0]) <= 10.0  # the sigmoid keeps kb inside its bounds
    back = tuner.param.from_gains(far)  # a gain the sigmoid rounded onto its bound maps back, finite
    assert np.all(np.isfinite(back)) and back[0] > 30.0
    np.testing.assert_allclose(tuner.param.to_gains(jnp.asarray(back)).kb, far.kb, rtol=1e-12)
    idx = np.arange(8, dtype=np.int32)
    cvar, _ = tuner.evaluate(theta, idx)
    mean_tuner = T.Tuner.from_dict(dict(d, tune=dict(d["tune"], risk="mean")))
    mean, _ = mean_tuner.evaluate(theta, idx)
    assert float(cvar) > float(mean)  # the worst half costs more than the average
    with pytest.raises(ConfigError, match=r"gains\.kb = \[2\.0\] must lie inside its tuning bounds"):
        T.Tuner.from_dict(dict(d, tune=dict(d["tune"], bounds={"kb": [3.0, 10.0]})))  # start outside


def test_k_a_is_bounded_by_its_feasibility_limits_and_a_user_bound_tightens_them():
    tuner = T.Tuner.from_dict({**CROSSING, "tune": {"params": ["ka"]}})
    (name, lo, hi), = tuner.param.bounds  # fmt: skip
    assert name == "ka" and lo == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(hi, tuner.ka_limits * (1 - 1e-6))
    far = tuner.param.to_gains(jnp.full(3, 40.0))
    assert np.all(np.asarray(far.ka) < tuner.ka_limits)  # no parameter reaches an infeasible k_a
    user = T.Tuner.from_dict({**CROSSING, "tune": {"params": ["ka"], "bounds": {"ka": [0.5, 1.6]}}})
    (_, lo, hi), = user.param.bounds  # fmt: skip
    assert lo == (0.5, 0.5, 0.5) and hi[0] == 1.6 and hi[2] == pytest.approx(min(1.6, tuner.ka_limits[2] * (1 - 1e-6)))
