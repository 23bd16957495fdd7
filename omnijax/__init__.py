"""omnijax: a differentiable JAX simulator of the BLF-controlled omnidirectional robot of
Zheng & Jia (2017), for Monte Carlo evaluation and gradient-based gain tuning."""

from omnijax.constraints import FAMILIES, Families, StateBounds
from omnijax.controller import Barrier, Controller, Gains
from omnijax.disturbance import Disturbance, band_limited_noise
from omnijax.reference import Circle, Custom, FigureEight, SetPoint
from omnijax.robot import RobotParams, coefficients
from omnijax.rollout import InitialState, Scenario, SimSettings, Summary, Trajectory, simulate

__version__ = "0.1.0"

__all__ = [
    "FAMILIES",
    "Barrier",
    "Circle",
    "Controller",
    "Custom",
    "Disturbance",
    "Families",
    "FigureEight",
    "Gains",
    "InitialState",
    "RobotParams",
    "Scenario",
    "SetPoint",
    "SimSettings",
    "StateBounds",
    "Summary",
    "Trajectory",
    "band_limited_noise",
    "coefficients",
    "simulate",
]
