"""The paper's own claims on its Sect. 4 scenario (its figures: part 1 of `omnijax study`, tests/test_study.py)."""

from pathlib import Path

import numpy as np
import pytest

from omnijax import config as C
from tests import helpers as H

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_paper_scenario_keeps_every_error_inside_its_barrier_and_settles_to_millimetres():
    cfg = C.load(ROOT / "experiments" / "configs" / "paper.toml")
    traj, s = cfg.simulate()
    assert not bool(s.violated)
    z1, z2 = np.abs(np.asarray(traj.z1)), np.abs(np.asarray(traj.z2))
    assert np.all(z1 < np.asarray(cfg.controller.barrier.k1)) and np.all(z2 < np.asarray(cfg.controller.barrier.k2))
    late = z1[np.asarray(traj.t) >= 10.0]
    assert late[:, :2].max() < 0.01  # position errors of millimetres after the transient
    assert late[:, :2].max() > 1e-4  # ... but not zero: the leaky d_hat never cancels d fully
    assert np.asarray(traj.dhat)[-1] < 0.01


@pytest.mark.slow
def test_recorded_torque_is_the_independent_control_law_at_the_recorded_state():
    # At every grid point the torque recorded by the rollout must be eq. (12) of the independent NumPy
    # statement (tests/helpers.py) evaluated at the recorded state and time (no violation here, so no
    # held torque): a wrong sign, a swapped input-matrix row or a torque recorded one step late breaks it.
    cfg = C.load(ROOT / "experiments" / "configs" / "paper.toml")
    traj, s = cfg.simulate()
    f = H.numpy_closed_loop(H.PAPER_ROBOT, H.PAPER_ROBOT, H.PAPER_GAINS, H.PAPER_BARRIER, H.paper_disturbance)
    t = np.asarray(traj.t)
    y = np.concatenate([traj.pose, traj.twist, np.asarray(traj.dhat)[:, None]], axis=1)
    law = [f.control(float(ti), yi) for ti, yi in zip(t, y)]
    tau = np.array([c[0] for c in law])
    assert tau.shape == (4501, 3)
    # float64: the two statements agree to ~3e-14 N m over the 45 s run.
    np.testing.assert_allclose(np.asarray(traj.tau), tau, rtol=0, atol=1e-11)
    np.testing.assert_allclose(np.asarray(traj.z1), [c[2] for c in law], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(traj.z2), [c[3] for c in law], rtol=0, atol=1e-12)
    # The summary's peak torque is the recorded torque's max over the grid, per wheel.
    np.testing.assert_array_equal(np.asarray(s.peak_torque), np.abs(np.asarray(traj.tau)).max(axis=0))
    np.testing.assert_allclose(np.asarray(s.peak_torque), np.abs(tau).max(axis=0), rtol=0, atol=1e-11)
    # "a few N m" in the paper: peaks of 4.52, 6.38 and 6.59 N m here, in the first 0.05 s.
    np.testing.assert_allclose(np.asarray(s.peak_torque), [4.5176, 6.3836, 6.5933], atol=1e-4)
