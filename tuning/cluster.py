"""Several processes, one run: JAX's multi-controller runtime, and what the application layer needs of it.

    omnijax mc --config c.toml --coordinator HOST:PORT --num-processes P --process-id I
    omnijax mc --config c.toml --cluster                # SLURM, Open MPI, Kubernetes: JAX detects them
    omnijax launch --local 2 -- mc --config c.toml      # P processes on this machine (127.0.0.1)

Every process runs the same command on the same inputs (SPMD): each one builds the same global
batch, `put` hands each process's devices their slices (no collective), the jitted program runs on
the global mesh of every process's devices, and `fetch` gathers a result onto every host (one
compiled program). So every process holds the same results and takes the same decisions; a decision
that rests on a measurement (a timing) is process 0's, sent to the others (`same`). Only the first
process (`writer()`) writes files, prints results and shows progress; `lock.held` makes every
process share the lock's verdict, and waits for every process at the end of a run's block, so that a
file written in it is there for every process after it.

What starts the runtime (`initialize`): `--coordinator` (with `--num-processes` and `--process-id`),
or `--cluster`, which lets JAX detect the cluster (`jax.distributed.initialize()` without arguments:
SLURM, Open MPI, Kubernetes, cloud TPUs). Values given on the command line win; JAX fills in only
what was left out. Without either, one process runs alone and nothing here costs anything.
"""

from __future__ import annotations

import functools
import ipaddress
import socket
import time
from typing import NamedTuple

import numpy as np

from omnijax.schema import ConfigError

__all__ = [
    "Cluster",
    "agree",
    "barrier",
    "check_reachable",
    "fetch",
    "initialize",
    "parse_address",
    "processes",
    "put",
    "same",
    "writer",
]


class Cluster(NamedTuple):
    """How a process joins a run: all None (and auto False) for one process alone."""

    coordinator: str | None = None  # HOST:PORT of process 0's coordination service
    num_processes: int | None = None
    process_id: int | None = None
    auto: bool = False  # --cluster: JAX detects what is not given
    timeout_s: int = 60  # to reach the coordinator, and for every process to join

    @property
    def enabled(self) -> bool:
        return self.auto or self.coordinator is not None


def parse_address(text: str, what: str = "--coordinator") -> tuple[str, int]:
    """(host, port) of HOST:PORT ([v6]:PORT for an IPv6 address); ConfigError naming `what`."""
    host, sep, port = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"{what} = {text!r} must be HOST:PORT with a port in 1 ... 65535")
    return host, int(port)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def check_reachable(c: Cluster) -> None:
    """Before JAX is started: process 0 must be able to bind the coordinator's port, every other
    process must reach it within `timeout_s` (JAX itself would abort the process after its own
    timeout, with a C++ stack trace and no word of the address)."""
    if c.coordinator is None or c.process_id is None:  # JAX detects which process this is: it checks
        return
    host, port = parse_address(c.coordinator)
    if c.process_id == 0:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host, port))
            except OSError as e:
                raise ConfigError(
                    f"--coordinator {c.coordinator}: process 0 cannot serve it from this host ({e.strerror})"
                ) from None
        return
    deadline = time.monotonic() + c.timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=max(0.1, min(2.0, deadline - time.monotonic()))):
                return
        except OSError as e:
            if time.monotonic() >= deadline:
                raise ConfigError(
                    f"cannot reach the coordinator {c.coordinator} (--coordinator) within {c.timeout_s} s "
                    f"(--cluster-timeout): {e.strerror or e}; is process 0 running there?"
                ) from None
            time.sleep(0.2)


def initialize(c: Cluster) -> None:
    """Join the run (before any JAX array exists): CPU collectives over gloo, the coordinator checked
    first (`check_reachable`); a coordinator on a loopback address binds only that address."""
    if not c.enabled:
        if c.num_processes is not None or c.process_id is not None:
            raise ConfigError("--num-processes and --process-id need --coordinator HOST:PORT (or --cluster)")
        return
    import jax

    if c.coordinator is not None:
        parse_address(c.coordinator)
    if c.coordinator is not None and (c.num_processes is None or c.process_id is None) and not c.auto:
        raise ConfigError("--coordinator needs --num-processes and --process-id (or --cluster to detect them)")
    if c.num_processes is not None and c.process_id is not None and not 0 <= c.process_id < c.num_processes:
        raise ConfigError(f"--process-id = {c.process_id} must be in 0 ... {c.num_processes - 1} (--num-processes)")
    check_reachable(c)
    bind = None
    if c.coordinator is not None and _is_loopback(parse_address(c.coordinator)[0]):
        bind = c.coordinator
    try:
        jax.distributed.initialize(
            coordinator_address=c.coordinator,
            num_processes=c.num_processes,
            process_id=c.process_id,
            initialization_timeout=c.timeout_s,
            coordinator_bind_address=bind,
        )
    except ValueError as e:
        if c.coordinator is None:  # --cluster where JAX detects none
            raise ConfigError(
                f"--cluster: JAX detected no cluster to join (SLURM, Open MPI, Kubernetes, cloud TPU: {e}); "
                "give --coordinator HOST:PORT --num-processes P --process-id I"
            ) from None
        raise ConfigError(f"--coordinator {c.coordinator}: {e}") from None
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # before the CPU backend starts


def processes() -> int:
    """The number of processes of the run (1 alone)."""
    import jax

    return jax.process_count()


def writer() -> bool:
    """Whether this process writes the run's files and prints its results (the first process)."""
    import jax

    return jax.process_index() == 0


def _spread(a) -> bool:
    import jax

    return isinstance(a, jax.Array) and not a.is_fully_addressable and not a.sharding.is_fully_replicated


@functools.cache
def _replicate(sharding):
    import jax

    return jax.jit(lambda leaves: leaves, out_shardings=sharding)


def fetch(tree):
    """NumPy copies of a pytree of JAX arrays, on every process. The arrays that span other
    processes' devices are gathered in one compiled program (an identity whose outputs are
    replicated: XLA's all-gathers, one dispatch for the whole tree; `process_allgather` would make
    one per leaf), the others are copied from the local devices."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    leaves, treedef = jax.tree_util.tree_flatten(tree)
    spread = [i for i, a in enumerate(leaves) if _spread(a)]
    if spread:
        mesh = leaves[spread[0]].sharding.mesh
        gathered = _replicate(NamedSharding(mesh, PartitionSpec()))([leaves[i] for i in spread])
        for i, a in zip(spread, gathered):
            leaves[i] = a
    return jax.tree_util.tree_unflatten(treedef, [np.asarray(a) for a in leaves])


def put(tree, sharding):
    """A pytree of NumPy arrays (the same on every process) laid out by `sharding`: alone, a
    `device_put`; across processes, each process hands its own devices their slices
    (`jax.make_array_from_callback`), without the collective by which `device_put` would first
    check that every process passed the same values."""
    import jax

    if processes() == 1:
        return jax.device_put(tree, sharding)

    def one(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])

    return jax.tree_util.tree_map(one, tree)


def same(value: int) -> int:
    """Process 0's `value` on every process (alone: `value`): for a choice that rests on a
    measurement, which two processes may take differently."""
    if processes() == 1:
        return value
    from jax.experimental import multihost_utils

    return int(multihost_utils.broadcast_one_to_all(np.int64(value)))


def barrier(name: str) -> None:
    """Every process waits here until all have arrived (nothing with one process)."""
    if processes() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def agree(ok: bool, what: str) -> None:
    """Every process's verdict, on every process: where another process failed (and raised its own
    error), this one raises ConfigError(what) instead of going on to wait for a partner that left.
    Nothing with one process."""
    if processes() == 1:
        return
    from jax.experimental import multihost_utils

    verdicts = np.asarray(multihost_utils.process_allgather(np.int32(ok)))
    if ok and not verdicts.all():
        raise ConfigError(what)
