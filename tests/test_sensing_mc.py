"""Sensing in Monte Carlo and in configs: a sample's measurement noise is its own (the same whatever the
chunks, the devices or the other samples, another with another seed), an exported sample reproduces
it, and bad `[sensing]` input is refused naming the field."""

import tomllib

import jax
import jax.tree_util as jtu
import numpy as np
import pytest

import omnijax as oj
from omnijax import config as C
from tuning import cli, io
from tuning import mc as M
from tuning.mc import scenarios as SC

SIM = {"T": 1.0, "dt": 0.01, "mode": "sampled", "control_period": 0.02}
SENSING = {
    "pose_noise_std": [{"uniform": [0.005, 0.03]}, 0.02, 0.005],
    "twist_noise_std": [0.03, {"truncnormal": [0.01, 0.005, 0.0, 0.03]}, 0.02],
    "delay_periods": 1,
    "seed": 99,  # a single rollout's: each sample's is its noise seed
}
IDX = np.array([1, 5, 6, 7])  # the samples whose trajectories are compared
N_SAMPLES = 8


def _config(chunk_size=3, seed=0) -> dict:
    return {
        "sim": dict(SIM),
        "sensing": dict(SENSING),
        "disturbance": {"bias": [{"uniform": [0.0, 2.0]}, 0.0, 0.0]},
        "sampling": {"n": N_SAMPLES, "chunk_size": chunk_size, "seed": seed, "trajectories": 0},
    }


@pytest.fixture(scope="module")
def mc():
    return M.from_dict(_config())


@pytest.fixture(scope="module")
def three(tmp_path_factory):
    """The samples evaluated as `omnijax mc` does, in chunks of 3 on both devices (each padded to 4)."""
    return M.evaluate(M.from_dict(_config(3)), tmp_path_factory.mktemp("three"), progress=False)


@pytest.fixture(scope="module")
def eight(tmp_path_factory):
    """The same samples in one chunk of 8 on one device."""
    return M.evaluate(
        M.from_dict(_config(8)), tmp_path_factory.mktemp("eight"), devices=jax.devices()[:1], progress=False
    )


@pytest.fixture(scope="module")
def trajectories(mc):
    return M.Evaluator(mc).trajectories(IDX)


def _noise(traj, mc, x):
    """The measurement errors at the control instants, standardised by each sample's own std:
    (samples, periods, 6)."""
    std = np.tile(np.r_[mc.cfg.scenario.sensing.pose_noise_std, mc.cfg.scenario.sensing.twist_noise_std], (len(x), 1))
    for j, name in enumerate(mc.space.names):
        if name.startswith("sensing."):
            key, i = name.removeprefix("sensing.").rstrip("]").split("[")
            std[:, int(i) + (3 if key == "twist_noise_std" else 0)] = x[:, j]
    rows = slice(0, -1, 2)
    err = np.concatenate(
        [traj.measured.pose[:, rows] - traj.pose[:, rows], traj.measured.twist[:, rows] - traj.twist[:, rows]], -1
    )
    return err / std[:, None, :]


def _same(a, b, what):
    """Flags, indices, seeds and draws identical; floats equal but for the last bits."""
    if np.issubdtype(np.asarray(a).dtype, np.floating):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14, err_msg=what)
    else:
        np.testing.assert_array_equal(a, b, err_msg=what)


@pytest.mark.slow
def test_the_config_samples_the_noise_std_and_gives_each_sample_its_own_seed(mc, three):
    assert mc.space.names == ["disturbance.bias[0]", "sensing.pose_noise_std[0]", "sensing.twist_noise_std[1]"]
    assert mc.cfg.settings.max_delay_periods == 1
    assert len(set(three["noise_seed"].tolist())) == N_SAMPLES
    x = three["x"]
    assert np.all((x[:, 1] >= 0.005) & (x[:, 1] <= 0.03)) and np.ptp(x[:, 1]) > 0.005
    assert np.all((x[:, 2] >= 0.0) & (x[:, 2] <= 0.03)) and np.ptp(x[:, 2]) > 0.001


@pytest.mark.slow  # Monte Carlo evaluators on one and two devices
def test_per_sample_summaries_do_not_depend_on_chunk_size_or_device_count(three, eight):
    """Chunks of 3 on two devices (each padded to 4) against one chunk of 8 on one device: the same
    draws, noise seeds and flags, and the same floats but for the last bits, which XLA's
    vectorisation of batches of different shapes changes with or without sensing (as in
    tests/test_montecarlo.py); a different noise realisation would move them by the noise."""
    assert three.keys() == eight.keys() and np.array_equal(three["index"], np.arange(N_SAMPLES))
    for k in three:
        _same(three[k], eight[k], k)
    for k in ("u", "x", "noise_seed", "violated", "first_violation_time"):
        np.testing.assert_array_equal(three[k], eight[k], err_msg=k)


@pytest.mark.slow  # Monte Carlo evaluators on one and two devices
def test_trajectories_do_not_depend_on_the_device_count(mc, three, trajectories):
    one = M.Evaluator(mc, devices=jax.devices()[:1]).trajectories(IDX)
    for (path, a), b in zip(jtu.tree_leaves_with_path(trajectories), jtu.tree_leaves(one)):
        _same(a, b, jtu.keystr(path))
    noise = _noise(trajectories, mc, three["x"][IDX])
    np.testing.assert_allclose(noise, _noise(one, mc, three["x"][IDX]), rtol=0, atol=1e-9)
    assert 0.5 < noise.std() < 2.0  # standardised by each sample's own (sampled) std
    # They are the trajectories of the summaries' samples.
    np.testing.assert_allclose(np.abs(trajectories.z1[:, -1]), three["final_error"][IDX], rtol=1e-12, atol=1e-15)


@pytest.mark.slow  # Monte Carlo evaluators on one and two devices
def test_another_sampling_seed_is_another_realisation(trajectories):
    other = M.Evaluator(M.from_dict(_config(seed=1))).trajectories(IDX)
    err = trajectories.measured.pose - trajectories.pose
    apart = np.abs((other.measured.pose - other.pose) - err)[:, :-1]
    assert apart.max() > 0.02 and apart.mean() > 0.5 * np.abs(err).mean(), (apart.max(), apart.mean())


@pytest.mark.slow  # Monte Carlo evaluators on one and two devices
def test_an_exported_sample_reproduces_its_trajectory(mc, three, trajectories):
    """The sample's config (`tuning.mc.scenarios.sample_config`, written as TOML as `omnijax
    export-sample` writes it) run by `omnijax.from_dict(...).simulate()`: its sensing seed is the
    sample's noise seed and its trajectory the Monte Carlo one."""
    j, i = 1, int(IDX[1])
    d = SC.sample_config(mc.cfg.resolved, mc.space, three["x"][i], three["noise_seed"][i])
    cfg = C.from_dict(tomllib.loads(io.toml_text(d)))
    assert cfg.scenario.sensing.seed == int(three["noise_seed"][i]) and cfg.settings.max_delay_periods == 1
    assert cfg.scenario.sensing.pose_noise_std[0] == three["x"][i, 1]
    traj, summary = cfg.simulate()
    for (path, a), b in zip(jtu.tree_leaves_with_path(traj), jtu.tree_leaves(trajectories)):
        _same(a, np.asarray(b)[j], jtu.keystr(path))
    _same(np.asarray(summary.rms_error), three["rms_error"][i], "rms_error")
    assert bool(summary.violated) == bool(three["violated"][i])


# ----------------------------------------------------------------------------------------------------
# Bad input.

BAD_SENSING = {
    "sensing in continuous mode": (
        {"sim": {"T": 1.0}, "sensing": {"pose_noise_std": [0.01, 0.01, 0.0]}},
        "[sensing] needs sim.mode = 'sampled', not 'continuous'",
    ),
    "negative pose std": (
        {"sensing": {"pose_noise_std": [0.0, -0.1, 0.0]}},
        "sensing.pose_noise_std[1] = -0.1 must be >= 0",
    ),
    "negative twist std": (
        {"sensing": {"twist_noise_std": [-2.0, 0.0, 0.0]}},
        "sensing.twist_noise_std[0] = -2.0 must be >= 0",
    ),
    "zero counts": ({"sensing": {"encoder_counts": 0}}, "sensing.encoder_counts = 0 must be >= 1"),
    "fractional counts": ({"sensing": {"encoder_counts": 100.5}}, "sensing.encoder_counts = 100.5 must be an integer"),
    "fractional delay": ({"sensing": {"delay_periods": 1.5}}, "sensing.delay_periods = 1.5 must be an integer"),
    "negative delay": ({"sensing": {"delay_periods": -1}}, "sensing.delay_periods = -1 must be >= 0"),
    "a string seed": ({"sensing": {"seed": "x"}}, "sensing.seed = 'x' must be an integer"),
    "unknown key": ({"sensing": {"delay": 1}}, "sensing: unknown key 'delay'"),
    "a predictor past the queue": (
        {"sensing": {"delay_periods": 1, "predict_periods": 2}},
        "sensing.predict_periods = 2 must be an integer in [0, sim.max_delay_periods = 1]",
    ),
}


def _with_sim(d):
    """d in sampled mode, unless d has a [sim] of its own."""
    return {"sim": dict(SIM), **d}


@pytest.mark.parametrize("name", list(BAD_SENSING))
def test_config_refuses_bad_sensing_naming_the_field(name):
    d, text = BAD_SENSING[name]
    with pytest.raises(C.ConfigError) as e:
        C.from_dict(_with_sim(d))
    assert text in str(e.value), str(e.value)


def test_a_good_sensing_table_sets_the_queue_length_and_the_sensors():
    cfg = C.from_dict(_with_sim({"sensing": {"delay_periods": 2, "encoder_counts": 512, "seed": 7}}))
    assert cfg.settings.max_delay_periods == 2 and cfg.settings.mode == "sampled"
    assert cfg.scenario.sensing == oj.Sensing(None, None, 512, 2, 7)  # the noises not given: none drawn
    assert cfg.resolved["sensing"] == {"delay_periods": 2, "encoder_counts": 512, "seed": 7}
    assert C.from_dict({"sim": dict(SIM)}).scenario.sensing is None  # no table: the true state
    predicted = C.from_dict(_with_sim({"sensing": {"delay_periods": 2, "predict_periods": 2}}))
    assert predicted.settings.predict_periods == 2 and predicted.resolved["sensing"]["predict_periods"] == 2
    assert cfg.settings.predict_periods == 0  # none unless asked for


def test_the_python_api_refuses_sensing_outside_sampled_mode_and_a_delay_past_the_queue():
    with pytest.raises(ValueError, match=r"sim\.max_delay_periods = 2: an input delay needs sim\.mode = 'sampled'"):
        oj.SimSettings(T=1.0, max_delay_periods=2)
    with pytest.raises(ValueError, match=r"sensing needs sim\.mode = 'sampled', not 'continuous'"):
        oj.simulate(scenario=oj.Scenario(sensing=oj.Sensing()), settings=oj.SimSettings(T=1.0))
    settings = oj.SimSettings(**SIM, max_delay_periods=1)
    ok = (oj.Controller(), oj.Scenario(sensing=oj.Sensing(delay_periods=1)), oj.FigureEight(), oj.StateBounds())
    C.validate(*ok, settings)  # the positive control
    for sensing, text in (
        (
            oj.Sensing(delay_periods=2),
            "sensing.delay_periods = 2.0 must be an integer in [0, sim.max_delay_periods = 1]",
        ),
        (oj.Sensing(delay_periods=0.5), "sensing.delay_periods = 0.5 must be an integer"),
        (oj.Sensing(twist_noise_std=(0.0, -1.0, 0.0)), "sensing.twist_noise_std[1] = -1.0 must be >= 0"),
        (oj.Sensing(encoder_counts=0), "sensing.encoder_counts = 0.0 must be > 0"),
    ):
        with pytest.raises(C.ConfigError) as e:
            C.validate(ok[0], oj.Scenario(sensing=sensing), *ok[2:], settings)
        assert text in str(e.value), str(e.value)


@pytest.mark.parametrize("d", [float("nan"), float("inf")], ids=["nan", "inf"])
def test_validate_refuses_a_non_finite_delay_naming_the_field(d):
    settings = oj.SimSettings(**SIM, max_delay_periods=1)
    scenario = oj.Scenario(sensing=oj.Sensing(delay_periods=d))
    with pytest.raises(C.ConfigError, match=r"sensing\.delay_periods = (nan|inf) must be"):
        C.validate(oj.Controller(), scenario, oj.FigureEight(), oj.StateBounds(), settings)


@pytest.mark.parametrize(
    "sensing, text",
    [
        ({"encoder_counts": {"uniform": [100, 200]}}, "sensing.encoder_counts cannot be a distribution"),
        (
            {"delay_periods": {"uniform": [0, 2]}},
            "sensing.delay_periods = {uniform = ...}: an integer field; its distribution is {integers = [lo, hi]}",
        ),
        ({"seed": {"uniform": [0, 9]}}, "sensing.seed cannot be a distribution"),
        (
            {"pose_noise_std": [{"normal": [0.01, 0.005]}, 0.0, 0.0]},
            "sensing.pose_noise_std[0] = {normal = [0.01, 0.005]} can reach -0.0325, but sensing.pose_noise_std[0] "
            "must be >= 0",
        ),
        (
            {"twist_noise_std": [0.0, {"uniform": [-0.01, 0.01]}, 0.0]},
            "sensing.twist_noise_std[1] = {uniform = [-0.01, 0.01]} can reach -0.01",
        ),
    ],
    ids=["counts", "delay", "seed", "normal-std", "uniform-std"],
)
def test_monte_carlo_refuses_unsampleable_sensing_and_a_std_that_can_go_negative(sensing, text):
    with pytest.raises(C.ConfigError) as e:
        M.from_dict({"sim": dict(SIM), "sensing": sensing})
    assert text in str(e.value), str(e.value)


@pytest.mark.parametrize("name", ["sensing in continuous mode", "negative pose std", "zero counts"])
def test_cli_simulate_refuses_bad_sensing_without_a_traceback(name, tmp_path, capsys):
    d, text = BAD_SENSING[name]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(io.toml_text(_with_sim(d)))
    try:
        rc = cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "out")])
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert text in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()
