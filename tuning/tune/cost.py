"""The tuning cost of one scenario: tracking, a relaxed log-barrier on the margins, and effort.

Per time point (integrated with the trapezoid rule over the rollout's grid, in `omnijax.simulate`'s
`running_cost` hook):

    tracking   sum_i W_i z1i^2                                   ∫ ||z1||^2_W dt
    barrier    sum_i beta(1 - (z1i/k1i)^2) + beta(1 - (z2i/k2i)^2)   the BLF's own margins
    effort     sum_i tau_i^2                                     ∫ ||tau||^2 dt
    state      sum_i beta(1 - (x1i/k_c1i)^2) + beta(1 - (x2i/k_v1i)^2)   optional full-state terms

beta is the relaxed log-barrier of Hauser & Saccon (2006): -log(q) for q >= delta, and below delta
the quadratic that continues it with the same value, slope and curvature,
beta(q) = -log(delta) + ((q - 2 delta)^2 / delta^2 - 1) / 2. It is C^2, finite for every q (a sample
beyond its barrier, q < 0, pays a large finite price and keeps a finite gradient), and exact inside.
q = 1 - (z/k)^2 is the argument of the paper's own BLF (7), (9): log(k^2 / (k^2 - z^2)) = -log q.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp

from omnijax import schema, vec3
from omnijax.barrier import relaxed_log_barrier
from omnijax.schema import field

TERMS = ("tracking", "barrier", "effort", "state")
__all__ = ["TERMS", "CostWeights", "relaxed_log_barrier"]


@dataclasses.dataclass(frozen=True)
class CostWeights:
    """The `[cost]` table: weights of the cost terms (static: a change recompiles); tracking_w
    weighs z1's axes; delta is the relaxed log-barrier's switch point, in (0, 1)."""

    tracking: float = field(1.0, schema.NONNEGATIVE)
    barrier: float = field(0.01, schema.NONNEGATIVE)
    effort: float = field(1e-3, schema.NONNEGATIVE)
    state: float = field(0.0, schema.NONNEGATIVE)
    tracking_w: tuple = field((1.0, 1.0, 1.0), lambda p, v: tuple(schema.Vector(schema.NONNEGATIVE)(p, v)))
    delta: float = field(0.05, schema.Real(lo=0.0, hi=1.0))

    def __call__(self, rec, barrier, bounds) -> jnp.ndarray:
        """The four *unweighted* integrands at one time point, shape=(4,) (see `TERMS`).

        rec: the rollout's record at one point (fields z1, z2, pose, twist, tau: 3-vectors, `Vec3`s
        in the rollout or (3,) arrays);
        barrier: the controller's `Barrier`; bounds: the `StateBounds`. The squared margins
        1 - (z/k)^2 are smooth where the normalised 1 - |z|/k is not (at z = 0).
        """

        def b(x, k):
            return vec3.map(lambda q: relaxed_log_barrier(q, self.delta), 1.0 - (x / k) ** 2).sum()

        z1 = vec3.of(rec.z1)
        tracking = (self.tracking_w * z1**2).sum()
        blf = b(z1, barrier.k1) + b(vec3.of(rec.z2), barrier.k2)
        effort = (vec3.of(rec.tau) ** 2).sum()
        state = b(vec3.of(rec.pose), bounds.pose_max) + b(vec3.of(rec.twist), bounds.twist_max)
        return jnp.stack([tracking, blf, effort, state])

    @property
    def vector(self) -> tuple:
        return (self.tracking, self.barrier, self.effort, self.state)


class CostTerms(NamedTuple):
    """The integrated terms of a batch, each shape=(n,), and the weighted total (n,)."""

    tracking: jnp.ndarray
    barrier: jnp.ndarray
    effort: jnp.ndarray
    state: jnp.ndarray
    total: jnp.ndarray


def combine(integrals: jnp.ndarray, weights: CostWeights) -> CostTerms:
    """Per-scenario terms (..., 4) -> `CostTerms` with the weighted total."""
    total = integrals @ jnp.asarray(weights.vector, integrals.dtype)
    return CostTerms(integrals[..., 0], integrals[..., 1], integrals[..., 2], integrals[..., 3], total)


def cvar(x: jnp.ndarray, alpha: float) -> jnp.ndarray:
    """CVaR_alpha of the samples x (n,): the mean of the worst (largest) (1 - alpha) fraction.

    alpha = 0 is the mean. Computed by sorting (the tail's mean; differentiable almost everywhere:
    the gradient flows to the samples in the tail).
    """
    n = x.shape[0]
    k = max(1, round((1.0 - alpha) * n))
    return jnp.mean(jnp.sort(x)[n - k :])
