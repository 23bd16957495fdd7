"""The falsification objective: the smallest constraint margin of one scenario of a box, and its
soft-minimum, as pure jitted functions of the unit coordinates s.

Notation. The scenario set is the box B = prod_j [lo_j, hi_j] of the supports of the config's
distributions (`tuning.mc.scenarios.Sampled.support`: the bounds of a uniform, loguniform or
truncnormal; mean +- U_MAX std for a normal), times, when d_max > 0, the box [-d_max, d_max]^(3 M)
of the values of a piecewise-constant disturbance of M intervals of T / M seconds each
(`omnijax.Disturbance.pwc`, which then replaces the config's own pwc). The search runs in unit
coordinates s in [0, 1]^P: x_j = lo_j + (hi_j - lo_j) s_j (geometric for a loguniform:
log x_j linear in s_j), pwc = d_max (2 s - 1). The projection onto B is clip(s, 0, 1).

Objective. m(s) is the minimum over the time grid and the constraint components (3 per family, of
every family or of one chosen family) of the normalised margin (`omnijax.constraints`: 1 - |z|/k,
>= 0 satisfied). Its gradient exists almost everywhere but flows to one time point only; the search
descends the soft-minimum

    m_tau(s) = -tau log( 1/(C T) int_0^T sum_c exp(-max(m_c(t), M_FLOOR) / tau) dt ),

integrated inside the rollout's scan by `omnijax.simulate`'s running_cost hook (no trajectory is
materialised), with temperature tau (default 0.02, in units of normalised margin) and C the number
of components. m_tau >= max(m, M_FLOOR), and m_tau -> m as tau -> 0; the floor M_FLOOR = -1 keeps
exp(-m/tau) finite in float32 for a state far outside a monitored-only bound (a falsified start,
whose gradient there is zero). The exact m of every evaluated point is what is reported.
"""

from __future__ import annotations

import dataclasses
import functools
import operator
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from omnijax import constraints as _constraints
from omnijax import schema
from omnijax.constraints import FAMILIES
from omnijax.settings import SimSettings
from tuning import optim
from tuning.mc import sample as _sample
from tuning.mc.scenarios import ScenarioSpace

__all__ = [
    "FAMILY_CHOICES",
    "M_FLOOR",
    "Box",
    "FalsifySettings",
    "Objective",
    "SearchState",
    "SoftMin",
    "check_settings",
    "init_search",
    "margins",
    "pgd_step",
]

M_FLOOR = -1.0
FAMILY_CHOICES = ("all",) + FAMILIES


@dataclasses.dataclass(frozen=True)
class FalsifySettings:
    """Settings of one falsification run.

    starts: random starts per round; steps: PGD steps per round; restarts: rounds of fresh starts;
    learning_rate: Adam's step in unit coordinates; temperature: tau of the soft-minimum [normalised
    margin]; family: "all" or one of `FAMILIES`; seed: of the starts and of random search; d_max:
    bound of the adversarial piecewise-constant disturbance (0: none) [m/s^2, m/s^2, rad/s^2];
    pwc_intervals: its M; grad_cost: rollouts one value-and-gradient counts for.
    """

    starts: int = 64
    steps: int = 30
    restarts: int = 1
    learning_rate: float = 0.05
    temperature: float = 0.02
    family: str = "all"
    seed: int = 0
    d_max: float = 0.0
    pwc_intervals: int = 8
    grad_cost: int = 5


_SPEC: dict[str, schema.Parser] = {
    **{name: schema.Integer(lo=1) for name in ("starts", "steps", "restarts", "pwc_intervals", "grad_cost")},
    "seed": schema.SEED,
    "learning_rate": schema.POSITIVE,
    "temperature": schema.POSITIVE,
    "d_max": schema.NONNEGATIVE,
    "family": schema.Choice(FAMILY_CHOICES),
}


def check_settings(s: FalsifySettings, options: Mapping[str, str] | None = None) -> None:
    """ConfigError naming the field if a setting is out of range (before anything is traced): as
    `falsify.<field>`, or as the command-line option `options[field]` that set it (see
    `tuning.falsify.command.OPTIONS`)."""
    options = options or {}
    for key, value in dataclasses.asdict(s).items():
        _SPEC[key](f"{options[key]} (falsify.{key})" if key in options else f"falsify.{key}", value)


@dataclasses.dataclass(frozen=True)
class SoftMin:
    """The running cost of the soft-minimum: sum_c exp(-max(m_c(t), M_FLOOR) / tau), shape=(1,).

    A hashable callable for `omnijax.simulate(running_cost=...)`; families: the families counted.
    """

    temperature: float
    families: tuple = FAMILIES

    def __call__(self, rec, barrier, bounds) -> jnp.ndarray:
        m = _constraints.margins(rec.z1, rec.z2, rec.pose, rec.twist, barrier.k1, barrier.k2, bounds)
        terms = [jnp.exp(-jnp.maximum(c, M_FLOOR) / self.temperature) for f in self.families for c in getattr(m, f)]
        return functools.reduce(operator.add, terms)[None]

    @property
    def components(self) -> int:
        return 3 * len(self.families)


@dataclasses.dataclass(frozen=True)
class Box:
    """The search box in unit coordinates (static): the sampled components' supports lo, hi (dim,)
    (geometric where `log`, rounded to an integer where `integer`: a sampled delay), and n_pwc
    waveform intervals of pwc_interval seconds (0: none)."""

    space: ScenarioSpace
    lo: tuple
    hi: tuple
    log: tuple
    n_pwc: int
    pwc_interval: float
    integer: tuple = ()

    @classmethod
    def of(cls, space: ScenarioSpace, n_pwc: int, pwc_interval: float) -> Box:
        supports = [s.support() for s in space.sampled]
        return cls(
            space,
            tuple(float(a) for a, _ in supports),
            tuple(float(b) for _, b in supports),
            tuple(s.kind == "loguniform" for s in space.sampled),
            n_pwc,
            pwc_interval,
            tuple(s.kind == "integers" for s in space.sampled),
        )

    @property
    def dim(self) -> int:
        """P: the sampled components and the waveform's 3 M values."""
        return self.space.dim + 3 * self.n_pwc

    def decode(self, s, d_max):
        """Unit coordinates s (P,) -> (x (dim,) the sampled components, pwc (3, M))."""
        dt = s.dtype
        k = self.space.dim
        if k:
            lo, hi, log = jnp.asarray(self.lo, dt), jnp.asarray(self.hi, dt), jnp.asarray(self.log)
            u = s[:k]
            log_lo = jnp.log(jnp.where(log, lo, 1.0))
            log_hi = jnp.log(jnp.where(log, hi, 1.0))
            geometric = jnp.exp(log_lo + (log_hi - log_lo) * u)
            x = jnp.where(log, geometric, lo + (hi - lo) * u)
            x = jnp.clip(x, lo, hi)  # exp(log lo) may round just outside the box
            if any(self.integer):
                x = jnp.where(jnp.asarray(self.integer), jnp.round(x), x)
        else:
            x = jnp.zeros((0,), dt)
        pwc = d_max * (2.0 * s[k:] - 1.0)
        return x, pwc.reshape(3, self.n_pwc)


@dataclasses.dataclass(frozen=True)
class Objective:
    """What the margin of a unit point depends on besides the traced problem (static): the box,
    the rollout settings (`checkpointed` for gradients, `forward` for plain evaluations), the
    soft-minimum, the families watched, and Adam's step."""

    box: Box
    checkpointed: SimSettings
    forward: SimSettings
    softmin: SoftMin
    learning_rate: float

    def exact(self, summary):
        """The smallest margin of the watched families."""
        return jnp.min(jnp.stack([jnp.min(getattr(summary.min_margin, f)) for f in self.softmin.families]))

    def soft(self, problem, s, d_max, noise_seed):
        """(soft-min, (exact min, violated, x, pwc)) of one unit point."""
        x, pwc = self.box.decode(s, d_max)
        _, summary = _sample.rollout(
            problem,
            self.box.space,
            self.checkpointed,
            x,
            noise_seed,
            pwc=pwc,
            pwc_interval=self.box.pwc_interval,
            running_cost=self.softmin,
        )
        mean = summary.cost[0] / (self.softmin.components * self.forward.T)
        return -self.softmin.temperature * jnp.log(mean), (self.exact(summary), summary.violated, x, pwc)

    def margin(self, problem, s, d_max, noise_seed):
        """(exact min, violated, x, pwc) of one unit point, without the soft-min."""
        x, pwc = self.box.decode(s, d_max)
        _, summary = _sample.rollout(
            problem, self.box.space, self.forward, x, noise_seed, pwc=pwc, pwc_interval=self.box.pwc_interval
        )
        return self.exact(summary), summary.violated, x, pwc

    @property
    def optimizer(self) -> optax.GradientTransformation:
        return optax.adam(self.learning_rate)


class SearchState(NamedTuple):
    """One round of projected gradient descent (a pytree, optax style)."""

    s: Any  # shape=(n, P): the unit points now
    opt_state: Any  # Adam's state
    noise_seed: Any  # shape=(n,), int32: each point's noise realisation (not searched)


def init_search(objective: Objective, s, noise_seed) -> SearchState:
    """The state of a round starting at the unit points s (n, P)."""
    return SearchState(s, objective.optimizer.init(s), noise_seed)


@functools.partial(jax.jit, static_argnames="objective")
def pgd_step(objective: Objective, problem, state: SearchState, d_max):
    """One projected Adam step of the batch: (next state, soft (n,), (exact, violated, x, pwc) at
    the current points, every gradient finite (n,), gradient (n, P))."""
    vg = jax.value_and_grad(objective.soft, argnums=1, has_aux=True)
    (soft, aux), g = jax.vmap(vg, in_axes=(None, 0, None, 0))(problem, state.s, d_max, state.noise_seed)
    finite = jnp.all(jnp.isfinite(g), axis=1)
    safe = jnp.where(jnp.isfinite(g), g, 0.0)  # never a NaN step (none expected: see the tests)
    updates, opt_state = optim.update(objective.optimizer, safe, state.opt_state, state.s)
    s_next = jnp.clip(optax.apply_updates(state.s, updates), 0.0, 1.0)
    return state._replace(s=s_next, opt_state=opt_state), soft, aux, finite, g


@functools.partial(jax.jit, static_argnames="objective")
def margins(objective: Objective, problem, s, d_max, noise_seed):
    """`Objective.margin` of a batch of unit points s (n, P)."""
    return jax.vmap(objective.margin, in_axes=(None, 0, None, 0))(problem, s, d_max, noise_seed)
