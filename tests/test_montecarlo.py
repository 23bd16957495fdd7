"""Monte Carlo: distributions, draws independent of chunking and devices, resume, brute force."""

import json

import jax
import numpy as np
import pytest

import omnijax as oj
from omnijax import config as C
from tests import helpers as H
from tuning import mc as M
from tuning.mc import scenarios as SC
from tuning.mc import stats as S

CROSSING = {
    "disturbance": {"bias": [{"uniform": [0.0, 8.0]}, 0.0, 0.0], "amp": [0.05, {"normal": [0.05, 0.02]}, 0.05]},
    "initial": {"pose": [{"uniform": [-0.55, -0.45]}, 0.2, 0.1]},
    "plant": {"m": {"normal": [9.4, 0.5]}},
    "sim": {"T": 2.0, "integrator": "euler"},  # Euler: a third of RK4's compile; the runner is under test
    "sampling": {"n": 200, "chunk_size": 64, "trajectories": 8},
}


def test_distributions_parse_to_centers_and_a_canonical_order():
    mc = M.from_dict({"plant": {"m": {"normal": [9.4, 0.5]}}, "initial": {"dhat": {"uniform": [0.0, 0.4]}}})
    assert mc.space.names == ["initial.dhat", "plant.m"]  # canonical order, whatever the file's
    assert mc.cfg.scenario.plant.m == 9.4 and mc.cfg.scenario.initial.d_hat == 0.2


BAD = [
    ({"disturbance": {"amp": [{"uniform": [0.2, 0.0]}, 0.05, 0.05]}}, "lo = 0.2 must be <= hi = 0.0"),
    ({"plant": {"m": {"normal": [9.4, -0.5]}}}, "std = -0.5 must be >= 0"),
    ({"plant": {"m": {"normal": [9.4, 2.0]}}}, "plant.m = {normal = [9.4, 2.0]} can reach -7.6"),
    ({"plant": {"Iv": {"uniform": [-1.0, 12.0]}}}, "plant.Iv = {uniform = [-1.0, 12.0]} can reach -1"),
    ({"plant": {"m": {"loguniform": [0.0, 12.0]}}}, "needs 0 < lo <= hi"),
    ({"plant": {"m": {"gauss": [9.4, 0.5]}}}, "plant.m = {'gauss'"),
    ({"plant": {"m": {"normal": [9.4]}}}, "plant.m.normal = [9.4] must be a list of 2 numbers"),
    ({"initial": {"pose": [{"uniform": [-0.7, -0.3]}, 0.2, 0.1]}}, "initial.pose[0] can give |z11(0)| = 0.7"),
    ({"initial": {"twist": [{"normal": [0.0, 0.1]}, 0.0, 0.0]}}, "initial.twist[0]"),
    ({"gains": {"kb": [{"uniform": [1.0, 3.0]}, 2.0, 2.0]}}, "gains.kb cannot be a distribution"),
    ({"disturbance": {"noise_terms": {"uniform": [1, 5]}}}, "disturbance.noise_terms cannot be a distribution"),
    ({"sampling": {"n": 0}}, "sampling.n = 0 must be >= 1"),
    ({"sampling": {"confidence": 1.0}}, "sampling.confidence = 1.0 must lie in (0, 1)"),
    ({"sampling": {"chunks": 3}}, "sampling: unknown key 'chunks'"),
]


@pytest.mark.parametrize("bad, text", BAD, ids=[t for _, t in BAD])
def test_bad_distributions_are_refused_naming_the_field(bad, text):
    with pytest.raises(C.ConfigError) as e:
        M.from_dict(bad)
    assert text in str(e.value)


@pytest.mark.slow
def test_inverse_cdf_draws_have_the_right_distributions():
    import jax.numpy as jnp
    from scipy import stats

    space = SC.ScenarioSpace(
        (
            SC.Sampled("plant", "m", None, "uniform", (8.0, 11.0)),
            SC.Sampled("plant", "Iv", None, "loguniform", (1.0, 100.0)),
            SC.Sampled("plant", "k", None, "truncnormal", (1.0, 0.5, 0.8, 1.1)),
            SC.Sampled("disturbance", "bias", 0, "normal", (0.3, 0.2)),
        ),
        0,
    )
    u = jax.vmap(lambda i: SC.draw_u(5, i, 4, jnp.float64)[0])(jnp.arange(4000))
    x = np.asarray(jax.vmap(lambda v: SC.values(space, v))(u))
    for j, dist in enumerate(
        [
            stats.uniform(8.0, 3.0),
            stats.loguniform(1.0, 100.0),
            stats.truncnorm(-0.4, 0.2, loc=1.0, scale=0.5),
            stats.norm(0.3, 0.2),
        ]
    ):
        assert stats.kstest(x[:, j], dist.cdf).pvalue > 1e-3, j


@pytest.mark.slow
def test_results_do_not_depend_on_chunk_size_or_device_count():
    assert len(jax.devices()) >= 2, "the suite runs with two forced host devices (conftest)"
    mc = M.from_dict(CROSSING)
    one = M.Evaluator(mc, devices=jax.devices()[:1]).summaries(0, 100)
    two = M.Evaluator(mc, devices=jax.devices()[:2])
    chunked = [two.summaries(0, 37), two.summaries(37, 63)]
    joined = {k: np.concatenate([c[k] for c in chunked]) for k in one}
    for k in one:
        if np.issubdtype(one[k].dtype, np.floating):
            # XLA vectorises batches of different shapes differently: the last bits may differ.
            np.testing.assert_allclose(joined[k], one[k], rtol=1e-12, atol=1e-14, err_msg=k)
        else:  # flags, indices, noise seeds: identical
            np.testing.assert_array_equal(joined[k], one[k], err_msg=k)
    assert np.array_equal(one["index"], np.arange(100))
    assert 0 < one["violated"].sum() < 100
    assert M.satisfaction(joined, 0.95) == M.satisfaction(one, 0.95)


@pytest.mark.slow
def test_run_writes_summary_samples_figures_and_manifest(tmp_path):
    mc = M.from_dict(CROSSING)
    result = M.run(mc, tmp_path, progress=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["satisfaction"].keys() == {"all", "z1", "z2", "pose", "twist"}
    for r in summary["satisfaction"].values():
        assert r["n"] == 200 and r["confidence"] == 0.95
        assert r["clopper_pearson"][0] <= r["p_hat"] <= r["clopper_pearson"][1]
        assert r["wilson"][0] <= r["p_hat"] <= r["wilson"][1]
        assert set(r) >= {"successes", "n", "p_hat", "clopper_pearson", "wilson", "confidence"}
    p = summary["satisfaction"]["all"]["p_hat"]
    assert 0.3 < p < 0.9  # this config violates often: the estimate must show it
    samples = H.load_npz(tmp_path / "samples.npz")
    assert samples["violated"].shape == (200,) and samples["x"].shape == (200, 4)
    assert list(samples["x_names"]) == mc.space.names
    assert np.sum(~samples["violated"]) == summary["satisfaction"]["all"]["successes"]
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["seed"] == 0 and len(manifest["devices"]) == 2
    assert manifest["config"]["disturbance"]["bias"][0] == {"uniform": [0.0, 8.0]}
    # The throughput is what was simulated (n samples x T / dt steps) over the time it took, and each
    # phase's time lies inside the run's.
    timing = summary["timing"]
    assert mc.cfg.settings.n_steps == 200
    assert timing["sample_steps_per_s"] == pytest.approx(200 * 200 / timing["evaluate_s"], rel=1e-12)
    assert timing["evaluate_s"] > 0 and timing["statistics_s"] > 0
    assert timing["evaluate_s"] + timing["statistics_s"] <= timing["wall_s"]
    for name, figure in (
        ("envelopes", "envelopes"),
        ("margins_hist", "margin_histograms"),
        ("estimate_vs_n", "estimate_vs_n"),
    ):
        H.assert_png(tmp_path / f"{name}.png", figure)
    assert result["satisfaction"] == summary["satisfaction"]


def test_failed_samples_count_as_violations_in_every_family():
    n = 10
    samples = {"violated": np.zeros(n, bool), "failed": np.zeros(n, bool)}
    for fam in oj.FAMILIES:
        samples[f"family_violated_{fam}"] = np.zeros(n, bool)
    samples["failed"][3] = samples["violated"][3] = True
    sat = M.satisfaction(samples, 0.95)
    assert all(r["successes"] == 9 for r in sat.values())


@pytest.mark.slow
def test_each_sample_re_simulates_alone_and_the_estimate_matches_single_rollouts(tmp_path):
    mc = M.from_dict(CROSSING)
    M.run(mc, tmp_path, progress=False, plots=False)
    samples = H.load_npz(tmp_path / "samples.npz")
    for i in (0, 5, 17, 42, 199):
        cfg = C.from_dict(M.sample_config(tmp_path, i))
        _, s = cfg.simulate(save_trajectory=False)
        assert bool(s.violated) == bool(samples["violated"][i])
        np.testing.assert_allclose(float(s.worst_margin), samples["worst_margin"][i], rtol=1e-12, atol=1e-12)
    # An independent brute force: draws from NumPy, one single rollout each, the same model.
    rng = np.random.default_rng(2024)
    n = 200
    violated = []
    settings = oj.SimSettings(T=2.0)
    for _ in range(n):
        scenario = oj.Scenario(
            plant=oj.RobotParams(m=rng.normal(9.4, 0.5)),
            disturbance=oj.Disturbance(bias=(rng.uniform(0, 8), 0.0, 0.0), amp=(0.05, rng.normal(0.05, 0.02), 0.05)),
            initial=oj.InitialState(pose=(rng.uniform(-0.55, -0.45), 0.2, 0.1)),
        )
        _, s = oj.simulate(scenario=scenario, bounds=mc.cfg.bounds, settings=settings, save_trajectory=False)
        violated.append(bool(s.violated))
    p_brute = 1 - np.mean(violated)
    p_mc = 1 - samples["violated"].mean()
    pooled = (p_brute + p_mc) / 2
    assert abs(p_brute - p_mc) < 4 * np.sqrt(pooled * (1 - pooled) * 2 / n)
    ci = S.proportion(int(n - np.sum(violated)), n, 0.999)["clopper_pearson"]
    assert ci[0] <= p_mc <= ci[1]


@pytest.mark.slow
def test_a_different_config_in_the_same_folder_is_refused(tmp_path):
    small = dict(CROSSING, sampling={"n": 10, "chunk_size": 8, "trajectories": 0})
    M.evaluate(M.from_dict(small), tmp_path, progress=False)
    other = dict(small, sim={"T": 1.0})
    with pytest.raises(C.ConfigError, match=r"a mc run of a different config .*sim.T = 2.0 there, 1.0 now"):
        M.evaluate(M.from_dict(other), tmp_path, progress=False)
    # A larger n with the same config reuses the finished chunks.
    more = M.evaluate(M.from_dict(dict(small, sampling={"n": 20, "chunk_size": 8})), tmp_path, progress=False)
    assert len(more["index"]) == 20


@pytest.mark.slow
def test_cli_mc_and_export_sample(tmp_path, capsys):
    import re

    from tuning import cli

    cfg = tmp_path / "mc.toml"
    cfg.write_text(
        "[disturbance]\nbias = [{uniform = [0.0, 8.0]}, 0.0, 0.0]\n[sim]\nT = 1.0\n"
        "[sampling]\nn = 20\nchunk_size = 16\ntrajectories = 0\n"
    )
    assert cli.main(["mc", "--config", str(cfg), "--out", str(tmp_path / "run"), "--quiet", "--no-plots"]) == 0
    # The table names each violating sample, its families and times; export-sample reproduces it.
    table = capsys.readouterr().out
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    failures = summary["certificate"]["failures"]
    assert re.search(rf"^all +{failures} +20 ", table, re.M) and 0 < failures < 20
    first = summary["violating_samples"][0]
    fam, t = min(first["families"].items(), key=lambda kv: kv[1])
    assert f"sample {first['index']}: {fam} at t = {t:.3f} s" in table and "omnijax export-sample" in table
    out = str(tmp_path / "v.toml")
    assert cli.main(["export-sample", str(tmp_path / "run"), str(first["index"]), "--out", out]) == 0
    assert cli.main(["simulate", "--config", out, "--out", str(tmp_path / "v"), "--no-plots"]) == 0
    assert f"VIOLATED ({', '.join(first['families'])})" in capsys.readouterr().out
    again = json.loads((tmp_path / "v" / "summary.json").read_text())
    assert again["violated"] and again["first_violation_time"] == pytest.approx(first["first_violation_time"])
    assert cli.main(["export-sample", str(tmp_path / "run"), "3", "--out", str(tmp_path / "s3.toml")]) == 0
    assert (
        cli.main(["simulate", "--config", str(tmp_path / "s3.toml"), "--out", str(tmp_path / "sim"), "--no-plots"]) == 0
    )
    got = json.loads((tmp_path / "sim" / "summary.json").read_text())["worst_margin"]
    np.testing.assert_allclose(got, H.load_npz(tmp_path / "run" / "samples.npz")["worst_margin"][3], rtol=1e-12)
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nm = {normal = [9.4, 5.0]}\n")
    assert cli.main(["mc", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
