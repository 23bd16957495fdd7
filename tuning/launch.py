"""`omnijax launch --local P -- COMMAND ...`: one run as P processes on this machine.

Starts P copies of `omnijax COMMAND ...` with `--coordinator 127.0.0.1:PORT --num-processes P
--process-id I` (a free port unless `--port`; the coordinator binds 127.0.0.1 only), each pinned
to its own P-th of this process's CPUs (`cpu_slices`, given as `--cpus`, which the process applies
before JAX starts its threads; `--no-pin` leaves them to the scheduler) and,
unless the command says otherwise, with `--cpu-devices` = its CPUs. Unpinned, every process's XLA
runtime sizes its thread pools to all the machine's cores, and P processes on the same cores
preempt each other: on 2 cores, 2 unpinned processes spent 0.82 ms of CPU per sample of
`mc_paper.toml` against 0.35 ms pinned and 0.45 ms for one process with 2 devices
(docs/cluster.md#one-host). Process 0 prints the results. When one
process fails or is killed, the others are ended (SIGTERM, then SIGKILL) and launch exits with the
first failure's status, so that a run never waits for a partner that is gone; the same command then
resumes the run from its files. This is how a cluster's launcher (`srun`, `mpirun`) runs omnijax,
on one host: for tests, and for measuring what the processes' collectives cost.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import time

__all__ = ["add_parser", "commands", "cpu_slices", "free_port", "launch"]

_RUNTIME = ("--coordinator", "--num-processes", "--process-id", "--cluster", "--cpus")


def add_parser(sub) -> None:
    from tuning.cli import positive

    p = sub.add_parser("launch", help="run one command as P processes on this machine (tests, measurements)")
    p.add_argument("--local", type=positive, required=True, metavar="P", help="number of processes")
    p.add_argument("--port", type=positive, help="the coordinator's port on 127.0.0.1 (default: a free one)")
    p.add_argument(
        "--pin",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="pin each process to its own share of the CPUs (default; --no-pin: leave them to the scheduler)",
    )
    p.add_argument("--grace", type=_seconds, default=2.0, help="seconds between SIGTERM and SIGKILL (default 2)")
    p.add_argument("rest", nargs=argparse.REMAINDER, metavar="-- COMMAND ...", help="the omnijax command to run")
    p.set_defaults(func=launch_command)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{value} must be a finite number of seconds >= 0")
    return value


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_slices(processes: int) -> list[set[int]] | None:
    """The CPUs of each process: P equal runs of this process's CPUs in order (the rest of an uneven
    split unused), or None where it has fewer CPUs than P, or the platform cannot pin (not pinned)."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < processes:
        return None
    k = len(cpus) // processes
    return [set(cpus[i * k : (i + 1) * k]) for i in range(processes)]


def commands(rest: list[str], processes: int, port: int, pin: bool = True) -> list[list[str]]:
    """The command line of each process (`python -m tuning ...`)."""
    from omnijax.schema import ConfigError

    rest = rest[1:] if rest and rest[0] == "--" else rest
    if not rest or rest[0] == "launch":
        raise ConfigError(
            "launch needs the command to run after --, e.g. omnijax launch --local 2 -- mc --config c.toml"
        )
    given = [a for a in rest if a.split("=")[0] in _RUNTIME]
    if given:
        raise ConfigError(f"launch sets {', '.join(_RUNTIME[:3])} itself: remove {given[0]} from the command")
    if not 0 < port < 65536:
        raise ConfigError(f"--port = {port} must be in 1 ... 65535")
    slices = cpu_slices(processes) if pin else None
    cores = len(slices[0]) if slices else (os.cpu_count() or 1) // processes
    extra = [] if any(a.split("=")[0] == "--cpu-devices" for a in rest) else ["--cpu-devices", str(max(1, cores))]
    pins = [["--cpus", ",".join(map(str, sorted(c)))] for c in slices] if slices else [[]] * processes
    base = [
        sys.executable,
        "-m",
        "tuning",
        *rest,
        *extra,
        "--coordinator",
        f"127.0.0.1:{port}",
        "--num-processes",
        str(processes),
    ]
    return [[*base, "--process-id", str(i), *pins[i]] for i in range(processes)]


def _end(procs: list[subprocess.Popen], grace: float) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def launch(rest: list[str], processes: int, port: int | None = None, grace: float = 2.0, pin: bool = True) -> int:
    """Run the processes to their end: 0 when all succeed, else the first failure's exit status
    (128 + N for a process killed by signal N: the cause, where others then failed for want of
    it), the others ended. pin: each process on its own `cpu_slices` share of the CPUs."""
    cmds = commands(rest, processes, free_port() if port is None else port, pin)
    procs = [subprocess.Popen(c) for c in cmds]
    try:
        while True:
            codes = [p.poll() for p in procs]
            failed = sorted((c for c in codes if c not in (None, 0)), key=lambda c: c > 0)  # a signal first
            if failed:
                _end(procs, grace)
                return failed[0] if failed[0] > 0 else 128 - failed[0]
            if all(c == 0 for c in codes):
                return 0
            time.sleep(0.05)
    except KeyboardInterrupt:  # each process says what it kept
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        _end(procs, grace)
        return 130


def launch_command(args) -> int:
    return launch(args.rest, args.local, args.port, args.grace, args.pin)
