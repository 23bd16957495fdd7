"""3-vectors as three separate components, the layout of the rollout's hot loop.

Every vector of the model has three components (x, y, theta; one per wheel; one per channel).
Held as one array of shape (3,), a vmapped batch of them is an (N, 3) array: every component is a
strided slice of it, every `jnp.stack` a scatter into it, and XLA's CPU backend spends the step
moving data instead of computing (measured: 2.5x slower than the same maths on components; see
`python -m benchmarks`'s levers). A `Vec3` holds the three components as separate leaves, so that under
`vmap` each is a contiguous (N,) array and the whole step is elementwise work over the batch --
the structure-of-arrays layout a hand-vectorised NumPy loop would use, written per sample.

`Vec3` has componentwise arithmetic; an operand that is not a scalar is taken as a 3-vector
(a `Vec3` or anything of leading dimension 3), so `ka * z1` works for ka of shape (3,) as well.
Comparisons are not defined (a tuple would compare lexicographically). Public functions accept
either form and return `Vec3`s; `jnp.asarray(v)` or `v.array()` gives the (3,) array back.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, TypeAlias

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np


def _parts(v) -> tuple:
    """(v0, v1, v2) of a 3-vector, or (v, v, v) of a scalar."""
    if isinstance(v, Vec3):
        return v
    if np.ndim(v) == 0:
        return (v, v, v)
    if np.shape(v)[0] != 3:
        raise ValueError(f"a 3-vector needs a leading dimension of 3, got shape {np.shape(v)}")
    return (v[0], v[1], v[2])


def _binary(op: Callable[[Any, Any], Any], swap: bool = False) -> Callable[[Vec3, Any], Vec3]:
    def method(self: Vec3, other: Any) -> Vec3:
        o = _parts(other)
        return Vec3(*(op(b, a) if swap else op(a, b) for a, b in zip(self, o)))

    return method


class _Components(NamedTuple):
    """The fields of `Vec3`. A NamedTuple's body may declare only fields and methods (type checkers
    refuse other class attributes, such as `__array_ufunc__`), so the operators live in the subclass."""

    x: Any
    y: Any
    z: Any


class Vec3(_Components):
    """A 3-vector as its components, each any array (shape=() per sample in the rollout)."""

    __slots__ = ()
    __array_ufunc__ = None  # NumPy defers its operators to ours instead of stacking the tuple

    __add__ = _binary(lambda a, b: a + b)
    __radd__ = _binary(lambda a, b: a + b, swap=True)
    __sub__ = _binary(lambda a, b: a - b)
    __rsub__ = _binary(lambda a, b: a - b, swap=True)
    __mul__ = _binary(lambda a, b: a * b)
    __rmul__ = _binary(lambda a, b: a * b, swap=True)
    __truediv__ = _binary(lambda a, b: a / b)
    __rtruediv__ = _binary(lambda a, b: a / b, swap=True)
    __pow__ = _binary(lambda a, b: a**b)

    def __neg__(self):
        return Vec3(-self.x, -self.y, -self.z)

    def __abs__(self):
        return Vec3(jnp.abs(self.x), jnp.abs(self.y), jnp.abs(self.z))

    def _no_order(self, other):
        raise TypeError("Vec3 has no ordering; compare components, or use vec3.map")

    __lt__ = __le__ = __gt__ = __ge__ = _no_order

    def sum(self):
        """x + y + z."""
        return self.x + self.y + self.z

    def min(self):
        """The smallest component."""
        return jnp.minimum(jnp.minimum(self.x, self.y), self.z)

    def max(self):
        """The largest component."""
        return jnp.maximum(jnp.maximum(self.x, self.y), self.z)

    def array(self, axis: int = -1):
        """The components stacked along `axis` (shape (3,) for scalar components)."""
        return jnp.stack(self, axis=axis)


Vec3Like: TypeAlias = Vec3 | jax.Array | np.ndarray | Sequence[Any]
"""A 3-vector in any form `of` accepts: a `Vec3`, an array of leading dimension 3 ((3,), (3, K)), or
a sequence of three numbers or rows, such as the tuple defaults of the parameter NamedTuples."""


def of(v) -> Vec3:
    """A `Vec3` of a 3-vector (a `Vec3`, or an array or sequence of leading dimension 3)."""
    if isinstance(v, Vec3):
        return v
    if np.ndim(v) == 0:
        raise ValueError(f"a 3-vector needs a leading dimension of 3, got shape {np.shape(v)}")
    return Vec3(*_parts(v))


def map(fn: Callable, *args) -> Vec3:
    """Vec3(fn(a0, b0, ...), fn(a1, b1, ...), fn(a2, b2, ...)); scalar arguments are broadcast."""
    parts = [_parts(a) for a in args]
    return Vec3(*(fn(*(p[i] for p in parts)) for i in range(3)))


def matvec(m, v) -> Vec3:
    """M v for a 3x3 matrix (a (3, 3) array, or a `Vec3` of rows) and a 3-vector."""
    v = _parts(v)
    return Vec3(*(m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3)))


def matrix(m) -> Vec3:
    """A (3, 3) matrix as a `Vec3` of `Vec3` rows (the layout `matvec` reads fastest)."""
    return Vec3(*(of(m[i]) for i in range(3)))


def split(tree):
    """Every array leaf of leading dimension 3 in `tree` as a `Vec3` of its rows; others unchanged.

    For one sample's parameters (gains, barrier widths, disturbance coefficients of shape (3,) or
    (3, K), bounds), called once before a time loop so that the loop never slices a batched array.
    """

    def leaf(a):
        return Vec3(a[0], a[1], a[2]) if np.ndim(a) >= 1 and np.shape(a)[0] == 3 else a

    return jtu.tree_map(leaf, tree, is_leaf=lambda v: isinstance(v, Vec3))  # a Vec3 is split already


def stack(tree, axis: int = -1):
    """Every `Vec3` in `tree` stacked into one array along `axis` (the inverse of `split`)."""
    return jtu.tree_map(
        lambda v: v.array(axis) if isinstance(v, Vec3) else v, tree, is_leaf=lambda v: isinstance(v, Vec3)
    )
