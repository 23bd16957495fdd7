"""A Monte Carlo config: a simulation config with distributions, plus `[sampling]` and `[rare]`.

    mc = load("experiments/configs/mc_paper.toml", n=10000)

Every number of `[initial]`, `[disturbance]` and `[plant]` may be a distribution (see
`tuning.mc.scenarios`); `[sampling]` says how many samples, from which seed, in which chunks, and
at which confidence the statistics are given; `[rare]` turns on the importance sampler.
"""

from __future__ import annotations

import copy
import dataclasses

from omnijax import config as _config
from omnijax import schema
from omnijax.schema import ConfigError, field
from tuning.mc import scenarios as _scenarios

__all__ = ["MonteCarlo", "Rare", "Sampling", "from_dict", "load"]


@dataclasses.dataclass(frozen=True)
class Sampling:
    """The `[sampling]` table: n samples from `seed`, evaluated `chunk_size` at a time; the first
    `trajectories` samples are also kept as full trajectories; intervals at `confidence`; the
    certificate asks whether P(violation) <= certify_eps at confidence 1 - certify_beta."""

    n: int = field(1000, schema.Integer(lo=1, hi=schema.MAX_SAMPLES))
    seed: int = field(0, schema.SEED)
    chunk_size: int = field(1024, schema.Integer(lo=1, hi=schema.MAX_SAMPLES))
    trajectories: int = field(64, schema.Integer(lo=0, hi=schema.MAX_SAMPLES))
    confidence: float = field(0.95, schema.UnitInterval())
    certify_eps: float = field(1e-2, schema.UnitInterval())
    certify_beta: float = field(1e-3, schema.UnitInterval())


@dataclasses.dataclass(frozen=True)
class Rare:
    """The `[rare]` table: cross-entropy importance sampling after the plain run (`tuning.mc.rare`)."""

    enabled: bool = field(False, schema.Boolean())
    n_per_level: int = field(1000, schema.Integer(lo=10, hi=schema.MAX_SAMPLES))
    rho: float = field(0.1, schema.UnitInterval())
    max_levels: int = field(12, schema.Integer(lo=1))
    n_final: int = field(2000, schema.Integer(lo=10, hi=schema.MAX_SAMPLES))
    seed: int = field(1, schema.SEED)


@dataclasses.dataclass(frozen=True)
class MonteCarlo:
    """A parsed Monte Carlo config: the nominal `SimConfig`, the random components, the sampling."""

    cfg: _config.SimConfig
    space: _scenarios.ScenarioSpace
    sampling: Sampling
    raw: dict  # the config as given (distribution tables included), for the manifest
    rare: Rare = Rare()

    def resolved(self) -> dict:
        """The resolved config: defaults filled in, each random component as its distribution."""
        r = copy.deepcopy(self.cfg.resolved)
        for s in self.space.sampled:
            dist = {s.kind: list(s.params)}
            if s.index is None:
                r[s.section][s.key] = dist
            else:
                r[s.section][s.key][s.index] = dist
        r["sampling"] = dataclasses.asdict(self.sampling)
        r["rare"] = dataclasses.asdict(self.rare)
        return r

    def with_controller(self, controller) -> MonteCarlo:
        """The same config with another controller (e.g. tuned gains)."""
        return dataclasses.replace(self, cfg=dataclasses.replace(self.cfg, controller=controller))


def from_dict(d: dict, **overrides) -> MonteCarlo:
    """Parse a Monte Carlo config (a simulate config plus distributions and `[sampling]`);
    overrides (e.g. n=..., None: not given) replace keys of `[sampling]`."""
    if not isinstance(d, dict):
        raise ConfigError(f"a config must be a table of tables, got {type(d).__name__}")
    d = dict(d)
    sampling = schema.parse_into(Sampling, "sampling", d.pop("sampling", {}), overrides)
    rare = schema.parse_into(Rare, "rare", d.pop("rare", {}))
    cfg, space = _scenarios.from_config(d)
    if rare.enabled and space.dim == 0:
        raise ConfigError("rare.enabled = true needs at least one distribution in [initial], [disturbance] or [plant]")
    return MonteCarlo(cfg, space, sampling, d, rare)


def load(path, **overrides) -> MonteCarlo:
    """Read a Monte Carlo TOML config (`from_dict`)."""
    return from_dict(_config.read_toml(path), **overrides)
