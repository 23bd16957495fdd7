"""One sample of a scenario distribution: the pure function that Monte Carlo, tuning and
falsification all evaluate.

    problem = Problem.of(cfg)                       # the traced inputs every sample shares
    u, noise_seed = draw(seed, index, space.dim, dtype)
    traj, summary = rollout(problem, space, settings, values(space, u), noise_seed)

`rollout` takes everything as an argument -- the controller, the nominal scenario, the reference
and the bounds as a `Problem` pytree (traced: a gain sweep or a gradient changes no compiled code),
the `ScenarioSpace`, `SimSettings` and running cost as static arguments -- so a jitted caller
captures no configuration in a closure, and an argument sent to the devices is the one used.
Callers vmap it once at the outside (`tuning.mc.evaluator`, `tuning.tune.tuner`,
`tuning.falsify.search`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

import omnijax
from omnijax.config import SimConfig
from omnijax.constraints import StateBounds
from omnijax.controller import Controller
from omnijax.scenario import Scenario
from omnijax.sensing import Sensing
from omnijax.settings import SimSettings
from tuning.mc import scenarios as _scenarios
from tuning.mc.scenarios import ScenarioSpace, draw_u, values

__all__ = ["Problem", "draw", "rollout", "values"]

draw = draw_u


class Problem(NamedTuple):
    """The traced inputs every sample of a run shares, arrays of the run's dtype.

    controller: the gains, barrier, torque limit and nominal model; scenario: the nominal scenario
    (every random component at its centre); reference; bounds: the full-state constraints.
    """

    controller: Controller
    scenario: Scenario
    reference: Any
    bounds: StateBounds

    @classmethod
    def of(cls, cfg: SimConfig, controller: Controller | None = None) -> Problem:
        """The problem of a config (its controller, or `controller`), as arrays of its dtype."""
        dtype = jnp.dtype(cfg.settings.dtype)
        c = cfg.controller if controller is None else controller
        parts = (c, cfg.scenario, cfg.reference, cfg.bounds)
        return cls(*(omnijax.as_arrays(x, dtype) for x in parts))


def scenario(problem: Problem, space: ScenarioSpace, x, noise_seed, pwc=None, pwc_interval=None) -> Scenario:
    """The scenario of one sample: the random components x (dim,), the noise realisation of
    `noise_seed`, and (pwc (3, M) with M > 0) a piecewise-constant waveform of `pwc_interval` [s]
    steps in place of the config's own."""
    sc = _scenarios.scenario_of(space, problem.scenario, x, noise_seed)
    if pwc is not None and pwc.shape[-1]:
        dist = sc.disturbance._replace(pwc=pwc, pwc_interval=jnp.asarray(pwc_interval, pwc.dtype))
        sc = sc._replace(disturbance=dist)
    return sc


def rollout(
    problem: Problem,
    space: ScenarioSpace,
    settings: SimSettings,
    x,
    noise_seed,
    *,
    controller: Controller | None = None,
    sensing: Sensing | None = None,
    pwc=None,
    pwc_interval=None,
    running_cost=None,
    save: bool = False,
):
    """`omnijax.simulate` of one sample: (trajectory or None, `Summary`).

    x (dim,): the sample's random components; noise_seed (): its noise realisation; controller:
    another controller than the problem's (the tuner's gains, a sweep's point); sensing: other
    sensors than the problem's (a sensing sweep's point; its seed is replaced by the sample's, as the
    config's is); pwc, pwc_interval: see `scenario`; running_cost: integrated into `Summary.cost`
    (static); save: keep the trajectory.
    """
    c = problem.controller if controller is None else controller
    sc = scenario(problem, space, x, noise_seed, pwc, pwc_interval)
    if sensing is not None:
        sc = sc._replace(sensing=_scenarios.with_seed(sensing, noise_seed))
    return omnijax.simulate(c, sc, problem.reference, problem.bounds, settings, save, running_cost)
