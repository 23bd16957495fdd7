"""Persistence: every file a command writes, and the guards that make a rerun resume safely.

Writes are atomic: the bytes go to a temporary file in the same folder, are flushed and fsynced,
and `os.replace` puts them in place, so a killed run leaves either the old file or the new one,
never half of one; a failed write removes its temporary file and names the file it was writing.
A state that spans several values (a tuner's parameters, optimiser state and loop counters) is one
file (`save_checkpoint`), so it is committed as a unit.

JSON has one rule for numbers it cannot hold: a non-finite float is written as the string "nan",
"inf" or "-inf" (`jsonable`), and `read_json` turns those strings back into floats.

A run folder belongs to one config: `claim` records what its files depend on in
`<kind>_state.json` and refuses a rerun with another config, naming the first key that differs.
Every output folder gets a `manifest.json` (`manifest`: command, resolved config, seed, versions,
devices, machine).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import datetime
import hashlib
import io as _io
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple, cast

import jax
import jax.tree_util as jtu
import numpy as np

import omnijax
from omnijax.schema import ConfigError, abridged
from tuning import cluster, compile_cache

_NON_FINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give a new file


# ----------------------------------------------------------------------------------------------------
# Atomic writes.


@contextlib.contextmanager
def _atomic(path: Path, mode: str) -> Iterator[Any]:
    """A file to write `path` through: a temporary beside it, renamed over it once whole."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise OSError(e.errno, f"cannot write it: {e.strerror}", str(path)) from None
    try:
        os.fchmod(fd, _FILE_MODE)  # mkstemp's 0600 would make every output private to its writer
        text: dict[str, Any] = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **text) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename is None:
            raise OSError(e.errno, f"cannot write it: {e.strerror}", str(path)) from None
        raise


def write_bytes(path, data: bytes) -> None:
    """Write `data` to `path` atomically (temporary file, fsync, rename). Like every writer here,
    only the writing process of a run of several writes (`tuning.cluster.writer`); the others
    return at once."""
    if not cluster.writer():
        return
    with _atomic(Path(path), "wb") as f:
        f.write(data)


def write_text(path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    if not cluster.writer():
        return
    with _atomic(Path(path), "w") as f:
        f.write(text)


def write_with(path, write: Callable[[Any], None], binary: bool = True) -> None:
    """Atomically write what `write(file)` writes into an open file (for writers that take a file,
    such as `Figure.savefig` or `np.savez`); other processes than the writer do not call `write`."""
    if not cluster.writer():
        return
    with _atomic(Path(path), "wb" if binary else "w") as f:
        write(f)


# ----------------------------------------------------------------------------------------------------
# Formats.


def jsonable(obj: Any) -> Any:
    """Plain JSON values: NamedTuples and dataclasses as dicts, tuples as lists, NumPy and JAX
    scalars and arrays as Python numbers and lists, non-finite floats as "nan", "inf", "-inf"."""
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):
        return {k: jsonable(v) for k, v in cast(NamedTuple, obj)._asdict().items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (bool, str)) or obj is None:
        return obj
    if isinstance(obj, (int, float)) and not isinstance(obj, (np.generic,)):
        if isinstance(obj, float) and not math.isfinite(obj):
            return "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
        return obj
    a = np.asarray(obj)
    if a.dtype.kind in "OUS":
        return jsonable(a.tolist())
    if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
        return a.tolist()
    return jsonable(a.astype(float).tolist())


def _decode(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v) for v in obj]
    if isinstance(obj, str) and obj in _NON_FINITE:
        return _NON_FINITE[obj]
    return obj


def dumps(obj: Any) -> str:
    """`obj` as indented JSON text (`jsonable`), ending with a newline."""
    return json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n"


def write_json(path, obj: Any) -> None:
    """Write `obj` as JSON (`jsonable`) atomically."""
    write_text(path, dumps(obj))


def read_json(path) -> Any:
    """A JSON file written by `write_json`, its "nan"/"inf"/"-inf" strings back as floats; a
    ConfigError naming the file if it cannot be read or parsed."""
    try:
        return _decode(json.loads(Path(path).read_text(encoding="utf-8")))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: cannot read it as JSON ({e})") from None


def write_npz(path, arrays: dict) -> None:
    """Write NumPy arrays as an .npz file atomically."""
    write_with(path, lambda f: np.savez(f, **arrays))


def read_npz(path) -> dict[str, np.ndarray]:
    """Every array of an .npz file, or a ConfigError naming the file if it is missing or damaged."""
    try:
        with open(path, "rb") as f, np.load(f) as z:  # our own handle: closed when numpy's parse fails
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ConfigError(f"{path}: cannot read it as .npz ({e})") from None


def write_csv(path, rows: list[dict]) -> None:
    """Rows of a table (dicts with the same keys) as CSV, atomically; nothing for no rows."""
    if not rows:
        return
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    write_text(path, buf.getvalue())


def toml_text(d: dict, header: str = "") -> str:
    """A config of tables of numbers, strings, lists and inline tables (distributions) as TOML text
    (floats by repr, which round-trips exactly; inf as inf)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):  # an inline table, e.g. a distribution {uniform = [lo, hi]}
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return repr(v)

    lines = [f"# {line}" for line in header.splitlines()] + ([""] if header else [])
    for section, table in d.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {value(v)}" for k, v in table.items()]
        lines.append("")
    return "\n".join(lines)


def write_toml(path, d: dict, header: str = "") -> None:
    """Write a config (`toml_text`) atomically."""
    write_text(path, toml_text(d, header))


def save_figure(fig, path, dpi: int = 110) -> Path:
    """Save a matplotlib `Figure` as PNG atomically (only the writing process renders it)."""
    write_with(path, lambda f: fig.savefig(f, format="png", dpi=dpi))
    return Path(path)


def write_trajectory(path, traj: omnijax.Trajectory) -> None:
    """`trajectory.npz`: t, pose, twist, dhat, z1, z2, alpha1, tau, tau_barrier, margin_<family> and,
    with sensing, measured_pose, measured_twist and measured_tau_command, one row per time point
    (t = 0 included)."""
    skip = ("margins", "measured")
    arrays = {name: np.asarray(getattr(traj, name)) for name in traj._fields if name not in skip}
    arrays.update({f"margin_{k}": np.asarray(v) for k, v in traj.margins._asdict().items()})
    if traj.measured is not None:
        arrays.update({f"measured_{k}": np.asarray(v) for k, v in traj.measured._asdict().items()})
    write_npz(path, arrays)


# ----------------------------------------------------------------------------------------------------
# Checkpoints: a pytree and its loop's bookkeeping in one file.


def save_checkpoint(path, tree: Any, meta: dict) -> None:
    """The leaves of `tree` and the JSON `meta` in one .npz, written atomically: they are committed
    together or not at all."""
    arrays = {f"leaf_{i}": np.asarray(x) for i, x in enumerate(jtu.tree_leaves(tree))}
    arrays["meta"] = np.frombuffer(dumps(meta).encode(), np.uint8)
    write_npz(path, arrays)


def load_checkpoint(path, template: Any) -> tuple[Any, dict] | None:
    """(tree shaped like `template`, meta) from `save_checkpoint`'s file; None if there is none.

    A damaged file, or one whose leaves do not match the template, is a ConfigError naming it.
    """
    path = Path(path)
    if not path.exists():
        return None
    arrays = read_npz(path)
    leaves, treedef = jtu.tree_flatten(template)
    if "meta" not in arrays or len(arrays) != len(leaves) + 1:
        raise ConfigError(f"{path}: not a checkpoint of this run ({len(arrays) - 1} arrays, {len(leaves)} expected)")
    meta = _decode(json.loads(arrays["meta"].tobytes().decode()))
    loaded = [np.asarray(arrays[f"leaf_{i}"], dtype=np.asarray(t).dtype) for i, t in enumerate(leaves)]
    for i, (a, t) in enumerate(zip(loaded, leaves)):
        if a.shape != np.shape(t):
            raise ConfigError(f"{path}: leaf {i} has shape {a.shape}, this run's has {np.shape(t)}")
    return jtu.tree_unflatten(treedef, loaded), meta


# ----------------------------------------------------------------------------------------------------
# Run folders: one config per folder.


def fingerprint(config: Any) -> str:
    """A short hash of a JSON-able config (keys sorted)."""
    return hashlib.sha256(json.dumps(jsonable(config), sort_keys=True).encode()).hexdigest()[:16]


def differences(old: Any, new: Any, path: str = "") -> list[tuple[str, Any, Any]]:
    """Every (dotted key, old value, new value) where two JSON values differ; a list that differs
    is one entry (its key), not one per component."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            sub = f"{path}.{key}" if path else str(key)
            if key not in old or key not in new:
                out.append((sub, old.get(key, "(absent)"), new.get(key, "(absent)")))
            else:
                out += differences(old[key], new[key], sub)
        return out
    return [] if old == new else [(path or "(config)", old, new)]


def claim(folder, kind: str, config: Any, *, empty: bool = False) -> None:
    """Tie `folder` to one `kind` of run (mc, tune, study, ...) with `config`, what its files depend on.

    The first call writes `folder/<kind>_state.json`; a later call with the same config passes, one
    with another config raises ConfigError naming the first key that differs. empty=True (the
    folder holds no result of the old config yet) lets the new config take the folder over.
    """
    folder = Path(folder)
    state = folder / f"{kind}_state.json"
    config = jsonable(config)
    fp = fingerprint(config)
    if state.exists() and not empty:
        try:
            old = read_json(state)
        except ConfigError as e:  # what the folder's results belong to is unknown: refuse, naming it
            raise ConfigError(f"{e}; delete {folder} to start afresh") from None
        if old.get("fingerprint") != fp:
            diff = differences(old["config"], config) if "config" in old else []
            shown = [f"{k} = {abridged(a)} there, {abridged(b)} now" for k, a, b in diff[:4]]
            more = f"; and {len(diff) - 4} more" if len(diff) > 4 else ""
            what = "; ".join(shown) + more if diff else f"fingerprint {old.get('fingerprint')} there, {fp} now"
            raise ConfigError(
                f"{folder} holds a {kind} run of a different config ({what}): use another --out, "
                f"or delete {folder} to start afresh"
            )
        return
    folder.mkdir(parents=True, exist_ok=True)
    write_json(state, {"kind": kind, "fingerprint": fp, "config": config})


# ----------------------------------------------------------------------------------------------------
# Manifests.


def _git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=True
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    """Where a run ran: CPU model and count, platform, load average, JAX devices, versions."""
    import jaxlib
    import matplotlib
    import optax
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "load_average": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
        "devices": [str(d) for d in jax.devices()],  # of every process of the run
        "processes": jax.process_count(),
        "gpu": any(d.platform == "gpu" for d in jax.devices()),
        "versions": {
            "omnijax": omnijax.__version__,
            "python": platform.python_version(),
            "jax": jax.__version__,
            "jaxlib": jaxlib.__version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "optax": optax.__version__,
            "matplotlib": matplotlib.__version__,
        },
    }


def manifest(command: str, config: Any, seed: Any, argv: list | None = None) -> dict:
    """What a run needs to be reproduced: command, resolved config, seed, versions and devices."""
    machine = machine_info()
    return {
        "command": command,
        "argv": list(sys.argv if argv is None else argv),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "seed": seed,
        "config": config,
        "versions": machine["versions"],
        "git_commit": _git_commit(),
        "devices": machine["devices"],
        "platform": machine["platform"],
        "machine": machine,
        "x64": bool(jax.config.read("jax_enable_x64")),
        "compile_cache": compile_cache.counts(),
    }


def write_manifest(folder, command: str, config: Any, seed: Any) -> None:
    """`folder/manifest.json` (`manifest`)."""
    write_json(Path(folder) / "manifest.json", manifest(command, config, seed))
