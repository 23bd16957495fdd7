"""docs/systems.md runs as written: every Python block, in order, in one namespace; then what the
page says of its results, checked."""

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_systems_walkthrough_runs_and_says_what_it_computes(capsys):
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "systems.md").read_text(encoding="utf-8"), re.S)
    assert len(blocks) == 7
    namespace: dict = {}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/systems.md, block {i + 1}", "exec"), namespace)
    out = capsys.readouterr().out
    assert "(1001, 2) (1001,)" in out  # the shapes the page prints
    summary, result, tuned, worst = (namespace[k] for k in ("summary", "result", "tuned", "worst"))
    assert not bool(summary.violated) and 0 < float(summary.min_margin["position"]) < 1
    assert all(np.isfinite(float(v)) for v in namespace["grad"].values())
    lo, hi = result.p_hold["clopper_pearson"]
    assert lo <= result.p_hold["p_hat"] <= hi and result.n == 1000
    assert tuned.validation_after < tuned.validation_before
    assert all(tuned.theta[k] > 0 for k in ("kp", "kd", "ki"))
    assert np.all(np.abs(worst.v) <= np.array([0.2, 6.0]) + 1e-12)
    # a search, not a draw: no corner of the box is worse than what it found
    simulate, push, cart, settings = (namespace[k] for k in ("simulate", "push", "cart", "settings"))
    corners = [np.array([a, b]) for a in (-0.2, 0.2) for b in (-6.0, 6.0)]
    margins = [float(simulate(cart, tuned.theta, *push(c), settings, False)[1].worst_margin) for c in corners]
    assert worst.worst_margin <= min(margins) + 1e-6
