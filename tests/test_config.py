"""Configs: paper defaults, TOML loading, and a clear error naming the field for every bad input."""

import math
import tomllib

import numpy as np
import pytest

import omnijax as oj
from omnijax import config as C


def test_empty_config_is_the_papers_scenario():
    cfg = C.from_dict({})
    assert cfg.controller.gains == oj.Gains(ka=[1.5] * 3, kb=[2.0] * 3, eps=3.0, gamma_d=4.0)
    assert cfg.controller.barrier == oj.Barrier(k1=[0.6, 0.3, 0.8], k2=[1.2] * 3)
    assert cfg.scenario.initial == oj.InitialState([-0.5, 0.2, 0.1], [0.0] * 3, 0.2)
    assert cfg.scenario.plant == cfg.controller.model == oj.RobotParams()
    assert cfg.settings == oj.SimSettings()
    assert isinstance(cfg.reference, oj.FigureEight) and cfg.reference == oj.FigureEight()
    # Derived full-state bounds: k_c1 = k1 + max|x1d|, k_v1 = k2 + body-frame reference speed.
    np.testing.assert_allclose(cfg.bounds.pose_max, [1.35, 1.3, 0.8 + math.pi / 4], atol=1e-5)
    np.testing.assert_allclose(cfg.bounds.twist_max[2], 1.2 + math.pi**2 / 64, rtol=1e-6)


def test_plant_defaults_to_robot_and_overrides_per_key():
    cfg = C.from_dict({"robot": {"m": 10.0}, "plant": {"Iv": 12.0}})
    assert cfg.controller.model.m == 10.0 and cfg.scenario.plant.m == 10.0
    assert cfg.scenario.plant.Iv == 12.0 and cfg.controller.model.Iv == 11.25


@pytest.mark.slow
def test_toml_file_round_trip(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(
        """
[gains]
kb = [2.5, 2.0, 1.5]
[reference]
kind = "circle"
radius = 0.4
period = 40.0
[initial]
pose = [0.35, 0.05, 0.0]
[disturbance]
noise_std = [0.05, 0.05, 0.0]
noise_terms = 16
noise_seed = 3
[sim]
T = 2.0
mode = "sampled"
control_period = 0.02
torque_max = 3.0
"""
    )
    cfg = C.load(p)
    assert cfg.controller.gains.kb == [2.5, 2.0, 1.5]
    assert cfg.reference == oj.Circle(radius=0.4, period=40.0)
    assert cfg.settings.mode == "sampled" and cfg.settings.substeps == 2
    assert cfg.controller.torque_max == [3.0] * 3
    assert np.asarray(cfg.scenario.disturbance.noise_amp).shape == (3, 16)
    assert cfg.resolved["reference"]["radius"] == 0.4 and cfg.resolved["sim"]["torque_max"] == [3.0] * 3
    _, s = cfg.simulate(save_trajectory=False)
    assert not bool(s.violated) and float(np.max(s.peak_torque)) <= 3.0


BAD = [
    # (config, text that the message must contain)
    ({"barrier": {"k1": [0.2, 0.5, math.pi]}}, "barrier.k1[0]"),  # the paper's infeasible set
    ({"barrier": {"k2": [0.2, 0.4, 0.2]}}, "barrier.k2[0]"),
    ({"gains": {"ka": [1.5, 0.0, 1.5]}}, "gains.ka[1] = 0.0 must be > 0"),
    ({"gains": {"kb": [2, -2, 2]}}, "gains.kb[1] = -2 must be > 0"),
    ({"gains": {"eps": 0}}, "gains.eps = 0 must be > 0"),
    ({"gains": {"gamma_d": -1.0}}, "gains.gamma_d = -1.0 must be >= 0"),
    ({"barrier": {"k1": [0.6, -0.3, 0.8]}}, "barrier.k1[1] = -0.3 must be > 0"),
    ({"robot": {"m": 0.0}}, "robot.m = 0.0 must be > 0"),
    ({"plant": {"m": -9.4}}, "plant.m = -9.4 must be > 0"),
    ({"plant": {"c": -1e-6}}, "plant.c = -1e-06 must be >= 0"),
    ({"sim": {"dt": 0.0}}, "sim.dt = 0.0 must be > 0"),
    ({"sim": {"T": -45.0}}, "sim.T = -45.0 must be > 0"),
    ({"sim": {"dt": 0.007}}, "sim.dt = 0.007 must divide sim.T = 45.0"),
    ({"sim": {"mode": "sampled", "control_period": 0.015}}, "sim.control_period = 0.015"),
    ({"sim": {"torque_max": 0.0}}, "sim.torque_max = 0.0 must be > 0"),
    ({"gains": {"eps": float("nan")}}, "gains.eps = nan must be finite"),
    ({"disturbance": {"amp": [0.05, float("inf"), 0.05]}}, "disturbance.amp[1] = inf must be finite"),
    ({"initial": {"pose": [float("nan"), 0.2, 0.1]}}, "initial.pose[0] = nan must be finite"),
    ({"gains": {"ka": [1.5, 1.5]}}, "gains.ka = [1.5, 1.5] must have exactly 3 entries"),
    ({"initial": {"twist": [0, 0, 0, 0]}}, "initial.twist = [0, 0, 0, 0] must have exactly 3 entries"),
    ({"gains": {"kb": 2.0}}, "gains.kb = 2.0 must be a list of 3 numbers"),
    ({"gains": {"eps": "3"}}, "gains.eps = '3' must be a number"),
    ({"gains": {"eps": True}}, "gains.eps = True must be a number"),
    ({"disturbance": {"noise_terms": 2.5}}, "disturbance.noise_terms = 2.5 must be an integer"),
    ({"sim": {"integrator": "rk45"}}, "sim.integrator = 'rk45' must be one of"),
    ({"sim": {"dtype": "float16"}}, "sim.dtype = 'float16' must be one of"),
    ({"gains": {"kp": [1, 1, 1]}}, "gains: unknown key 'kp'"),
    ({"gain": {"ka": [1, 1, 1]}}, "config: unknown key 'gain'"),
    ({"reference": {"kind": "spiral"}}, "reference.kind = 'spiral' must be one of"),
    ({"reference": {"kind": "circle", "x_amp": 1.0}}, "unknown key 'x_amp'"),
    ({"reference": {"kind": "circle", "radius": -1.0}}, "reference.radius = -1.0 must be > 0"),
    ({"initial": {"pose": [-0.5, 0.2, -0.1]}}, "|z13(0)|"),
    ({"initial": {"twist": [2.5, 0.0, 0.0]}}, "|z21(0)|"),
    ({"gains": "fast"}, "gains = 'fast' must be a table"),
    ({"disturbance": {"pwc": [[0.1], [0.2]]}}, "disturbance.pwc = [[0.1], [0.2]] must be a list of 3 lists"),
    ({"disturbance": {"pwc": [0.1, 0.2, 0.3]}}, "disturbance.pwc = [0.1, 0.2, 0.3] must be a list of 3 lists"),
    ({"disturbance": {"pwc": [[0.1, 0.2], [0.1], [0.1]]}}, "the same number of values per channel, not [2, 1, 1]"),
    ({"disturbance": {"pwc": [[0.1], [float("nan")], [0.1]]}}, "disturbance.pwc[1][0] = nan must be finite"),
    ({"disturbance": {"pwc": [[0.1], ["x"], [0.1]]}}, "disturbance.pwc[1][0] = 'x' must be a number"),
    ({"disturbance": {"pwc_interval": 0.0}}, "disturbance.pwc_interval = 0.0 must be > 0"),
]


@pytest.mark.parametrize("bad, text", BAD, ids=[t for _, t in BAD])
def test_bad_input_names_the_field(bad, text):
    with pytest.raises(C.ConfigError) as e:
        C.from_dict(bad)
    assert text in str(e.value)


def test_initial_error_message_gives_value_and_bound():
    with pytest.raises(C.ConfigError) as e:
        C.from_dict({"barrier": {"k1": [0.2, 0.5, math.pi]}})
    msg = str(e.value)
    assert "0.5" in msg and "0.2" in msg and "Theorem 1" in msg


def test_invalid_toml_and_missing_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[gains\nka = 1")
    with pytest.raises(C.ConfigError, match="not valid TOML"):
        C.load(p)
    with pytest.raises(C.ConfigError, match="cannot read"):
        C.load(tmp_path / "missing.toml")


def test_a_byte_order_mark_is_skipped(tmp_path):
    # A Windows editor's UTF-8 file starts with EF BB BF, which is no TOML: read as if it were not there.
    text = '[gains]\neps = 4.0\n[reference]\nkind = "circle"\n'
    plain, marked = tmp_path / "plain.toml", tmp_path / "marked.toml"
    plain.write_text(text, encoding="utf-8")
    marked.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert C.read_toml(marked) == C.read_toml(plain) == {"gains": {"eps": 4.0}, "reference": {"kind": "circle"}}


def test_validate_checks_python_objects_too():
    with pytest.raises(C.ConfigError, match=r"gains.kb\[2\]"):
        C.validate(
            oj.Controller(gains=oj.Gains(kb=(1.0, 1.0, -1.0))),
            oj.Scenario(),
            oj.FigureEight(),
            oj.StateBounds(),
            oj.SimSettings(),
        )
    C.validate(oj.Controller(), oj.Scenario(), oj.FigureEight(), oj.StateBounds(), oj.SimSettings())


def test_experiment_configs_load():
    from pathlib import Path

    paths = sorted((Path(__file__).parents[1] / "experiments" / "configs").glob("*.toml"))
    assert paths
    for p in paths:
        with open(p, "rb") as f:
            d = tomllib.load(f)
        if "tune" in d:  # a tuning config
            from tuning.tune import Tuner

            Tuner.load(p)
        elif "sampling" in d:  # a Monte Carlo config
            from tuning import mc

            mc.load(p)
        else:
            C.load(p)
