"""Several processes, one run (`tuning.cluster`, `omnijax launch`): two processes on 127.0.0.1 give
the single-process answers and write one set of outputs, also after one of them was killed and the
run resumed; a coordinator that cannot be reached is named within the timeout.

Each test starts real processes (`python -m tuning launch --local 2 -- ...`), each holding one CPU
device, with a bounded time; every process started is ended by the test."""

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import jax
import numpy as np
import pytest

from omnijax.schema import ConfigError
from tests import helpers as H
from tuning import cluster, io, launch
from tuning import mc as M
from tuning.tune import tuner as T

MC = """
[initial]
pose = [{uniform = [-0.5, 0.5]}, -0.2, 0.1]
[disturbance]
bias = [{uniform = [0.0, 8.0]}, 0.0, 0.0]
[sim]
T = 1.0
integrator = "euler"
[sampling]
n = 20
chunk_size = 8
trajectories = 2
"""

TUNE = """
[disturbance]
bias = [{uniform = [0.0, 8.0]}, 0.0, 0.0]
[initial]
pose = [{uniform = [-0.55, -0.45]}, 0.2, 0.1]
[sim]
T = 1.0
integrator = "euler"
[sampling]
n = 10
[cost]
tracking = 1.0
barrier = 0.05
effort = 1e-3
[tune]
params = ["kb", "eps"]
tie_axes = true
budget = 160
n_train = 4
n_train_max = 4
n_val = 4
n_test = 4
validations = 2
"""  # every set of 4 samples: one compiled shape per entry point


_env, _launch = H.launch_env, H.launch


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def _without_timing(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "timing"}


@pytest.mark.slow
def test_two_processes_tune_to_the_single_process_gains(tmp_path):
    config = _config(tmp_path, TUNE)
    r = _launch("tune", "--config", str(config), "--out", str(tmp_path / "two"))
    assert r.returncode == 0, r.stderr
    two = io.read_json(tmp_path / "two" / "summary.json")
    one = T.Tuner.load(config).run(tmp_path / "one", progress=False)
    assert two["iterations"] == one["iterations"] >= 2 and two["gradient_rows"] == one["gradient_rows"]
    for name, value in one["best_gains"].items():
        np.testing.assert_allclose(two["best_gains"][name], value, rtol=1e-9, err_msg=name)
    np.testing.assert_allclose(two["validation"], one["validation"], rtol=1e-9)
    assert two["best_validation_cost"] < two["initial_validation_cost"]  # it tuned something
    assert _files(tmp_path / "two") == _files(tmp_path / "one")


def _process(launcher: int, process_id: int) -> int:
    """The pid of the launcher's child that runs --process-id `process_id` (read from /proc)."""
    with open(f"/proc/{launcher}/task/{launcher}/children") as f:
        children = [int(p) for p in f.read().split()]
    for pid in children:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
        if argv[argv.index(b"--process-id") + 1] == str(process_id).encode():
            return pid
    raise AssertionError(f"no process {process_id} among {children}")


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/task"), reason="reads the launcher's children from /proc")
def test_two_processes_give_the_single_process_monte_carlo_write_it_once_and_resume_a_killed_run(tmp_path):
    """A two-process run whose process 1 is killed mid-run, relaunched as two processes, or resumed
    by one process with one device: the result of one uninterrupted process with two devices, and
    one set of outputs, written by process 0 alone."""
    config = _config(tmp_path, MC.replace("n = 20", "n = 512"))  # 64 chunks: the kill lands mid-run
    out = tmp_path / "cut"
    argv = [sys.executable, "-m", "tuning", "launch", "--local", "2", "--", "mc", "--config", str(config)]
    argv += ["--out", str(out), "--cpu-devices", "1", "--quiet", "--no-plots"]
    with open(tmp_path / "stderr", "w") as err:
        p = subprocess.Popen(argv, env=_env(), stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + 180
        while not (out / "chunks" / "chunk_000000.npz").exists():
            assert p.poll() is None and time.monotonic() < deadline, "the run ended before its first chunk"
            time.sleep(0.02)
        os.kill(_process(p.pid, 1), signal.SIGKILL)  # mid-run
        rc = p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == 128 + signal.SIGKILL, (tmp_path / "stderr").read_text()  # process 0 ended, the kill reported
    assert not (out / "summary.json").exists()
    done = len(list((out / "chunks").glob("chunk_*.npz")))
    assert 1 <= done < 64
    shutil.copytree(out, tmp_path / "cut_alone")  # to be resumed by one process instead
    r = _launch("mc", "--config", str(config), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("P(violation) <=") == 1  # process 0 prints the table, process 1 nothing
    mc = M.load(config)
    reference = M.run(mc, tmp_path / "full", progress=False)  # 1 process x 2 devices
    alone = M.run(mc, tmp_path / "cut_alone", progress=False, devices=jax.devices()[:1])  # 1 process x 1 device
    assert 0 < reference["satisfaction"]["all"]["successes"] < 512  # a test of something: some samples violate
    for folder, result in ((out, io.read_json(out / "summary.json")), (tmp_path / "cut_alone", alone)):
        assert _without_timing(result) == _without_timing(reference), folder
        a, b = io.read_npz(folder / "samples.npz"), io.read_npz(tmp_path / "full" / "samples.npz")
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{folder}: {k}")
        assert _files(folder) == _files(tmp_path / "full"), folder  # one set of outputs, no temporaries
    manifest = io.read_json(out / "manifest.json")
    assert manifest["machine"]["processes"] == 2 and len(manifest["devices"]) == 2


@pytest.mark.slow
def test_a_coordinator_that_cannot_be_reached_is_named_within_the_timeout(tmp_path):
    """Also: --cluster where JAX detects no cluster is refused, naming the option."""
    config = _config(tmp_path, MC)
    address = f"127.0.0.1:{launch.free_port()}"  # nothing listens there
    argv = [sys.executable, "-m", "tuning", "mc", "--config", str(config), "--out", str(tmp_path / "o")]
    argv += ["--coordinator", address, "--num-processes", "2", "--process-id", "1", "--cluster-timeout", "3"]
    t0 = time.monotonic()
    r = subprocess.run(argv, env=_env(), capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - t0
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"cannot reach the coordinator {address} (--coordinator) within 3 s" in r.stderr
    assert elapsed >= 3  # it waited the stated timeout, and then it ended (not JAX's 300 s)
    assert not (tmp_path / "o").exists()
    # --cluster where there is none (no SLURM, Open MPI, ... variables): refused, naming the option.
    argv = [sys.executable, "-m", "tuning", "mc", "--config", str(config), "--out", str(tmp_path / "o"), "--cluster"]
    env = {k: v for k, v in _env().items() if not k.startswith(("SLURM_", "OMPI_", "JAX_COORDINATOR"))}
    r = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--cluster: JAX detected no cluster" in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--coordinator", "127.0.0.1"], "--coordinator = '127.0.0.1' must be HOST:PORT"),
        (["--coordinator", "127.0.0.1:5", "--num-processes", "2"], "--coordinator needs --num-processes and"),
        (["--num-processes", "2", "--process-id", "0"], "--num-processes and --process-id need --coordinator"),
        (
            ["--coordinator", "127.0.0.1:5", "--num-processes", "2", "--process-id", "2"],
            "--process-id = 2 must be in 0 ... 1",
        ),
    ],
)
def test_bad_cluster_options_are_refused_before_jax_starts(argv, message):
    from tuning import cli

    args = cli.parser().parse_args(["simulate", *argv])
    c = cluster.Cluster(args.coordinator, args.num_processes, args.process_id, args.cluster, args.cluster_timeout)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        cluster.initialize(c)


def test_launch_refuses_a_command_that_sets_the_runtime_itself():
    with pytest.raises(ConfigError, match="remove --process-id"):
        launch.commands(["--", "mc", "--config", "c.toml", "--process-id", "0"], 2, 1234)
    with pytest.raises(ConfigError, match="needs the command to run"):
        launch.commands(["--"], 2, 1234)
    cmds = launch.commands(["--", "mc", "--config", "c.toml"], 2, 1234)
    assert [c[-1] for c in cmds] == ["0", "1"] and all("127.0.0.1:1234" in c for c in cmds)


def test_launch_pins_each_process_to_its_own_share_of_the_cpus(monkeypatch):
    """P processes on equal runs of the launcher's CPUs (the rest of an uneven split unused), each
    given as many CPU devices as it has CPUs; fewer CPUs than processes: not pinned, cores / P."""
    monkeypatch.setattr(launch.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 5}, raising=False)
    assert launch.cpu_slices(2) == [{0, 1}, {2, 3}] and launch.cpu_slices(5) == [{0}, {1}, {2}, {3}, {5}]
    assert launch.cpu_slices(6) is None
    cmds = launch.commands(["--", "mc", "--config", "c.toml"], 2, 1234)
    assert [c[c.index("--cpus") + 1] for c in cmds] == ["0,1", "2,3"]
    assert all(c[c.index("--cpu-devices") + 1] == "2" for c in cmds)
    unpinned = launch.commands(["--", "mc"], 2, 1234, pin=False)
    assert "--cpus" not in unpinned[0]
    assert unpinned[0][unpinned[0].index("--cpu-devices") + 1] == str(max(1, (os.cpu_count() or 1) // 2))
    with pytest.raises(ConfigError, match="remove --cpus"):
        launch.commands(["--", "mc", "--cpus", "0"], 2, 1234)


def test_cpus_pins_the_process_before_jax_starts(monkeypatch, tmp_path):
    """--cpus is parsed (ranges and numbers, CPUs the process may use only) and applied before JAX's
    backend starts its threads."""
    from tuning import cli

    assert cli.cpu_list("0-2,5") == {0, 1, 2, 5} if {0, 1, 2, 5} <= os.sched_getaffinity(0) else True
    for bad in ("x", "3-1", "99999"):
        with pytest.raises(argparse.ArgumentTypeError, match="CPU"):
            cli.cpu_list(bad)
    pinned = []
    monkeypatch.setattr(cli.os, "sched_setaffinity", lambda pid, cpus: pinned.append((pid, cpus)))
    cpu = min(os.sched_getaffinity(0))
    (tmp_path / "c.toml").write_text("[sim]\nT = 0.1\n")
    argv = ["simulate", "--cpus", str(cpu), "--config", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o")]
    assert cli.main([*argv, "--no-plots"]) == 0
    assert pinned == [(0, {cpu})]


def _slurm(i: int, port: int) -> dict:
    """The variables JAX's SLURM detection reads, for task i of 2 on this host; the coordinator's
    port is derived from the job id (61440 + id mod 4096)."""
    return {**_env(), "SLURM_JOB_ID": str(port - 61440), "SLURM_STEP_NODELIST": "localhost", "SLURM_NTASKS": "2",
            "SLURM_PROCID": str(i), "SLURM_LOCALID": str(i)}  # fmt: skip


def _slurm_port() -> int:
    """A free port of the range JAX's SLURM detection derives the coordinator's port from."""
    for port in range(61440, 65536):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    pytest.skip("no free port in 61440 ... 65535")


@pytest.mark.slow
def test_cluster_detects_slurm_and_the_command_line_wins(tmp_path):
    config = _config(tmp_path, MC)
    base = [sys.executable, "-m", "tuning", "mc", "--config", str(config), "--cpu-devices", "1", "--quiet"]
    base += ["--no-plots", "--cluster", "--cluster-timeout", "30"]
    port = _slurm_port()
    procs = [
        subprocess.Popen([*base, "--out", str(tmp_path / "two")], env=_slurm(i, port), stdout=subprocess.DEVNULL)
        for i in (0, 1)
    ]
    try:
        codes = [p.wait(timeout=180) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert codes == [0, 0]
    two = io.read_json(tmp_path / "two" / "summary.json")
    assert io.read_json(tmp_path / "two" / "manifest.json")["machine"]["processes"] == 2
    # --num-processes 1 wins over SLURM_NTASKS = 2: the process runs alone (else it would wait for a peer).
    alone = [*base, "--out", str(tmp_path / "one"), "--num-processes", "1", "--process-id", "0"]
    r = subprocess.run(alone, env=_slurm(0, _slurm_port()), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert io.read_json(tmp_path / "one" / "manifest.json")["machine"]["processes"] == 1
    assert _without_timing(io.read_json(tmp_path / "one" / "summary.json")) == _without_timing(two)


@pytest.mark.slow
def test_a_folder_in_use_ends_every_process_of_the_run(tmp_path):
    """Process 0 is refused the lock; process 1 follows its verdict instead of waiting for it."""
    from tuning import lock

    config = _config(tmp_path, MC)
    with lock.held(tmp_path / "busy"):
        r = _launch("mc", "--config", str(config), "--out", str(tmp_path / "busy"), timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "is in use by another omnijax process" in r.stderr
    assert "another process of this run could not take the folder" in r.stderr


@pytest.mark.slow
def test_a_process_that_is_not_the_writer_writes_nothing(tmp_path, monkeypatch):
    """What every process but the first does with a run's files: nothing (no file, no temporary),
    and the run still ends with its result (it never reads back what it would have written)."""
    mc = M.load(_config(tmp_path, MC))
    reference = M.run(mc, tmp_path / "writer", progress=False)
    monkeypatch.setattr(cluster, "writer", lambda: False)
    result = M.run(mc, tmp_path / "other", progress=False)
    assert _without_timing(result) == _without_timing(reference)
    assert _files(tmp_path / "other") == {".lock"}  # the folder's lock: one process alone holds its own
    assert len(_files(tmp_path / "writer")) > 5


@pytest.mark.slow
def test_a_minibatch_split_over_the_devices_is_the_unsplit_one(tmp_path):
    """The tuning objective on a mesh of 2 devices against the same objective on one: CVaR (which
    needs the whole batch), value and gradient in both modes, a population, and a batch of 5 (not a
    multiple of the device count: padded, the padding dropped)."""
    import dataclasses

    from tuning.tune import objective as O

    d = tomllib.loads(TUNE)
    d["sim"]["T"] = 0.5
    tuner = T.Tuner.from_dict({**d, "tune": {**d["tune"], "risk": "cvar_cost", "alpha": 0.6}})
    split = tuner.objective
    assert split.mesh is not None and split.mesh.size == 2
    alone = dataclasses.replace(split, mesh=None)
    theta, idx = tuner.theta0(), jax.numpy.arange(5, dtype=np.int32)
    for fn in (O.value_and_grad, O.value_and_grad_forward):
        (v1, aux1, g1), (v2, aux2, g2) = (fn(o, theta, tuner.problem, idx) for o in (split, alone))
        np.testing.assert_allclose(v1, v2, rtol=1e-12)
        np.testing.assert_allclose(g1, g2, rtol=1e-10, atol=1e-14)
        assert int(aux1["violating"]) == int(aux2["violating"]) and 0 < int(aux1["violating"]) < 5
    thetas = np.stack([np.asarray(theta), np.asarray(theta) + 0.1])
    p1, p2 = (O.population_loss(o, thetas, tuner.problem, idx) for o in (split, alone))
    np.testing.assert_allclose(p1, p2, rtol=1e-12)
