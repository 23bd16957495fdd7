"""The tuning objective: the cost of a minibatch of scenarios as a pure function of theta.

`Objective` is the static description (hashable: the scenario space, the simulation settings, the
cost weights, the parameterisation, the seed and the risk measure); `loss`, `value_and_grad` and
`value_and_grad_forward` are jitted functions of (objective, theta, problem, indices, extra), where
`problem` holds the traced controller, nominal scenario, reference and bounds
(`tuning.mc.sample.Problem`), `indices` the minibatch's sample indices and `extra` optional fixed
scenarios (counterexamples of `tuning.falsify`) that every minibatch is averaged with.

Per sample: `tuning.mc.sample.rollout` with the cost's running integrand (`tuning.tune.cost`);
the batch value is the mean of the weighted totals, or a CVaR of them, or the mean plus a CVaR of
the negated worst margins (`risk`); with a chance constraint (`[tune] max_violation`), the mean
and the augmented Lagrangian's term of its surrogate (`tuning.tune.chance`).

With a `mesh` of several devices (of one process or of several, `tuning.cluster`) the minibatch is
split over the devices by `shard_map`: each device rolls out its share of the samples, and one
`all_gather` of the per-sample results (n x 6 numbers; their tangents too in forward mode, the
transpose, a `psum_scatter`, in reverse mode) gives every device the whole batch, which it reduces
exactly as one device would. No collective runs inside the scan, and every risk measure, CVaR's
sort included, sees the whole batch.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, PartitionSpec

from omnijax.settings import SimSettings
from tuning.mc import sample as _sample
from tuning.mc.scenarios import ScenarioSpace
from tuning.tune import chance as _chance
from tuning.tune import cost as _cost
from tuning.tune.params import Parameterisation

__all__ = [
    "TEST_OFFSET",
    "VAL_OFFSET",
    "Fixed",
    "Objective",
    "loss",
    "population_loss",
    "sample_costs",
    "value_and_grad",
    "value_and_grad_forward",
]

RISKS = ("mean", "cvar_cost", "cvar_margin")
# Sample indices of the three sets, disjoint by construction: training < VAL_OFFSET <= validation
# < TEST_OFFSET <= test.
VAL_OFFSET = 1 << 29
TEST_OFFSET = 1 << 30


class Fixed(NamedTuple):
    """E fixed scenarios that every minibatch is averaged with (counterexamples).

    x (E, dim): their random components; pwc (E, 3, M): their waveforms (M = 0: none);
    noise_seed (E,); pwc_interval (): the waveforms' step [s].
    """

    x: jnp.ndarray
    pwc: jnp.ndarray
    noise_seed: jnp.ndarray
    pwc_interval: jnp.ndarray


@dataclasses.dataclass(frozen=True)
class Objective:
    """What the loss of a minibatch depends on besides theta and the traced problem (static)."""

    space: ScenarioSpace
    settings: SimSettings
    weights: _cost.CostWeights
    param: Parameterisation
    seed: int
    risk: str = "mean"
    alpha: float = 0.9
    margin_weight: float = 1.0
    mesh: Mesh | None = None  # the devices a minibatch is split over (None or one device: not split)
    max_violation: float | None = None  # eps of the chance constraint (`tuning.tune.chance`); None: none
    margin_target: float = 0.0  # its margin target s

    def _one(self, problem, gains, x, noise_seed, pwc=None, pwc_interval=None):
        controller = problem.controller._replace(gains=gains)
        _, summary = _sample.rollout(
            problem,
            self.space,
            self.settings,
            x,
            noise_seed,
            controller=controller,
            pwc=pwc,
            pwc_interval=pwc_interval,
            running_cost=self.weights,
        )
        return summary.cost, summary.violated, summary.worst_margin

    def per_sample(self, problem, gains, index):
        """(cost integrals (4,), violated (), worst margin ()) of sample `index`."""
        u, noise_seed = _sample.draw(self.seed, index, self.space.dim, jnp.dtype(self.settings.dtype))
        return self._one(problem, gains, _sample.values(self.space, u), noise_seed)

    def rows(self, problem, gains, indices):
        """(cost integrals (n, 4), violated (n,), worst margin (n,)) of the minibatch `indices` (n,),
        split over the mesh's devices (see the module)."""
        local = jax.vmap(self.per_sample, in_axes=(None, None, 0))
        k = 1 if self.mesh is None else self.mesh.size
        if k == 1:
            return local(problem, gains, indices)
        n = indices.shape[0]
        padded = jnp.concatenate([indices, jnp.repeat(indices[-1:], -(-n // k) * k - n)])  # the last repeated

        def gathered(problem, gains, indices):
            return jax.tree.map(lambda a: jax.lax.all_gather(a, "samples", tiled=True), local(problem, gains, indices))

        replicated, split = PartitionSpec(), PartitionSpec("samples")
        out = jax.shard_map(gathered, mesh=self.mesh, in_specs=(replicated, replicated, split),
                            out_specs=replicated, check_vma=False)(problem, gains, padded)  # fmt: skip
        return jax.tree.map(lambda a: a[:n], out)

    def value(self, theta, problem, indices, extra: Fixed | None = None, count=None, multipliers=None):
        """(loss (), aux dict) of the minibatch `indices` (n,) (and the fixed scenarios `extra`).

        With a chance constraint (max_violation), aux also holds "objective", the mean cost f, and
        "constraint", its surrogate g (`tuning.tune.chance.surrogate`; <= 0: satisfied on these
        samples); the loss is f, or with multipliers = (lam, rho) (traced, shape=(2,)) the augmented
        Lagrangian f + `tuning.tune.chance.lagrangian_term`.

        count (a traced int, or None: n): only the first `count` samples count, the others are
        padding (`Tuner.value_and_grad` pads L-BFGS's smaller stages to the largest one's shape, so
        that one compiled program serves every stage): weighted by zero through `where` (their
        value and tangent are never multiplied in) and the means divided by the true count."""
        gains = self.param.to_gains(theta)
        integrals, violated, margin = self.rows(problem, gains, indices)
        terms = _cost.combine(integrals, self.weights)
        mean, total_of, lowest, b = _reducers(indices.shape[0], count, terms.total.dtype)
        if count is not None and self.risk != "mean":
            raise ValueError("a padded batch (count) needs risk = 'mean'")
        if self.risk == "cvar_cost":
            value = _cost.cvar(terms.total, self.alpha)
        elif self.risk == "cvar_margin":
            value = jnp.mean(terms.total) + self.margin_weight * _cost.cvar(-margin, self.alpha)
        else:
            value = mean(terms.total)
        chance = {}
        if self.max_violation is not None:
            g = _chance.surrogate(_chance.counted_margin(margin, violated), self.max_violation, self.margin_target)
            chance = {"objective": value, "constraint": g}
            if multipliers is not None:
                value = value + _chance.lagrangian_term(chance["constraint"], multipliers)
        aux = {
            **chance,
            **{name: mean(getattr(terms, name)) for name in _cost.TERMS},
            "violating": total_of(violated),
            "worst_margin": lowest(margin),
        }
        if extra is not None:
            one = functools.partial(self._one, problem, gains, pwc_interval=extra.pwc_interval)
            fixed, _, fixed_margin = jax.vmap(one)(extra.x, extra.noise_seed, extra.pwc)
            total = _cost.combine(fixed, self.weights).total
            e = extra.x.shape[0]
            value = (b * value + jnp.sum(total)) / (b + e)
            aux["worst_margin"] = jnp.minimum(aux["worst_margin"], jnp.min(fixed_margin))
        return value, aux


def _reducers(n: int, count, dtype):
    """(mean, sum, min, number of samples) over a batch of n: of all of it (count None: jnp's own
    reductions), or of its first `count` only, the others selected out by `where` (never multiplied
    in, so that neither their value nor their tangent reaches the result) and the mean divided by
    the true count."""
    if count is None:
        return jnp.mean, jnp.sum, jnp.min, n
    kept = jnp.arange(n, dtype=count.dtype) < count

    def total_of(a):
        return jnp.sum(jnp.where(kept, a, jnp.zeros_like(a)))

    def mean(a):
        return total_of(a) / count.astype(dtype)

    def lowest(a):
        return jnp.min(jnp.where(kept, a, jnp.full_like(a, jnp.inf)))

    return mean, total_of, lowest, count.astype(dtype)


@functools.partial(jax.jit, static_argnames="objective")
def loss(objective: Objective, theta, problem, indices, extra=None, count=None, multipliers=None):
    """(value, aux) of `Objective.value`, jitted."""
    return objective.value(theta, problem, indices, extra, count, multipliers)


@functools.partial(jax.jit, static_argnames="objective")
def population_loss(objective: Objective, thetas, problem, indices, extra=None):
    """The losses (G,) of G parameter vectors thetas (G, P) on the same samples: one vmapped batch
    of G * n rollouts (what a population method evaluates per generation)."""
    return jax.vmap(lambda t: objective.value(t, problem, indices, extra)[0])(thetas)


@functools.partial(jax.jit, static_argnames="objective")
def sample_costs(objective: Objective, thetas, problem, indices):
    """The weighted cost of each sample (G, n) for G parameter vectors thetas (G, P): what the
    test set's paired comparison of gain sets needs."""

    def one(theta):
        gains = objective.param.to_gains(theta)
        integrals, _, _ = objective.rows(problem, gains, indices)
        return _cost.combine(integrals, objective.weights).total

    return jax.vmap(one)(thetas)


@functools.partial(jax.jit, static_argnames="objective")
def value_and_grad(objective: Objective, theta, problem, indices, extra=None, count=None, multipliers=None):
    """(value, aux, d value / d theta) by reverse mode (count, multipliers: `Objective.value`'s)."""
    (value, aux), grad = jax.value_and_grad(objective.value, has_aux=True)(
        theta, problem, indices, extra, count, multipliers
    )
    return value, aux, grad


@functools.partial(jax.jit, static_argnames="objective")
def value_and_grad_forward(objective: Objective, theta, problem, indices, extra=None, count=None, multipliers=None):
    """(value, aux, d value / d theta) by forward mode (one tangent per parameter; count,
    multipliers: `Objective.value`'s)."""

    def value_and_aux(t):
        value, aux = objective.value(t, problem, indices, extra, count, multipliers)
        return value, (value, aux)

    grad, (value, aux) = jax.jacfwd(value_and_aux, has_aux=True)(theta)
    return value, aux, grad


GRADIENTS = {"reverse": value_and_grad, "forward": value_and_grad_forward}
