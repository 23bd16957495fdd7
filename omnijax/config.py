"""Simulation configs: a TOML schema, and validation of every input before anything is traced.

`load(path)` reads a TOML file with the standard library's tomllib; `from_dict(d)` builds and checks
a `SimConfig` from its tables. Every key is optional and defaults to the paper's value (Sect. 4 of the
seed paper, with the consistent barrier set: see docs/decisions.md). `validate` checks
already-built objects with the same messages, for users of the Python API.

Errors are `ConfigError` (a ValueError) whose message names the field, the value and the bound, e.g.
``gains.kb[1] = -2.0 must be > 0``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from omnijax import constraints as _constraints
from omnijax import controller as _controller
from omnijax import disturbance as _disturbance
from omnijax import integrators as _integrators
from omnijax import reference as _reference
from omnijax import robot as _robot
from omnijax import rollout as _rollout
from omnijax import scenario as _scenario
from omnijax import schema
from omnijax import sensing as _sensing
from omnijax import settings as _settings
from omnijax.schema import ConfigError, check_keys, fail, number, read_toml

__all__ = ["ConfigError", "SimConfig", "default_bounds", "from_dict", "load", "read_toml", "validate"]


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Everything `omnijax.simulate` takes, built from a config, plus the resolved config itself."""

    controller: _controller.Controller
    scenario: _scenario.Scenario
    reference: Any
    bounds: _constraints.StateBounds
    settings: _settings.SimSettings
    resolved: dict  # every table and key, defaults filled in; JSON-serialisable

    def simulate(self, save_trajectory: bool = True):
        """`omnijax.simulate` on this config."""
        return _rollout.simulate(
            self.controller, self.scenario, self.reference, self.bounds, self.settings, save_trajectory
        )


# ----------------------------------------------------------------------------------------------------
# The schema: table -> key -> parser (`omnijax.schema`). Defaults come from the NamedTuples and
# dataclasses the tables build (`_defaults`), never from literals here.


def _pwc(path, value):
    """Three lists of M numbers each (M >= 0, the same for every channel)."""
    if not isinstance(value, list) or len(value) != 3 or not all(isinstance(row, list) for row in value):
        fail(path, value, "must be a list of 3 lists of numbers (one per channel)")
    if len({len(row) for row in value}) != 1:
        fail(path, value, f"must have the same number of values per channel, not {[len(r) for r in value]}")
    return [[number(f"{path}[{i}][{j}]", v) for j, v in enumerate(row)] for i, row in enumerate(value)]


_ROBOT = {k: (schema.NONNEGATIVE if k == "c" else schema.POSITIVE) for k in _robot.RobotParams._fields}
_VEC = schema.Vector(schema.Real())
_POS_VEC = schema.Vector(schema.POSITIVE)
_NONNEG_VEC = schema.Vector(schema.NONNEGATIVE)

MAX_NOISE_TERMS = 100_000
"""The most Fourier terms of band-limited noise: each term is three cosines per channel and step,
and each sample holds 9 numbers per term (far past the terms a disturbance's spectrum can show)."""

SECTIONS: dict[str, dict[str, schema.Parser] | None] = {
    "robot": {**_ROBOT, "input_matrix": schema.Choice(_robot.INPUT_MATRICES)},
    "plant": dict(_ROBOT),
    "gains": {"ka": _POS_VEC, "kb": _POS_VEC, "eps": schema.POSITIVE, "gamma_d": schema.NONNEGATIVE},
    "barrier": {"k1": _POS_VEC, "k2": _POS_VEC},
    "constraints": {"pose_max": _POS_VEC, "twist_max": _POS_VEC},
    "initial": {"pose": _VEC, "twist": _VEC, "dhat": schema.Real()},
    "disturbance": {
        "bias": _VEC,
        "amp": _VEC,
        "freq": _VEC,
        "phase": _VEC,
        "step_time": schema.NONNEGATIVE,
        "step_size": _VEC,
        "noise_std": _NONNEG_VEC,
        "noise_cutoff": schema.POSITIVE,
        "noise_terms": schema.Integer(lo=0, hi=MAX_NOISE_TERMS),
        "noise_seed": schema.SEED,
        "pwc": _pwc,
        "pwc_interval": schema.POSITIVE,
    },
    "reference": None,  # depends on `kind`, see REFERENCES
    "sim": {
        "T": schema.POSITIVE,
        "dt": schema.POSITIVE,
        "integrator": schema.Choice(_integrators.INTEGRATORS),
        "dtype": schema.Choice(_settings.DTYPES),
        "mode": schema.Choice(_settings.MODES),
        "law": schema.Choice(_controller.LAWS),
        "control_period": schema.POSITIVE,
        "torque_max": schema.RealOrVector(schema.POSITIVE),
    },
    "sensing": {  # only where given (resolved too): without it the law sees the true state
        "pose_noise_std": _NONNEG_VEC,
        "twist_noise_std": _NONNEG_VEC,
        "encoder_counts": schema.OrInfinity(schema.Integer(lo=1)),
        "delay_periods": schema.Integer(lo=0, hi=_settings.MAX_DELAY_PERIODS),
        "delay_start": schema.Choice(_settings.DELAY_STARTS),  # a static setting: SimSettings.delay_start
        "predict_periods": schema.Integer(lo=0, hi=_settings.MAX_DELAY_PERIODS),  # static: SimSettings.predict_periods
        "seed": schema.SEED,
    },
}
"""The tables of a simulation config and the parser of each key (`[reference]`: see REFERENCES)."""

_SIM_KEYS = ("T", "dt", "integrator", "dtype", "mode", "law")  # the `SimSettings` fields of [sim]

REFERENCES: dict[str, tuple[type, dict[str, schema.Parser]]] = {
    "paper": (_reference.FigureEight, {}),
    "figure_eight": (
        _reference.FigureEight,
        {k: (schema.POSITIVE if "period" in k else schema.Real()) for k in _reference.FigureEight._fields},
    ),
    "circle": (
        _reference.Circle,
        {k: (schema.POSITIVE if k in ("radius", "period") else schema.Real()) for k in _reference.Circle._fields},
    ),
    "setpoint": (_reference.SetPoint, {"target": _VEC}),
}
"""`[reference] kind` -> (the reference class, the spec of its other keys)."""


def _defaults() -> dict:
    """The paper's values for every key (the resolved config of an empty file), from the types."""
    robot = schema.defaults_of(_robot.RobotParams)
    initial = schema.defaults_of(_scenario.InitialState)
    settings = schema.defaults_of(_settings.SimSettings)
    disturbance = schema.defaults_of(_disturbance.Disturbance)
    return {
        "robot": {**robot, "input_matrix": settings["input_matrix"]},
        "plant": dict(robot),
        "gains": schema.defaults_of(_controller.Gains),
        "barrier": schema.defaults_of(_controller.Barrier),
        "constraints": {},  # derived from the barrier and the reference when absent
        "initial": {"pose": initial["pose"], "twist": initial["twist"], "dhat": initial["d_hat"]},
        "disturbance": {
            **{k: v for k, v in disturbance.items() if not k.startswith(("noise_", "pwc"))},
            **schema.defaults_of(_disturbance.NoiseSpec),
            "pwc": [[], [], []],
            "pwc_interval": disturbance["pwc_interval"],
        },
        "reference": {"kind": "paper"},
        "sim": {k: settings[k] for k in _SIM_KEYS},
    }


def _parse_reference(table) -> dict:
    check_keys("reference", table, ["kind", *sorted({k for _, ks in REFERENCES.values() for k in ks})])
    kind = schema.Choice(tuple(REFERENCES))("reference.kind", table.get("kind", "paper"))
    cls, spec = REFERENCES[kind]
    check_keys(f"reference (kind = {kind!r})", table, ["kind", *spec])
    out: dict[str, Any] = {"kind": kind}
    for key, default in cls()._asdict().items():
        if key in spec:
            out[key] = (
                spec[key](f"reference.{key}", table[key])
                if key in table
                else (list(default) if isinstance(default, tuple) else float(default))
            )
    return out


def _parse(d: Mapping) -> dict:
    """Type- and range-check every table of a raw config; returns the resolved dict."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"a config must be a table of tables, got {type(d).__name__}")
    check_keys("config", d, list(SECTIONS))
    out = _defaults()
    for section, spec in SECTIONS.items():
        table = d.get(section, {})
        if spec is None:
            out["reference"] = _parse_reference(table)
        elif section == "sensing":
            if section in d:  # a sensor not given is none (None), and is left out of the resolved table
                given = {k: v for k, v in schema.defaults_of(_sensing.Sensing).items() if v is not None}
                out[section] = {**given, **schema.parse_table(section, table, spec)}
        else:
            out[section].update(schema.parse_table(section, table, spec))
    for key in _ROBOT:  # the plant defaults to the nominal model
        if key not in d.get("plant", {}):
            out["plant"][key] = out["robot"][key]
    return out


def _build(r: dict) -> SimConfig:
    sim = r["sim"]
    sensing = r.get("sensing")
    if sensing is not None and sim["mode"] != "sampled":
        raise ConfigError(
            f"[sensing] needs sim.mode = 'sampled', not {sim['mode']!r}: the controller measures, and its delay is "
            "counted, once a control period"
        )
    sensing = None if sensing is None else dict(sensing)
    delay_start = "zero" if sensing is None else sensing.pop("delay_start", "zero")
    predict = 0 if sensing is None else sensing.pop("predict_periods", 0)
    settings = _make_settings(
        sim, r["robot"]["input_matrix"], 0 if sensing is None else sensing["delay_periods"], delay_start, predict
    )
    dist = r["disturbance"]
    noise = (((), (), ()),) * 3
    if dist["noise_terms"] > 0 and any(s > 0 for s in dist["noise_std"]):
        key = jax.random.PRNGKey(dist["noise_seed"])
        noise = _disturbance.band_limited_noise(
            key, np.asarray(dist["noise_std"]), dist["noise_cutoff"], dist["noise_terms"]
        )
    disturbance = _disturbance.Disturbance(
        dist["bias"],
        dist["amp"],
        dist["freq"],
        dist["phase"],
        dist["step_time"],
        dist["step_size"],
        *noise,
        np.asarray(dist["pwc"], float).reshape(3, -1),
        dist["pwc_interval"],
    )
    robot = {k: r["robot"][k] for k in _ROBOT}
    controller = _controller.Controller(
        model=_robot.RobotParams(**robot),
        gains=_controller.Gains(**r["gains"]),
        barrier=_controller.Barrier(**r["barrier"]),
        torque_max=sim.get("torque_max", [math.inf] * 3),
    )
    scenario = _scenario.Scenario(
        plant=_robot.RobotParams(**r["plant"]),
        disturbance=disturbance,
        initial=_scenario.InitialState(r["initial"]["pose"], r["initial"]["twist"], r["initial"]["dhat"]),
        sensing=None if sensing is None else _sensing.Sensing(**sensing),
    )
    ref = dict(r["reference"])
    cls, _ = REFERENCES[ref.pop("kind")]
    reference = cls(**ref)
    cons = _with_derived_bounds(r["constraints"], controller.barrier, reference, settings)
    bounds = _constraints.StateBounds(cons["pose_max"], cons["twist_max"])
    validate(controller, scenario, reference, bounds, settings)
    return SimConfig(controller, scenario, reference, bounds, settings, r)


def _with_derived_bounds(cons: dict, barrier, reference, settings) -> dict:
    """`[constraints]` with the bounds it leaves out derived (`default_bounds`), or a ConfigError
    naming sim.T when the reference over the horizon gives no finite bound (T = 1e308)."""
    missing = [name for name in ("pose_max", "twist_max") if name not in cons]
    if not missing:
        return cons
    derived = default_bounds(barrier, reference, settings)
    for name in missing:
        value = np.asarray(getattr(derived, name), float)
        if not np.all(np.isfinite(value)):
            raise ConfigError(
                f"sim.T = {settings.T!r}: the reference over [0, sim.T] gives constraints.{name} = {_fmt(value)}, "
                f"not finite: shorten sim.T or give [constraints] {name}"
            )
        cons[name] = [float(v) for v in value]
    return cons


def _make_settings(
    sim: dict, input_matrix: str, max_delay: int = 0, delay_start: str = "zero", predict_periods: int = 0
) -> _settings.SimSettings:
    kw = {k: sim[k] for k in (*_SIM_KEYS, "control_period") if k in sim}
    try:
        return _settings.SimSettings(
            **kw,
            input_matrix=input_matrix,
            max_delay_periods=max_delay,
            delay_start=delay_start,
            predict_periods=predict_periods,
        )
    except ValueError as e:
        raise ConfigError(str(e)) from None


def from_dict(d: Mapping) -> SimConfig:
    """Build and validate a `SimConfig` from the tables of a config (as tomllib returns them)."""
    return _build(_parse(d))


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
    return _constraints.StateBounds(np.asarray(barrier.k1, float) + kc2, np.asarray(barrier.k2, float) + kv2)


def _fmt(v):
    return "(" + ", ".join(f"{x:.6g}" for x in np.ravel(v)) + ")"


def _check_values(path, value, lo=None, strict=True, allow_inf=False):
    a = np.asarray(value, dtype=float)
    for i, x in enumerate(np.ravel(a)):
        p = path + (f"[{i}]" if a.ndim else "")
        if np.isnan(x) or (np.isinf(x) and not allow_inf):
            fail(p, float(x), "must be finite (no NaN or inf)")
        if lo is not None and (x <= lo if strict else x < lo):
            fail(p, float(x), f"must be {'>' if strict else '>='} {lo}")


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
    if getattr(scenario, "sensing", None) is not None:
        _check_sensing(scenario.sensing, settings)
    check_initial_inside_barrier(controller, scenario.initial, reference)


def _check_sensing(sensing, settings) -> None:
    if settings.mode != "sampled":
        fail("sim.mode", settings.mode, "must be 'sampled' with a Scenario.sensing (it measures once a period)")
    for name in ("pose_noise_std", "twist_noise_std"):
        if getattr(sensing, name) is not None:
            _check_values(f"sensing.{name}", getattr(sensing, name), lo=0.0, strict=False)
    if sensing.encoder_counts is not None:
        _check_values("sensing.encoder_counts", sensing.encoder_counts, lo=0.0, allow_inf=True)
    d = float(np.asarray(sensing.delay_periods))
    if not (math.isfinite(d) and d == int(d) and 0 <= d <= settings.max_delay_periods):
        bound = f"must be an integer in [0, sim.max_delay_periods = {settings.max_delay_periods}]"
        fail("sensing.delay_periods", d, bound)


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
