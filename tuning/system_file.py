"""A user's system for the command line: a Python file's function that returns an
`omnijax.system.System`, and the config tables its commands read (docs/systems.md).

    omnijax mc --system path/to/file.py:function [--config run.toml]

or, in the config itself,

    [system]
    file = "file.py"          # relative to the config's folder
    function = "function"
    args = { x_max = 1.0 }    # keyword arguments of the function (optional)

    [theta]      the parameters' values, where not the defaults (each inside its Param's bounds)
    [sim]        T (default 10 s), dt, integrator, mode, control_period, dtype, checkpoint
                 (`SimSettings`)
    [sampling]   n, seed, chunk_size, confidence, eps, beta: `omnijax mc`; seed and index: simulate
    [tune]       n_train, n_val, barrier, barrier_delta, max_iter: `omnijax tune`
    [falsify]    world (a function of the same file, v -> (x0, p)), lower, upper, starts, steps,
                 learning_rate: `omnijax falsify`

`load` reads both, imports the file, calls the function, checks the system on its first sample
(`omnijax.system.check`) and returns a `UserRun`; every mistake is a ConfigError naming the file,
the function or the key, before anything long runs. The resolved config (`UserRun.resolved`)
holds the file's SHA-256, so a run folder of an edited file is not resumed as if it were the same
system (`tuning.runs.claim`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import sys
from pathlib import Path
from typing import Any

from omnijax import schema as S
from omnijax.schema import ConfigError, field
from omnijax.settings import SimSettings
from omnijax.system import System
from tuning.tune import chance

__all__ = ["UserRun", "load", "wanted"]

TABLES = ("system", "theta", "sim", "sampling", "tune", "falsify")


@dataclasses.dataclass(frozen=True)
class Sampling:
    n: int = field(1000, S.Integer(lo=1, hi=S.MAX_SAMPLES))
    seed: int = field(0, S.SEED)
    index: int = field(0, S.Integer(lo=0, hi=S.MAX_SAMPLES - 1))  # simulate's sample
    chunk_size: int = field(4096, S.Integer(lo=1, hi=S.MAX_SAMPLES))
    confidence: float = field(0.95, S.UnitInterval())
    eps: float = field(0.01, S.UnitInterval())  # the certificate's P(violation) <= eps ...
    beta: float = field(1e-3, S.UnitInterval())  # ... at confidence 1 - beta


@dataclasses.dataclass(frozen=True)
class Tune:
    n_train: int = field(64, S.Integer(lo=1, hi=1 << 20))
    n_val: int = field(256, S.Integer(lo=1, hi=1 << 20))
    barrier: float = field(0.01, S.NONNEGATIVE)
    barrier_delta: float = field(0.05, S.Real(lo=0.0, hi=1.0, hi_strict=False))
    max_iter: int = field(50, S.Integer(lo=1, hi=100_000))
    # A chance constraint (tuning.systems.Chance): P(any constraint violated) <= max_violation, certified
    # at `confidence` on fresh samples; None: none. Its fields come last (`chance.resolved_table`).
    max_violation: float | None = field(None, S.UnitInterval())
    confidence: float = field(0.999, S.UnitInterval())
    margin_target: float = field(0.0, S.NONNEGATIVE)
    outer_iterations: int = field(5, S.Integer(lo=1, hi=1000))
    n_certify: int = field(0, S.Integer(lo=0, hi=S.MAX_SAMPLES))


def _name(path: str, value: Any) -> str:
    if not (isinstance(value, str) and value.isidentifier()):
        S.fail(path, value, "must be the name of a function")
    return value


@dataclasses.dataclass(frozen=True)
class Falsify:
    world: str = field("", _name)
    lower: tuple = field((), S.ListOf(S.Real()))
    upper: tuple = field((), S.ListOf(S.Real()))
    starts: int = field(8, S.Integer(lo=1, hi=4096))
    steps: int = field(100, S.Integer(lo=1, hi=100_000))
    learning_rate: float = field(0.05, S.POSITIVE)


_SIM: dict[str, S.Parser] = {
    "T": S.POSITIVE,
    "dt": S.POSITIVE,
    "integrator": S.Choice(("rk4", "euler")),
    "mode": S.Choice(("continuous", "sampled")),
    "control_period": S.POSITIVE,
    "dtype": S.Choice(("float64", "float32")),
    "checkpoint": S.Boolean(),
}


@dataclasses.dataclass(frozen=True)
class UserRun:
    """What a command needs of a user's system: the system, theta (the parameters' values, NumPy),
    the settings, the tables, the module the system came from, and the resolved config (JSON)."""

    system: System
    theta: dict
    settings: SimSettings
    sampling: Sampling
    tune: Tune
    falsify: Falsify
    module: Any
    resolved: dict

    def of(self, kind: str) -> dict:
        """The resolved tables a `kind` command's results depend on (its run folder's fingerprint):
        an mc folder is not refused for a changed [tune] table."""
        tables = {"simulate": ("sampling",), "mc": ("sampling",), "tune": ("tune",), "falsify": ("falsify",)}[kind]
        out = {k: self.resolved[k] for k in ("system", "theta", "sim", *tables)}
        if kind in ("tune", "falsify"):
            out["seed"] = self.sampling.seed
        return out

    def world(self):
        """[falsify] world: the function of the system's file that maps v to (x0, p)."""
        name = self.falsify.world
        if not name:
            raise ConfigError("falsify.world: name the function of the system's file that maps v to (x0, p)")
        fn = getattr(self.module, name, None)
        if not callable(fn):
            raise ConfigError(f"falsify.world = {name!r}: {self.resolved['system']['file']} has no function {name!r}")
        if not self.falsify.lower or len(self.falsify.lower) != len(self.falsify.upper):
            raise ConfigError(
                f"falsify.lower = {list(self.falsify.lower)} and falsify.upper = {list(self.falsify.upper)} "
                "must be lists of one length >= 1"
            )
        return fn


def wanted(args, config_required: bool) -> bool:
    """Whether a command's arguments name a user's system: --system, or a config with [system].
    Neither, and no --config where the paper's command needs one: a ConfigError."""
    if getattr(args, "system", None):
        return True
    config = getattr(args, "config", None)
    if not config:
        if config_required:
            raise ConfigError("--config is required (or --system FILE.py:FUNCTION: docs/systems.md)")
        user = False
    else:
        user = "system" in S.read_toml(config)
    if not user and getattr(args, "theta", None):
        raise ConfigError("--theta applies to a user's system (--system, or a config with [system])")
    return user


def _split_spec(text: str) -> tuple[str, str]:
    file, sep, function = text.rpartition(":")
    if not sep or not file or not function:
        raise ConfigError(f"--system {text!r} must be FILE.py:FUNCTION, e.g. experiments/systems/cartpole.py:cartpole")
    return file, function


def _import(path: Path, source: bytes):
    """The module of `path`, imported under a name of its own (its hash: two files never collide),
    with the file's folder on `sys.path` as `python file.py` would put it, so that it may import
    modules beside it."""
    name = f"omnijax_user_system_{hashlib.sha256(str(path).encode() + source).hexdigest()[:16]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ConfigError(f"system.file = {str(path)!r}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    folder = str(path.resolve().parent)
    if folder not in sys.path:
        sys.path.insert(0, folder)
    try:
        spec.loader.exec_module(module)
    except Exception as e:  # the user's own error, named
        raise ConfigError(f"system.file = {str(path)!r}: importing it raised {type(e).__name__}: {e}") from None
    sys.modules[name] = module
    return module


def _system(path: Path, function: str, kwargs: dict) -> tuple[System, Any, str]:
    if path.suffix != ".py":
        raise ConfigError(f"system.file = {str(path)!r} must be a Python file (.py)")
    try:
        source = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"system.file = {str(path)!r}: cannot read: {e.strerror}") from None
    module = _import(path, source)
    fn = getattr(module, function, None)
    if not callable(fn):
        defined = sorted(k for k, v in vars(module).items() if getattr(v, "__module__", None) == module.__name__)
        raise ConfigError(f"system.function = {function!r}: {path} has no such function (it defines {defined})")
    try:
        system = fn(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{path}:{function}: {e}") from None
    except Exception as e:
        raise ConfigError(f"{path}:{function}(**{kwargs}) raised {type(e).__name__}: {e}") from None
    if not isinstance(system, System):
        raise ConfigError(f"{path}:{function} must return an omnijax.system.System, got {type(system).__name__}")
    return system, module, hashlib.sha256(source).hexdigest()


def _theta(system: System, table: Any) -> dict:
    """Every parameter's value: the table's where given (inside the Param's bounds), else the default."""
    import numpy as np

    S.check_keys("theta", table, list(system.params))
    out = {}
    for name, p in system.params.items():
        value = table.get(name, p.default)
        path = f"theta.{name}"
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            S.fail(path, value, "must be a number or a list of numbers")
        if isinstance(value, bool) or a.shape != np.shape(p.default):
            S.fail(path, value, f"must be a number of the default's shape {list(np.shape(p.default))}")
        if not np.all(np.isfinite(a)) or not (np.all(a > p.lower) and np.all(a < p.upper)):
            S.fail(path, value, f"must lie inside ({p.lower:g}, {p.upper:g})")
        out[name] = a
    return out


def _settings(table: Any) -> SimSettings:
    values = S.parse_table("sim", table, _SIM)
    values.setdefault("T", 10.0)
    try:
        return SimSettings(**values)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def load(config: str | None, system: str | None = None, overrides: dict | None = None,
         theta: str | None = None) -> UserRun:  # fmt: skip
    """The user's system and tables from a config file and/or --system FILE.py:FUNCTION (which
    wins over the config's [system] file and function); overrides {table: {key: value}} are
    command-line options (None values ignored); theta a TOML file whose [theta] table replaces
    the config's (--theta, e.g. `omnijax tune`'s tuned.toml). A ConfigError names what is wrong."""
    d = S.read_toml(config) if config else {}
    S.check_keys("config", d, TABLES)
    table = d.get("system", {})
    S.check_keys("system", table, ["file", "function", "args"])
    if system is not None:
        file, function = _split_spec(system)
        path = Path(file)
    else:
        if "file" not in table or "function" not in table:
            raise ConfigError("system: name file and function (or give --system FILE.py:FUNCTION)")
        file, function = table["file"], table["function"]
        if not isinstance(file, str) or not isinstance(function, str):
            raise ConfigError(f"system.file = {file!r} and system.function = {function!r} must be strings")
        path = Path(config).parent / file if config else Path(file)
    kwargs = table.get("args", {})
    S.check_keys("system.args", kwargs, list(kwargs) if isinstance(kwargs, dict) else [])
    sys_, module, sha = _system(path, function, dict(kwargs))
    over = {k: {kk: vv for kk, vv in v.items() if vv is not None} for k, v in (overrides or {}).items()}
    sampling = S.parse_into(Sampling, "sampling", d.get("sampling", {}), over.get("sampling"))
    tune = S.parse_into(Tune, "tune", d.get("tune", {}), over.get("tune"))
    falsify = S.parse_into(Falsify, "falsify", d.get("falsify", {}), over.get("falsify"))
    settings = _settings(d.get("sim", {}))
    if theta is not None:
        given = S.read_toml(theta)
        S.check_keys(theta, given, ["theta"])
        d["theta"] = given.get("theta", {})
    params = _theta(sys_, d.get("theta", {}))
    resolved = {
        "system": {"file": str(path), "function": function, "args": dict(kwargs), "sha256": sha, "name": sys_.name},
        "theta": {k: v.tolist() for k, v in params.items()},
        "sim": {f.name: getattr(settings, f.name) for f in dataclasses.fields(SimSettings) if f.name in _SIM},
        "sampling": dataclasses.asdict(sampling),
        "tune": chance.resolved_table(tune),  # the chance keys only where there is a constraint
        "falsify": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(falsify).items()},
    }
    run = UserRun(sys_, params, settings, sampling, tune, falsify, module, resolved)
    _check(run)
    return run


def _check(run: UserRun) -> None:
    """The system's functions traced on its first sample (`omnijax.system.check`)."""
    from tuning import systems

    if run.system.sample is None:
        raise ConfigError(f"system {run.system.name}: the commands need its scenario distribution, System(sample=...)")
    systems.checked(run.system, run.theta, run.system.sample, run.settings, run.sampling.seed)
