"""omnijax: a differentiable JAX simulator of the BLF-controlled omnidirectional robot of
Zheng & Jia (2017), for Monte Carlo evaluation and gradient-based gain tuning.

The model library, one concept per module. It imports no optax, plotting or file output, and reads
no environment variable; the application layer (`tuning`) builds on it.

Modules:

  robot        the plant, eqs. 1-4 (`RobotParams`, `coefficients`)
  reference    the desired trajectories and their derivatives
  disturbance  the disturbance d(t): bias, sines, step, band-limited noise, piecewise constant
  barrier      the BLFs' widths and guarded terms
  controller   the adaptive backstepping law, eqs. 10 and 12 (`Controller`, `Gains`)
  integrators  RK4 and Euler steps
  constraints  full-state bounds, signed margins (`StateBounds`, `FAMILIES`)
  scenario     what the world chooses (`Scenario`, `InitialState`)
  sensing      measurement noise, encoders and input delay of the sampled controller
  settings     the static `SimSettings`
  records      what a rollout records (`Trajectory`, `Summary`), violations as data
  fusion       how XLA's CPU backend fuses the step: fusion boundaries
  scan         the time loop's checkpointed scan
  sampled      the sampled-data loop
  rollout      `simulate`
  system       the closed-loop system contract (`System`, `Constraint`, `Param`, `check`)
  system_loop  the rollout of any `System` (`simulate`, `SystemTrajectory`, `SystemSummary`)
  robot_system  the paper's robot and BLF law written as a `System`
  classic      a PID and a sliding-mode law on the same robot, through the same contract
  vec3         the time loop's layout (`Vec3`)
  trig         the time loop's sin/cos
  schema       field parsers, `read_toml` and `ConfigError`
  config       the TOML schema of a simulation, validation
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
from omnijax.system import Constraint, Param, System
from omnijax.vec3 import Vec3

__version__ = "0.1.0"

__all__ = [
    "FAMILIES",
    "Barrier",
    "Circle",
    "ConfigError",
    "Constraint",
    "Controller",
    "Custom",
    "Disturbance",
    "Families",
    "FigureEight",
    "Gains",
    "InitialState",
    "Measured",
    "Param",
    "RobotParams",
    "Scenario",
    "Sensing",
    "SetPoint",
    "SimConfig",
    "SimSettings",
    "StateBounds",
    "Summary",
    "System",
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
