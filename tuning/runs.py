"""Run folders: one config per folder, and the state of a resumable loop committed as a unit.

A run folder belongs to one config: `claim` records what its files depend on in
`<kind>_state.json` and refuses a rerun with another config, naming the first key that differs
(`fingerprint`, `differences`). A state that spans several values (a tuner's parameters,
optimiser state and loop counters) is one file (`save_checkpoint`), so it is committed as a unit.
Every file goes through `tuning.io`'s atomic writes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import jax.tree_util as jtu
import numpy as np

from omnijax.schema import ConfigError, abridged
from tuning import io

# ----------------------------------------------------------------------------------------------------
# Checkpoints: a pytree and its loop's bookkeeping in one file.


def save_checkpoint(path, tree: Any, meta: dict) -> None:
    """The leaves of `tree` and the JSON `meta` in one .npz, written atomically: they are committed
    together or not at all."""
    arrays = {f"leaf_{i}": np.asarray(x) for i, x in enumerate(jtu.tree_leaves(tree))}
    arrays["meta"] = np.frombuffer(io.dumps(meta).encode(), np.uint8)
    io.write_npz(path, arrays)


def load_checkpoint(path, template: Any) -> tuple[Any, dict] | None:
    """(tree shaped like `template`, meta) from `save_checkpoint`'s file; None if there is none.

    A damaged file, or one whose leaves do not match the template, is a ConfigError naming it.
    """
    path = Path(path)
    if not path.exists():
        return None
    arrays = io.read_npz(path)
    leaves, treedef = jtu.tree_flatten(template)
    if "meta" not in arrays or len(arrays) != len(leaves) + 1:
        raise ConfigError(f"{path}: not a checkpoint of this run ({len(arrays) - 1} arrays, {len(leaves)} expected)")
    meta = io.loads(arrays["meta"].tobytes().decode())
    loaded = [np.asarray(arrays[f"leaf_{i}"], dtype=np.asarray(t).dtype) for i, t in enumerate(leaves)]
    for i, (a, t) in enumerate(zip(loaded, leaves)):
        if a.shape != np.shape(t):
            raise ConfigError(f"{path}: leaf {i} has shape {a.shape}, this run's has {np.shape(t)}")
    return jtu.tree_unflatten(treedef, loaded), meta


# ----------------------------------------------------------------------------------------------------
# One config per folder.


def fingerprint(config: Any) -> str:
    """A short hash of a JSON-able config (keys sorted)."""
    return hashlib.sha256(json.dumps(io.jsonable(config), sort_keys=True).encode()).hexdigest()[:16]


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
    config = io.jsonable(config)
    fp = fingerprint(config)
    if state.exists() and not empty:
        try:
            old = io.read_json(state)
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
    io.write_json(state, {"kind": kind, "fingerprint": fp, "config": config})
