"""The tuner's parameters theta (P,) and the gains they stand for.

theta are unconstrained reals mapped to positive gains: gain = exp(theta), or lo + (hi - lo)
sigmoid(theta) inside the optional bounds of `[tune] bounds`. `[tune] params` says which of
k_a, k_b, eps, gamma_d are tuned; `tie_axes` gives k_a and k_b one value for all three axes.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from omnijax.controller import Gains
from omnijax.schema import ConfigError, Real, Vector, fail, read_toml
from tuning import io

__all__ = [
    "GAIN_NAMES",
    "Parameterisation",
    "gain_columns",
    "gains_from_columns",
    "parse_bounds",
    "parse_params",
    "parse_sigma",
    "read_gains_toml",
    "write_gains_toml",
]

GAIN_NAMES = ("ka", "kb", "eps", "gamma_d")
_VECTOR = ("ka", "kb")


def parse_params(path, v):
    """`[tune] params`: a non-empty list of distinct gain names, in GAIN_NAMES order."""
    if not isinstance(v, list) or not v or any(x not in GAIN_NAMES for x in v) or len(set(v)) != len(v):
        fail(path, v, f"must be a non-empty list of distinct names from {list(GAIN_NAMES)}")
    return tuple(x for x in GAIN_NAMES if x in v)


def parse_bounds(path, v):
    """`[tune] bounds`: a table name = [lo, hi] with 0 < lo < hi; ((name, lo, hi), ...)."""
    if not isinstance(v, dict):
        fail(path, v, "must be a table name = [lo, hi]")
    out = []
    for name, lohi in v.items():
        if name not in GAIN_NAMES:
            fail(f"{path}.{name}", lohi, f"names no gain; gains are {list(GAIN_NAMES)}")
        lo, hi = Vector(Real(lo=0.0), 2)(f"{path}.{name}", lohi)
        if not lo < hi:
            fail(f"{path}.{name}", lohi, "needs lo < hi")
        out.append((name, lo, hi))
    return tuple(out)


def parse_sigma(path, v):
    """`[tune] sigma`: one number > 0 (every coordinate), "auto" (CMA-ES's pilot), or a table name =
    number (or, for k_a and k_b, a list of three: one per axis), each > 0; a float, "auto" or
    ((name, float | (3 floats)), ...)."""
    if v == "auto":
        return v
    if not isinstance(v, dict):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            fail(path, v, 'must be a number > 0, "auto" or a table name = number (ka, kb: or a list of 3 numbers)')
        return Real(lo=0.0)(path, v)
    out: list[tuple] = []
    for name, x in v.items():
        if name not in GAIN_NAMES:
            fail(f"{path}.{name}", x, f"names no gain; gains are {list(GAIN_NAMES)}")
        if isinstance(x, list) and name in _VECTOR:
            out.append((name, tuple(Vector(Real(lo=0.0), 3)(f"{path}.{name}", x))))
        elif isinstance(x, list):
            fail(f"{path}.{name}", x, "must be one number > 0 (a list only for ka and kb)")
        else:
            out.append((name, Real(lo=0.0)(f"{path}.{name}", x)))
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Parameterisation:
    """theta (P,) <-> Gains: which gains are tuned, tied across axes or not, and their bounds.

    bounds: ((name, lo, hi), ...) with lo, hi floats or, for k_a and k_b, 3-tuples (one per axis);
    a bounded gain is lo + (hi - lo) sigmoid(theta), an unbounded one exp(theta)."""

    base: tuple  # the untuned gains, as floats: (ka (3,), kb (3,), eps, gamma_d)
    params: tuple
    tie_axes: bool
    bounds: tuple

    @classmethod
    def of(cls, gains: Gains, params: tuple, tie_axes: bool, bounds: tuple) -> Parameterisation:
        """The parameterisation around `gains` (the untuned gains keep these values)."""
        base = (
            tuple(map(float, gains.ka)),
            tuple(map(float, gains.kb)),
            float(np.asarray(gains.eps)),
            float(np.asarray(gains.gamma_d)),
        )
        return cls(base, params, tie_axes, bounds)

    @property
    def size(self) -> int:
        """P, the number of parameters."""
        return sum(self.sizes())

    def sizes(self):
        return [(3 if (p in _VECTOR and not self.tie_axes) else 1) for p in self.params]

    def _bound(self, name, size):
        """(lo, hi) of a bounded gain, each shape=(size,) as floats, or None (log parameter)."""
        for b in self.bounds:
            if b[0] == name:
                return tuple(np.broadcast_to(np.asarray(x, float), (size,)) for x in b[1:])
        return None

    def to_gains(self, theta) -> Gains:
        values = dict(zip(GAIN_NAMES, (jnp.asarray(v, theta.dtype) for v in self.base)))
        i = 0
        for name, size in zip(self.params, self.sizes()):
            t = theta[i : i + size]
            i += size
            b = self._bound(name, size)
            if b is None:
                g = jnp.exp(t)
            else:
                lo, hi = (jnp.asarray(x, theta.dtype) for x in b)
                g = lo + (hi - lo) * jax.nn.sigmoid(t)
            values[name] = jnp.broadcast_to(g, (3,)) if name in _VECTOR else g[0]
        return Gains(**values)

    def relative_slope(self, theta) -> np.ndarray:
        """(d gain_i / d theta_i) / gain_i at theta (P,): the relative change of each gain per unit
        step of its parameter; 1 for a log gain, (hi - lo) s (1 - s) / gain for a bounded one."""
        theta = np.asarray(theta, float)
        out, i = [], 0
        for name, size in zip(self.params, self.sizes()):
            t = theta[i : i + size]
            i += size
            b = self._bound(name, size)
            if b is None:
                out.append(np.ones(size))
                continue
            lo, hi = b
            sig = 1.0 / (1.0 + np.exp(-t))
            out.append((hi - lo) * sig * (1.0 - sig) / (lo + (hi - lo) * sig))
        return np.concatenate(out)

    def per_coordinate(self, table: tuple, default: float, path: str) -> np.ndarray:
        """A value per parameter (P,) from a table ((name, float | (3 floats)), ...) (`[tune] sigma`):
        a gain left out takes `default`; a list of three needs that gain untied."""
        given = dict(table)
        out = []
        for name, size in zip(self.params, self.sizes()):
            v = given.get(name, default)
            if isinstance(v, tuple) and size == 1:
                raise ConfigError(
                    f"{path}.{name} = {list(v)} must be one number with tune.tie_axes = true (one parameter, all axes)"
                )
            out.append(np.broadcast_to(np.asarray(v, float), (size,)))
        return np.concatenate(out)

    def from_gains(self, gains: Gains) -> np.ndarray:
        out = []
        for name, size in zip(self.params, self.sizes()):
            v = np.atleast_1d(np.asarray(getattr(gains, name), float))
            if size == 1 and v.size == 3:
                if not np.allclose(v, v[0]):
                    raise ConfigError(f"tune.tie_axes = true needs equal components of gains.{name}, got {v.tolist()}")
                v = v[:1]
            b = self._bound(name, size)
            if b is None:
                out.append(np.log(v))
                continue
            lo, hi = b
            if np.any(v < lo) or np.any(v > hi):
                raise ConfigError(
                    f"gains.{name} = {v.tolist()} must lie inside its tuning bounds [{lo.tolist()}, {hi.tolist()}]"
                    " (tune.bounds, and for ka the feasibility limits of the initial-state box)"
                )
            # A gain on a bound is what a saturated sigmoid gives back (to_gains of a large |theta|
            # rounds to lo or hi): it maps to the largest finite |theta|, never to an infinite one.
            eps = np.finfo(float).eps
            p = np.clip((v - lo) / (hi - lo), eps, 1.0 - eps)
            out.append(np.log(p / (1 - p)))
        return np.concatenate(out)


def gain_columns(gains: Gains) -> dict:
    """The gains as flat named columns: ka1, ka2, ka3, kb1, kb2, kb3, eps, gamma_d."""
    out = {}
    for name in GAIN_NAMES:
        v = np.atleast_1d(np.asarray(getattr(gains, name), float))
        if v.size == 1:
            out[name] = float(v[0])
        else:
            out.update({f"{name}{i + 1}": float(x) for i, x in enumerate(v)})
    return out


def gains_from_columns(columns: dict) -> Gains:
    """The inverse of `gain_columns`."""
    return Gains(
        ka=tuple(columns[f"ka{i}"] for i in (1, 2, 3)),
        kb=tuple(columns[f"kb{i}"] for i in (1, 2, 3)),
        eps=columns["eps"],
        gamma_d=columns["gamma_d"],
    )


def write_gains_toml(gains: Gains, path) -> None:
    """`[gains]` as TOML, usable in any config."""
    g = {name: (np.asarray(getattr(gains, name), float).tolist()) for name in GAIN_NAMES}
    io.write_toml(path, {"gains": g})


def read_gains_toml(path) -> Gains:
    """The `Gains` of a file `write_gains_toml` wrote (3-vectors as tuples: values, not pytree nodes)."""
    g = read_toml(path)["gains"]
    return Gains(ka=tuple(g["ka"]), kb=tuple(g["kb"]), eps=g["eps"], gamma_d=g["gamma_d"])
