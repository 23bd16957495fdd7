"""Tuned for the robot as it runs (`experiments/tune_robot.py`, the study's robot part `tuning.study.robot`):
its configs are the study's robot tuning, the front reads its grid as stated, and the committed
results are what the README and docs/tune_robot show."""

import re
from pathlib import Path

import pytest

from benchmarks import predictor as pr
from omnijax import config as OC
from tuning import io, readme
from tuning.study import config as study_config
from tuning.study import robot_report as tr
from tuning.tune.tuner import Tuner

ROOT = Path(__file__).resolve().parents[1]


def test_the_predictor_config_is_the_studys_robot_tuning_of_the_largest_range():
    """experiments/configs/tune_robot_predictor.toml is, table for table, the tuning the study's robot
    part runs for delays 0 .. 6 (`Study.robot_tables`): the tune part's problem, the sensing
    distribution, the predictor and the chance constraint."""
    d = OC.read_toml(ROOT / "experiments" / "configs" / "tune_robot_predictor.toml")
    built = study_config.from_dict(study_config.DEFAULT, 1.0)
    assert max(built.settings.robot_ranges) == 6 and d == built.robot_tables(6)
    tuner = Tuner.from_dict(d)  # valid as written
    assert (tuner.settings.max_violation, tuner.settings.confidence) == (0.01, 0.999)
    assert tuner.mc.cfg.settings.max_delay_periods == 6
    assert "sensing.delay_periods" in tuner.mc.space.names


@pytest.mark.parametrize(
    "name, key, value", [("first_command", "delay_start", "first_command"), ("predictor", "predict_periods", 6)]
)
def test_the_variant_configs_differ_only_by_their_delayed_loop(name, key, value):
    """The start of the delayed loop, or the controller's predictor over the delay."""
    base = OC.read_toml(ROOT / "experiments" / "configs" / "tune_robot.toml")
    variant = OC.read_toml(ROOT / "experiments" / "configs" / f"tune_robot_{name}.toml")
    assert variant["sensing"].pop(key) == value and variant == base
    tuner = Tuner.from_dict(OC.read_toml(ROOT / "experiments" / "configs" / f"tune_robot_{name}.toml"))
    assert getattr(tuner.mc.cfg.settings, key) == value


def _row(d, p, p_hat):
    return {"delay_periods": d, "pose_noise_std": p, "satisfaction": {"p_hat": p_hat}, "rms_position_error_mean": 0.1}


def test_the_front_is_the_largest_level_before_the_first_drop_below_one_minus_eps():
    rows = [_row(0, 0.0, 1.0), _row(2, 0.0, 0.995), _row(4, 0.0, 0.98), _row(6, 0.0, 1.0)]
    rows += [_row(0, 0.01, 0.99), _row(0, 0.05, 0.5)]
    assert tr.largest_holding(rows, 0.01, "delay_periods") == 2  # d = 6 holds again, after the first drop
    assert tr.largest_holding(rows, 0.01, "pose_noise_std") == 0.01
    assert tr.largest_holding([_row(0, 0.0, 0.9)], 0.01, "delay_periods") == -1  # not even the exact sensors
    f = tr.front({"g": rows}, 0.01)["g"]
    assert f == {"tracking_m": 0.1, "largest_delay_holding": 2, "largest_noise_holding": 0.01}


def _assert_rendered(table: str, block: str, md) -> None:
    """The README's block `block` and the Markdown file `md` are `table`, as the experiment writes them."""
    begin, end = readme.markers(block)
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found = re.search(re.escape(begin) + r"\n\n(.*?)\n\n" + re.escape(end), text, re.S)
    assert found is not None and found.group(1) == table
    assert md.read_text(encoding="utf-8") == table + "\n"


@pytest.mark.artifacts
def test_the_readme_block_and_the_tables_are_the_rendering_of_the_committed_result():
    result = io.read_json(ROOT / "docs" / "tune_robot" / "tune_robot.json")
    _assert_rendered(tr.tables(result), "tune-robot", ROOT / "docs" / "tune_robot" / "tune_robot.md")
    assert result["front"] == tr.front(result["grid"], result["eps"])


@pytest.mark.artifacts
def test_the_predictor_block_and_tables_are_the_rendering_of_the_committed_result():
    """`experiments/predictor.py`'s committed result: the README block and predictor.md are its
    rendering, and its horizon 0 is the study's own loop (the sensing part's P(hold) at every delay,
    on the same samples, as docs/tune_robot records for the paper's gains)."""
    result = io.read_json(ROOT / "docs" / "predictor" / "predictor.json")
    _assert_rendered(pr.report(result), "predictor", ROOT / "docs" / "predictor" / "predictor.md")
    paper = {r["delay_periods"]: r["satisfaction"]["p_hat"] for r in io.read_json(
        ROOT / "docs" / "tune_robot" / "tune_robot.json")["grid"]["paper"] if r["pose_noise_std"] == 0.0}  # fmt: skip
    unpredicted = {r["delay_periods"]: r["satisfaction"]["p_hat"] for r in result["sets"]["paper"]["0"]}
    assert unpredicted == {d: paper[d] for d in unpredicted}
