"""What `python -m benchmarks` measures (`BenchSettings`), its range check, and the configs it runs on.

The Monte Carlo and tuning configs are files given with --mc-config / --tune-config, or (None, the
default) the built-in study's (`tuning.study.config.DEFAULT`); the sections override their horizon,
step and batch (`mc_tables`, `tune_tables`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import omnijax

SECTIONS = ("forward", "baselines", "gradient", "recompiles", "scaling", "levers", "mc", "processes", "cache")
# Sections run only when asked for (--sections): the diffrax section needs the optional extra and
# took about 3.5 min at the default sizes (N = 4096 x 45 s, gradient 256 x 45 s) on the 2-core
# machine (docs/performance.md).
OPTIONAL_SECTIONS = ("diffrax",)


@dataclasses.dataclass(frozen=True)
class BenchSettings:
    """What `run` measures. Sizes are numbers of scenarios; T, grad_T horizons [s]; dt [s];
    mc_config, tune_config: TOML files (None: the built-in study's configs)."""

    sizes: tuple = (1, 256, 4096, 65536)
    T: float = 45.0
    dt: float = 0.01
    dtypes: tuple = ("float32", "float64")
    modes: tuple = ("continuous", "sampled")
    control_period: float = 0.02  # the sampled mode's controller period [s] (50 Hz)
    repeats: int = 3
    baseline_n: int = 4096  # N of the NumPy baseline and of the 1-vs-all-devices rows
    ivp_scenarios: int = 4  # scenarios solved one at a time by solve_ivp / python-control
    grad_batch: int = 256
    grad_T: float = 45.0
    scaling_n: int = 1024
    scaling_T: tuple = (0.25, 0.5, 1.0)  # fractions of T
    mc_sizes: tuple = (10_000,)
    mc_chunk: int = 4096  # 0: the largest chunk that fits a device's memory (`tuning.mc.memory`)
    process_n: int = 32_768  # N of the processes section (1 process x all devices against 1 per core)
    mc_config: str | None = None
    tune_config: str | None = None
    seed: int = 0
    sections: tuple = SECTIONS

    @classmethod
    def quick(cls, **overrides) -> BenchSettings:
        """Tiny sizes and a short horizon: every section runs, in a few minutes on 2 cores."""
        q: dict[str, Any] = dict(
            sizes=(8, 64),
            T=0.5,
            repeats=2,
            baseline_n=64,
            ivp_scenarios=2,
            grad_batch=8,
            grad_T=0.5,
            scaling_n=16,
            mc_sizes=(64,),
            mc_chunk=64,
            process_n=256,
        )
        q.update(overrides)
        return cls(**q)


def gpu(**overrides) -> BenchSettings:
    """What `experiments/gpu_bench.sh` runs on a machine with a GPU, in under 5 minutes: the forward
    rows in float32, sampled mode, up to N = 10^6; one gradient row; `omnijax mc` at N = 10^6 in the
    largest chunk that fits the device's memory."""
    g: dict[str, Any] = dict(
        sizes=(4096, 65536, 1_000_000),
        dtypes=("float32",),
        modes=("sampled",),
        mc_sizes=(1_000_000,),
        mc_chunk=0,
        sections=("forward", "gradient", "mc"),
    )
    g.update(overrides)
    return BenchSettings(**g)


def mc_chunk(bs: BenchSettings, d: dict, n: int) -> int:
    """The chunk of an mc run of n samples of the config `d`: `mc_chunk`, or (0) the largest that
    fits a device's memory; never more than n."""
    if bs.mc_chunk:
        return min(bs.mc_chunk, n)
    from tuning import mc
    from tuning.mc import memory

    config = mc.from_dict(d, n=n)
    return min(n, memory.largest_rows(memory.sample_bytes(config.cfg.settings, **memory.sizes(config))))


def sim_settings(bs: BenchSettings, dtype: str, mode: str, T: float | None = None, **kw) -> omnijax.SimSettings:
    """The rollout settings of a forward row: the bench's T (or `T`) and dt, `dtype`, `mode` (the
    sampled mode at `control_period`), and any other SimSettings field in kw."""
    period = bs.control_period if mode == "sampled" else None
    return omnijax.SimSettings(
        T=bs.T if T is None else T, dt=bs.dt, dtype=dtype, mode=mode, control_period=period, **kw
    )


def _study():
    from tuning.study import config as study_config

    return study_config.from_dict(study_config.DEFAULT)


def _tables(path: str | None, default: str) -> dict:
    """The tables of the TOML file `path`, or the built-in study's `default` tables."""
    from omnijax import config as _config

    return _config.read_toml(path) if path is not None else getattr(_study(), default)


def mc_tables(bs: BenchSettings) -> dict:
    """The Monte Carlo config of the mc section: `mc_config` (or the study's) over the bench's T and dt."""
    d = _tables(bs.mc_config, "mc_tables")
    d.setdefault("sim", {}).update(T=bs.T, dt=bs.dt)
    return d


def tune_tables(bs: BenchSettings) -> dict:
    """The tuning config of the gradient section and the levers: `tune_config` (or the study's) on
    `grad_batch` scenarios over `grad_T`, float32."""
    d = _tables(bs.tune_config, "tune_tables")
    d.setdefault("sim", {}).update(T=bs.grad_T, dt=bs.dt, dtype="float32")
    d.setdefault("tune", {})["batch"] = bs.grad_batch
    return d


def check(bs: BenchSettings) -> None:
    """Raise ConfigError naming the option if a setting is out of range, or if a config the chosen
    sections run on is not valid (before anything runs)."""
    from omnijax.config import ConfigError

    unknown = set(bs.sections) - set(SECTIONS + OPTIONAL_SECTIONS)
    if unknown:
        raise ConfigError(f"bench sections {sorted(unknown)} unknown: choose from {SECTIONS + OPTIONAL_SECTIONS}")
    if bs.mc_chunk < 0:
        raise ConfigError(f"bench mc_chunk = {bs.mc_chunk!r} must be >= 0 (0: the largest that fits)")
    for name in ("repeats", "baseline_n", "ivp_scenarios", "grad_batch", "scaling_n", "process_n"):
        if getattr(bs, name) < 1:
            raise ConfigError(f"bench {name} = {getattr(bs, name)!r} must be >= 1")
    if not bs.sizes or min(bs.sizes) < 1:
        raise ConfigError(f"bench sizes = {bs.sizes!r} must be integers >= 1")
    if bs.mc_sizes and min(bs.mc_sizes) < 1:
        raise ConfigError(f"bench mc_sizes = {bs.mc_sizes!r} must be integers >= 1")
    if bs.ivp_scenarios > bs.baseline_n:
        raise ConfigError(f"bench ivp_scenarios = {bs.ivp_scenarios} must be <= baseline_n = {bs.baseline_n}")
    for name in ("T", "grad_T"):
        v = getattr(bs, name)
        if not (v > 0 and math.isclose(round(v / bs.control_period) * bs.control_period, v, rel_tol=1e-9)):
            raise ConfigError(
                f"bench {name} = {v!r} must be a positive multiple of the control period {bs.control_period}"
            )
    _check_configs(bs)


def _check_configs(bs: BenchSettings) -> None:
    """Parse the configs of the sections that will run (parsing traces nothing)."""
    on = set(bs.sections)
    if ("mc" in on and bs.mc_sizes) or on & {"processes", "cache"}:
        from tuning import mc

        mc.from_dict(mc_tables(bs))
    if on & {"gradient", "levers", "cache"}:
        from tuning.tune.tuner import Tuner

        Tuner.from_dict(tune_tables(bs))
