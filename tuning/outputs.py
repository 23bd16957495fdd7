"""Writing a run's outputs: arrays, JSON summaries and the manifest every output folder carries."""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np

import omnijax


def to_jsonable(tree):
    """A pytree of arrays (NamedTuples, dicts, lists) as plain JSON values; NamedTuples become dicts."""
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        return {k: to_jsonable(v) for k, v in tree._asdict().items()}
    if isinstance(tree, dict):
        return {k: to_jsonable(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [to_jsonable(v) for v in tree]
    a = np.asarray(tree)
    if a.dtype == bool:
        return a.tolist()
    if np.issubdtype(a.dtype, np.integer):
        return a.tolist()
    return a.astype(float).tolist()


def write_json(path: Path, obj) -> None:
    """Write JSON atomically (a killed run never leaves half a file)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=True
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def manifest(command: str, config: dict, seed, argv=None) -> dict:
    """What a run needs to be reproduced: command, resolved config, seed, versions and devices."""
    import jaxlib
    import matplotlib
    import scipy

    return {
        "command": command,
        "argv": list(sys.argv if argv is None else argv),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "seed": seed,
        "config": config,
        "versions": {
            "omnijax": omnijax.__version__,
            "python": platform.python_version(),
            "jax": jax.__version__,
            "jaxlib": jaxlib.__version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "matplotlib": matplotlib.__version__,
        },
        "git_commit": _git_commit(),
        "devices": [str(d) for d in jax.devices()],
        "platform": platform.platform(),
        "x64": bool(jax.config.read("jax_enable_x64")),
    }


def write_trajectory(path: Path, traj: omnijax.Trajectory) -> None:
    """`trajectory.npz`: t, pose, twist, dhat, z1, z2, alpha1, tau and margin_<family>, one row per
    time point (t = 0 included)."""
    arrays = {name: np.asarray(getattr(traj, name)) for name in traj._fields if name != "margins"}
    arrays.update({f"margin_{k}": np.asarray(v) for k, v in traj.margins._asdict().items()})
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
