"""Tuning under sensing: `omnijax tune` takes a config with `[sensing]`, and its gradients see the
measured signals (noise, encoders, delay) of each training sample."""

import jax.numpy as jnp
import numpy as np
import pytest

from tuning import cli, io
from tuning.tune import tuner as T

SENSED = {
    "initial": {"pose": [{"uniform": [-0.5, -0.3]}, 0.1, 0.3]},
    "sim": {"T": 2.0, "mode": "sampled", "control_period": 0.02},
    "sensing": {"pose_noise_std": [0.01, 0.01, 0.02], "twist_noise_std": [0.02, 0.02, 0.02], "delay_periods": 1},
    "sampling": {"n": 10},
    "cost": {"tracking": 1.0, "barrier": 0.01, "effort": 1e-3},
    "tune": {"params": ["kb", "eps"], "tie_axes": True, "batch": 4, "n_train": 4, "n_train_max": 4, "n_val": 4,
             "budget": 60, "validations": 2, "n_test": 40},
}  # fmt: skip


def _without_sensing(d: dict) -> dict:
    return {k: v for k, v in d.items() if k != "sensing"}


@pytest.mark.slow  # three reverse- and forward-mode compilations, about 35 s
def test_the_tuning_gradient_sees_the_noise_and_agrees_in_both_modes():
    """The objective and its gradient move when the sensors do (the noise is in the loop, not beside
    it), and reverse mode equals forward mode with the noise of each sample fixed by its index."""
    idx = np.arange(4, dtype=np.int32)
    sensed, clean = T.Tuner.from_dict(SENSED), T.Tuner.from_dict(_without_sensing(SENSED))
    theta = jnp.asarray(sensed.theta0())
    v_s, _, g_rev = sensed.value_and_grad(theta, idx, "reverse")
    _, _, g_fwd = sensed.value_and_grad(theta, idx, "forward")
    v_c, _, g_c = clean.value_and_grad(theta, idx, "reverse")
    assert np.isfinite(float(v_s)) and np.all(np.isfinite(np.asarray(g_rev)))
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-9, atol=1e-12)
    assert float(v_s) != float(v_c) and not np.allclose(g_rev, g_c, rtol=1e-3)
    # The same samples give the same realisation: the objective is a function of theta alone.
    assert float(sensed.value_and_grad(theta, idx, "reverse")[0]) == float(v_s)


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
