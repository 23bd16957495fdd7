"""The persistent compilation cache of the command line (`tuning.compile_cache`): a second process
run compiles from it, a corrupted entry costs a compilation but never the run, and
`--no-compile-cache` writes nothing. Each case is a real process (`python -m tuning simulate`)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import load_npz
from tuning import compile_cache, io

CONFIG = """
[sim]
T = 1.0
"""


def _simulate(tmp_path: Path, out: str, *options: str, env: dict | None = None) -> tuple[dict, str]:
    argv = [sys.executable, "-m", "tuning", "simulate", "--config", str(tmp_path / "c.toml")]
    argv += ["--out", str(tmp_path / out), "--cpu-devices", "1", *options]
    env = {k: v for k, v in (env or os.environ).items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")}
    r = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return io.read_json(tmp_path / out / "manifest.json")["compile_cache"], r.stderr


def _same_trajectory(a: Path, b: Path) -> None:
    x, y = load_npz(a / "trajectory.npz"), load_npz(b / "trajectory.npz")
    assert x.keys() == y.keys()
    for k in x:
        np.testing.assert_array_equal(x[k], y[k], err_msg=k)


@pytest.mark.slow
def test_a_second_run_compiles_from_the_cache_and_a_corrupted_entry_costs_only_a_compilation(tmp_path):
    (tmp_path / "c.toml").write_text(CONFIG)
    cache = tmp_path / "cache"
    first, _ = _simulate(tmp_path, "first", "--compile-cache", str(cache))
    entries = sorted(p for p in cache.rglob("*") if p.is_file())
    # The first run compiles (misses) and writes the entries; it may already hit one of them where it
    # compiles the same program twice (two jitted functions of one computation).
    assert first["folder"] == str(cache) and first["misses"] >= 1 and entries
    second, _ = _simulate(tmp_path, "second", "--compile-cache", str(cache))
    assert second["hits"] >= first["misses"] and second["misses"] == 0
    assert second["compile_s"] < first["compile_s"]  # what XLA spent: the hits were not compiled
    _same_trajectory(tmp_path / "first", tmp_path / "second")
    for p in entries:  # every entry cut in half, as a killed writer would leave it
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    third, stderr = _simulate(tmp_path, "third", "--compile-cache", str(cache))
    assert third["misses"] >= 1
    assert "Error reading persistent compilation cache entry" in stderr
    _same_trajectory(tmp_path / "first", tmp_path / "third")


@pytest.mark.slow  # a fresh `omnijax simulate` process
def test_no_compile_cache_writes_nothing(tmp_path):
    (tmp_path / "c.toml").write_text(CONFIG)
    env_folder = tmp_path / "from_env"
    env = {**os.environ, "OMNIJAX_COMPILE_CACHE": str(env_folder)}
    off, _ = _simulate(tmp_path, "off", "--no-compile-cache", env=env)
    assert off["folder"] is None and off["hits"] == 0 and not env_folder.exists()


def test_the_option_then_the_environment_chooses_the_folder(tmp_path, monkeypatch):
    env_folder = tmp_path / "from_env"
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("OMNIJAX_COMPILE_CACHE", "off")
    assert compile_cache._chosen(None, False) is None
    monkeypatch.setenv("OMNIJAX_COMPILE_CACHE", str(env_folder))
    assert compile_cache._chosen(None, False) == str(env_folder)
    assert compile_cache._chosen(str(tmp_path / "flag"), False) == str(tmp_path / "flag")  # the option wins
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))
    assert compile_cache._chosen(None, False) == str(tmp_path / "jax")  # JAX's own variable before ours
    assert compile_cache._chosen(str(tmp_path / "flag"), True) is None
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.delenv("OMNIJAX_COMPILE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache._chosen(None, False) == str(tmp_path / "xdg" / "omnijax" / "jax")
