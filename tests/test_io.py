"""Persistence (`tuning.io`): atomic writes that a kill cannot half-do, one JSON rule for non-finite
numbers, single-file checkpoints, and run folders that refuse another config by name."""

import json
import math
import subprocess
import sys
import tomllib
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import optax
import pytest

from omnijax.schema import ConfigError
from tuning import io, optim, runs


@pytest.mark.slow
def test_a_write_killed_before_the_rename_leaves_the_old_file_intact(tmp_path):
    target = tmp_path / "summary.json"
    io.write_json(target, {"n": 1})
    # A child process that dies (os._exit: no cleanup, no finally) between writing the temporary
    # file and renaming it over the target.
    script = (
        "import os, sys\n"
        "from tuning import io\n"
        "os.replace = lambda *a, **k: os._exit(137)\n"
        f"io.write_json({str(target)!r}, {{'n': 2, 'big': list(range(100000))}})\n"
    )
    p = subprocess.run([sys.executable, "-c", script], capture_output=True)
    assert p.returncode == 137
    assert io.read_json(target) == {"n": 1}  # the old file, whole
    leftovers = [f.name for f in tmp_path.iterdir() if f.name != "summary.json"]
    assert leftovers and all(f.startswith(".summary.json.") and f.endswith(".tmp") for f in leftovers)


def test_a_failed_write_names_the_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "chunk.npz"
    io.write_npz(target, {"a": np.zeros(3)})

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", full)
    with pytest.raises(OSError, match=r"cannot write it: No space left on device: .*chunk\.npz"):
        io.write_npz(target, {"a": np.ones(3)})
    assert sorted(f.name for f in tmp_path.iterdir()) == ["chunk.npz"]
    np.testing.assert_array_equal(io.read_npz(target)["a"], np.zeros(3))


def test_json_writes_non_finite_numbers_as_strings_and_reads_them_back(tmp_path):
    class Pair(NamedTuple):
        a: object
        b: object

    obj = {
        "nan": math.nan,
        "inf": [math.inf, -math.inf],
        "f32": np.float32(1.5),
        "array": np.array([1.0, np.nan]),
        "ints": np.arange(3, dtype=np.int32),
        "flag": np.bool_(True),
        "pair": Pair(jnp.asarray(2.0), (1, 2)),
    }
    path = tmp_path / "x.json"
    io.write_json(path, obj)
    raw = json.loads(path.read_text())  # strict JSON: no NaN or Infinity tokens
    assert raw["nan"] == "nan" and raw["inf"] == ["inf", "-inf"] and raw["array"] == [1.0, "nan"]
    assert raw["pair"] == {"a": 2.0, "b": [1, 2]} and raw["ints"] == [0, 1, 2] and raw["flag"] is True
    back = io.read_json(path)
    assert math.isnan(back["nan"]) and back["inf"] == [math.inf, -math.inf] and back["f32"] == 1.5


def test_unreadable_files_are_refused_naming_them(tmp_path):
    bad = tmp_path / "mc_state.json"
    bad.write_text('{"fingerprint": ')  # a state file cut by a kill
    with pytest.raises(ConfigError, match=r"mc_state\.json: cannot read it as JSON"):
        io.read_json(bad)
    # A folder whose state is unreadable while it holds results is refused; without results it is claimed afresh.
    with pytest.raises(ConfigError, match=r"mc_state\.json: cannot read it as JSON .*; delete .* to start afresh"):
        runs.claim(tmp_path, "mc", {"a": 1})
    runs.claim(tmp_path, "mc", {"a": 1}, empty=True)
    assert io.read_json(bad)["config"] == {"a": 1}
    chunk = tmp_path / "chunk_000000.npz"
    chunk.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ConfigError, match=r"chunk_000000\.npz: cannot read it as \.npz"):
        io.read_npz(chunk)


def test_toml_round_trips_configs_with_distributions_and_infinities(tmp_path):
    d = {
        "initial": {"pose": [{"uniform": [-0.5, 0.5]}, 0.2, 0.1]},
        "sim": {"T": 45.0, "mode": "sampled", "flag": True},
        "study": {"torque_max": [math.inf, 4.0, 0.1 + 0.2]},
    }
    path = tmp_path / "c.toml"
    io.write_toml(path, d, header="two\nlines")
    assert path.read_text().startswith("# two\n# lines\n")
    with open(path, "rb") as f:
        assert tomllib.load(f) == d  # floats by repr: exact


def test_a_checkpoint_is_one_file_and_restores_an_optax_state(tmp_path):
    opt = optax.adam(0.1)
    theta = jnp.array([1.0, -2.0, 0.5])
    state = opt.init(theta)
    _, state = optim.update(opt, jnp.array([0.1, 0.2, 0.3]), state, theta)
    path = tmp_path / "checkpoint.npz"
    runs.save_checkpoint(path, (theta, state), {"step": 1, "history": [{"loss": 0.5}]})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.npz"]
    (theta2, state2), meta = runs.load_checkpoint(path, (jnp.zeros(3), opt.init(jnp.zeros(3))))
    assert meta == {"step": 1, "history": [{"loss": 0.5}]}
    np.testing.assert_array_equal(theta2, theta)
    for a, b in zip(jax_leaves(state2), jax_leaves(state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert runs.load_checkpoint(tmp_path / "none.npz", theta) is None
    with pytest.raises(ConfigError, match="not a checkpoint of this run"):
        runs.load_checkpoint(path, theta)  # another run's pytree


def jax_leaves(tree):
    import jax

    return jax.tree_util.tree_leaves(tree)


def test_a_run_folder_refuses_another_config_naming_the_keys(tmp_path):
    config = {"sim": {"T": 45.0, "dt": 0.01}, "sampling": {"seed": 0}}
    runs.claim(tmp_path, "mc", config)
    runs.claim(tmp_path, "mc", json.loads(json.dumps(config)))  # the same config: passes
    other = {"sim": {"T": 45.0, "dt": 0.02}, "sampling": {"seed": 3}}
    with pytest.raises(ConfigError) as e:
        runs.claim(tmp_path, "mc", other)
    msg = str(e.value)
    assert "sampling.seed = 0 there, 3 now" in msg and "sim.dt = 0.01 there, 0.02 now" in msg
    assert str(tmp_path) in msg and "another --out" in msg
    # A folder that holds no result of the old config yet is taken over by the new one.
    runs.claim(tmp_path, "mc", other, empty=True)
    runs.claim(tmp_path, "mc", other)


def test_differences_lists_every_changed_key_once():
    old = {"a": {"x": [1, 2, 3], "y": 1}, "b": 2}
    new = {"a": {"x": [1, 2, 4], "y": 1}, "c": 3}
    assert runs.differences(old, new) == [("a.x", [1, 2, 3], [1, 2, 4]), ("b", 2, "(absent)"), ("c", "(absent)", 3)]
    assert runs.differences(old, old) == []


def test_written_files_have_the_permissions_of_a_plain_open_and_a_missing_folder_is_named(tmp_path):
    target = tmp_path / "summary.json"
    io.write_json(target, {"n": 1})
    with open(tmp_path / "plain", "w"):
        pass
    assert target.stat().st_mode & 0o777 == (tmp_path / "plain").stat().st_mode & 0o777
    with pytest.raises(OSError, match=r"cannot write it: No such file or directory") as e:
        io.write_text(tmp_path / "missing" / "x.toml", "")
    assert e.value.filename == str(tmp_path / "missing" / "x.toml")
