"""Tuning under sensing: the tuner takes a config with `[sensing]` and tunes the gains of the robot as it
will run (the gradients through noise and delay are checked in tests/test_sensing.py and
tests/test_chance.py; a whole run under a sensing distribution, as `omnijax tune` runs it, is the
study's robot part, tests/test_study.py)."""

import numpy as np

from tuning.tune import tuner as T

SENSED = {
    "initial": {"pose": [{"uniform": [-0.5, -0.3]}, 0.1, 0.3]},
    "sim": {"T": 2.0, "mode": "sampled", "control_period": 0.02, "integrator": "euler"},
    "sensing": {"pose_noise_std": [0.01, 0.01, 0.02], "twist_noise_std": [0.02, 0.02, 0.02], "delay_periods": 1},
    "sampling": {"n": 10},
    "cost": {"tracking": 1.0, "barrier": 0.01, "effort": 1e-3},
    "tune": {"params": ["kb", "eps"], "tie_axes": True, "batch": 4, "n_train": 4, "n_train_max": 4, "n_val": 4,
             "budget": 60, "validations": 2, "n_test": 40},
}  # fmt: skip


def test_the_tuners_rollouts_carry_the_sensors():
    """What the tuner differentiates is the sensed loop: its problem's scenario has the sensors and its
    rollouts' settings the delay queue (nothing of [sensing] is dropped on the way)."""
    tuner = T.Tuner.from_dict(SENSED)
    sensing = tuner.problem.scenario.sensing
    assert sensing is not None and float(sensing.delay_periods) == 1.0
    np.testing.assert_array_equal(np.asarray(sensing.pose_noise_std), SENSED["sensing"]["pose_noise_std"])
    assert sensing.encoder_counts is None  # not given: no encoder
    assert tuner.objective.settings.max_delay_periods == 1 and tuner.objective.settings.mode == "sampled"
