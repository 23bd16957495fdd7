"""Tuning under sensing: `omnijax tune` takes a config with `[sensing]` and tunes the gains of the robot
as it will run (the gradients through noise and delay are checked in tests/test_sensing.py)."""

import numpy as np
import pytest

from tuning import cli, io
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


@pytest.mark.slow  # a tuning run, about 20 s
def test_omnijax_tune_runs_a_config_with_sensing(tmp_path):
    cfg = tmp_path / "sensed.toml"
    io.write_toml(cfg, SENSED)
    out = tmp_path / "out"
    assert cli.main(["tune", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    result = io.read_json(out / "summary.json")
    manifest = io.read_json(out / "manifest.json")
    assert manifest["config"]["sensing"]["delay_periods"] == 1  # the run saw the sensors it was given
    gains = result["best_gains"]
    assert result["finished"] and result["rollouts"] <= SENSED["tune"]["budget"]
    assert np.isfinite(gains["kb1"]) and gains["kb1"] == gains["kb3"]  # tie_axes
    assert result["best_validation_cost"] <= result["initial_validation_cost"]
    assert (out / "gains.toml").exists() and result["test"]["tuned"]["n"] == SENSED["tune"]["n_test"]
