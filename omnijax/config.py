"""Simulation configs: a TOML schema, and validation of every input before anything is traced.

`load(path)` reads a TOML file with the standard library's tomllib; `from_dict(d)` builds and checks
a `SimConfig` from its tables. Every key is optional and defaults to the paper's value (Sect. 4 of the
seed paper, with the consistent barrier set of `../shared/docs/paper-notes.md`). `validate` checks
already-built objects with the same messages, for users of the Python API.

Errors are `ConfigError` (a ValueError) whose message names the field, the value and the bound, e.g.
``gains.kb[1] = -2.0 must be > 0``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from omnijax import constraints as _constraints
from omnijax import controller as _controller
from omnijax import disturbance as _disturbance
from omnijax import reference as _reference
from omnijax import robot as _robot
from omnijax import rollout as _rollout


class ConfigError(ValueError):
    """A user input that is out of range, of the wrong type or unknown; the message says which."""


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Everything `omnijax.simulate` takes, built from a config, plus the resolved config itself."""

    controller: _controller.Controller
    scenario: _rollout.Scenario
    reference: Any
    bounds: _constraints.StateBounds
    settings: _rollout.SimSettings
    resolved: dict  # every table and key, defaults filled in; JSON-serialisable

    def simulate(self, save_trajectory: bool = True):
        """`omnijax.simulate` on this config."""
        return _rollout.simulate(
            self.controller, self.scenario, self.reference, self.bounds, self.settings, save_trajectory
        )


# ----------------------------------------------------------------------------------------------------
# Field checks. Each returns the parsed value or raises ConfigError naming `path`.


def _fail(path, value, bound):
    raise ConfigError(f"{path} = {value!r} {bound}")


def _number(path, value, *, lo=None, strict=True, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(path, value, "must be a number" if not integer else "must be an integer")
    if integer and not isinstance(value, int):
        _fail(path, value, "must be an integer")
    if not math.isfinite(value):
        _fail(path, value, "must be finite (no NaN or inf)")
    if lo is not None and (value <= lo if strict else value < lo):
        _fail(path, value, f"must be {'>' if strict else '>='} {lo}")
    return value if integer else float(value)


def _vector(path, value, n=3, **kw):
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"must be a list of {n} numbers")
    if len(value) != n:
        _fail(path, value, f"must have exactly {n} entries, not {len(value)}")
    return [_number(f"{path}[{i}]", v, **kw) for i, v in enumerate(value)]


def _pwc(path, value):
    """Three lists of M numbers each (M >= 0, the same for every channel)."""
    if not isinstance(value, list) or len(value) != 3 or not all(isinstance(row, list) for row in value):
        _fail(path, value, "must be a list of 3 lists of numbers (one per channel)")
    if len({len(row) for row in value}) != 1:
        _fail(path, value, f"must have the same number of values per channel, not {[len(r) for r in value]}")
    return [[_number(f"{path}[{i}][{j}]", v) for j, v in enumerate(row)] for i, row in enumerate(value)]


def _choice(path, value, choices):
    if not isinstance(value, str) or value not in choices:
        _fail(path, value, f"must be one of {', '.join(map(repr, choices))}")
    return value


def _check_keys(section, table, known):
    if not isinstance(table, Mapping):
        _fail(section, table, "must be a table")
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ConfigError(
            f"{section}: unknown key {unknown[0]!r}; known keys are {', '.join(sorted(known))}"
        )


# Specs: key -> (parser, default). Parsers take (path, value).
_POS = dict(lo=0.0)
_NONNEG = dict(lo=0.0, strict=False)


def _scalar(**kw):
    return lambda p, v: _number(p, v, **kw)


def _vec3(**kw):
    return lambda p, v: _vector(p, v, 3, **kw)


_ROBOT = {
    "Iv": _scalar(**_POS),
    "Iw": _scalar(**_POS),
    "m": _scalar(**_POS),
    "c": _scalar(**_NONNEG),
    "k": _scalar(**_POS),
    "L": _scalar(**_POS),
    "r": _scalar(**_POS),
}

_SECTIONS = {
    "robot": {**_ROBOT, "input_matrix": lambda p, v: _choice(p, v, _robot.INPUT_MATRICES)},
    "plant": dict(_ROBOT),
    "gains": {"ka": _vec3(**_POS), "kb": _vec3(**_POS), "eps": _scalar(**_POS), "gamma_d": _scalar(**_NONNEG)},
    "barrier": {"k1": _vec3(**_POS), "k2": _vec3(**_POS)},
    "constraints": {"pose_max": _vec3(**_POS), "twist_max": _vec3(**_POS)},
    "initial": {"pose": _vec3(), "twist": _vec3(), "dhat": _scalar()},
    "disturbance": {
        "bias": _vec3(),
        "amp": _vec3(),
        "freq": _vec3(),
        "phase": _vec3(),
        "step_time": _scalar(**_NONNEG),
        "step_size": _vec3(),
        "noise_std": _vec3(**_NONNEG),
        "noise_cutoff": _scalar(**_POS),
        "noise_terms": lambda p, v: _number(p, v, lo=0, strict=False, integer=True),
        "noise_seed": lambda p, v: _number(p, v, lo=0, strict=False, integer=True),
        "pwc": lambda p, v: _pwc(p, v),
        "pwc_interval": _scalar(**_POS),
    },
    "reference": None,  # depends on `kind`, see _REFERENCES
    "sim": {
        "T": _scalar(**_POS),
        "dt": _scalar(**_POS),
        "integrator": lambda p, v: _choice(p, v, ("rk4", "euler")),
        "dtype": lambda p, v: _choice(p, v, _rollout.DTYPES),
        "mode": lambda p, v: _choice(p, v, _rollout.MODES),
        "law": lambda p, v: _choice(p, v, _controller.LAWS),
        "control_period": _scalar(**_POS),
        "torque_max": lambda p, v: _vector(p, v, 3, **_POS) if isinstance(v, list) else [_number(p, v, **_POS)] * 3,
    },
}

_REFERENCES = {
    "paper": (_reference.FigureEight, {}),
    "figure_eight": (_reference.FigureEight, {k: _scalar(**(_POS if "period" in k else {})) for k in _reference.FigureEight._fields}),
    "circle": (
        _reference.Circle,
        {k: _scalar(**(_POS if k in ("radius", "period") else {})) for k in _reference.Circle._fields},
    ),
    "setpoint": (_reference.SetPoint, {"target": _vec3()}),
}

_DEFAULT_NOISE = {"noise_std": [0.0, 0.0, 0.0], "noise_cutoff": 1.0, "noise_terms": 0, "noise_seed": 0}


def _defaults() -> dict:
    """The paper's values for every key (the resolved config of an empty file)."""
    robot = _robot.RobotParams()._asdict()
    d = _disturbance.Disturbance()
    return {
        "robot": {**robot, "input_matrix": "printed"},
        "plant": dict(robot),
        "gains": {k: (list(v) if isinstance(v, tuple) else v) for k, v in _controller.Gains()._asdict().items()},
        "barrier": {k: list(v) for k, v in _controller.Barrier()._asdict().items()},
        "constraints": {},  # derived from the barrier and the reference when absent
        "initial": {"pose": list(_rollout.InitialState().pose), "twist": [0.0, 0.0, 0.0], "dhat": 0.2},
        "disturbance": {
            "bias": list(d.bias),
            "amp": list(d.amp),
            "freq": list(d.freq),
            "phase": list(d.phase),
            "step_time": 0.0,
            "step_size": list(d.step_size),
            **_DEFAULT_NOISE,
            "pwc": [[], [], []],
            "pwc_interval": 1.0,
        },
        "reference": {"kind": "paper"},
        "sim": {"T": 45.0, "dt": 0.01, "integrator": "rk4", "dtype": "float64", "mode": "continuous", "law": "blf"},
    }


def _parse_reference(table) -> dict:
    _check_keys("reference", table, ["kind", *sorted({k for _, ks in _REFERENCES.values() for k in ks})])
    kind = _choice("reference.kind", table.get("kind", "paper"), tuple(_REFERENCES))
    cls, spec = _REFERENCES[kind]
    _check_keys(f"reference (kind = {kind!r})", table, ["kind", *spec])
    out = {"kind": kind}
    for key, default in cls()._asdict().items():
        if key in spec:
            out[key] = spec[key](f"reference.{key}", table[key]) if key in table else (
                list(default) if isinstance(default, tuple) else float(default)
            )
    return out


def _parse(d: Mapping) -> dict:
    """Type- and range-check every table of a raw config; returns the resolved dict."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"a config must be a table of tables, got {type(d).__name__}")
    _check_keys("config", d, list(_SECTIONS))
    out = _defaults()
    for section, spec in _SECTIONS.items():
        table = d.get(section, {})
        if section == "reference":
            out["reference"] = _parse_reference(table)
            continue
        _check_keys(section, table, list(spec))
        for key, value in table.items():
            out[section][key] = spec[key](f"{section}.{key}", value)
    for key in _ROBOT:  # the plant defaults to the nominal model
        if key not in d.get("plant", {}):
            out["plant"][key] = out["robot"][key]
    return out


def _build(r: dict) -> SimConfig:
    sim = r["sim"]
    settings = _make_settings(sim, r["robot"]["input_matrix"])
    dist = r["disturbance"]
    noise = (((), (), ()),) * 3
    if dist["noise_terms"] > 0 and any(s > 0 for s in dist["noise_std"]):
        key = jax.random.PRNGKey(dist["noise_seed"])
        noise = _disturbance.band_limited_noise(
            key, np.asarray(dist["noise_std"]), dist["noise_cutoff"], dist["noise_terms"]
        )
    disturbance = _disturbance.Disturbance(
        dist["bias"], dist["amp"], dist["freq"], dist["phase"], dist["step_time"], dist["step_size"], *noise,
        np.asarray(dist["pwc"], float).reshape(3, -1), dist["pwc_interval"],
    )
    robot = {k: r["robot"][k] for k in _ROBOT}
    controller = _controller.Controller(
        model=_robot.RobotParams(**robot),
        gains=_controller.Gains(**r["gains"]),
        barrier=_controller.Barrier(**r["barrier"]),
        torque_max=sim.get("torque_max", [math.inf] * 3),
    )
    scenario = _rollout.Scenario(
        plant=_robot.RobotParams(**r["plant"]),
        disturbance=disturbance,
        initial=_rollout.InitialState(r["initial"]["pose"], r["initial"]["twist"], r["initial"]["dhat"]),
    )
    ref = dict(r["reference"])
    cls, _ = _REFERENCES[ref.pop("kind")]
    reference = cls(**ref)
    derived = default_bounds(controller.barrier, reference, settings)
    cons = r["constraints"]
    cons.setdefault("pose_max", [float(v) for v in derived.pose_max])
    cons.setdefault("twist_max", [float(v) for v in derived.twist_max])
    bounds = _constraints.StateBounds(cons["pose_max"], cons["twist_max"])
    validate(controller, scenario, reference, bounds, settings)
    return SimConfig(controller, scenario, reference, bounds, settings, r)


def _make_settings(sim: dict, input_matrix: str) -> _rollout.SimSettings:
    kw = {k: sim[k] for k in ("T", "dt", "integrator", "dtype", "mode", "law") if k in sim}
    if "control_period" in sim:
        kw["control_period"] = sim["control_period"]
    try:
        return _rollout.SimSettings(**kw, input_matrix=input_matrix)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def from_dict(d: Mapping) -> SimConfig:
    """Build and validate a `SimConfig` from the tables of a config (as tomllib returns them)."""
    return _build(_parse(d))


def read_toml(path) -> dict:
    """The tables of a TOML file (tomllib), or a ConfigError naming the file and what is wrong."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None


def load(path) -> SimConfig:
    """Read a TOML config file and build it (`from_dict`)."""
    return from_dict(read_toml(path))


# ----------------------------------------------------------------------------------------------------
# Checks on built objects (shared by the config path and the Python API).


def default_bounds(barrier, reference, settings) -> _constraints.StateBounds:
    """Full-state bounds derived the paper's way when none are given.

    Pose: k_c1 = k1 + k_c2, with k_c2 = max_t |x1d(t)| over the horizon (Sect. 2: k1 = k_c1 - k_c2).
    Twist (not given by the paper): k_v1 = k2 + k_v2, with k_v2 the bound of the reference's twist in
    the body frame -- max_t ||(x_d', y_d')|| for v_x and v_y, max_t |theta_d'| for omega.
    """
    ts = np.linspace(0.0, settings.T, settings.n_steps + 1)
    ref = _reference.on_grid(reference, ts)
    pos, vel = np.asarray(ref.pos), np.asarray(ref.vel)
    kc2 = np.abs(pos).max(axis=0)
    speed = np.hypot(vel[:, 0], vel[:, 1]).max()
    kv2 = np.array([speed, speed, np.abs(vel[:, 2]).max()])
    return _constraints.StateBounds(
        np.asarray(barrier.k1, float) + kc2, np.asarray(barrier.k2, float) + kv2
    )


def _fmt(v):
    return "(" + ", ".join(f"{x:.6g}" for x in np.ravel(v)) + ")"


def _check_values(path, value, lo=None, strict=True, allow_inf=False):
    a = np.asarray(value, dtype=float)
    for i, x in enumerate(np.ravel(a)):
        p = path + (f"[{i}]" if a.ndim else "")
        if np.isnan(x) or (np.isinf(x) and not allow_inf):
            _fail(p, float(x), "must be finite (no NaN or inf)")
        if lo is not None and (x <= lo if strict else x < lo):
            _fail(p, float(x), f"must be {'>' if strict else '>='} {lo}")


def _check_tree(prefix, tree, **kw):
    for name, value in tree._asdict().items():
        _check_values(f"{prefix}.{name}", value, **kw)


def validate(controller, scenario, reference, bounds, settings) -> None:
    """Check concrete inputs of `omnijax.simulate`; raise ConfigError naming the first bad field.

    Ranges: physical parameters > 0 (friction c >= 0); ka, kb, eps, k1, k2 > 0; gamma_d >= 0;
    torque_max > 0; bounds > 0; no NaN or inf (except an inf torque_max or bound: no limit).
    Theorem 1's precondition: |z1(0)| < k1 and |z2(0)| < k2 for the initial state.
    """
    for prefix, params in (("robot", controller.model), ("plant", scenario.plant)):
        for name, value in params._asdict().items():
            _check_values(f"{prefix}.{name}", value, lo=0.0, strict=name != "c")
    g = controller.gains
    for name in ("ka", "kb", "eps"):
        _check_values(f"gains.{name}", getattr(g, name), lo=0.0)
    _check_values("gains.gamma_d", g.gamma_d, lo=0.0, strict=False)
    _check_tree("barrier", controller.barrier, lo=0.0)
    _check_values("sim.torque_max", controller.torque_max, lo=0.0, allow_inf=True)
    _check_tree("constraints", bounds, lo=0.0, allow_inf=True)
    _check_tree("initial", scenario.initial)
    _check_tree("disturbance", scenario.disturbance)
    _check_values("disturbance.pwc_interval", scenario.disturbance.pwc_interval, lo=0.0)
    check_initial_inside_barrier(controller, scenario.initial, reference)


def check_initial_inside_barrier(controller, initial, reference) -> None:
    """Theorem 1's precondition |z1i(0)| < k1i, |z2i(0)| < k2i, or ConfigError naming the component."""
    ref = _reference.evaluate(_reference.as_reference(reference), jnp.asarray(0.0))
    x1 = jnp.asarray(initial.pose, float)
    x2 = jnp.asarray(initial.twist, float)
    e = _controller.errors(ref, x1, x2, jnp.cos(x1[2]), jnp.sin(x1[2]), jnp.asarray(controller.gains.ka, float))
    axes = ("x", "y", "theta")
    for name, z, k, field in (
        ("z1", e.z1, controller.barrier.k1, "initial.pose"),
        ("z2", e.z2, controller.barrier.k2, "initial.twist"),
    ):
        z, k = np.abs(np.asarray(z)), np.asarray(k, float)
        bad = np.nonzero(z >= k)[0]
        if bad.size:
            i = int(bad[0])
            width = "barrier.k1" if name == "z1" else "barrier.k2"
            raise ConfigError(
                f"{field} gives |{name}{i + 1}(0)| = {z[i]:.6g} ({axes[i]}) >= {width}[{i}] = {k[i]:.6g}: "
                f"the initial error must lie inside the barrier (Theorem 1's precondition); "
                f"|{name}(0)| = {_fmt(z)}, {width} = {_fmt(k)}"
            )
