"""Falsification (`tuning.falsify`): a known worst case, finite gradients across the barrier, gradient
search against random search on the default scenario set, and the exported worst case re-simulated."""

import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import config as C
from tests import helpers as H
from tuning import cli, io
from tuning import falsify as F
from tuning import mc as M

# Two random components on a 2 s figure-eight (float64; Euler steps of 20 ms under a 50 Hz sampled
# controller, to keep compilation short): the initial x-error and a bias along x. The initial heading
# is the reference's, theta_d(0) = pi/4, so that the x-axis decides.
_PLANE = {
    "sim": {"T": 2.0, "dt": 0.02, "integrator": "euler", "mode": "sampled", "control_period": 0.02},
    "initial": {"pose": [{"uniform": [-0.3, 0.3]}, 0.0, math.pi / 4]},
    "disturbance": {"bias": [{"uniform": [-3.0, 3.0]}, 0.0, 0.0], "amp": [0.0, 0.0, 0.0]},
}


@pytest.fixture(scope="module")
def plane():
    """One Falsifier (one compiled PGD step) shared by the first two tests."""
    return F.Falsifier(M.from_dict(_PLANE), F.FalsifySettings(starts=4, steps=5, learning_rate=0.1, family="z1"))


@pytest.mark.slow
def test_search_finds_the_worst_scenario_of_a_dense_grid(plane):
    g = np.linspace(0.0, 1.0, 21)
    exact, violated, x, _ = plane.evaluate(np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2))
    assert not violated.any()
    i = int(np.argmin(exact))
    # The grid's worst is a corner, and not an obvious one: the largest initial error on one side,
    # the largest bias pushing the other way.
    np.testing.assert_allclose(x[i], [-0.3, 3.0])
    with H.compiled() as names:
        r = plane.gradient_search()
    assert names.count("jit(pgd_step)") <= 1  # every step one program, the first as well (0: from the cache)
    assert r["best"]["margin"] <= exact[i] + 1e-9
    np.testing.assert_allclose(r["best"]["x"], x[i], atol=1e-6)
    assert r["all_gradients_finite"]
    # Random search at the same budget: no uniform point beats the grid's worst corner.
    q = plane.random_search()
    assert q["best"]["margin"] >= exact[i] - 1e-9
    for res in (r, q):
        _check_curve(res, per_step=4 * 5, points=5)  # 4 starts (or 20 points) x grad_cost 5 per step
        assert res["rollouts"] == plane.budget == 100
    # Each method's best margin is the exact margin of its best point, re-evaluated alone.
    best = [r["best"], q["best"]]
    margin, _, xs, _ = plane.evaluate(np.stack([b["s"] for b in best]), noise_seed=[b["noise_seed"] for b in best])
    np.testing.assert_allclose(margin, [b["margin"] for b in best], rtol=0, atol=1e-12)
    np.testing.assert_allclose(xs, np.stack([b["x"] for b in best]), rtol=0, atol=1e-12)


def _check_curve(r, per_step, points):
    """A best-so-far curve: one point per step (and round), at the rollouts spent so far, ending at
    the run's rollouts and its best margin."""
    c = np.asarray(r["curve"], float)
    assert c.shape == (points, 2)
    np.testing.assert_array_equal(c[:, 0], per_step * np.arange(1, points + 1))
    assert c[-1, 0] == r["rollouts"] and c[-1, 1] == r["best"]["margin"]


@pytest.mark.slow
def test_gradients_are_finite_for_every_start_including_those_that_cross_the_barrier(plane):
    # The same compiled objective with the torque limited to 1 N m per wheel (the limit is an array
    # argument): the strong biases at the box's corners then drive z2 across its barrier.
    weak = plane.problem._replace(controller=plane.problem.controller._replace(torque_max=jnp.full((3,), 1.0)))
    s = np.array([[0.5, 0.51], [0.5, 0.49], [0.0, 1.0], [1.0, 0.0]])  # 4 points: the search's batch shape
    soft, exact, violated, g = plane.value_and_grad(s, problem=weak)
    assert violated[2:].all() and not violated[:2].any()  # the corners cross, the center does not
    assert np.isfinite(g).all() and np.isfinite(soft).all()
    assert np.all(np.abs(g).sum(axis=1) > 0)  # a crossing start still has a direction
    assert np.all(soft >= np.maximum(exact, F.M_FLOOR) - 1e-12)  # the soft-min bounds the exact min from above
    # The soft-min's gradient at the center against a central difference along the bias (float64).
    fd = (soft[0] - soft[1]) / 0.02
    np.testing.assert_allclose(0.5 * (g[0, 1] + g[1, 1]), fd, rtol=2e-2)


def _paper_set(tmp_path, T=3.0):
    text = (Path(__file__).resolve().parents[1] / "experiments" / "configs" / "mc_paper.toml").read_text()
    assert "T = 45.0\n" in text
    path = tmp_path / "mc_short.toml"
    path.write_text(text.replace("T = 45.0\n", f"T = {T}\n"))  # shortened from 45 s to keep the test short
    return path


@pytest.mark.slow
def test_gradient_beats_random_search_on_the_paper_set_and_the_worst_case_reproduces(tmp_path, capsys):
    cfg = _paper_set(tmp_path)
    out = tmp_path / "fal"
    assert (
        cli.main(["falsify", "--config", str(cfg), "--out", str(out), "--starts", "8", "--steps", "6", "--quiet"]) == 0
    )
    r = json.loads((out / "result.json").read_text())
    print(capsys.readouterr().out)
    assert r["budget_rollouts"] == 8 * 6 * 5 == r["gradient"]["rollouts"] == r["random"]["rollouts"]
    assert r["gradient"]["best_margin"] <= r["random"]["best_margin"]
    assert (r["starts"], r["steps"], r["restarts"], r["grad_cost"]) == (8, 6, 1, 5)
    for name in ("gradient", "random"):  # best-so-far curves: one point per step, ending at the budget
        c = np.asarray(r[name]["curve"], float)
        assert c.shape == (6, 2)
        np.testing.assert_array_equal(c[:, 0], 8 * 5 * np.arange(1, 7))
        assert c[-1, 0] == r["budget_rollouts"] and c[-1, 1] == r[name]["best_margin"]
    # The worst case is the better of the two methods' bests, and lies inside the searched box.
    assert r["worst"]["margin"] == min(r["gradient"]["best_margin"], r["random"]["best_margin"])
    assert r["worst"]["margin"] == r[r["worst"]["method"]]["best_margin"]
    assert r["worst"]["x"].keys() == r["search_space"].keys()
    for name, (lo, hi) in r["search_space"].items():  # the run is float32: so are the box's ends
        assert np.float32(lo) <= np.float32(r["worst"]["x"][name]) <= np.float32(hi), name
    assert r["gradient"]["all_gradients_finite"]
    for name, figure in (
        ("worst_errors", "fig2_errors"),
        ("worst_margins", "margins_plot"),
        ("budget", "budget_curves"),
    ):
        H.assert_png(out / f"{name}.png", figure)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "falsify" and manifest["config"]["sim"]["T"] == 3.0
    assert manifest["config"]["falsify"]["starts"] == 8 and manifest["config"]["falsify"]["steps"] == 6
    # The exported worst case, re-simulated by `omnijax simulate`, gives the reported margin.
    sim = tmp_path / "sim"
    assert cli.main(["simulate", "--config", str(out / "worst.toml"), "--out", str(sim), "--no-plots"]) == 0
    s = json.loads((sim / "summary.json").read_text())
    assert s["worst_margin"] == r["worst"]["resimulated_margin"]
    np.testing.assert_allclose(s["worst_margin"], r["worst"]["margin"], atol=1e-5)  # float32, batch vs single


@pytest.mark.slow
def test_adversarial_waveform_respects_d_max_and_bisection_brackets_the_breaking_size():
    # No random component: the search is over the 3 x 4 values of a piecewise-constant disturbance.
    plain = {
        "sim": {**_PLANE["sim"], "torque_max": 2.0},
        "initial": {"pose": [0.0, 0.0, math.pi / 4]},
        "disturbance": {"amp": [0.0, 0.0, 0.0]},
    }
    f = F.Falsifier(
        M.from_dict(plain), F.FalsifySettings(starts=4, steps=6, learning_rate=0.2, d_max=1.0, pwc_intervals=4)
    )
    r = f.run(baseline=False)
    d = f.scenario_config(r["worst"])
    pwc = np.asarray(d["disturbance"]["pwc"])
    assert pwc.shape == (3, 4) and np.abs(pwc).max() <= 1.0 and d["disturbance"]["pwc_interval"] == 0.5
    nominal = float(C.from_dict(plain).simulate(False)[1].worst_margin)
    assert r["worst"]["margin"] < nominal - 0.1  # the worst waveform of size 1 hurts, and it is found
    assert f.margin_of_config(d)[0] == pytest.approx(r["worst"]["margin"], abs=1e-9)  # and exported exactly
    b = F.smallest_breaking_d_max(f, 4.0, 3)  # the same compiled step: d_max is an array argument
    assert b["broken"] and 0.0 <= b["lower"] < b["upper"] <= 4.0 and b["upper"] - b["lower"] == 0.5
    by_size = dict(b["steps"])
    assert by_size[b["upper"]] < 0 and (b["lower"] == 0.0 or by_size[b["lower"]] >= 0)


@pytest.mark.parametrize(
    "args, text",
    [
        (["--family", "speed"], "--family (falsify.family) = 'speed' must be one of"),
        (["--starts", "0"], "--starts (falsify.starts) = 0 must be >= 1"),
        (["--temperature", "0"], "--temperature (falsify.temperature) = 0.0 must be > 0"),
        (["--lr", "nan"], "--lr (falsify.learning_rate) = nan must be finite"),
        (["--bisect", "3"], "--bisect needs --d-max > 0"),
    ],
)
def test_bad_falsify_input_exits_2_with_the_field(tmp_path, capsys, args, text):
    cfg = _paper_set(tmp_path)
    assert cli.main(["falsify", "--config", str(cfg), "--out", str(tmp_path / "o"), *args]) == 2
    assert text in capsys.readouterr().err


def test_a_config_with_nothing_to_search_is_refused(tmp_path):
    with pytest.raises(C.ConfigError, match="nothing to search"):
        F.Falsifier(M.from_dict({"sim": {"T": 1.0}}))


@pytest.mark.slow
def test_counterexample_tuner_averages_the_minibatch_and_the_counterexamples():
    from omnijax import rollout
    from tuning.falsify import counterexample
    from tuning.mc import scenarios
    from tuning.tune import cost as _cost
    from tuning.tune.tuner import Tuner

    # The problem of the counterexample-rounds test below, so that the two share their compiled loss.
    d = {**_PLANE, "tune": {"params": ["kb"], "batch": 4, "n_val": 4}}
    base = Tuner.from_dict(d)
    x, seed = np.array([0.25, -2.0]), 0
    cx = counterexample.with_counterexamples(base, [(x, np.zeros((3, 0)), seed)], 1.0)
    theta = jnp.asarray(base.param.from_gains(base.mc.cfg.controller.gains))
    idx = base.train_indices(0)
    (v_base, _), (v_cx, aux) = base.evaluate(theta, idx), cx.evaluate(theta, idx)
    # The counterexample's cost from an independent rollout of its exported config.
    cfg = C.from_dict(scenarios.sample_config(base.mc.cfg.resolved, base.mc.space, x, seed))
    _, s = rollout.simulate(cfg.controller, cfg.scenario, cfg.reference, cfg.bounds, cfg.settings, False, base.weights)
    own = float(_cost.combine(s.cost, base.weights).total)
    np.testing.assert_allclose(float(v_cx), (4 * float(v_base) + own) / 5, rtol=1e-10)
    assert float(aux["worst_margin"]) <= float(s.worst_margin) + 1e-12


def test_counterexample_rounds_refuse_a_risk_they_cannot_average():
    from tuning.falsify import counterexample
    from tuning.tune.tuner import Tuner

    base = Tuner.from_dict({**_PLANE, "tune": {"risk": "cvar_cost"}})
    with pytest.raises(C.ConfigError, match=r"tune\.risk = 'cvar_cost': counterexample rounds need risk = 'mean'"):
        counterexample.with_counterexamples(base, [(np.zeros(2), np.zeros((3, 0)), 0)], 1.0)


def test_the_waveform_keys_cannot_be_distributions():
    with pytest.raises(C.ConfigError, match=r"disturbance\.pwc_interval cannot be a distribution"):
        M.from_dict({"disturbance": {"pwc_interval": {"uniform": [0.5, 1.0]}}})


@pytest.mark.slow
def test_tune_with_counterexample_rounds_reports_the_worst_margin_before_and_after(tmp_path, capsys):
    d = {
        **_PLANE,
        "tune": {"budget": 100, "n_train": 4, "n_train_max": 4, "n_val": 4, "validations": 2, "params": ["kb"]},
    }
    cfg = tmp_path / "tune.toml"
    io.write_toml(cfg, d)
    out = tmp_path / "cegis"
    args = [
        "tune",
        "--config",
        str(cfg),
        "--out",
        str(out),
        "--counterexample-rounds",
        "1",
        "--falsify-starts",
        "2",
        "--falsify-steps",
        "2",
        "--quiet",
    ]
    assert cli.main(args) == 0
    r = json.loads((out / "tune_rounds.json").read_text())
    assert [h["round"] for h in r["rounds"]] == [0, 1] and r["counterexamples"] == 1
    assert r["worst_margin_before"] == r["rounds"][0]["worst_margin"] and math.isfinite(r["worst_margin_after"])
    assert r["rounds"][1]["gains"] != r["rounds"][0]["gains"]  # the round tuned k_b
    assert json.loads((out / "manifest.json").read_text())["command"] == "tune --counterexample-rounds"
    assert "before" in capsys.readouterr().out
