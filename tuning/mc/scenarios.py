"""Scenario distributions: which numbers of a config are random, and how to draw them.

In the `[initial]`, `[disturbance]`, `[plant]` and `[sensing]` tables of a config, any scalar -- and
any component of a 3-list -- may be a distribution table instead of a number (in `[sensing]`, the
noise standard deviations and the delay: the encoder's counts and the seed are fixed):

    {uniform = [lo, hi]}            lo <= hi
    {normal = [mean, std]}          std >= 0 (drawn within +-U_MAX std, see below)
    {loguniform = [lo, hi]}         0 < lo <= hi
    {truncnormal = [mean, std, lo, hi]}   std > 0, lo < hi
    {integers = [lo, hi]}           every integer of [lo, hi] equally likely, integers 0 <= lo <= hi:
                                    the only kind of `[sensing] delay_periods`, and only there

A sampled delay's nominal value is its largest, hi: the torque queue's length
(`SimSettings.max_delay_periods`) is static and sized by the nominal config.

Every sample i draws a standard normal vector u_i (one entry per random component, in the canonical
order: [initial], [disturbance], [plant], keys in schema order, then components) from the key
`fold_in(PRNGKey(seed), i)`, and maps each entry to its distribution by the inverse-CDF transform
x = F^-1(Phi(u)). Draws therefore depend on the seed and the sample's index only -- not on chunk
size, device count or order -- and an importance sampler can reweight them in u-space. The same key
gives each sample its noise seed: its band-limited disturbance realisation and, with `[sensing]`, its
measurement noise (a stream of its own, `omnijax.sensing`) both come from it; `[sensing] seed` is
that of a single rollout and is replaced per sample.

A distribution is refused when its support can leave what the field allows: a normal or a uniform
that can make a mass negative, a sampled initial pose whose error can leave the barrier. Normal
draws are limited to |u| <= U_MAX = 8.5 standard deviations (probability 2e-17 outside), so "can"
is decided on that box.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import jax.numpy as jnp
import jax.random as jr
import jax.scipy.stats as jstats
import numpy as np

from omnijax import config as _config
from omnijax import disturbance as _disturbance
from omnijax.scenario import Scenario
from omnijax.schema import ConfigError, number
from tuning.mc import start as _start

U_MAX = 8.5
KINDS = {"uniform": 2, "normal": 2, "loguniform": 2, "truncnormal": 4, "integers": 2}
INTEGER_FIELDS = {("sensing", "delay_periods")}  # sampled by {integers = [lo, hi]} alone
SAMPLED_SECTIONS = ("initial", "disturbance", "plant", "sensing")
# Lower bounds of the sampleable fields that have one: (bound, strict).
_LOWER = {
    **{("plant", k): (0.0, k != "c") for k in ("Iv", "Iw", "m", "c", "k", "L", "r")},
    ("disturbance", "step_time"): (0.0, False),
    ("disturbance", "noise_std"): (0.0, False),
    ("disturbance", "noise_cutoff"): (0.0, True),
    ("sensing", "pose_noise_std"): (0.0, False),
    ("sensing", "twist_noise_std"): (0.0, False),
}
_NOT_SAMPLEABLE = {("disturbance", k) for k in ("noise_terms", "noise_seed", "pwc", "pwc_interval")} | {
    ("sensing", k) for k in ("encoder_counts", "seed")
}
# Config key -> field of the Scenario pytree.
_FIELD = {("initial", "dhat"): ("initial", "d_hat")}


@dataclasses.dataclass(frozen=True)
class Sampled:
    """One random component: `name` as in the config (e.g. "disturbance.amp[0]")."""

    section: str
    key: str
    index: int | None
    kind: str
    params: tuple

    @property
    def name(self) -> str:
        return f"{self.section}.{self.key}" + ("" if self.index is None else f"[{self.index}]")

    def support(self) -> tuple[float, float]:
        p = self.params
        if self.kind in ("uniform", "loguniform", "integers"):
            return p[0], p[1]
        if self.kind == "normal":
            return p[0] - U_MAX * p[1], p[0] + U_MAX * p[1]
        return p[2], p[3]

    def center(self) -> float:
        """The nominal value: midpoint, mean, geometric mean, the mean clipped into [lo, hi], or
        (integers) the largest value (see the module)."""
        p = self.params
        if self.kind == "integers":
            return int(p[1])
        if self.kind == "uniform":
            return 0.5 * (p[0] + p[1])
        if self.kind == "loguniform":
            return math.sqrt(p[0] * p[1])
        if self.kind == "normal":
            return p[0]
        return min(max(p[0], p[2]), p[3])


def _parse_distribution(path: str, table: dict) -> tuple[str, tuple]:
    kinds = [k for k in table if k in KINDS]
    if len(table) != 1 or len(kinds) != 1:
        raise ConfigError(
            f"{path} = {table!r} must be a number or one distribution table: "
            + ", ".join(f"{{{k} = [{', '.join(['...'] * n)}]}}" for k, n in KINDS.items())
        )
    kind = kinds[0]
    p = table[kind]
    n = KINDS[kind]
    if not isinstance(p, list) or len(p) != n:
        raise ConfigError(f"{path}.{kind} = {p!r} must be a list of {n} numbers")
    p = tuple(number(f"{path}.{kind}[{i}]", v) for i, v in enumerate(p))
    if kind == "uniform" and p[0] > p[1]:
        raise ConfigError(f"{path}.uniform = {list(p)}: lo = {p[0]} must be <= hi = {p[1]}")
    if kind == "normal" and p[1] < 0:
        raise ConfigError(f"{path}.normal = {list(p)}: std = {p[1]} must be >= 0")
    if kind == "loguniform" and not 0 < p[0] <= p[1]:
        raise ConfigError(f"{path}.loguniform = {list(p)}: needs 0 < lo <= hi")
    if kind == "truncnormal" and (p[1] <= 0 or p[2] >= p[3]):
        raise ConfigError(f"{path}.truncnormal = {list(p)}: needs std > 0 and lo < hi")
    if kind == "integers" and not (all(float(v).is_integer() for v in p) and 0 <= p[0] <= p[1]):
        raise ConfigError(f"{path}.integers = {list(p)}: needs integers 0 <= lo <= hi")
    return kind, p


def _check_kind(path: str, section: str, key: str, kind: str) -> None:
    """{integers = ...} for an integer field and for nothing else."""
    integer = (section, key) in INTEGER_FIELDS
    if integer and kind != "integers":
        raise ConfigError(f"{path} = {{{kind} = ...}}: an integer field; its distribution is {{integers = [lo, hi]}}")
    if kind == "integers" and not integer:
        fields = sorted(".".join(f) for f in INTEGER_FIELDS)
        raise ConfigError(f"{path} = {{integers = ...}}: integers are for {fields} alone")


def split(d: dict) -> tuple[dict, tuple[Sampled, ...]]:
    """Replace every distribution table of a raw config by its center; list what is random.

    Returns (a plain config for `omnijax.config.from_dict`, the `Sampled` components in config
    order). Raises ConfigError for a malformed or infeasible distribution.
    """
    plain = copy.deepcopy(dict(d))
    sampled = []
    for section in d:
        if not isinstance(d[section], dict):
            continue
        for key, value in d[section].items():
            entries = value if isinstance(value, list) else [value]
            has_dist = any(isinstance(v, dict) for v in entries)
            if not has_dist:
                continue
            path = f"{section}.{key}"
            if section not in SAMPLED_SECTIONS or (section, key) in _NOT_SAMPLEABLE:
                raise ConfigError(
                    f"{path} cannot be a distribution (only numbers of [{'], ['.join(SAMPLED_SECTIONS)}] can)"
                )
            out = []
            for i, v in enumerate(entries):
                idx = i if isinstance(value, list) else None
                if isinstance(v, dict):
                    kind, p = _parse_distribution(path + ("" if idx is None else f"[{idx}]"), v)
                    _check_kind(path, section, key, kind)
                    s = Sampled(section, key, idx, kind, p)
                    _check_support(s)
                    sampled.append(s)
                    out.append(s.center())
                else:
                    out.append(v)
            plain[section][key] = out if isinstance(value, list) else out[0]
    return plain, tuple(sorted(sampled, key=_canonical))


def _canonical(s: Sampled):
    """Sections in SAMPLED_SECTIONS order, keys in schema order, then components: the order of u's
    entries does not depend on how the config was written."""
    keys = list(_config.SECTIONS[s.section] or {})
    return (SAMPLED_SECTIONS.index(s.section), keys.index(s.key), -1 if s.index is None else s.index)


def _check_support(s: Sampled) -> None:
    bound = _LOWER.get((s.section, s.key))
    if bound is None:
        return
    lo, _ = s.support()
    b, strict = bound
    if lo < b or (strict and lo <= b):
        hint = " (a normal: use truncnormal = [mean, std, lo, hi], or a smaller std)" if s.kind == "normal" else ""
        raise ConfigError(
            f"{s.name} = {{{s.kind} = {list(s.params)}}} can reach {lo:.6g}, but {s.name} must be "
            f"{'>' if strict else '>='} {b}{hint}"
        )


def check_initial_support(cfg: _config.SimConfig, sampled: tuple[Sampled, ...]) -> None:
    """Refuse a sampled initial state whose error can leave the barrier (Theorem 1's precondition).

    Exact on the box of the initial state's supports (`tuning.mc.start`): |z1(0)| at its corners,
    |z2(0)| = |twist - J(theta)^T (x1d'(0) - K_a z1(0))| over every pose, heading and twist of it.
    """
    box = _start.of_config(cfg, sampled)
    k1, k2 = np.asarray(cfg.controller.barrier.k1, float), np.asarray(cfg.controller.barrier.k2, float)
    z1_max = np.asarray(_start.z1_extent(box))
    for i in np.nonzero(z1_max >= k1)[0]:
        raise ConfigError(
            f"initial.pose[{i}] can give |z1{i + 1}(0)| = {z1_max[i]:.6g} >= barrier.k1[{i}] = {k1[i]:.6g}: "
            "a sampled initial error must stay inside the barrier (Theorem 1's precondition)"
        )
    ka = np.asarray(cfg.controller.gains.ka, float)
    z2_max = np.asarray(_start.z2_extent(box, ka))
    for i in np.nonzero(z2_max >= k2)[0]:
        scale = _start.feasible_scale(box, ka, k2)
        raise ConfigError(
            f"initial.twist[{i}] with the sampled initial pose and gains.ka = {ka.tolist()} can give "
            f"|z2{i + 1}(0)| up to {z2_max[i]:.6g} >= barrier.k2[{i}] = {k2[i]:.6g}: a sampled initial error must "
            f"stay inside the barrier (Theorem 1's precondition); over this box of initial states the largest feasible "
            f"gains.ka is {scale:.4g} x the one given"
        )


@dataclasses.dataclass(frozen=True)
class ScenarioSpace:
    """The random components around a nominal scenario (hashable: static under jit).

    sampled: the random components in canonical order; noise_terms: > 0 when every sample draws
    its own band-limited noise realisation of noise_std (3,) and noise_cutoff [rad/s] (the config's
    values; a sampled noise_std or noise_cutoff replaces them per sample).
    """

    sampled: tuple[Sampled, ...]
    noise_terms: int = 0
    noise_std: tuple = (0.0, 0.0, 0.0)
    noise_cutoff: float = 1.0

    @property
    def dim(self) -> int:
        return len(self.sampled)

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.sampled]


def from_config(d: dict) -> tuple[_config.SimConfig, ScenarioSpace]:
    """Build the nominal `SimConfig` (every distribution at its center) and the `ScenarioSpace`."""
    plain, sampled = split(d)
    cfg = _config.from_dict(plain)
    check_initial_support(cfg, sampled)
    dist = cfg.resolved["disturbance"]
    noisy = dist["noise_terms"] > 0 and (
        any(v > 0 for v in dist["noise_std"]) or any(s.key == "noise_std" for s in sampled)
    )
    space = ScenarioSpace(sampled, dist["noise_terms"] if noisy else 0, tuple(dist["noise_std"]), dist["noise_cutoff"])
    return cfg, space


def _from_u(s: Sampled, u):
    """The inverse-CDF map of one standard normal entry u to the distribution of `s`."""
    p = s.params
    if s.kind == "normal":
        return p[0] + p[1] * u
    phi = jstats.norm.cdf(u)
    if s.kind == "integers":
        return jnp.clip(jnp.floor(p[0] + (p[1] - p[0] + 1) * phi), p[0], p[1])
    if s.kind == "uniform":
        return p[0] + (p[1] - p[0]) * phi
    if s.kind == "loguniform":
        return jnp.exp(math.log(p[0]) + (math.log(p[1]) - math.log(p[0])) * phi)
    a, b = jstats.norm.cdf((p[2] - p[0]) / p[1]), jstats.norm.cdf((p[3] - p[0]) / p[1])
    x = p[0] + p[1] * jstats.norm.ppf(a + (b - a) * phi)
    return jnp.clip(x, p[2], p[3])


def draw_u(seed: int, index, dim: int, dtype):
    """The standard normal vector u_i (shape=(dim,)) and the noise seed of sample `index`."""
    key = jr.fold_in(jr.PRNGKey(seed), index)
    k_u, k_noise = jr.split(key)
    u = jnp.clip(jr.normal(k_u, (dim,), dtype), -U_MAX, U_MAX)
    noise_seed = jr.randint(k_noise, (), 0, 2**31 - 1, dtype=jnp.int32)
    return u, noise_seed


def values(space: ScenarioSpace, u):
    """The random components x = F^-1(Phi(u)), shape=(dim,), for one sample."""
    if space.dim == 0:
        return jnp.zeros((0,), u.dtype)
    return jnp.stack([_from_u(s, u[j]) for j, s in enumerate(space.sampled)])


def scenario_of(space: ScenarioSpace, base: Scenario, x, noise_seed) -> Scenario:
    """The `Scenario` of one sample: `base` (the nominal scenario, arrays of the run's dtype) with
    the random components set to x (dim,) and, with noise, the realisation of `noise_seed`."""
    tables = {
        "initial": base.initial._asdict(),
        "disturbance": base.disturbance._asdict(),
        "plant": base.plant._asdict(),
        "sensing": {} if base.sensing is None else base.sensing._asdict(),
    }
    noise = {
        "noise_std": jnp.asarray(space.noise_std, x.dtype),
        "noise_cutoff": jnp.asarray(space.noise_cutoff, x.dtype),
    }
    for j, s in enumerate(space.sampled):
        if s.key in noise:
            target, field = noise, s.key
        else:
            target, field = tables[s.section], _FIELD.get((s.section, s.key), (s.section, s.key))[1]
        if s.index is None:
            target[field] = x[j]
        else:
            target[field] = jnp.asarray(target[field]).at[s.index].set(x[j])
    if space.noise_terms:
        amp, freq, phase = _disturbance.band_limited_noise(
            jr.PRNGKey(noise_seed), noise["noise_std"], noise["noise_cutoff"], space.noise_terms
        )
        tables["disturbance"].update(noise_amp=amp, noise_freq=freq, noise_phase=phase)
    sensing = None
    if base.sensing is not None:
        sensing = with_seed(type(base.sensing)(**tables["sensing"]), noise_seed)
    return Scenario(
        plant=type(base.plant)(**tables["plant"]),
        disturbance=type(base.disturbance)(**tables["disturbance"]),
        initial=type(base.initial)(**tables["initial"]),
        sensing=sensing,
    )


def with_seed(sensing, noise_seed):
    """`sensing` with the sample's noise seed as its own (uint32): a sample's measurement noise comes
    from the seed that also draws its disturbance noise, in a stream of its own."""
    return sensing._replace(seed=jnp.asarray(noise_seed).astype(jnp.uint32))


def sample_config(resolved: dict, space: ScenarioSpace, x, noise_seed) -> dict:
    """A plain config (for `omnijax simulate`) that reproduces one sample exactly."""
    d = copy.deepcopy(resolved)
    for j, s in enumerate(space.sampled):
        value = int(x[j]) if s.kind == "integers" else float(x[j])
        if s.index is None:
            d[s.section][s.key] = value
        else:
            d[s.section][s.key][s.index] = value
    if space.noise_terms:
        d["disturbance"]["noise_seed"] = int(noise_seed)
    if "sensing" in d:
        d["sensing"]["seed"] = int(noise_seed)
    return d
