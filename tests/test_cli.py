"""The `omnijax simulate` command: its files, and a clean non-zero exit on bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests import helpers as H
from tuning import cli


@pytest.mark.slow
def test_simulate_writes_trajectory_summary_and_manifest(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[sim]\nT = 2.0\ndt = 0.01\n[gains]\nkb = [2.5, 2.0, 2.0]\n")
    out = tmp_path / "run"
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(out)]) == 0
    z = H.load_npz(out / "trajectory.npz")
    for name in ("t", "pose", "twist", "dhat", "z1", "z2", "alpha1", "tau"):
        assert z[name].shape[0] == 201, name
    assert z["t"][0] == 0.0 and z["t"][-1] == 2.0 and z["pose"].shape == (201, 3)
    np.testing.assert_allclose(z["pose"][0], [-0.5, 0.2, 0.1])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["violated"] is False
    np.testing.assert_allclose(summary["final_error"], np.abs(z["z1"][-1]))
    np.testing.assert_allclose(summary["peak_torque"], np.abs(z["tau"]).max(axis=0))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["gains"]["kb"] == [2.5, 2.0, 2.0]
    assert manifest["config"]["sim"]["T"] == 2.0
    assert {"jax", "numpy", "omnijax"} <= set(manifest["versions"]) and manifest["devices"]
    for name, figure in (("errors", "fig2_errors"), ("tracking", "fig3_tracking"), ("margins", "margins_plot")):
        H.assert_png(out / f"{name}.png", figure)
    # The trajectory holds a margin per family, and the summary's worst margin is their minimum.
    assert list(summary["min_margin"]) == ["z1", "z2", "pose", "twist"]
    for fam, m in summary["min_margin"].items():
        assert z[f"margin_{fam}"].shape == (201, 3)
        np.testing.assert_array_equal(m, z[f"margin_{fam}"].min(axis=0), err_msg=fam)
    assert summary["worst_margin"] == min(min(m) for m in summary["min_margin"].values())


@pytest.mark.slow
def test_bad_config_exits_nonzero_without_traceback(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[barrier]\nk1 = [0.2, 0.5, 3.14159]\n")
    p = subprocess.run(
        [sys.executable, "-m", "tuning", "simulate", "--config", str(cfg), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert "barrier.k1[0]" in p.stderr and "initial.pose" in p.stderr


def test_missing_config_file_exits_nonzero(tmp_path, capsys):
    assert cli.main(["simulate", "--config", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]) == 2
    assert "cannot read" in capsys.readouterr().err
