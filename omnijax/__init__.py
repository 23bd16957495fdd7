"""omnijax: a differentiable JAX simulator of the BLF-controlled omnidirectional robot of
Zheng & Jia (2017), for Monte Carlo evaluation and gradient-based gain tuning.

The model library, one concept per module: `robot` (eqs. 1-4), `reference`, `disturbance`,
`barrier` (the BLFs' widths and guarded terms), `controller` (10, 12), `integrators`, `constraints`
(full-state bounds, signed margins), `scenario` (what the world chooses), `sensing` (measurement
noise, encoders and input delay of the sampled controller), `settings` (static `SimSettings`),
`records` (what a rollout records, violations as data), `fusion` (how XLA's CPU backend fuses the
step), `scan` (the time loop's checkpointed scan), `sampled` (the sampled-data loop), `rollout`
(`simulate`), `vec3` and `trig` (the time loop's layout and sin/cos), `schema`
(field parsers and `ConfigError`) and `config` (the TOML schema of a simulation, validation).
It imports no optax, plotting or file output; the application layer (`tuning`) builds on it.
"""

from omnijax.barrier import Barrier
from omnijax.config import SimConfig, from_dict, load, validate
from omnijax.constraints import FAMILIES, Families, StateBounds
from omnijax.controller import Controller, Gains
from omnijax.disturbance import Disturbance, band_limited_noise
from omnijax.records import Summary, Trajectory
from omnijax.reference import Circle, Custom, FigureEight, SetPoint
from omnijax.robot import RobotParams, coefficients
from omnijax.rollout import as_arrays, simulate
from omnijax.scenario import InitialState, Scenario
from omnijax.schema import ConfigError
from omnijax.sensing import Measured, Sensing
from omnijax.settings import SimSettings
from omnijax.vec3 import Vec3

__version__ = "0.1.0"

__all__ = [
    "FAMILIES",
    "Barrier",
    "Circle",
    "ConfigError",
    "Controller",
    "Custom",
    "Disturbance",
    "Families",
    "FigureEight",
    "Gains",
    "InitialState",
    "Measured",
    "RobotParams",
    "Scenario",
    "Sensing",
    "SetPoint",
    "SimConfig",
    "SimSettings",
    "StateBounds",
    "Summary",
    "Trajectory",
    "Vec3",
    "as_arrays",
    "band_limited_noise",
    "coefficients",
    "from_dict",
    "load",
    "simulate",
    "validate",
]
