"""The batch of scenarios every implementation of the benchmarks rolls out, and omnijax's side of it.

The scenarios (`draw_batch`) are the paper's robot (continuous mode, figure-eight reference, BLF
controller (10), (12), plant = the nominal model) with a per-sample initial pose and disturbance
bias + amp cos(freq t + phase). They are drawn to stay inside the barriers, so that the NumPy loop
(`benchmarks.numpy_loop`), which does not implement omnijax's violation freezing or non-finite
refusal, is the same computation. The full-state families (pose, twist) are unbounded (margins
identically 1) and are not tracked here.

For omnijax the batch is `jax_inputs` (`omnijax.as_arrays` of the defaults, the drawn leaves batched
along `SCENARIO_AXES`, everything else shared) rolled out by `batched_simulate`, jit(vmap(simulate)).
The draws are NumPy's generator, not `tuning.mc.scenarios`' (a Monte Carlo sample's u from its
index by jax.random): the NumPy and scipy baselines roll out the same scenarios from the same seed.
"""

from __future__ import annotations

import math

import jax
import numpy as np

import omnijax


def draw_batch(n: int, seed: int) -> dict:
    """Per-sample draws (float64, shape (n, 3)): initial poses around the paper's (-0.5, 0.2, 0.1)
    and disturbance parameters. The perturbations keep every initial error inside the barriers
    (worst initial margin of the paper's pose is 0.14; +-0.05 leaves >= 0.07)."""
    rng = np.random.default_rng(seed)
    pose = np.array([-0.5, 0.2, 0.1]) + rng.uniform(-0.05, 0.05, (n, 3))
    return dict(
        pose=pose,
        bias=rng.uniform(-0.02, 0.02, (n, 3)),  # [m/s^2, m/s^2, rad/s^2]
        amp=rng.uniform(0.0, 0.2, (n, 3)),  # same units
        freq=rng.uniform(0.02, 1.0, (n, 3)),  # [rad/s]; the paper's is 0.02
        phase=rng.uniform(0.0, 2.0 * math.pi, (n, 3)),  # [rad]
    )


def size(batch: dict) -> int:
    """The number of scenarios of a batch."""
    return len(batch["pose"])


def sub_batch(batch: dict, idx) -> dict:
    """The scenarios `idx` (a slice or index array) of a batch."""
    return {k: v[idx] for k, v in batch.items()}


# The ignores: an in_axes prefix tree has the scenario's structure with an axis or None for its
# leaves, which the fields' annotations (parameter values) cannot express.
SCENARIO_AXES = omnijax.Scenario(
    plant=None,  # type: ignore[arg-type]
    disturbance=omnijax.Disturbance(0, 0, 0, 0, None, None, None, None, None, None, None),  # type: ignore[arg-type]
    initial=omnijax.InitialState(pose=0, twist=None, d_hat=None),  # type: ignore[arg-type]
)  # vmap in_axes of `jax_inputs`' scenario: only the drawn leaves are batched


def jax_inputs(batch: dict, dtype):
    """(controller, scenario, reference, bounds) of the batch for omnijax, as arrays of dtype
    (`omnijax.as_arrays`: one array per field, so that vmap sees one leaf per field).

    Batched leaves (initial pose, disturbance bias/amp/freq/phase) carry a leading axis of size N
    (vmap in_axes `SCENARIO_AXES`); everything else is unbatched and stays so inside the rollout.
    """
    scenario = omnijax.as_arrays(omnijax.Scenario(), dtype)
    scenario = scenario._replace(
        disturbance=scenario.disturbance._replace(
            **{k: batch[k].astype(dtype) for k in ("bias", "amp", "freq", "phase")}
        ),
        initial=scenario.initial._replace(pose=batch["pose"].astype(dtype)),
    )
    controller, reference, bounds = (
        omnijax.as_arrays(x, dtype) for x in (omnijax.Controller(), omnijax.FigureEight(), omnijax.StateBounds())
    )
    return controller, scenario, reference, bounds


def batched_simulate(settings: omnijax.SimSettings, save_trajectory: bool = False):
    """jit(vmap(simulate)) over the scenario (`SCENARIO_AXES`); controller, reference and bounds
    are shared by the batch."""

    def one(controller, scenario, reference, bounds):
        return omnijax.simulate(controller, scenario, reference, bounds, settings, save_trajectory)

    return jax.jit(jax.vmap(one, in_axes=(None, SCENARIO_AXES, None, None)))


def row_head(implementation: str, dtype: str, n: int, T: float, n_steps: int, mode: str = "continuous") -> dict:
    """The keys every forward and baseline row begins with (one device)."""
    return dict(implementation=implementation, dtype=dtype, mode=mode, n=n, T=T, n_steps=n_steps, devices=1)


def final_state(traj) -> np.ndarray:
    """The final state (7, n) of a batched `Trajectory`, in `numpy_loop`'s row order."""
    return np.concatenate(
        [np.asarray(traj.pose[:, -1]), np.asarray(traj.twist[:, -1]), np.asarray(traj.dhat[:, -1, None])], axis=1
    ).T.astype(np.float64)
