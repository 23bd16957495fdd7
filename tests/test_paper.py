"""The paper's own claims on its Sect. 4 scenario (its figures: part 1 of `omnijax study`, tests/test_study.py)."""

from pathlib import Path

import numpy as np

from omnijax import config as C

ROOT = Path(__file__).resolve().parents[1]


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
    assert 1.0 < np.abs(np.asarray(traj.tau)).max() < 10.0  # "a few N m"
