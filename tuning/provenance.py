"""Provenance: where and with what a run ran, for its `manifest.json`.

`manifest` holds what a run needs to be reproduced: the command, the resolved config, the seed,
the versions of the libraries, the git commit, the devices and the machine (`machine_info`: CPU,
platform, load average, JAX devices and processes), whether float64 is on, and the persistent
compilation cache's hits and misses. `tuning.io.write_manifest` writes it.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import jax
import numpy as np

import omnijax
from tuning import compile_cache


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
