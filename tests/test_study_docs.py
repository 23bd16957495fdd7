"""The committed study (docs/study, shown in the README) is what the code computes: the fast parts,
rerun at scale 1 with the same seeds, give the same results."""

import math
from pathlib import Path

import pytest

from tuning import cli, io

DOCS = Path(__file__).resolve().parents[1] / "docs" / "study"
VOLATILE = {"wall_s", "tuner_wall_s", "load_average_at_start"}  # the machine's, not the study's


def _compare(new, old, path=""):
    """Every difference between two results: counts and flags exactly, floats to float32 rounding."""
    if isinstance(old, dict):
        assert set(new) == set(old), path
        for k in old:
            if k not in VOLATILE:
                _compare(new[k], old[k], f"{path}.{k}")
    elif isinstance(old, list):
        assert len(new) == len(old), path
        for i, (a, b) in enumerate(zip(new, old)):
            _compare(a, b, f"{path}[{i}]")
    elif isinstance(old, float) and not isinstance(old, bool) and math.isfinite(old):
        # XLA's float32 reductions may round differently on another CPU's vector width.
        assert new == pytest.approx(old, rel=1e-5, abs=1e-7), path
    else:
        assert new == old, path


@pytest.mark.slow
@pytest.mark.artifacts
def test_the_fast_parts_of_the_committed_study_reproduce(tmp_path):
    out = tmp_path / "study"
    assert cli.main(["study", "--out", str(out), "--only", "paper", "sweeps", "saturation", "--quiet"]) == 0
    for part in ("paper", "sweeps", "saturation"):
        _compare(io.read_json(out / part / "result.json"), io.read_json(DOCS / part / "result.json"), part)
