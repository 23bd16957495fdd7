"""One process per run folder: an advisory lock on `<folder>/.lock`.

    with lock.held(out):          # ConfigError if another live process holds `out`
        ...                       # the run: every write into `out`

The lock is `fcntl.flock` on the file, so the kernel releases it when its holder ends, however it
ends (a SIGKILL included): a lock file whose holder is gone is stale by construction, and the next
process takes it over with a one-line note naming the process that left it. The file records who
holds it (pid, host, since when) for the refusal message, and is emptied when the holder ends
normally. Within one process the lock is re-entrant (a study holds its folder while its parts hold
theirs; a test may resume a run in the process that interrupted it). Taking the lock also removes
the temporary files of writes that a killed process left half done (they are never read), and a
run that fails before writing anything into a folder it created leaves no folder behind.

flock is local to one machine: on a network file system shared by several hosts it may not exclude
a process on another host (the file's host field says who wrote it). Where `fcntl` is missing (not a
POSIX system) runs are not locked.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

from omnijax.schema import ConfigError

try:
    import fcntl
except ImportError:  # pragma: no cover - not a POSIX system
    fcntl = None  # type: ignore[assignment]

__all__ = ["LOCK_FILE", "held"]

LOCK_FILE = ".lock"
_HELD: dict[Path, int] = {}  # lock files this process holds -> nesting depth


def _holder() -> str:
    since = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    return f"pid {os.getpid()} on {socket.gethostname()} since {since}"


def _remove_temporaries(folder: Path) -> None:
    """Delete the temporary files (`.<name>.<random>.tmp`, `tuning.io`'s atomic writes) that a killed
    writer left in `folder`: with the lock held, no write of another process is in flight."""
    left = [p for p in folder.rglob(".*.tmp") if p.is_file()]
    for p in left:
        p.unlink(missing_ok=True)
    if left:
        print(f"note: {folder}: removed {len(left)} temporary file(s) of an interrupted write", file=sys.stderr)


@contextlib.contextmanager
def held(folder) -> Iterator[None]:
    """Hold the run folder's lock for the duration of the block (see the module). In a run of
    several processes (`tuning.cluster`) the first one holds it and every process shares its
    verdict (where it was refused, they all end), and at the end of the block every process waits
    for the others, so that what the first one wrote is there for all."""
    from tuning import cluster

    if cluster.processes() == 1:
        with _held(folder):
            yield
        return
    refused = f"{folder}: another process of this run could not take the folder (see its error)"
    with contextlib.ExitStack() as stack:
        try:
            if cluster.writer():
                stack.enter_context(_held(folder))
        except BaseException:
            cluster.agree(False, refused)
            raise
        cluster.agree(True, refused)
        yield
    cluster.barrier(f"{folder}: written")


@contextlib.contextmanager
def _held(folder) -> Iterator[None]:
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"--out {folder} is a file, not a folder: use another --out")
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = (folder / LOCK_FILE).resolve()
    try:
        with _locked(folder, path):
            yield
    except BaseException:
        if created and [p.name for p in folder.iterdir()] == [LOCK_FILE]:  # refused before any write
            path.unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise


@contextlib.contextmanager
def _locked(folder: Path, path: Path) -> Iterator[None]:
    if path in _HELD or fcntl is None:
        _HELD[path] = _HELD.get(path, 0) + 1
        try:
            yield
        finally:
            _HELD[path] -= 1
            if not _HELD[path]:
                del _HELD[path]
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "a process"
        os.close(fd)
        raise ConfigError(
            f"{folder} is in use by another omnijax process ({holder}): wait for it to end, or use another --out"
        ) from None
    left = os.pread(fd, 4096, 0).decode(errors="replace").strip()
    if left:
        print(f"note: {folder}: taking over the lock left by {left}, which is no longer running", file=sys.stderr)
    os.ftruncate(fd, 0)
    os.pwrite(fd, _holder().encode(), 0)
    _remove_temporaries(folder)
    _HELD[path] = 1
    try:
        yield
    finally:
        del _HELD[path]
        os.ftruncate(fd, 0)  # a normal end leaves no note for the next process
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
