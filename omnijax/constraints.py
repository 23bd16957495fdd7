"""Constraints as data: the four constraint families and their signed, normalised margins.

Families (each a field of `Families`):
  z1     barrier of (7):   |z1i| < k1i        margin 1 - |z1i| / k1i
  z2     barrier of (9):   |z2i| < k2i        margin 1 - |z2i| / k2i
  pose   full state:       |x1i| < k_c1i      margin 1 - |x1i| / pose_max_i
  twist  full state:       |x2i| < k_v1i      margin 1 - |x2i| / twist_max_i
A margin >= 0 means satisfied. Leaving a barrier (z1 or z2) ends the controller's domain of
definition; the full-state families are monitored only.
"""

from __future__ import annotations

from typing import Generic, NamedTuple, TypeVar

from omnijax import barrier as _barrier
from omnijax import vec3
from omnijax.vec3 import Vec3Like

T = TypeVar("T")

FAMILIES = ("z1", "z2", "pose", "twist")
_INF3 = (float("inf"),) * 3


class Families(NamedTuple, Generic[T]):
    """One value per constraint family (see the module docstring)."""

    z1: T
    z2: T
    pose: T
    twist: T


class StateBounds(NamedTuple):
    """The full-state constraints |x1| < k_c1 = pose_max, |x2| < k_v1 = twist_max, shape=(3,) each
    [m, m, rad] and [m/s, m/s, rad/s]; inf disables a component."""

    pose_max: Vec3Like = _INF3
    twist_max: Vec3Like = _INF3


def margins(z1, z2, x1, x2, k1, k2, bounds: StateBounds) -> Families:
    """Normalised margins of every family at one time point, of 3-vectors ((3,) arrays or
    `Vec3`s); each field a `Vec3`."""
    return Families(
        vec3.map(_barrier.margin, z1, k1),
        vec3.map(_barrier.margin, z2, k2),
        vec3.map(_barrier.margin, x1, bounds.pose_max),
        vec3.map(_barrier.margin, x2, bounds.twist_max),
    )
