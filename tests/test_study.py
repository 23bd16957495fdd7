"""`omnijax study` at a tiny scale: the report, its figures, and numbers that are finite and consistent."""

import copy
import json
import math
import re
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from omnijax import config as C
from tests import helpers as H
from tuning import cli, io
from tuning.study import config as study
from tuning.study import laws, plots, robot, robot_report, sensing, sensing_report
from tuning.study import report as study_report
from tuning.study import runner as study_run
from tuning.tune import chance

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"
# Every figure of the report, and the figure function that draws it.
FIGURES = {
    "paper/fig2_errors.png": "fig2_errors",
    "paper/fig3_tracking.png": "fig3_tracking",
    "mc/envelopes.png": "envelopes",
    "mc/margins_hist.png": "margin_histograms",
    "mc/estimate_vs_n.png": "estimate_vs_n",
    "tune/validation.png": "validation_curves",
    "sweeps/sweep_eps_gamma.png": "heatmaps",
    "sweeps/sweep_ka_kb.png": "heatmaps",
    "baselines/baselines.png": "baselines",
    "saturation/saturation.png": "saturation",
    "sensing/pose_noise_std.png": "sensing",
    "sensing/delay_periods.png": "sensing",
    "sensing/encoder_counts.png": "sensing",
    "laws/laws_hold.png": "laws_hold",
    "laws/laws_front.png": "laws_front",
    "laws/sensing_pose_noise_std.png": "laws_sensing",
    "laws/sensing_delay_periods.png": "laws_sensing",
    "laws/sensing_encoder_counts.png": "laws_sensing",
    "robot/robot.png": "robot",
}


def _tiny() -> dict:
    """The built-in study with a 1.5 s horizon and small grids; scale 1 keeps its own small counts."""
    d = copy.deepcopy(study.DEFAULT)
    d["sim"].update(T=1.5, integrator="euler")
    # 12-row chunks: every batch of the sweeps, baselines, saturation and sensing parts is one shape,
    # so that parts with the same distribution and law share their compiled program.
    d["sampling"].update(chunk_size=12, trajectories=4)
    d["tune"].update(budget=200, batch=4, n_train=4, n_train_max=4, n_val=16, validations=2, population=4)
    d["study"].update(
        n_mc=120,
        n_test=40,
        n_sweep=12,
        n_baseline=24,
        n_saturation=12,
        paper_T=1.5,
        settled_after=1.0,
        eps=[1.0, 10.0],
        gamma_d=[0.5, 4.0],
        gain_scale=[0.5, 4.0],
        torque_max=[math.inf, 0.3],
        disturbance_scale=[6.0],
        # 16 samples per point at scale 0.5: each law of the sensing part compiles once for the module.
        n_sensing=32,
        pose_noise_std=[0.0, 0.1],
        delay_periods=[0, 3],
        encoder_counts=[math.inf, 16],
        # The laws part: 16 test samples per variant and factor (as many as the tuning validates on, so
        # that each law's forward program serves both), 4 per sensing point, 4 training samples.
        n_laws=32,
        n_laws_train=4,
        n_laws_sensing=8,
        laws_falsify_starts=2,
        laws_falsify_steps=2,
        # The robot part: one delay range (its predictor over 3 periods, the sensing grid's largest
        # delay, so that the grid's queue is the tuner's), 16 fresh samples at scale 0.5.
        robot_ranges=[3],
        robot_budget=200,
        n_robot_test=32,
    )
    return d


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("study")
    cfg = folder / "tiny.toml"
    io.write_toml(cfg, _tiny())
    out = folder / "out"
    assert cli.main(["study", "--config", str(cfg), "--out", str(out), "--scale", "0.5", "--quiet"]) == 0
    return cfg, out


def _numbers(obj, path=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


def _proportions(obj):
    if isinstance(obj, dict):
        if {"p_hat", "clopper_pearson", "wilson", "successes", "n"} <= set(obj):
            yield obj
        for v in obj.values():
            yield from _proportions(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _proportions(v)


@pytest.mark.slow
def test_report_and_every_figure_it_shows_exist(tiny_run):
    _, out = tiny_run
    report = (out / "report.md").read_text()
    for section in (
        "paper reproduced",
        "Monte Carlo of the paper's gains",
        "Tuning",
        "Theorem 1's knobs",
        "Baselines",
        "Input saturation",
        "Sensing",
        "Does tuning for accuracy cost robustness to noise?",
        "Is the barrier worth it?",
        "Tuned for the robot as it runs",
    ):
        assert section in report, section
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert sorted(images) == sorted(FIGURES)
    for name, figure in FIGURES.items():
        assert (out / name).read_bytes()[:8] == PNG, name
        H.assert_png(out / name, figure)
    assert (out / "headline.md").read_text() in report
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "study" and manifest["config"]["scale"] == 0.5 and manifest["devices"]
    # Each part runnable alone: its config parses back to what the study builds, and the study's own.
    parts = study.part_configs(study.from_dict(_tiny(), 0.5))
    assert sorted(p.name for p in (out / "configs").glob("*.toml")) == sorted([*parts, "study.toml"])
    for name, tables in parts.items():
        assert C.read_toml(out / "configs" / name) == json.loads(json.dumps(tables)), name
    assert C.read_toml(out / "configs" / "study.toml") == _tiny()


@pytest.mark.slow
def test_the_study_figures_show_the_saved_results(tiny_run, tmp_path):
    # The sweep, baseline and saturation figures, drawn again from the numbers in result.json, are
    # the PNGs the study wrote, pixel for pixel.
    _, out = tiny_run
    results = {
        name: io.read_json(out / name / "result.json")
        for name in ("sweeps", "baselines", "saturation", "sensing", "laws", "robot")
    }
    figures = {
        "sweeps/sweep_eps_gamma.png": plots.heatmaps(results["sweeps"]["eps_gamma"]),
        "sweeps/sweep_ka_kb.png": plots.heatmaps(results["sweeps"]["ka_kb"]),
        "baselines/baselines.png": plots.baselines(results["baselines"]["rows"], study.LAW_LABELS),
        "saturation/saturation.png": plots.saturation(results["saturation"]["levels"]),
        **{f"sensing/{g}.png": plots.sensing(g, results["sensing"]) for g in sensing.GRIDS},
        "laws/laws_hold.png": plots.laws_hold(results["laws"]["rows"], laws.VARIANTS),
        "laws/laws_front.png": plots.laws_front(results["laws"]["rows"], laws.VARIANTS),
        **{
            f"laws/sensing_{g}.png": plots.laws_sensing(g, results["laws"]["sensing"][g], laws.LAWS)
            for g in sensing.GRIDS
        },
        "robot/robot.png": plots.robot(results["robot"]),
    }
    for name, fig in figures.items():
        again = io.save_figure(fig, tmp_path / "again.png")
        np.testing.assert_array_equal(mpimg.imread(again), mpimg.imread(out / name), err_msg=name)


@pytest.mark.slow
def test_report_and_headline_are_rendered_from_study_json(tiny_run):
    # study.json holds everything report.md says: rendering it again gives the same Markdown.
    _, out = tiny_run
    saved = io.read_json(out / "study.json")
    assert saved["scale"] == 0.5 and list(saved["parts"]) == list(study.PARTS)
    assert saved["wall_s"] == {name: r["wall_s"] for name, r in saved["parts"].items()}
    again = study_report.report(study.from_dict(_tiny(), saved["scale"]), saved["parts"], saved["machine"])
    assert again == (out / "report.md").read_text()
    assert study_report.headline(saved["parts"]) + "\n" == (out / "headline.md").read_text()


@pytest.mark.slow
def test_key_numbers_are_finite_and_probabilities_lie_in_their_intervals(tiny_run):
    _, out = tiny_run
    data = json.loads((out / "study.json").read_text())
    numbers = list(_numbers(data))
    assert len(numbers) > 500
    bad = [(p, v) for p, v in numbers if not math.isfinite(v)]
    assert not bad, bad[:5]
    assert '"nan"' not in (out / "study.json").read_text()
    props = list(_proportions(data))
    assert len(props) > 20
    for p in props:
        assert p["p_hat"] == pytest.approx(p["successes"] / p["n"])
        for name in ("clopper_pearson", "wilson"):
            lo, hi = p[name]
            assert 0.0 <= lo <= p["p_hat"] <= hi <= 1.0, (name, p)
    parts = data["parts"]
    # Scale 0.5 halves every count, and the headline's Monte Carlo row is the mc part's own estimate.
    assert parts["mc"]["n"] == 60 and parts["sweeps"]["n_per_point"] == 6 and parts["saturation"]["n_per_level"] == 6
    assert parts["sensing"]["n_per_point"] == 16
    assert parts["mc"]["outcome"]["satisfaction"] == parts["mc"]["satisfaction"]["all"]
    assert parts["tune"]["test"]["tuned"]["satisfaction"]["n"] == 20
    # Outcomes that are known without running: a controller without a torque limit uses more torque
    # than one limited to 0.3 N m, which never exceeds it.
    levels = {str(r["torque_max"]): r for r in parts["saturation"]["levels"]}
    assert levels["0.3"]["peak_torque_mean"] <= 0.3 + 1e-6 < levels["inf"]["peak_torque_mean"]
    claims = parts["paper"]["claims"]
    assert claims["all_constraints_held"] and min(claims["min_margin"].values()) > 0


@pytest.mark.slow
def test_the_laws_part_compares_every_law_on_the_same_samples_and_tunes_each_the_same_way(tiny_run):
    """The laws part: every variant at every factor on the same fresh test samples, the BLF law with
    the paper's gains violating on exactly the samples the fast path (`tuning.mc`) says it does; each
    law tuned on the same budget, keeping its start where the tuned gains validate worse; the falsifier's worst
    scenario inside the searched box."""
    from tuning import mc as _mc
    from tuning.tune.objective import TEST_OFFSET

    _, out = tiny_run
    r = io.read_json(out / "laws" / "result.json")
    tiny = study.from_dict(_tiny(), 0.5)
    n = r["n_per_point"]
    assert n == 16 and r["test_index_range"] == [TEST_OFFSET, TEST_OFFSET + n]
    scales = list(tiny.settings.disturbance_scale)
    assert [(x["variant"], x["disturbance_scale"]) for x in r["rows"]] == [
        (v, f) for f in scales for v in laws.VARIANTS
    ]
    for f in scales:
        mc = _mc.from_dict(tiny.law_tables("blf", f))
        fast = _mc.Evaluator(mc).summaries_for(_mc.stack_controllers([mc.cfg.controller]), TEST_OFFSET, n)
        blf = next(x for x in r["rows"] if x["variant"] == "blf_paper" and x["disturbance_scale"] == f)
        want = [TEST_OFFSET + int(i) for i in np.flatnonzero(np.asarray(fast["violated"])[0])]
        assert [v["index"] for v in blf["violating_samples"]] == want[:10], f
        assert blf["satisfaction"]["successes"] == n - len(want)
    t = r["tuning"]
    assert t["n_train"] == 4 and t["evaluations_allowed"] == max(2, int(200 // (5.0 * 4)))
    for law, rec in t["laws"].items():
        assert rec["evaluations"] <= t["evaluations_allowed"] + 1, law  # L-BFGS-B stops within one line search
        better = rec["validation_cost_after"] <= rec["validation_cost_before"]
        better &= rec["validation_violations_after"] <= rec["validation_violations_before"]
        assert rec["kept"] == ("tuned" if better else "start"), law  # never worse than the start on validation
        assert set(rec["tuned"]) == set(rec["start"])
    assert set(r["falsify"]) == {"blf", "pid", "smc"}
    support = {s.name: s.support() for s in _mc.from_dict(tiny.law_tables("blf", 1.0)).space.sampled}
    for law, f in r["falsify"].items():  # the worst scenario lies in the searched box
        assert f["worst"].keys() == support.keys(), law
        assert all(support[k][0] - 1e-6 <= v <= support[k][1] + 1e-6 for k, v in f["worst"].items()), law
    for grid in sensing.GRIDS:
        g = r["sensing"][grid]
        assert list(g["rows"]) == ["blf", "pid", "smc"] and all(len(v) == len(g["levels"]) for v in g["rows"].values())


def _level_rows(result: dict, variant: str) -> dict:
    """(grid, level) -> the row of one variant in a sensing result."""
    return {(g, lvl): r for g, t in result["grids"].items() for lvl, r in zip(t["levels"], t["rows"][variant])}


@pytest.mark.slow
def test_the_sensing_part_compares_every_variant_on_the_same_samples(tiny_run):
    _, out = tiny_run
    r = io.read_json(out / "sensing" / "result.json")
    tiny = study.from_dict(_tiny(), 0.5).settings
    assert list(r["variants"]) == ["blf_paper", "quadratic_paper", "blf_tuned"] and r["notes"] == []
    assert r["tuned_gains"] == io.read_json(out / "tune" / "result.json")["best_gains"]
    # Every grid x variant, its levels those of [study], each probability inside its interval.
    for grid, table in r["grids"].items():
        assert table["levels"] == list(getattr(tiny, grid)), grid
        for variant in r["variants"]:
            rows = table["rows"][variant]
            assert [row["level"] for row in rows] == table["levels"]
            for row in rows:
                sat = row["satisfaction"]
                assert sat["n"] == row["n"] == 16
                assert sat["clopper_pearson"][0] <= sat["p_hat"] <= sat["clopper_pearson"][1]
                assert row["peak_barrier_torque_mean"] > 0
    # The three grids share their exact point (no noise, no delay, no quantisation): one evaluation.
    for variant in r["variants"]:
        rows = {k: {f: v for f, v in row.items() if f != "level"} for k, row in _level_rows(r, variant).items()}
        assert rows[("pose_noise_std", 0.0)] == rows[("delay_periods", 0)] == rows[("encoder_counts", math.inf)]
    # The same samples as the Monte Carlo part: at the exact point the paper's gains give, sample by
    # sample, what the mc part's rollouts without sensors gave on samples 0 .. 15.
    saved = H.load_npz(out / "sensing" / "samples.npz")
    exact = [tuple(s) for s in saved["settings"]].index((0.0, 0.0, math.inf))
    mc = H.load_npz(out / "mc" / "samples.npz")
    np.testing.assert_array_equal(saved["blf_paper_violated"][exact], mc["violated"][:16])
    np.testing.assert_allclose(
        saved["blf_paper_rms_position_error"][exact], np.hypot(*mc["rms_error"][:16, :2].T), rtol=1e-5
    )
    # Noise, delay and quantisation change the outcome (the sensors are applied), and the tuned
    # gains' comparison is the samples' own.
    assert not np.allclose(saved["blf_paper_rms_position_error"], saved["blf_paper_rms_position_error"][exact])
    for grid, table in r["grids"].items():
        for level, pair in zip(table["levels"], table["tuned_vs_paper"]):
            u = [tuple(s) for s in saved["settings"]].index(sensing.setting(grid, level))
            vt, vp = saved["blf_tuned_violated"][u], saved["blf_paper_violated"][u]
            assert pair["tuned_only_violations"] == int(np.sum(vt & ~vp))
            assert pair["paper_only_violations"] == int(np.sum(vp & ~vt))
            d = saved["blf_tuned_rms_position_error"][u] - saved["blf_paper_rms_position_error"][u]
            assert pair["rms_position_error_difference_mean"] == pytest.approx(float(d.mean()))
    report = (out / "report.md").read_text()
    question = report.split("### Does tuning for accuracy cost robustness to noise?")[1]
    assert re.search(r"\*\*Pose noise\.\*\* (Yes|Not measurably|No)", question)


def test_the_robot_tables_and_gain_sets_follow_the_study_settings():
    """`Study.robot_tables` per range (no delay distribution at 0, no predictor where off, no noise at
    0) and the gain sets the part compares (with and without the predictor, the tune part's where it
    ran), without running anything."""
    tiny = study.from_dict(_tiny(), 0.5)
    t = tiny.robot_tables(3)
    assert t["sensing"] == {"delay_periods": {"integers": [0, 3]}, "predict_periods": 3,
                            "pose_noise_std": [{"uniform": [0.0, 0.05]}] * 3}  # fmt: skip
    assert {k: t["tune"][k] for k in ("max_violation", "confidence", "budget", "n_test")} == {
        "max_violation": 0.01, "confidence": 0.999, "budget": 200, "n_test": 16}  # fmt: skip
    off = study.from_dict({**_tiny(), "study": {**_tiny()["study"], "robot_predict": False, "robot_noise": 0.0}}, 0.5)
    assert off.robot_tables(3)["sensing"] == {"delay_periods": {"integers": [0, 3]}}
    assert tiny.robot_tables(0)["sensing"] == {"delay_periods": 0, "pose_noise_std": [{"uniform": [0.0, 0.05]}] * 3}
    columns = dict(zip(["ka1", "ka2", "ka3", "kb1", "kb2", "kb3", "eps", "gamma_d"], [1.0] * 8))
    runs = {"3": {"certified": False, "gains": columns, "predict_periods": 3}}
    gains, predict = robot.gain_sets(runs, columns)
    assert list(gains) == ["chance-tuned, delay 0..3 (not certified)", "paper", "paper, predictor 3",
                           "accuracy-tuned (study part 3)", "accuracy-tuned (study part 3), predictor 3"]  # fmt: skip
    assert gains["paper"] is None and gains["paper, predictor 3"] is None
    assert predict == dict.fromkeys([*gains][::2], 3)  # the tuned set and the two with the predictor
    gains, predict = robot.gain_sets({"3": {**runs["3"], "certified": True, "predict_periods": 0}}, None)
    assert list(gains) == ["chance-tuned, delay 0..3", "paper"] and predict == {"chance-tuned, delay 0..3": 0}


@pytest.mark.slow
def test_the_robot_part_tunes_under_the_sensing_distribution_and_compares_on_the_sensing_grids(tiny_run):
    """One chance-constrained tuning per delay range, run as `omnijax tune` runs its config and
    certified on fresh samples of that distribution; then every gain set on part 7's samples: the
    paper's and the tuned gains without a predictor are, point for point, what part 7 found."""
    _, out = tiny_run
    tiny = study.from_dict(_tiny(), 0.5)
    r = io.read_json(out / "robot" / "result.json")
    [(d, run)] = r["runs"].items()
    tables = tiny.robot_tables(3)
    assert d == "3" and run["predict_periods"] == 3 and run["delay_range"] == [0, 3]
    summary = io.read_json(out / "robot" / "D3" / "summary.json")
    manifest = io.read_json(out / "robot" / "D3" / "manifest.json")
    seen = manifest["config"]["sensing"]  # the run saw the distribution it was given (and the default seed)
    assert {k: seen[k] for k in tables["sensing"]} == tables["sensing"] and set(seen) - set(tables["sensing"]) == {
        "seed"
    }
    assert summary["finished"] and summary["rollouts"] <= tables["tune"]["budget"] == 200
    assert (out / "robot" / "D3" / "gains.toml").exists()
    assert (run["certified"], run["kept"], run["certificate"]) == (
        summary["certified"], summary["kept"], summary["test"]["certificate"])  # fmt: skip
    assert run["gains"] == (summary["kept_gains"] or summary["best_gains"])
    names = {s["name"] for s in run["certificate"]["distribution"]["sampled"]}
    assert {"sensing.delay_periods", "sensing.pose_noise_std[0]"} <= names
    mark = "" if run["certified"] else " (not certified)"
    labels = [f"chance-tuned, delay 0..3{mark}", "paper", "paper, predictor 3", "accuracy-tuned (study part 3)",
              "accuracy-tuned (study part 3), predictor 3", "quadratic (paper's gains)"]  # fmt: skip
    assert list(r["grid"]) == labels and r["predict"] == dict(zip(labels, [3, 0, 3, 0, 3, 0])) and r["notes"] == []
    assert summary["test"]["tuned"]["satisfaction"]["n"] == run["certificate"]["rows"][0]["n"] >= 16  # n_test, or more
    sensing_rows = io.read_json(out / "sensing" / "result.json")
    for label, variant in (("paper", "blf_paper"), ("accuracy-tuned (study part 3)", "blf_tuned")):
        mine = {(g, row[g]): row for row in r["grid"][label] for g in ("delay_periods", "pose_noise_std")
                if row["delay_periods" if g == "pose_noise_std" else "pose_noise_std"] == 0}  # fmt: skip
        for (grid, level), row in _level_rows(sensing_rows, variant).items():
            if grid in ("delay_periods", "pose_noise_std"):
                same = mine[(grid, level)]
                assert same["satisfaction"] == row["satisfaction"] and same["n"] == 16, (label, grid, level)
                assert same["rms_position_error_mean"] == pytest.approx(row["rms_position_error_mean"], rel=1e-6)
    # The predictor is on where the labels say: at zero delay it predicts 3 periods for nothing, so the
    # same gains track differently with it, and the accuracy-tuned gains' predicted rows are their own.
    exact = {name: next(x for x in rows if x["delay_periods"] == 0 and x["pose_noise_std"] == 0)
             for name, rows in r["grid"].items()}  # fmt: skip
    for start in ("paper", "accuracy-tuned (study part 3)"):
        assert exact[start]["rms_position_error_mean"] != exact[f"{start}, predictor 3"]["rms_position_error_mean"]
    report = (out / "report.md").read_text()
    for line in [*chance.statement(run["certificate"]), *robot_report.cost_of_robustness(r)]:
        assert line in report


@pytest.mark.slow
def test_the_sensing_part_alone_without_the_tune_part_leaves_the_tuned_gains_out(tiny_run, tmp_path):
    cfg, out = tiny_run
    alone = tmp_path / "alone"
    assert (
        cli.main(["study", "--config", str(cfg), "--out", str(alone), "--scale", "0.5", "--quiet", "--only", "sensing"])
        == 0
    )
    assert sorted(p.name for p in alone.glob("*/result.json")) == ["result.json"]
    r = io.read_json(alone / "sensing" / "result.json")
    assert list(r["variants"]) == ["blf_paper", "quadratic_paper"] and r["tuned_gains"] is None
    assert r["notes"] == [sensing.NO_TUNE_NOTE]
    assert all("blf_tuned" not in t["rows"] and "tuned_vs_paper" not in t for t in r["grids"].values())
    report = (alone / "report.md").read_text()
    assert sensing.NO_TUNE_NOTE in report and "Not answered in this run." in report
    assert "BLF, tuned gains" not in report
    # The same samples whatever else is in the batch: the rows equal those of the whole study's run.
    full = io.read_json(out / "sensing" / "result.json")
    for variant in r["variants"]:
        for key, row in _level_rows(r, variant).items():
            other = _level_rows(full, variant)[key]
            assert row["satisfaction"] == other["satisfaction"], key
            assert row["rms_position_error_mean"] == pytest.approx(other["rms_position_error_mean"], rel=1e-5), key


def _row(level, violations, n=100, rms=0.03, barrier=4.0):
    from tuning.mc import stats

    return {
        "level": level,
        "n": n,
        "satisfaction": stats.proportion(n - violations, n, 0.95),
        "rms_position_error_mean": rms,
        "peak_barrier_torque_mean": barrier,
    }


def test_the_sensing_statements_come_from_the_numbers():
    # Encoder counts are harsher as they fall: the order of the grid is inf, 64, 16 whatever the config's.
    levels = [16, math.inf, 64]
    rows = [_row(16, 5, rms=0.09, barrier=5.0), _row(math.inf, 0), _row(64, 0, rms=0.04)]
    line = sensing_report.holds_line("encoder_counts", levels, rows, "X")
    assert line.startswith("- X: no violation up to 64 counts/rev (P(violation) = 0 [0, ")
    assert "the first at 16 counts/rev (P(violation) = 0.0500 [" in line
    assert "0.0300 -> 0.0900 m" in line and "from no quantisation to 16 counts/rev" in line
    clean = sensing_report.holds_line("pose_noise_std", [0.0, 0.1], [_row(0.0, 0), _row(0.1, 0)], "Y")
    assert "no violation at any level, up to std 0.1" in clean
    early = sensing_report.holds_line("delay_periods", [0, 2], [_row(0, 1), _row(2, 9)], "Z")
    assert "violations already at 0 periods" in early and "at 2 periods (P(violation) = 0.0900" in early

    def pair(level, b, c, p, d, se=0.001):
        return {
            "level": level,
            "tuned_only_violations": b,
            "paper_only_violations": c,
            "mcnemar_p_value": p,
            "rms_position_error_difference_mean": d,
            "rms_position_error_difference_se": se,
        }

    no = sensing_report.answer("pose_noise_std", [pair(0.0, 0, 0, 1.0, -0.01), pair(0.1, 1, 2, 1.0, -0.005)])
    assert no.startswith("No: at no level") and "by more than two paired standard errors at 2 of 2 levels" in no
    maybe = sensing_report.answer("pose_noise_std", [pair(0.0, 0, 0, 1.0, -0.01), pair(0.1, 3, 1, 0.625, 0.0)])
    assert maybe.startswith("Not measurably") and "std 0.1: 3 vs 1" in maybe and "at 1 of 2 levels" in maybe
    yes = sensing_report.answer("pose_noise_std", [pair(0.0, 0, 0, 1.0, 0.01), pair(0.1, 9, 0, 0.0039, 0.02)])
    assert yes.startswith("Yes, in constraint satisfaction") and "std 0.1 (p = 0.0039)" in yes
    assert "at 0 of 2 levels and above it at std 0, std 0.1" in yes


@pytest.mark.slow
def test_a_rerun_resumes_without_recomputing(tiny_run):
    cfg, out = tiny_run
    before = {p: (out / p / "result.json").stat().st_mtime_ns for p in study.PARTS}
    report = (out / "report.md").read_text()
    assert (
        cli.main(["study", "--config", str(cfg), "--out", str(out), "--scale", "0.5", "--quiet", "--only", "sweeps"])
        == 0
    )
    assert {p: (out / p / "result.json").stat().st_mtime_ns for p in study.PARTS} == before
    assert (out / "report.md").read_text() == report
    # Another scale is another study: refused, not mixed into this folder.
    assert cli.main(["study", "--config", str(cfg), "--out", str(out), "--scale", "0.25", "--quiet"]) == 2


@pytest.mark.slow
def test_a_study_part_killed_between_any_two_writes_resumes_to_the_same_result(tmp_path, monkeypatch):
    """Fault injection on the study's unit, a part (here the paper's scenario): its result.json is
    written after every file of the part, so a kill anywhere leaves either a finished part or one the
    rerun computes again, with the uninterrupted run's numbers. (The Monte Carlo chunks and the
    tuner's checkpoint inside other parts have their own fault tests.) Figures are written as a
    placeholder PNG here: each is still one atomic write, without the seconds of rendering."""
    import matplotlib.pyplot as plt

    def placeholder(fig, path, dpi=110):
        plt.close(fig)
        io.write_bytes(path, PNG)
        return Path(path)

    monkeypatch.setattr(io, "save_figure", placeholder)
    tiny = study.from_dict(_tiny(), 0.25)
    folders = []

    def run(out):
        folders.append(out)
        return study_run.run(tiny, out, only=["paper"], progress=False)

    def same(resumed, reference):
        drop = ("wall_s", "load_average_at_start")
        assert {k: v for k, v in resumed["paper"].items() if k not in drop} == {
            k: v for k, v in reference["paper"].items() if k not in drop
        }
        assert list(resumed) == ["paper"] and (folders[-1] / "report.md").exists()

    written = H.kill_between_every_write(monkeypatch, run, lambda k: tmp_path / str(k), same)
    names = [w.rsplit("/", 1)[-1] for w in written]
    assert names.index("trajectory.npz") < names.index("result.json") < names.index("report.md")
    assert len(names) >= 15


def test_a_damaged_part_result_is_computed_again_with_a_note(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setitem(study_run.PART_FUNCTIONS, "paper", lambda s, folder, progress: calls.append(1) or {"x": 1})
    tiny = study.from_dict(_tiny(), 0.25)
    (tmp_path / "paper").mkdir()
    (tmp_path / "paper" / "result.json").write_text('{"x": ')  # cut short outside the project
    study_run._run_part(tiny, tmp_path, "paper", progress=False)
    assert calls == [1] and io.read_json(tmp_path / "paper" / "result.json")["x"] == 1
    assert "result.json: cannot read it as JSON" in capsys.readouterr().err
    study_run._run_part(tiny, tmp_path, "paper", progress=False)  # whole now: not computed again
    assert calls == [1]


def test_bad_study_input_is_refused_before_anything_runs(tmp_path, capsys):
    d = _tiny()
    d["study"]["n_mc"] = 0
    cfg = tmp_path / "bad.toml"
    io.write_toml(cfg, d)
    assert cli.main(["study", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "study.n_mc = 0" in capsys.readouterr().err
    assert cli.main(["study", "--scale", "-1", "--out", str(tmp_path / "o")]) == 2
    assert "--scale" in capsys.readouterr().err
    with pytest.raises(C.ConfigError, match=r"study\.eps"):
        study.from_dict({**_tiny(), "study": {"eps": []}})
    with pytest.raises(C.ConfigError, match=r"study\.robot_ranges\[1\] = 1001 must be <= 1000"):
        study.from_dict({**_tiny(), "study": {"robot_ranges": [2, 1001]}})
    with pytest.raises(C.ConfigError, match=r"study\.robot_predict = 1 must be true or false"):
        study.from_dict({**_tiny(), "study": {"robot_predict": 1}})
    with pytest.raises(C.ConfigError, match=r"study\.robot_ranges = \[2, 4, 2\] must not repeat a range"):
        study.from_dict({**_tiny(), "study": {"robot_ranges": [2, 4, 2]}})
    with pytest.raises(
        C.ConfigError, match=r"study\.delay_periods = \[2, 4\] and study\.pose_noise_std = .* must both hold 0"
    ):
        study.from_dict({**_tiny(), "study": {"delay_periods": [2, 4]}})
    assert not (tmp_path / "o").exists()


@pytest.mark.artifacts
def test_the_shipped_study_configs_are_the_built_in_ones():
    # The committed study's configs/ (the one copy of the built-in study's configs in the repository).
    folder = ROOT / "docs" / "study" / "configs"
    assert C.read_toml(folder / "study.toml") == study.DEFAULT
    parts = study.part_configs(study.from_dict(study.DEFAULT))
    assert sorted(p.name for p in folder.glob("study_*.toml")) == sorted(parts)
    for name, tables in parts.items():
        assert C.read_toml(folder / name) == json.loads(json.dumps(tables)), name


def test_the_shipped_monte_carlo_config_is_the_studys_distribution():
    # experiments/configs/mc_paper.toml is the study's scenario distribution written by hand (with
    # comments): every table but [sampling] must equal the built-in study's.
    shipped = C.read_toml(ROOT / "experiments" / "configs" / "mc_paper.toml")
    built_in = study.from_dict(study.DEFAULT).mc_tables
    assert sorted(shipped) == sorted(built_in)
    for table in shipped:
        if table != "sampling":
            assert shipped[table] == json.loads(json.dumps(built_in[table])), table


@pytest.mark.artifacts
def test_readme_shows_the_study_that_the_command_wrote():
    docs = ROOT / "docs" / "study"
    readme = (ROOT / "README.md").read_text()
    assert study_run.readme_block(docs, ROOT) in readme
    assert json.loads((docs / "manifest.json").read_text())["config"]["scale"] == 1.0
    for _, name in study_run.README_FIGURES:
        assert (docs / name).read_bytes()[:8] == PNG, name


def _shipped_study():
    """docs/study's study.json, with the study config it was run with (the built-in one)."""
    saved = io.read_json(ROOT / "docs" / "study" / "study.json")
    assert set(saved) == {"scale", "machine", "parts", "wall_s"} and list(saved["parts"]) == list(study.PARTS)
    assert json.loads((ROOT / "docs" / "study" / "manifest.json").read_text())["config"]["scale"] == saved["scale"]
    for name, result in saved["parts"].items():  # study.json gathers the parts' own result.json
        assert io.read_json(ROOT / "docs" / "study" / name / "result.json") == result, name
    return saved, study.from_dict(study.DEFAULT, saved["scale"])


@pytest.mark.artifacts
def test_the_shipped_headline_is_rendered_from_the_shipped_study_json():
    saved, _ = _shipped_study()
    assert study_report.headline(saved["parts"]) + "\n" == (ROOT / "docs" / "study" / "headline.md").read_text()
    assert saved["wall_s"] == {name: r["wall_s"] for name, r in saved["parts"].items()}


@pytest.mark.artifacts
def test_the_shipped_report_is_rendered_from_the_shipped_study_json():
    saved, built_in = _shipped_study()
    again = study_report.report(built_in, saved["parts"], saved["machine"])
    assert again == (ROOT / "docs" / "study" / "report.md").read_text()
