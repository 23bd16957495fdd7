"""One process per run folder (tuning.lock): a second live process is refused, naming the holder;
the lock of a killed process is taken over with a note; one process may nest and repeat."""

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from omnijax.schema import ConfigError
from tuning import cli, lock

ROOT = Path(__file__).resolve().parents[1]
HOLD = textwrap.dedent(
    """
    import sys, time
    from tuning import lock
    with lock.held(sys.argv[1]):
        print("held", flush=True)
        time.sleep(120)
    """
)


def _holder(folder):
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "held"
    return p


def _kill(p):
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    assert p.stdout is not None
    p.stdout.close()


@pytest.mark.slow
def test_a_second_process_is_refused_and_a_killed_holders_lock_is_taken_over(tmp_path, capsys):
    p = _holder(tmp_path)
    try:
        with (
            pytest.raises(ConfigError, match=rf"in use by another omnijax process \(pid {p.pid} on .* since "),
            lock.held(tmp_path),
        ):
            pass
    finally:
        _kill(p)
    # The kernel released the killed process's lock; its record is still in the file.
    assert f"pid {p.pid}" in (tmp_path / lock.LOCK_FILE).read_text()
    with lock.held(tmp_path):
        assert f"pid {os.getpid()} on " in (tmp_path / lock.LOCK_FILE).read_text()
    assert f"taking over the lock left by pid {p.pid}" in capsys.readouterr().err
    assert (tmp_path / lock.LOCK_FILE).read_text() == ""  # a normal end leaves no note
    with lock.held(tmp_path):
        pass
    assert "taking over" not in capsys.readouterr().err


def test_a_file_as_the_run_folder_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match=r"--out .*f is a file, not a folder"), lock.held(tmp_path / "f"):
        pass


def test_one_process_may_nest_and_repeat_its_own_lock(tmp_path):
    with lock.held(tmp_path), lock.held(tmp_path / "part"), lock.held(tmp_path):
        pass
    with lock.held(tmp_path):
        pass
    assert not lock._HELD


@pytest.mark.slow
def test_the_cli_refuses_a_folder_another_process_runs_in(tmp_path, capsys):
    out = tmp_path / "mc"
    p = _holder(out)
    try:
        config = str(ROOT / "experiments" / "configs" / "mc_paper.toml")
        code = cli.main(["mc", "--config", config, "--out", str(out), "--n", "8"])
        err = capsys.readouterr().err
        assert code == 2 and "in use by another omnijax process" in err and "Traceback" not in err
        assert not (out / "summary.json").exists() and not (out / "chunks").exists()  # refused before any work
    finally:
        _kill(p)


def test_falsify_refuses_a_file_as_its_folder_before_the_search(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    config = str(ROOT / "experiments" / "configs" / "mc_paper.toml")
    assert cli.main(["falsify", "--config", config, "--out", str(tmp_path / "f"), "--starts", "2"]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and "Traceback" not in err
    assert (tmp_path / "f").read_text() == "x"


def test_taking_the_lock_removes_a_killed_writers_temporaries_and_a_refusal_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "run"
    (out / "chunks").mkdir(parents=True)
    left = [out / ".summary.json.abc123.tmp", out / "chunks" / ".chunk_000001.npz.x9.tmp"]
    for p in left:
        p.write_bytes(b"half a write")
    (out / "keep.txt").write_text("a result")
    with lock.held(out):
        pass
    assert not any(p.exists() for p in left) and (out / "keep.txt").exists()
    assert "removed 2 temporary file(s) of an interrupted write" in capsys.readouterr().err
    fresh = tmp_path / "fresh"
    with pytest.raises(ConfigError), lock.held(fresh):
        raise ConfigError("refused before any write")
    assert not fresh.exists()
