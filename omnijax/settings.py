"""Static settings of a rollout (`SimSettings`) and their checks.

Everything here is static under `jit`: changing a setting recompiles, changing any array does not.
`check_settings` runs when a `SimSettings` is built, so a bad value is refused with a message naming
the field before anything is traced.
"""

from __future__ import annotations

import dataclasses
import math

from omnijax import controller as _controller
from omnijax import integrators as _integrators
from omnijax import robot as _robot

MODES = ("continuous", "sampled")
DTYPES = ("float64", "float32")
DELAY_STARTS = ("zero", "first_command")

MAX_DELAY_PERIODS = 1000
"""The longest input delay, in control periods (a queue of that many torques is carried)."""

MAX_STEPS = 10**7
"""The most steps T / dt of one rollout: the paper's scenario takes 4,500; a saved trajectory of
10^7 steps already holds about 3 GB."""


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """Static settings of a rollout: changing them recompiles, changing any array does not.

    T: horizon [s]; dt: integration step [s], dividing T; integrator: "rk4" | "euler";
    mode: "continuous" | "sampled"; control_period: the controller's period in sampled mode [s], a
    multiple of dt (None: dt); dtype: "float64" | "float32" (every input is cast to it);
    input_matrix: B's first row, "printed" | "symmetric" (see `omnijax.robot.coefficients`);
    law: "blf" (the paper's) | "quadratic" | "no_adaptation" (ablations, see `omnijax.controller`);
    checkpoint: checkpoint the scan on two levels, about √n segments of √n steps, each segment and
    each step under `jax.checkpoint` (reverse-mode memory O(√n) carries for n steps, not O(n)
    stage intermediates; see `omnijax.rollout.segments`); unroll: `lax.scan` unroll factor; fusion_boundaries: keep
    XLA's CPU backend from fusing a copy of each RK stage into every consumer of its outputs: False
    (the default, for a process that turned on XLA's multi-output fusion as the command line does)
    or True (where it is off; see `omnijax.fusion`; no effect on other backends, no effect on results);
    max_delay_periods: the longest input delay of a `Sensing` a rollout can apply, in control periods (the length of its
    torque queue; sampled mode only; the delay itself, 0 .. this, is traced);
    delay_start: what a delayed loop applies before its first command arrives (at t = d T_c): "zero" torque (the
    queue starts empty) or "first_command" (the queue starts full of the first command, as if it had been known in
    advance);
    predict_periods: the BLF controller's predictor over an input delay, in control periods (0, the default: none;
    at most max_delay_periods): the law runs on the state it predicts for the instant its command will act,
    integrating its nominal model (no disturbance) over that many periods from the measurement, under the commands
    already queued for them (`omnijax.sampled`); sampled mode with a `Sensing` only.
    """

    T: float = 45.0
    dt: float = 0.01
    integrator: str = "rk4"
    mode: str = "continuous"
    control_period: float | None = None
    dtype: str = "float64"
    input_matrix: str = "printed"
    law: str = "blf"
    checkpoint: bool = False
    unroll: int = 1
    fusion_boundaries: bool = False
    max_delay_periods: int = 0
    delay_start: str = "zero"
    predict_periods: int = 0

    def __post_init__(self):
        check_settings(self)

    @property
    def n_steps(self) -> int:
        return round(self.T / self.dt)

    @property
    def substeps(self) -> int:
        """Plant steps per controller period (1 in continuous mode)."""
        if self.mode == "continuous" or self.control_period is None:
            return 1
        return round(self.control_period / self.dt)


def is_multiple(a: float, b: float) -> bool:
    n = round(a / b)
    return n >= 1 and math.isclose(n * b, a, rel_tol=1e-9, abs_tol=0.0)


def check_settings(s: SimSettings) -> None:
    """Raise ValueError naming the field if a static setting is out of range."""
    for name in ("T", "dt"):
        v = getattr(s, name)
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"sim.{name} = {v!r} must be a finite number > 0")
    steps = s.T / s.dt
    if not steps <= MAX_STEPS:  # also catches an overflow to inf (T = 1e308, dt = 1e-308)
        raise ValueError(
            f"sim.T = {s.T!r} and sim.dt = {s.dt!r} give T / dt = {steps:.3g} steps, more than the "
            f"{MAX_STEPS:.0e} a rollout may take: shorten sim.T or lengthen sim.dt"
        )
    if not is_multiple(s.T, s.dt):
        raise ValueError(f"sim.dt = {s.dt!r} must divide sim.T = {s.T!r} into a whole number of steps")
    if s.integrator not in _integrators.INTEGRATORS:
        raise ValueError(f"sim.integrator = {s.integrator!r} must be one of {_integrators.INTEGRATORS}")
    if s.mode not in MODES:
        raise ValueError(f"sim.mode = {s.mode!r} must be one of {MODES}")
    if s.dtype not in DTYPES:
        raise ValueError(f"sim.dtype = {s.dtype!r} must be one of {DTYPES}")
    if s.law not in _controller.LAWS:
        raise ValueError(f"sim.law = {s.law!r} must be one of {_controller.LAWS}")
    if s.input_matrix not in _robot.INPUT_MATRICES:
        raise ValueError(f"robot.input_matrix = {s.input_matrix!r} must be one of {_robot.INPUT_MATRICES}")
    if s.control_period is not None:
        p = s.control_period
        if not isinstance(p, (int, float)) or not math.isfinite(p) or p <= 0:
            raise ValueError(f"sim.control_period = {p!r} must be a finite number > 0")
        if not is_multiple(p, s.dt):
            raise ValueError(f"sim.control_period = {p!r} must be a whole multiple of sim.dt = {s.dt!r}")
        if s.mode == "sampled" and not is_multiple(s.T, p):
            raise ValueError(f"sim.control_period = {p!r} must divide sim.T = {s.T!r}")
    if not isinstance(s.fusion_boundaries, bool):
        raise ValueError(f"sim.fusion_boundaries = {s.fusion_boundaries!r} must be true or false")
    d = s.max_delay_periods
    if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= MAX_DELAY_PERIODS:
        raise ValueError(f"sim.max_delay_periods = {d!r} must be an integer in [0, {MAX_DELAY_PERIODS}]")
    if d > 0 and s.mode != "sampled":
        raise ValueError(
            f"sim.max_delay_periods = {d!r}: an input delay needs sim.mode = 'sampled' (the delay is counted in "
            f"control periods), not {s.mode!r}"
        )
    if s.delay_start not in DELAY_STARTS:
        raise ValueError(f"sensing.delay_start = {s.delay_start!r} must be one of {DELAY_STARTS}")
    h = s.predict_periods
    if isinstance(h, bool) or not isinstance(h, int) or not 0 <= h <= d:
        raise ValueError(
            f"sensing.predict_periods = {h!r} must be an integer in [0, sim.max_delay_periods = {d}] (the predictor "
            "integrates over commands already queued)"
        )
    if not isinstance(s.unroll, int) or s.unroll < 1:
        raise ValueError(f"sim.unroll = {s.unroll!r} must be an integer >= 1")
