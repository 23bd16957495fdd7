"""What the world chooses for one rollout: the true plant, the disturbance, the initial state and
the controller's sensors."""

from __future__ import annotations

from typing import NamedTuple

from jax.typing import ArrayLike

from omnijax import robot as _robot
from omnijax.disturbance import Disturbance
from omnijax.sensing import Sensing
from omnijax.vec3 import Vec3Like


class InitialState(NamedTuple):
    """Initial condition (Sect. 4): pose (3,) [m, m, rad], twist (3,) [m/s, m/s, rad/s], d_hat ()."""

    pose: Vec3Like = (-0.5, 0.2, 0.1)
    twist: Vec3Like = (0.0, 0.0, 0.0)
    d_hat: ArrayLike = 0.2


class Scenario(NamedTuple):
    """Everything the world chooses: the true plant, the disturbance, the initial state, and how the
    controller senses and acts (`omnijax.sensing.Sensing`; None: the true state, no delay; sampled
    mode only)."""

    plant: _robot.RobotParams = _robot.RobotParams()
    disturbance: Disturbance = Disturbance()
    initial: InitialState = InitialState()
    sensing: Sensing | None = None
