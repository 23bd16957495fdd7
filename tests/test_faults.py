"""Interruptions and failed writes: a Monte Carlo run killed between any two writes resumes to the
uninterrupted result; damaged or foreign chunks are recomputed; a full disk, a file-size limit and
Ctrl-C end the command with one line, exit 2 or 130, and no temporary file left."""

import errno
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from omnijax.schema import MAX_SAMPLES
from tests import helpers as H
from tuning import cli, io
from tuning import mc as M
from tuning.mc import memory

SMALL = {
    "initial": {"pose": [{"uniform": [-0.5, 0.5]}, -0.2, 0.1]},
    "disturbance": {"bias": [{"uniform": [-0.2, 0.2]}, 0.0, 0.0]},
    "sim": {"T": 1.0, "integrator": "euler"},
    "sampling": {"n": 20, "chunk_size": 8, "trajectories": 2},
}


def _small(**sampling):
    return M.from_dict({**SMALL, "sampling": {**SMALL["sampling"], **sampling}})


def _same_run(result, reference, out, ref_out):
    strip = {k: v for k, v in result.items() if k != "timing"}
    assert strip == {k: v for k, v in reference.items() if k != "timing"}
    a, b = io.read_npz(out / "samples.npz"), io.read_npz(ref_out / "samples.npz")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.slow
def test_a_monte_carlo_run_killed_between_any_two_writes_resumes_to_the_same_result(tmp_path, monkeypatch):
    mc = _small()
    folders = []

    def run(out):
        folders.append(out)
        return M.run(mc, out, progress=False, plots=False)

    def same(resumed, reference):
        _same_run(resumed, reference, folders[-1], tmp_path / "reference")

    written = H.kill_between_every_write(monkeypatch, run, lambda k: tmp_path / str(k), same)
    names = [os.path.basename(w) for w in written]
    assert names == ["mc_state.json", "chunk_000000.npz", "chunk_000001.npz", "chunk_000002.npz"] + [
        "samples.npz",
        "summary.json",
        "manifest.json",
    ]
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.slow
def test_damaged_and_foreign_chunks_are_recomputed_with_a_note(tmp_path, capsys):
    reference = M.evaluate(_small(), tmp_path / "ref", progress=False)
    out = tmp_path / "run"
    M.evaluate(_small(n=5), out, progress=False)  # n < chunk_size: one chunk of 5 samples, not 8
    assert len(io.read_npz(out / "chunks" / "chunk_000000.npz")["index"]) == 5
    capsys.readouterr()
    grown = M.evaluate(_small(), out, progress=False)
    assert "chunk_000000.npz holds 5 samples from 0, not [0, 8): computing it again" in capsys.readouterr().err
    chunk = out / "chunks" / "chunk_000001.npz"
    chunk.write_bytes(chunk.read_bytes()[:100])  # damaged outside the project: truncated
    again = M.evaluate(_small(), out, progress=False)
    assert "chunk_000001.npz cannot be used" in capsys.readouterr().err
    other = M.from_dict({**SMALL, "gains": {"kb": [2.5, 2.0, 2.0]}})  # the same compiled program
    M.evaluate(other, tmp_path / "other", progress=False)  # a chunk of another config, copied in
    (out / "chunks" / "chunk_000002.npz").write_bytes((tmp_path / "other" / "chunks" / "chunk_000002.npz").read_bytes())
    mixed = M.evaluate(_small(), out, progress=False)
    assert "chunk_000002.npz was computed for another config" in capsys.readouterr().err
    for k in reference:
        np.testing.assert_array_equal(mixed[k], reference[k], err_msg=k)
        np.testing.assert_array_equal(grown[k], reference[k], err_msg=k)
        np.testing.assert_array_equal(again[k], reference[k], err_msg=k)


def test_a_chunk_size_above_n_evaluates_n_samples():
    mc = _small(n=6, chunk_size=10**9)
    assert memory.chunk_rows(mc.sampling.n, mc.sampling.chunk_size) == 6
    assert "6 samples in 1 chunk of 6" in memory.check_chunk(mc)


@pytest.mark.slow
def test_sample_indices_near_the_int32_limit_are_the_ones_asked_for():
    ev = M.Evaluator(_small(), jax.devices())
    start = MAX_SAMPLES - 2  # three samples: the last is index 2^31 - 1, and padding must not wrap
    batch = ev.summaries(start, 3)
    np.testing.assert_array_equal(batch["index"], [start, start + 1, start + 2])
    one = M.Evaluator(_small(), jax.devices()[:1])
    for j in range(3):
        alone = one.summaries(start + j, 1)
        for k in ("u", "x", "noise_seed", "worst_margin"):
            np.testing.assert_array_equal(batch[k][j], alone[k][0], err_msg=k)
    assert np.isfinite(batch["worst_margin"]).all()


def _config_file(tmp_path, **sampling):
    path = tmp_path / "c.toml"
    io.write_toml(path, {**SMALL, "sampling": {**SMALL["sampling"], **sampling}})
    return str(path)


def test_a_full_disk_exits_2_naming_the_file_and_leaves_no_temporary(tmp_path, monkeypatch, capsys):
    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    cfg = _config_file(tmp_path)
    monkeypatch.setattr(io.os, "fsync", full)
    out = tmp_path / "o"
    assert cli.main(["mc", "--config", cfg, "--out", str(out), "--quiet", "--no-plots"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"omnijax mc: error: {out / 'mc_state.json'}: cannot write it: No space left on device"
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.slow
def test_ctrl_c_exits_130_with_one_line_and_the_same_command_resumes(tmp_path, monkeypatch, capsys):
    argv = ["mc", "--config", _config_file(tmp_path), "--quiet", "--no-plots"]
    out = tmp_path / "o"
    real = M.Evaluator.summaries
    calls = []

    def interrupted(self, start, size):
        calls.append(start)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, start, size)

    monkeypatch.setattr(M.Evaluator, "summaries", interrupted)
    assert cli.main([*argv, "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"omnijax mc: interrupted; every finished step in {out} is kept, and the same command resumes from there"
    ]
    assert [p.name for p in (out / "chunks").iterdir()] == ["chunk_000000.npz"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    assert cli.main([*argv, "--out", str(tmp_path / "whole")]) == 0
    drop = ("timing",)
    a, b = (io.read_json(f / "summary.json") for f in (out, tmp_path / "whole"))
    assert {k: v for k, v in a.items() if k not in drop} == {k: v for k, v in b.items() if k not in drop}
    a, b = io.read_npz(out / "samples.npz"), io.read_npz(tmp_path / "whole" / "samples.npz")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _omnijax(argv: list, prelude: str = "") -> str:
    """A `python -c` program that runs `prelude`, then the omnijax command line `argv`."""
    run = "runpy.run_module('tuning', run_name='__main__')"
    return f"import runpy, sys; {prelude}; sys.argv = {['omnijax', *argv]!r}; {run}"


@pytest.mark.slow
def test_sigint_in_a_real_process_prints_one_line_and_exits_130(tmp_path):
    out = tmp_path / "o"
    cfg = _config_file(tmp_path, n=4000, chunk_size=8)
    # Python's own handler, as at a terminal: a shell that starts a job in the background (nohup
    # ... &, as CI may) makes it ignore SIGINT.
    prelude = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)"
    argv = ["mc", "--config", cfg, "--out", str(out), "--quiet", "--no-plots", "--cpu-devices", "1"]
    p = subprocess.Popen([sys.executable, "-c", _omnijax(argv, prelude)], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list((out / "chunks").glob("chunk_*.npz")) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "interrupted" in err and "the same command resumes" in err


@pytest.mark.slow
def test_a_file_size_limit_exits_2_naming_the_file_and_leaves_no_temporary(tmp_path):
    out = tmp_path / "o"
    argv = ["mc", "--config", _config_file(tmp_path), "--out", str(out), "--quiet", "--no-plots"]
    limit = (  # EFBIG on the write, not the SIGXFSZ signal; the state file fits, a chunk does not
        "import resource, signal; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
        "resource.setrlimit(resource.RLIMIT_FSIZE, (4000, 4000))"
    )
    p = subprocess.run([sys.executable, "-c", _omnijax(argv, limit)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines()[-1].endswith("chunk_000000.npz: cannot write it: File too large")
    assert not list(tmp_path.rglob("*.tmp"))
