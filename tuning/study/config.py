"""The study config: the built-in study (`DEFAULT`), its `[study]` table, and the configs of its parts.

A study config is a Monte Carlo config (the scenario distribution, `[sim]`, `[sampling]`), plus the
`[cost]` and `[tune]` tables of `tuning.tune` and a `[study]` table (`StudySettings`). `DEFAULT` is
the built-in one; every study writes its config and its parts' into its folder's `configs/`
(`export_configs`; the built-in study's are committed in `docs/study/configs/`), and its scenario
distribution is `experiments/configs/mc_paper.toml`'s (a test ties the three together).
`scale` multiplies every sample count (not the tuner's steps): 0.01 for a smoke test, 100 for
10^6 Monte Carlo samples on a GPU.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

from omnijax import config as _config
from omnijax import schema
from omnijax.schema import ConfigError, field
from omnijax.settings import MAX_DELAY_PERIODS
from tuning import io
from tuning import mc as _mc
from tuning.tune.tuner import MAX_TEST, Tuner

__all__ = [
    "DEFAULT",
    "LAW_LABELS",
    "PARTS",
    "SENSING_LAWS",
    "Study",
    "StudySettings",
    "export_configs",
    "from_dict",
    "load",
    "part_configs",
]

PARTS = ("paper", "mc", "tune", "sweeps", "baselines", "saturation", "sensing", "laws", "robot")
LAW_LABELS = {
    "blf": "BLF backstepping (paper, eqs. 10, 12)",
    "quadratic": "quadratic-Lyapunov backstepping (no barrier terms)",
    "no_adaptation": "BLF without the adaptive law (d_hat = 0)",
}
_TWO_PI = 2 * math.pi

# The study's scenario distribution is that of experiments/configs/mc_paper.toml: initial pose errors
# filling most of the barrier, disturbances of random bias (|b| <= 0.2), amplitude (<= 0.3), frequency
# (0.01..2 rad/s, log-uniform) and phase -- up to ten times the paper's 0.05 --, the plant +-20 % off the
# controller's model, the controller sampled at 50 Hz with zero-order hold and 4 N m per wheel.
DEFAULT = {
    "initial": {"pose": [{"uniform": [-0.5, 0.5]}, {"uniform": [-0.25, 0.25]}, {"uniform": [0.135, 1.435]}]},
    "disturbance": {
        "bias": [{"uniform": [-0.2, 0.2]}] * 3,
        "amp": [{"uniform": [0.0, 0.3]}] * 3,
        "freq": [{"loguniform": [0.01, 2.0]}] * 3,
        "phase": [{"uniform": [0.0, _TWO_PI]}] * 3,
    },
    "plant": {
        "m": {"uniform": [7.52, 11.28]},
        "Iv": {"uniform": [9.0, 13.5]},
        "Iw": {"uniform": [0.016864, 0.025296]},
        "c": {"loguniform": [1e-6, 1e-4]},
        "k": {"uniform": [0.8, 1.2]},
    },
    "sim": {"T": 45.0, "dt": 0.01, "dtype": "float32", "mode": "sampled", "control_period": 0.02, "torque_max": 4.0},
    "sampling": {
        "seed": 0,
        "chunk_size": 4096,
        "trajectories": 64,
        "confidence": 0.95,
        "certify_eps": 0.01,
        "certify_beta": 0.001,
    },
    "cost": {"tracking": 1.0, "barrier": 0.01, "effort": 0.001, "delta": 0.05},
    # The tuner bounds k_a itself by the largest gains that keep every start of the initial-pose box
    # inside the barriers (tuning.mc.start.ka_limits): no hand-set bound. 4800 training rollouts: the
    # budget of 30 Adam steps of 32 samples at 5 rollouts per value-and-gradient.
    "tune": {
        "params": ["ka", "kb", "eps", "gamma_d"],
        "budget": 4800,
        "batch": 32,
        "n_train": 8,
        "n_train_max": 128,
        "n_val": 128,
        "validations": 10,
        "learning_rate": 0.05,
    },
    "study": {
        "n_mc": 10000,
        "n_test": 4000,
        "n_sweep": 256,
        "n_baseline": 2000,
        "n_saturation": 1000,
        "paper_T": 45.0,
        "settled_after": 10.0,
        "eps": [0.3, 1.0, 3.0, 10.0, 30.0],
        "gamma_d": [0.1, 0.5, 1.0, 4.0, 16.0],
        "gain_scale": [0.25, 0.5, 1.0, 2.0, 4.0],
        "torque_max": [math.inf, 4.0, 2.0, 1.0, 0.75, 0.5, 0.35, 0.25],
        "disturbance_scale": [1.0, 3.0, 6.0],
        "n_sensing": 400,
        "pose_noise_std": [0.0, 0.01, 0.02, 0.05, 0.1, 0.2],
        "delay_periods": [0, 1, 2, 3, 4, 6, 8],
        "encoder_counts": [math.inf, 1024, 256, 64, 32, 16],
        "n_laws": 500,
        "n_laws_train": 32,
        "n_laws_sensing": 100,
        "laws_falsify_starts": 4,
        "laws_falsify_steps": 10,
        "robot_ranges": [2, 4, 6],
        "robot_noise": 0.05,
        "robot_predict": True,
        "n_robot_test": 1000,
        "robot_budget": 12000,
    },
}
SENSING_LAWS = ("blf", "quadratic")  # the sensing part's laws: the paper's and the quadratic baseline


def _grid(positive_inf: bool = False) -> schema.ListOf:
    """A non-empty list of numbers > 0 (inf too, where allowed: no limit)."""
    item = schema.OrInfinity(schema.POSITIVE) if positive_inf else schema.POSITIVE
    return schema.ListOf(item)


@dataclasses.dataclass(frozen=True)
class StudySettings:
    """The `[study]` table. n_*: samples of each part at scale 1 (n_sweep per grid point, n_baseline
    per law and scenario set, n_saturation per limit); paper_T: horizon of the paper's scenario [s];
    settled_after: the time after which the paper's error is "settled" [s]; eps, gamma_d: the grid of
    the first sweep; gain_scale: factors on the paper's k_a (rows) and k_b (columns) of the second;
    torque_max: the per-wheel limits of the saturation part [N m] (inf: none); disturbance_scale:
    the factors on every disturbance bias and amplitude range at which the baselines are compared
    (1: the distribution itself); n_sensing: samples per point of the sensing part's grids, each of
    which varies one sensor with the others exact: pose_noise_std [m, m, rad] (one std for x, y
    and theta), delay_periods [control periods] (the largest sizes the torque queue) and
    encoder_counts [counts per wheel revolution] (inf: no quantisation); n_laws: test samples per
    variant and scenario set of the laws part, n_laws_train its training samples (not scaled: the
    tune part's first), n_laws_sensing per point of its sensing grids, laws_falsify_starts and
    laws_falsify_steps the falsifier's budget per tuned law (0 starts: no falsification);
    robot_ranges: the largest input delay [control periods] of each chance-constrained tuning of the
    robot part (delay uniform on 0 .. D), robot_noise the largest pose-noise std (uniform on
    [0, robot_noise] per component, every range), robot_predict whether the controller predicts
    over the range's largest delay (`[sensing] predict_periods = D`), n_robot_test the fresh samples
    of each certificate, robot_budget each tuning's training rollouts (not scaled)."""

    n_mc: int = field(10000, schema.Integer(lo=1))
    n_test: int = field(4000, schema.Integer(lo=1))
    n_sweep: int = field(256, schema.Integer(lo=1))
    n_baseline: int = field(2000, schema.Integer(lo=1))
    n_saturation: int = field(1000, schema.Integer(lo=1))
    paper_T: float = field(45.0, schema.POSITIVE)
    settled_after: float = field(10.0, schema.NONNEGATIVE)
    eps: tuple = field((0.3, 1.0, 3.0, 10.0, 30.0), _grid())
    gamma_d: tuple = field((0.1, 0.5, 1.0, 4.0, 16.0), _grid())
    gain_scale: tuple = field((0.25, 0.5, 1.0, 2.0, 4.0), _grid())
    torque_max: tuple = field((math.inf, 4.0, 2.0, 1.0, 0.75, 0.5, 0.35, 0.25), _grid(positive_inf=True))
    disturbance_scale: tuple = field((1.0, 3.0, 6.0), _grid())
    n_sensing: int = field(400, schema.Integer(lo=1))
    pose_noise_std: tuple = field((0.0, 0.01, 0.02, 0.05, 0.1, 0.2), schema.ListOf(schema.NONNEGATIVE))
    delay_periods: tuple = field((0, 1, 2, 3, 4, 6, 8), schema.ListOf(schema.Integer(lo=0, hi=MAX_DELAY_PERIODS)))
    encoder_counts: tuple = field(
        (math.inf, 1024, 256, 64, 32, 16), schema.ListOf(schema.OrInfinity(schema.Integer(lo=1)))
    )
    n_laws: int = field(500, schema.Integer(lo=1))
    n_laws_train: int = field(32, schema.Integer(lo=1))
    n_laws_sensing: int = field(100, schema.Integer(lo=1))
    laws_falsify_starts: int = field(4, schema.Integer(lo=0))
    laws_falsify_steps: int = field(10, schema.Integer(lo=1))
    robot_ranges: tuple = field((2, 4, 6), schema.ListOf(schema.Integer(lo=0, hi=MAX_DELAY_PERIODS)))
    robot_noise: float = field(0.05, schema.NONNEGATIVE)
    robot_predict: bool = field(True, schema.Boolean())
    n_robot_test: int = field(1000, schema.Integer(lo=1))
    robot_budget: int = field(12000, schema.Integer(lo=1))

    def scaled(self, name: str, scale: float) -> int:
        return max(1, round(getattr(self, name) * scale))


@dataclasses.dataclass(frozen=True)
class Study:
    """A parsed study config: the raw tables, `[study]`, the scale, and the configs of its parts."""

    raw: dict
    settings: StudySettings
    scale: float

    @property
    def mc_tables(self) -> dict:
        """The Monte Carlo config of the paper's gains (`omnijax mc`), at this scale."""
        d = {k: copy.deepcopy(v) for k, v in self.raw.items() if k not in ("study", "tune", "cost")}
        d.setdefault("sampling", {})["n"] = self.settings.scaled("n_mc", self.scale)
        return d

    @property
    def tune_tables(self) -> dict:
        """The tuning config (`omnijax tune`), its test set at this scale."""
        d = {k: copy.deepcopy(v) for k, v in self.raw.items() if k != "study"}
        d.setdefault("tune", {})["n_test"] = self.settings.scaled("n_test", self.scale)
        return d

    def law_tables(self, law: str, factor: float = 1.0) -> dict:
        """The Monte Carlo config of one control law (`sim.law`), every disturbance bias and amplitude
        range multiplied by `factor`."""
        d = self.mc_tables
        d["sim"] = {**d.get("sim", {}), "law": law}
        d["sampling"]["n"] = self.settings.scaled("n_baseline", self.scale)
        if factor != 1.0:
            f = factor
            dist = d.setdefault("disturbance", {})
            for key in ("bias", "amp"):
                if key in dist:
                    dist[key] = _scale_ranges(dist[key], f)
        return d

    def sensing_tables(self, law: str) -> dict:
        """The Monte Carlo config of the sensing part for one law: the distribution with `[sensing]`
        at the delay grid's largest delay, which sizes the torque queue (`SimSettings.
        max_delay_periods`); each grid point replaces every sensing value (`Evaluator.summaries_for`)."""
        d = self.mc_tables
        d["sim"] = {**d.get("sim", {}), "law": law}
        d["sensing"] = {"delay_periods": max(self.settings.delay_periods)}
        d["sampling"]["n"] = self.settings.scaled("n_sensing", self.scale)
        return d

    def robot_tables(self, d_max: int) -> dict:
        """The tuning config of the robot part for one delay range (`omnijax tune`): the tune part's
        problem with the delay uniform on 0 .. d_max and the pose noise's std on [0, robot_noise]
        per component, the predictor over d_max periods (robot_predict), and the chance constraint
        P(any constraint violated) <= sampling.certify_eps at confidence 1 - sampling.certify_beta
        with a margin target of 0 (the constraint's own boundary), certified on n_robot_test fresh
        samples (at this scale), robot_budget training rollouts."""
        s = self.settings
        d = self.tune_tables
        sensing: dict = {"delay_periods": {"integers": [0, d_max]} if d_max > 0 else 0}
        if s.robot_predict and d_max > 0:
            sensing["predict_periods"] = d_max
        if s.robot_noise > 0:
            sensing["pose_noise_std"] = [{"uniform": [0.0, s.robot_noise]}] * 3
        d["sensing"] = sensing
        sampling = schema.parse_into(_mc.Sampling, "sampling", d.get("sampling", {}))
        d["tune"].update(
            max_violation=sampling.certify_eps,
            confidence=1 - sampling.certify_beta,
            margin_target=0.0,
            budget=s.robot_budget,
            n_test=s.scaled("n_robot_test", self.scale),
        )
        return d

    def fingerprint_config(self) -> dict:
        """What a study folder's results depend on (`tuning.runs.claim`)."""
        return {"raw": self.raw, "scale": self.scale}


def _scale_ranges(value, f):
    """A number, a distribution table or a list of them with every parameter multiplied by f (for
    uniform, loguniform, normal and truncnormal alike this scales the random variable by f)."""
    if isinstance(value, list):
        return [_scale_ranges(v, f) for v in value]
    if isinstance(value, dict):
        return {kind: [p * f for p in params] for kind, params in value.items()}
    return value * f


def from_dict(d: dict, scale: float = 1.0) -> Study:
    """Parse and check a study config; every part's config is built (and so validated) here, before
    anything is traced."""
    if not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
        raise ConfigError(f"--scale = {scale!r} must be a finite number > 0")
    if not isinstance(d, dict):
        raise ConfigError(f"a config must be a table of tables, got {type(d).__name__}")
    d = copy.deepcopy(dict(d))
    settings = schema.parse_into(StudySettings, "study", d.get("study", {}))
    for name in ("n_mc", "n_test", "n_sweep", "n_baseline", "n_saturation", "n_sensing", "n_robot_test"):
        limit = MAX_TEST if name in ("n_test", "n_robot_test") else schema.MAX_SAMPLES
        if settings.scaled(name, scale) > limit:  # named here, not as the part's derived sampling.n
            raise ConfigError(
                f"--scale = {scale!r} gives study.{name} x scale = {settings.scaled(name, scale)} samples, more "
                f"than the {limit} that sample indices allow: lower --scale or study.{name}"
            )
    study = Study(d, settings, float(scale))
    _mc.from_dict(study.mc_tables)
    Tuner.from_dict(study.tune_tables)
    for law in LAW_LABELS:
        for f in settings.disturbance_scale:
            _mc.from_dict(study.law_tables(law, f))
    for law in SENSING_LAWS:
        _mc.from_dict(study.sensing_tables(law))
    _check_robot(settings)
    for d_max in settings.robot_ranges:
        Tuner.from_dict(study.robot_tables(d_max))
    return study


def _check_robot(s: StudySettings) -> None:
    """The robot part's ranges are distinct, and its front needs the point with exact sensors."""
    if len(set(s.robot_ranges)) != len(s.robot_ranges):
        raise ConfigError(f"study.robot_ranges = {list(s.robot_ranges)} must not repeat a range")
    if 0 not in s.delay_periods or 0 not in s.pose_noise_std:
        raise ConfigError(
            f"study.delay_periods = {list(s.delay_periods)} and study.pose_noise_std = {list(s.pose_noise_std)} "
            "must both hold 0: the robot part's front reads each gain set's tracking with exact sensors"
        )


def load(path, scale: float = 1.0) -> Study:
    return from_dict(_config.read_toml(path), scale)


HEADER = """The built-in study of `omnijax study` (tuning.study.config.DEFAULT), as the study writes it
into the configs/ of its folder (and `omnijax study --export-configs DIR` into DIR)
Run: omnijax study --config FILE [--scale S] [--only PART ...]"""
PART_HEADERS = {
    "paper": "Part 1 of the study: the paper's Sect. 4 scenario. Run: omnijax simulate --config FILE",
    "mc": "Part 2 of the study: Monte Carlo of the paper's gains. Run: omnijax mc --config FILE [--n N]",
    "tune": "Part 3 of the study: tuning and test-set certification. Run: omnijax tune --config FILE",
    "law": "Part 5 of the study: {label}, disturbance ranges x the factor in the\n"
    "file name. Run: omnijax mc --config FILE [--n N]",
    "sensing": "Part 7 of the study: sensing, {label}.\n"
    "This is the grid point of the largest input delay, which sizes the torque queue; another point:\n"
    "change [sensing] pose_noise_std, encoder_counts or delay_periods (at most this one).\n"
    "Run: omnijax mc --config FILE [--n N]",
    "robot": "Part 9 of the study: tuned for the robot as it runs, input delay 0 .. {d} control periods,\n"
    "chance-constrained and certified on fresh samples of the same distribution.\n"
    "Run: omnijax tune --config FILE",
}


def part_configs(study: Study) -> dict[str, dict]:
    """Each part as a config the plain commands run: file name -> tables."""
    return {name: tables for name, (tables, _) in _part_configs(study).items()}


def _part_configs(study: Study) -> dict[str, tuple[dict, str]]:
    paper = {"sim": {"T": study.settings.paper_T}}
    out = {
        "study_paper.toml": (paper, PART_HEADERS["paper"]),
        "study_mc.toml": (study.mc_tables, PART_HEADERS["mc"]),
        "study_tune.toml": (study.tune_tables, PART_HEADERS["tune"]),
    }
    for law, label in LAW_LABELS.items():
        for f in study.settings.disturbance_scale:
            out[f"study_{law}_d{f:g}.toml"] = (study.law_tables(law, f), PART_HEADERS["law"].format(label=label))
    for law in SENSING_LAWS:
        header = PART_HEADERS["sensing"].format(label=LAW_LABELS[law])
        out[f"study_sensing_{law}.toml"] = (study.sensing_tables(law), header)
    for d_max in study.settings.robot_ranges:
        out[f"study_robot_D{d_max}.toml"] = (study.robot_tables(d_max), PART_HEADERS["robot"].format(d=d_max))
    return out


def export_configs(study: Study, folder) -> None:
    """Write the study config (`study.toml`) and each part's config, with a header saying how to run
    it, into `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    io.write_toml(folder / "study.toml", study.raw, HEADER)
    for name, (tables, header) in _part_configs(study).items():
        io.write_toml(folder / name, tables, header)
