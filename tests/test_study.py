"""`omnijax study` at a tiny scale: the report, its figures, and numbers that are finite and consistent."""

import copy
import json
import math
import re
from pathlib import Path

import pytest

from omnijax import config as C
from tuning import cli, io
from tuning.study import config as study
from tuning.study import runner as study_run

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


def _tiny() -> dict:
    """The built-in study with a 1.5 s horizon and small grids; scale 1 keeps its own small counts."""
    d = copy.deepcopy(study.DEFAULT)
    d["sim"]["T"] = 1.5
    d["sampling"].update(chunk_size=64, trajectories=4)
    d["tune"].update(steps=2, batch=8, n_val=16, val_every=1)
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
    ):
        assert section in report, section
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert len(images) >= 10
    for name in images:
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, name
    assert (out / "headline.md").read_text() in report
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "study" and manifest["config"]["scale"] == 0.5 and manifest["devices"]
    for name in study.part_configs(study.from_dict(_tiny(), 0.5)):  # each part runnable alone
        assert (out / "configs" / name).exists(), name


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
    assert parts["mc"]["outcome"]["satisfaction"] == parts["mc"]["satisfaction"]["all"]
    assert parts["tune"]["test"]["tuned"]["satisfaction"]["n"] == 20
    # Outcomes that are known without running: a controller without a torque limit uses more torque
    # than one limited to 0.3 N m, which never exceeds it.
    levels = {str(r["torque_max"]): r for r in parts["saturation"]["levels"]}
    assert levels["0.3"]["peak_torque_mean"] <= 0.3 + 1e-6 < levels["inf"]["peak_torque_mean"]
    claims = parts["paper"]["claims"]
    assert claims["all_constraints_held"] and min(claims["min_margin"].values()) > 0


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
    assert not (tmp_path / "o").exists()


def test_the_shipped_study_configs_are_the_built_in_ones():
    folder = ROOT / "experiments" / "configs" / "study"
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


def test_readme_shows_the_study_that_the_command_wrote():
    docs = ROOT / "docs" / "study"
    readme = (ROOT / "README.md").read_text()
    assert study_run.readme_block(docs, ROOT) in readme
    assert json.loads((docs / "manifest.json").read_text())["config"]["scale"] == 1.0
    for _, name in study_run.README_FIGURES:
        assert (docs / name).read_bytes()[:8] == PNG, name
