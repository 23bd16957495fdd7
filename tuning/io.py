"""Persistence: every file a command writes, in its format, atomically.

Writes are atomic: the bytes go to a temporary file in the same folder, are flushed and fsynced,
and `os.replace` puts them in place, so a killed run leaves either the old file or the new one,
never half of one; a failed write removes its temporary file and names the file it was writing.
Every writer here goes through `_atomic` (the fault-injection tests count its calls).

JSON has one rule for numbers it cannot hold: a non-finite float is written as the string "nan",
"inf" or "-inf" (`jsonable`), and `read_json` (`loads`) turns those strings back into floats. The
formats: JSON, .npz, CSV, TOML (configs), PNG figures, and the layout of `trajectory.npz`; a run's
`manifest.json` is `write_manifest`'s (what it holds: `tuning.provenance`). Run folders, their
claims and checkpoints are `tuning.runs`.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io as _io
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple, cast

import numpy as np

import omnijax
from omnijax.schema import ConfigError
from tuning import cluster, provenance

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


def loads(text: str) -> Any:
    """JSON text as `dumps` writes it, its "nan"/"inf"/"-inf" strings back as floats."""
    return _decode(json.loads(text))


def write_json(path, obj: Any) -> None:
    """Write `obj` as JSON (`jsonable`) atomically."""
    write_text(path, dumps(obj))


def read_json(path) -> Any:
    """A JSON file written by `write_json`, its "nan"/"inf"/"-inf" strings back as floats; a
    ConfigError naming the file if it cannot be read or parsed."""
    try:
        return loads(Path(path).read_text(encoding="utf-8"))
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


def write_manifest(folder, command: str, config: Any, seed: Any) -> None:
    """`folder/manifest.json`: what the run needs to be reproduced (`tuning.provenance.manifest`)."""
    write_json(Path(folder) / "manifest.json", provenance.manifest(command, config, seed))
