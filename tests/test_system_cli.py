"""`omnijax simulate | mc | tune | falsify` on a user's system from a file: the shipped cart-pole
example (experiments/systems/) through every command, the results equal to the Python API's, runs
that resume, an edited system refused, and bad systems and configs ending in exit 2 with a message
that names what is wrong."""

import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import schema as S
from omnijax.system_loop import simulate
from tests import helpers as H
from tuning import cli, io, system_file, systems

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "experiments" / "systems"


def _config(tmp_path, name: str, **tables) -> Path:
    """The shipped config `name`, its tables updated by `tables`, beside a copy of cartpole.py."""
    shutil.copy(EXAMPLE / "cartpole.py", tmp_path / "cartpole.py")
    d = S.read_toml(EXAMPLE / name)
    for table, values in tables.items():
        d.setdefault(table, {}).update(values)
    path = tmp_path / name
    io.write_toml(path, d)
    return path


def test_simulate_writes_the_rollout_the_python_api_gives(tmp_path):
    cfg = _config(tmp_path, "cartpole_simulate.toml")
    out = tmp_path / "sim"
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(out)]) == 0
    run = system_file.load(str(cfg))
    x0, p = jax.tree_util.tree_map(lambda a: a[0], systems.draw(run.system.sample, 1, 0, 3))
    traj, summary = simulate(run.system, {k: jnp.asarray(v) for k, v in run.theta.items()}, x0, p, run.settings)
    saved = io.read_npz(out / "trajectory.npz")
    np.testing.assert_array_equal(saved["x"], np.asarray(traj.x))
    np.testing.assert_array_equal(saved["margins['rail']"], np.asarray(traj.margins["rail"]))
    result = io.read_json(out / "summary.json")
    assert result["cost"] == float(summary.cost) and result["index"] == 3
    assert {"rail", "angle"} == set(result["constraints"]) and not result["violated"]
    assert (out / "states.png").read_bytes()[:4] == b"\x89PNG" and (out / "margins.png").exists()
    manifest = io.read_json(out / "manifest.json")
    assert manifest["config"]["system"]["sha256"] == run.resolved["system"]["sha256"]


def test_mc_is_the_python_api_s_and_a_rerun_resumes_from_its_chunks(tmp_path):
    cfg = _config(tmp_path, "cartpole_mc.toml", sampling={"n": 600, "chunk_size": 200})
    out = tmp_path / "mc"
    assert cli.main(["mc", "--config", str(cfg), "--out", str(out), "--quiet", "--no-plots"]) == 0
    first = io.read_json(out / "summary.json")
    run = system_file.load(str(cfg))
    api = systems.monte_carlo(run.system, run.theta, n=600, seed=0, settings=run.settings, chunk_size=200)
    assert first["violations"] == api.violations and first["p_hold"] == api.p_hold
    assert 0 < first["violations"] < 600  # the defaults are slow: some scenarios leave the rail
    chunks = sorted((out / "chunks").iterdir())
    assert len(chunks) == 3
    kept = chunks[0].stat().st_mtime_ns
    chunks[1].unlink()  # as a kill after the first chunk would leave it (the summary too)
    chunks[2].write_bytes(b"torn")
    (out / "summary.json").unlink()
    assert cli.main(["mc", "--config", str(cfg), "--out", str(out), "--quiet", "--no-plots"]) == 0
    assert io.read_json(out / "summary.json") == first
    assert chunks[0].stat().st_mtime_ns == kept  # read back, not recomputed


@pytest.mark.slow
def test_an_edited_system_file_is_not_resumed(tmp_path, capsys):
    cfg = _config(tmp_path, "cartpole_mc.toml", sampling={"n": 50, "chunk_size": 50})
    out = tmp_path / "mc"
    assert cli.main(["mc", "--config", str(cfg), "--out", str(out), "--quiet", "--no-plots"]) == 0
    source = tmp_path / "cartpole.py"
    source.write_text(source.read_text().replace("U_MAX = 30.0", "U_MAX = 25.0"))
    capsys.readouterr()
    assert cli.main(["mc", "--config", str(cfg), "--out", str(out), "--quiet", "--no-plots"]) == 2
    assert "system.sha256" in capsys.readouterr().err


@pytest.mark.slow
def test_tune_lowers_the_validation_cost_and_resumes_from_its_evaluations(tmp_path):
    cfg = _config(tmp_path, "cartpole_tune.toml", tune={"n_train": 16, "n_val": 32, "max_iter": 8})
    out = tmp_path / "tune"
    assert cli.main(["tune", "--config", str(cfg), "--out", str(out)]) == 0
    first = io.read_json(out / "result.json")
    v = first["validation"]
    assert v["after"] < v["before"] and first["theta"] != first["theta0"]
    log = (out / "evaluations.jsonl").read_text().splitlines()
    assert len(log) == first["evaluations"]
    # A kill halfway, in the middle of writing a line: the rerun replays the half and ends the same.
    (out / "evaluations.jsonl").write_text("\n".join(log[: len(log) // 2]) + '\n{"x": [1.0, ')
    (out / "result.json").unlink()
    assert cli.main(["tune", "--config", str(cfg), "--out", str(out)]) == 0
    assert io.read_json(out / "result.json") == first
    assert (out / "evaluations.jsonl").read_text().splitlines() == log
    assert S.read_toml(out / "tuned.toml") == {"theta": first["theta"]}


@pytest.mark.slow
def test_a_chance_constrained_tune_of_a_user_system_certifies_states_it_and_resumes(tmp_path, capsys):
    tune = {"n_train": 16, "n_val": 16, "max_iter": 4, "max_violation": 0.1, "confidence": 0.99,
            "outer_iterations": 2, "n_certify": 40}  # fmt: skip
    cfg = _config(tmp_path, "cartpole_tune.toml", tune=tune)
    out = tmp_path / "tune"
    assert cli.main(["tune", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    first = io.read_json(out / "result.json")
    cert = first["certificate"]
    assert [r["label"] for r in cert["rows"]] == ["tuned", "initial"] and {r["n"] for r in cert["rows"]} == {40}
    assert first["certified"] == cert["certified"] and (cert["eps"], cert["confidence"]) == (0.1, 0.99)
    assert "certificate: P(any constraint violated) <= 0.1 at confidence 0.99" in printed
    # The outer iterations replay from the log: a kill halfway ends the same.
    log = (out / "evaluations.jsonl").read_text().splitlines()
    (out / "evaluations.jsonl").write_text("\n".join(log[: len(log) // 2]) + "\n")
    (out / "result.json").unlink()
    assert cli.main(["tune", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert io.read_json(out / "result.json") == first


@pytest.mark.slow
def test_falsify_finds_a_margin_no_worse_than_any_start_and_it_re_simulates(tmp_path):
    cfg = _config(tmp_path, "cartpole_falsify.toml", falsify={"starts": 4, "steps": 30})
    out = tmp_path / "falsify"
    assert cli.main(["falsify", "--config", str(cfg), "--out", str(out)]) == 0
    r = io.read_json(out / "result.json")
    assert r["worst_margin"] == min(r["starts"])
    run = system_file.load(str(cfg))
    x0, p = run.world()(jnp.asarray(r["v"]))
    _, s = simulate(run.system, {k: jnp.asarray(v) for k, v in run.theta.items()}, x0, p, run.settings, False)
    np.testing.assert_allclose(float(s.worst_margin), r["worst_margin"], rtol=1e-9)
    center = run.world()(jnp.zeros(2))
    assert r["worst_margin"] < float(simulate(run.system, run.theta, *center, run.settings, False)[1].worst_margin)


BAD = {
    "no such file": ("{tmp}/missing.py:cartpole", {}, "missing.py"),
    "no such function": ("{tmp}/cartpole.py:cart", {}, "no such function"),
    "not FILE:FUNCTION": ("{tmp}/cartpole.py", {}, "FILE.py:FUNCTION"),
    "not a Python file": ("{tmp}/cartpole.toml:cartpole", {}, "Python file"),
    "the function raises": ("{tmp}/bad.py:raises", {}, "ZeroDivisionError"),
    "returns no System": ("{tmp}/bad.py:not_a_system", {}, "must return an omnijax.system.System"),
    "the import raises": ("{tmp}/broken.py:cartpole", {}, "importing it raised NameError"),
    "untraceable control": ("{tmp}/bad.py:branching", {}, "Python control flow on a traced value"),
    "wrong dynamics shape": ("{tmp}/bad.py:short_dynamics", {}, "dynamics(t, x, u, p) must return"),
    "NaN initial state": ("{tmp}/bad.py:nan_start", {}, "not finite"),
    "no distribution": ("{tmp}/bad.py:no_sample", {}, "scenario distribution"),
    "unknown theta": ("{tmp}/cartpole.py:cartpole", {"theta": {"k_z": 1.0}}, "theta: unknown key 'k_z'"),
    "theta out of bounds": ("{tmp}/cartpole.py:cartpole", {"theta": {"k_x": -1.0}}, "theta.k_x = -1.0 must lie"),
    "unknown table": ("{tmp}/cartpole.py:cartpole", {"gains": {"k_x": 1.0}}, "config: unknown key 'gains'"),
    "bad sim": ("{tmp}/cartpole.py:cartpole", {"sim": {"dt": 0.03, "T": 1.0}}, "sim.dt = 0.03"),
    "bad sampling": ("{tmp}/cartpole.py:cartpole", {"sampling": {"n": 0}}, "sampling.n = 0"),
}

BAD_PY = """
import jax.numpy as jnp
from cartpole import cartpole as _cartpole, dynamics
import dataclasses

def raises():
    return 1 / 0

def not_a_system():
    return {"dynamics": dynamics}

def branching():
    def control(t, y, z, theta, r):
        return (1.0 if y[0] > 0 else -1.0) * theta["k_x"], ()
    return dataclasses.replace(_cartpole(), control=control)

def short_dynamics():
    return dataclasses.replace(_cartpole(), dynamics=lambda t, x, u, p: x[:2])

def nan_start():
    base = _cartpole()
    return dataclasses.replace(base, sample=lambda key: (base.sample(key)[0] * jnp.nan, base.sample(key)[1]))

def no_sample():
    return dataclasses.replace(_cartpole(), sample=None)
"""


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_system_or_config_exits_2_naming_it(tmp_path, capsys, monkeypatch, case):
    spec, tables, expected = BAD[case]
    cfg = _config(tmp_path, "cartpole_mc.toml", **tables)
    d = S.read_toml(cfg)
    del d["system"]
    io.write_toml(cfg, d)
    (tmp_path / "bad.py").write_text(BAD_PY)
    (tmp_path / "broken.py").write_text("undefined_name\n")
    (tmp_path / "cartpole.toml").write_text("")
    monkeypatch.setattr(sys, "path", list(sys.path))  # bad.py imports the example beside it: its folder is added
    rc = cli.main(["mc", "--config", str(cfg), "--system", spec.format(tmp=tmp_path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and expected in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()  # refused before any run folder


def test_an_option_of_the_paper_s_robot_is_refused_with_a_user_system(tmp_path, capsys):
    cfg = _config(tmp_path, "cartpole_tune.toml")
    assert cli.main(["tune", "--config", str(cfg), "--method", "adam", "--out", str(tmp_path / "o")]) == 2
    assert "--method applies to the paper's robot" in capsys.readouterr().err


def test_the_paper_s_commands_still_need_a_config(capsys):
    assert cli.main(["mc", "--n", "10"]) == 2
    assert "--config is required" in capsys.readouterr().err


@pytest.mark.slow
def test_two_processes_give_the_single_process_mc_and_tune_of_a_user_system(tmp_path):
    mc_cfg = _config(tmp_path, "cartpole_mc.toml", sampling={"n": 300, "chunk_size": 100})
    tune_cfg = _config(tmp_path, "cartpole_tune.toml", tune={"n_train": 8, "n_val": 16, "max_iter": 4})
    for kind, cfg in (("mc", mc_cfg), ("tune", tune_cfg)):
        r = H.launch(kind, "--config", str(cfg), "--out", str(tmp_path / f"{kind}-two"))
        assert r.returncode == 0, r.stderr
        assert cli.main([kind, "--config", str(cfg), "--out", str(tmp_path / f"{kind}-one"), "--quiet"]) == 0
    for kind, name in (("mc", "summary.json"), ("tune", "result.json")):
        assert io.read_json(tmp_path / f"{kind}-two" / name) == io.read_json(tmp_path / f"{kind}-one" / name), kind
    assert io.read_json(tmp_path / "mc-two" / "manifest.json")["machine"]["processes"] == 2


def test_tuned_gains_feed_mc_through_theta(tmp_path, capsys):
    cfg = _config(tmp_path, "cartpole_mc.toml", sampling={"n": 100, "chunk_size": 100})
    tuned = tmp_path / "tuned.toml"
    io.write_toml(tuned, {"theta": {"k_x": 20.0, "k_v": 20.0, "k_theta": 120.0, "k_omega": 30.0}})
    out = tmp_path / "mc"
    assert cli.main(["mc", "--config", str(cfg), "--theta", str(tuned), "--out", str(out), "--quiet"]) == 0
    assert io.read_json(out / "manifest.json")["config"]["theta"]["k_theta"] == 120.0
    capsys.readouterr()
    assert cli.main(["mc", "--config", str(ROOT / "experiments/configs/mc_paper.toml"), "--theta", str(tuned)]) == 2
    assert "--theta applies to a user's system" in capsys.readouterr().err


@pytest.mark.slow
def test_options_given_win_over_the_tables_and_defaults_do_not(tmp_path):
    cfg = _config(tmp_path, "cartpole_falsify.toml", falsify={"starts": 3, "steps": 2}, sampling={"seed": 5})
    assert cli.main(["falsify", "--config", str(cfg), "--out", str(tmp_path / "a")]) == 0
    manifest = io.read_json(tmp_path / "a" / "manifest.json")["config"]
    assert (manifest["falsify"]["starts"], manifest["falsify"]["steps"], manifest["sampling"]["seed"]) == (3, 2, 5)
    assert len(io.read_json(tmp_path / "a" / "result.json")["starts"]) == 3
    assert cli.main(["falsify", "--config", str(cfg), "--starts", "2", "--out", str(tmp_path / "b")]) == 0
    assert io.read_json(tmp_path / "b" / "manifest.json")["config"]["falsify"]["starts"] == 2


@pytest.mark.slow  # two fresh `omnijax simulate` processes
def test_a_second_process_compiles_a_user_system_from_the_cache(tmp_path):
    cfg = _config(tmp_path, "cartpole_simulate.toml")
    cache = tmp_path / "cache"
    env = {k: v for k, v in H.launch_env().items() if k != "JAX_COMPILATION_CACHE_DIR"}
    counts = []
    for out in ("first", "second"):
        argv = [sys.executable, "-m", "tuning", "simulate", "--config", str(cfg), "--out", str(tmp_path / out)]
        argv += ["--compile-cache", str(cache), "--no-plots"]
        r = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        counts.append(io.read_json(tmp_path / out / "manifest.json")["compile_cache"])
    assert counts[0]["misses"] >= 2 and counts[1]["misses"] == 0 and counts[1]["hits"] >= counts[0]["misses"]
    a, b = io.read_npz(tmp_path / "first" / "trajectory.npz"), io.read_npz(tmp_path / "second" / "trajectory.npz")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
