"""A closed-loop system written as pure JAX functions: the contract that `omnijax.system_loop` rolls
out for any plant and controller (docs/systems.md).

A `System` is a frozen dataclass of functions, hashable, so it is a static argument of `jax.jit`:

  dynamics(t, x, u, p) -> dx/dt       the plant; x a pytree of arrays (the state), u the command
                                      (a pytree), p the world's parameters (plant constants,
                                      disturbance amplitudes, ...: a pytree, vmappable)
  control(t, y, z, theta, r) -> (u, dz/dt)
                                      the controller, with a state z of its own (an integrator,
                                      an adaptive estimate, a filter; () for none): y what it
                                      measures, theta the tunable parameters (a dict of arrays),
                                      r the reference at t. In sampled mode the command is held
                                      over each control period and z takes the explicit Euler
                                      step z + period * dz/dt, as a digital controller would.
  init(theta, y0, r0) -> z0           the controller's initial state (default: ())
  observe(t, x, p) -> y               what the controller measures (default: y = x)
  reference(t) -> r                   the reference (default: None)
  constraints                         named signed margins g(t, x, z, theta, r) -> array, satisfied
                                      where every entry is >= 0 (`Constraint`); a `freeze`
                                      constraint is a barrier past which the law is undefined:
                                      its violation freezes the sample there, as data
  cost(t, x, u, z, r) -> ()           the running cost, integrated over the horizon
  params                              the tunable parameters' defaults and bounds (`Param`)
  feasible(theta) -> array            optional: margins >= 0 where theta is admissible
  sample(key) -> (x0, p)              optional: the scenario distribution, one sample of the
                                      initial state and the world per JAX random key
  outputs(t, x, u, z, theta, r) -> {name: ()}
                                      optional: named scalar signals (a tracking error, a torque,
                                      a term of the law); each sample reports their time-mean
                                      (the trapezoid rule over [0, T]) and their peak
  delay(p) -> d                       optional, sampled mode: the input delay in control periods
                                      (a traced integer-valued scalar, clipped to [0,
                                      SimSettings.max_delay_periods]): the command computed at
                                      t_k is applied from t_{k+d}, zero before t_d

Every function must be traceable: no Python branching on traced values, no NumPy on them.
`check` calls each once on a nominal sample, before anything long runs, and names the function,
the expected shape or dtype, and what came back.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from omnijax.schema import ConfigError

__all__ = ["Constraint", "Param", "System", "check", "default_theta"]


class Constraint(NamedTuple):
    """A named constraint: margin(t, x, z, theta, r) -> array, satisfied where every entry is >= 0
    (theta: a margin may depend on the gains, as the paper's z2 = x2 - alpha1(k_a) does).

    Write the margin normalised where you can (1 - (x / c)^2 rather than c^2 - x^2): the tuning
    cost's barrier term is the relaxed log-barrier of the margin itself. freeze: a barrier past
    which the controller is undefined; the first violation freezes the sample there (its state
    and records are held; no law is evaluated beyond it). Otherwise the violation is counted and
    the rollout goes on.
    """

    name: str
    margin: Callable
    freeze: bool = False


class Param(NamedTuple):
    """A tunable parameter: its default value (a number or an array) and its bounds, lower < upper
    (inf allowed); positive parameters take lower = 0."""

    default: Any
    lower: float = -math.inf
    upper: float = math.inf


def _no_state(theta, y0, r0):
    return ()


def _identity(t, x, p):
    return x


def _zero_cost(t, x, u, z, r):
    return jnp.zeros((), jtu.tree_leaves(x)[0].dtype)


@dataclasses.dataclass(frozen=True, eq=False)
class System:
    """A plant under a controller, as pure functions (the module docstring gives each signature).

    Hashed by identity: two `System`s built from the same functions are two programs to `jit`.
    """

    dynamics: Callable
    control: Callable
    params: Mapping[str, Param]
    constraints: tuple[Constraint, ...] = ()
    cost: Callable = _zero_cost
    init: Callable = _no_state
    observe: Callable = _identity
    reference: Callable | None = None
    feasible: Callable | None = None
    sample: Callable | None = None
    delay: Callable | None = None
    outputs: Callable | None = None
    name: str = "system"

    def __post_init__(self):
        object.__setattr__(self, "constraints", tuple(self.constraints))
        object.__setattr__(self, "params", dict(self.params))
        optional_fields = ("reference", "feasible", "sample", "delay", "outputs")
        for field in ("dynamics", "control", "cost", "init", "observe", *optional_fields):
            optional = field in optional_fields and getattr(self, field) is None
            if not optional and not callable(getattr(self, field)):
                raise ConfigError(f"system {self.name}: {field} must be a function, got {getattr(self, field)!r}")
        if not self.params:
            raise ConfigError(f"system {self.name}: params must name at least one tunable parameter")
        for name, p in self.params.items():
            _check_param(self.name, name, p)
        names = [c.name if isinstance(c, Constraint) else None for c in self.constraints]
        for c, n in zip(self.constraints, names):
            if not isinstance(c, Constraint) or not isinstance(n, str) or not n:
                raise ConfigError(f"system {self.name}: every constraint must be a Constraint with a name, got {c!r}")
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError(f"system {self.name}: constraint {twice[0]!r} is named twice")

    def r(self, t):
        return None if self.reference is None else self.reference(t)


def _check_param(system: str, name: str, p) -> None:
    if not isinstance(name, str) or not name.isidentifier():
        raise ConfigError(f"system {system}: parameter name {name!r} must be an identifier")
    if not isinstance(p, Param):
        raise ConfigError(f"system {system}: params.{name} must be a Param(default, lower, upper), got {p!r}")
    value = np.asarray(p.default, dtype=float)
    if not np.all(np.isfinite(value)):
        raise ConfigError(f"system {system}: params.{name}.default = {p.default!r} must be finite")
    if not p.lower < p.upper:
        raise ConfigError(f"system {system}: params.{name} needs lower < upper, got {p.lower!r} and {p.upper!r}")
    if not (np.all(value > p.lower) and np.all(value < p.upper)):
        raise ConfigError(
            f"system {system}: params.{name}.default = {p.default!r} must lie inside ({p.lower}, {p.upper})"
        )


def default_theta(system: System, dtype=jnp.float64) -> dict:
    """The parameters' defaults, as arrays of `dtype`."""
    return {k: jnp.asarray(p.default, dtype) for k, p in system.params.items()}


def _shapes(tree) -> str:
    return str(jtu.tree_map(lambda a: f"{jnp.dtype(a.dtype).name}{list(a.shape)}", tree))


def _call(system: System, what: str, fn, *args):
    """Trace fn(*args) abstractly (nothing runs): the output's shapes, or a ConfigError naming
    the function and what went wrong."""
    try:
        return jax.eval_shape(fn, *args)
    except ConfigError:
        raise
    except Exception as e:  # a user function's own error, or an untraceable one, named
        kind = type(e).__name__
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        hint = ""
        if isinstance(e, (jax.errors.TracerBoolConversionError, jax.errors.ConcretizationTypeError)):
            hint = " (Python control flow on a traced value: use jnp.where or lax.cond)"
        elif isinstance(e, jax.errors.TracerArrayConversionError):
            hint = " (a NumPy call on a traced value: use jax.numpy)"
        raise ConfigError(f"system {system.name}: {what} failed when traced: {kind}: {first}{hint}") from None


def _same_structure(system: System, what: str, got, want, expected: str) -> None:
    same_tree = bool(jtu.tree_structure(got) == jtu.tree_structure(want))  # type: ignore[operator]
    ok = same_tree and all(a.shape == b.shape for a, b in zip(jtu.tree_leaves(got), jtu.tree_leaves(want)))
    if not ok:
        raise ConfigError(f"system {system.name}: {what} must return {expected} {_shapes(want)}, got {_shapes(got)}")


def check(system: System, theta, x0, p, dtype) -> None:
    """Trace every function of `system` once on one sample (x0, p) and theta, and run the nominal
    sample's first evaluation: a ConfigError naming the function, what it should return and what
    it returned, before anything long runs. Checks that the state and dz/dt keep their shapes and
    floating dtype, that margins and the cost are floating (the cost a scalar), and that the
    initial state and the law's first command are finite."""
    unknown = sorted(set(theta) - set(system.params))
    missing = sorted(set(system.params) - set(theta))
    if unknown or missing:
        raise ConfigError(
            f"system {system.name}: theta names {unknown[0] if unknown else missing[0]!r}, "
            f"{'unknown to' if unknown else 'missing from'} its params {sorted(system.params)}"
        )
    t = jnp.zeros((), dtype)
    for leaf in jtu.tree_leaves(x0):
        if not jnp.issubdtype(jnp.asarray(leaf).dtype, jnp.floating):
            raise ConfigError(f"system {system.name}: the initial state must be floating, got {_shapes(x0)}")
    r = _call(system, "reference(t)", system.r, t)
    y = _call(system, "observe(t, x, p)", system.observe, t, x0, p)
    z0 = _call(system, "init(theta, y0, r0)", system.init, theta, y, r)
    out = _call(system, "control(t, y, z, theta, r)", system.control, t, y, z0, theta, r)
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ConfigError(
            f"system {system.name}: control(t, y, z, theta, r) must return (u, dz/dt), got {_shapes(out)}"
        )
    u, dz = out
    _same_structure(system, "control(t, y, z, theta, r)'s dz/dt", dz, z0, "the shapes of z")
    dx = _call(system, "dynamics(t, x, u, p)", system.dynamics, t, x0, u, p)
    _same_structure(system, "dynamics(t, x, u, p)", dx, jax.eval_shape(lambda: x0), "the shapes of x")
    for c in system.constraints:
        m = _call(system, f"constraint {c.name!r}", c.margin, t, x0, z0, theta, r)
        if not all(jnp.issubdtype(a.dtype, jnp.floating) for a in jtu.tree_leaves(m)) or len(jtu.tree_leaves(m)) != 1:
            raise ConfigError(
                f"system {system.name}: constraint {c.name!r} must return one floating array, got {_shapes(m)}"
            )
    cost = _call(system, "cost(t, x, u, z, r)", system.cost, t, x0, u, z0, r)
    if len(jtu.tree_leaves(cost)) != 1 or jtu.tree_leaves(cost)[0].shape != ():
        raise ConfigError(f"system {system.name}: cost(t, x, u, z, r) must return a scalar, got {_shapes(cost)}")
    if system.feasible is not None:
        _call(system, "feasible(theta)", system.feasible, theta)
    if system.outputs is not None:
        o = _call(system, "outputs(t, x, u, z, theta, r)", system.outputs, t, x0, u, z0, theta, r)
        if not isinstance(o, dict) or not all(getattr(v, "shape", None) == () for v in o.values()):
            raise ConfigError(
                f"system {system.name}: outputs(t, x, u, z, theta, r) must return a dict of scalars, got {_shapes(o)}"
            )
    if system.delay is not None:
        d = _call(system, "delay(p)", system.delay, p)
        if len(jtu.tree_leaves(d)) != 1 or jtu.tree_leaves(d)[0].shape != ():
            raise ConfigError(f"system {system.name}: delay(p) must return a scalar, got {_shapes(d)}")
    _first_command_is_finite(system, theta, x0, p, t)


def _first_command_is_finite(system: System, theta, x0, p, t) -> None:
    """Evaluate the initial state and the law's first command (one small program): both finite."""

    def first():
        y0, r0 = system.observe(t, x0, p), system.r(t)
        return x0, system.control(t, y0, system.init(theta, y0, r0), theta, r0)[0]

    values = jax.jit(first)()
    if not all(bool(jnp.all(jnp.isfinite(a))) for a in jtu.tree_leaves(values)):
        raise ConfigError(f"system {system.name}: the initial state or the law's first command is not finite: {values}")
