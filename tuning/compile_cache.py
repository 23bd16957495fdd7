"""JAX's persistent compilation cache for the command line: compile a program once, not every run.

    omnijax tune --config c.toml                       # programs cached in ~/.cache/omnijax/jax
    omnijax tune --config c.toml --compile-cache DIR   # another folder
    omnijax tune --config c.toml --no-compile-cache    # none

Which folder: `--no-compile-cache` (none), else `--compile-cache DIR`, else the environment's
`JAX_COMPILATION_CACHE_DIR` (JAX's own variable), else `OMNIJAX_COMPILE_CACHE` (`off`: none), else
`$XDG_CACHE_HOME/omnijax/jax` (`~/.cache/omnijax/jax`). Every program is cached, however fast it
compiled (the many small ones of a tuning run add up). The cache is JAX's: keyed by the program,
the devices and the versions, shared by concurrent processes (two that compile the same program
both write it; the first file stays). An entry that cannot be read (a truncated file, another
version's) costs a warning and a compilation, never a wrong result or a failed run (tested).

`counts()` says how many compilations the cache answered (hits) and how many it could not
(misses), from JAX's monitoring events; the manifest of every run records them. `compilations()`
is the number of XLA compilations so far, from the same listener (`tuning.timing.CompileCounter`).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["COMPILE_EVENT", "compilations", "configure", "counts", "default_folder", "folder", "listen"]

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"  # one per XLA compilation, with its seconds

_COUNTS: dict[str, float] = {"hits": 0, "misses": 0, "compile_s": 0.0, "saved_s": 0.0}
_FOLDER: list[str | None] = [None]
_LISTENING = [False]
_COMPILATIONS = [0]
_EVENTS = {"/jax/compilation_cache/cache_hits": "hits", "/jax/compilation_cache/cache_misses": "misses"}
_DURATIONS = {
    COMPILE_EVENT: "compile_s",  # what XLA spent compiling
    "/jax/compilation_cache/compile_time_saved_sec": "saved_s",  # what the hits saved
}


def default_folder() -> Path:
    """`$XDG_CACHE_HOME/omnijax/jax`, or `~/.cache/omnijax/jax`."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "omnijax" / "jax"


def _chosen(directory: str | None, disabled: bool) -> str | None:
    if disabled:
        return None
    if directory:
        return directory
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    env = os.environ.get("OMNIJAX_COMPILE_CACHE")
    if env is not None:
        return None if env.lower() in ("", "0", "off", "false", "no") else env
    return str(default_folder())


def configure(directory: str | None = None, disabled: bool = False) -> str | None:
    """Before anything compiles: the cache folder (see the module; None: no cache), created if
    needed, and the listener that counts hits and misses. A folder that cannot be created turns the
    cache off with a note, rather than failing a run that does not need it."""
    import sys

    import jax

    chosen = _chosen(directory, disabled)
    if chosen is not None:
        try:
            Path(chosen).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            print(f"note: compile cache {chosen}: {e.strerror}; running without it", file=sys.stderr)
            chosen = None
    jax.config.update("jax_compilation_cache_dir", chosen)
    if chosen is not None:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    listen()
    _FOLDER[0] = chosen
    return chosen


def listen() -> None:
    """Register the listener of JAX's monitoring events that `counts` and `compilations` read (once
    a process: jax has no public way to remove one)."""
    import jax.monitoring

    if not _LISTENING[0]:
        jax.monitoring.register_event_listener(_count)
        jax.monitoring.register_event_duration_secs_listener(_duration)
        _LISTENING[0] = True


def _count(event: str, **_: str | int) -> None:
    if event in _EVENTS:
        _COUNTS[_EVENTS[event]] += 1


def _duration(event: str, duration_secs: float, **_: str | int) -> None:
    if event == COMPILE_EVENT:
        _COMPILATIONS[0] += 1
    if event in _DURATIONS:
        _COUNTS[_DURATIONS[event]] += duration_secs


def compilations() -> int:
    """XLA compilations of this process since `listen` (or `configure`) first ran."""
    return _COMPILATIONS[0]


def folder() -> str | None:
    """The folder `configure` chose (None: no cache, or not configured)."""
    return _FOLDER[0]


def counts() -> dict:
    """{"folder", "hits", "misses", "compile_s", "saved_s"} of this process so far: compilations
    the cache answered and could not, seconds XLA spent compiling, and seconds the hits saved
    (as JAX recorded them when it wrote the entries)."""
    return {"folder": _FOLDER[0], **_COUNTS}
