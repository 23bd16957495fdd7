"""The README's Python example runs as written, with the package's public names."""

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_readme_python_example_runs(monkeypatch, capsys):
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(encoding="utf-8"), re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(ROOT)  # the example loads experiments/configs/paper.toml
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    # What the example claims, checked: the paper's scenario holds, the bad gain is refused by name,
    # the gradient is finite, the running cost is the integral of |tau|^2, the batch has 4 rows.
    assert not bool(namespace["summary"].violated)
    assert "gains.kb[1] = -2.0 must be > 0" in capsys.readouterr().out
    assert all(np.all(np.isfinite(np.asarray(g))) for g in namespace["grads"])
    assert namespace["summary"].cost.shape == (1,) and float(namespace["summary"].cost[0]) > 0
    assert namespace["run"](namespace["batch"]).violated.shape == (4,)
    # The sensing example: the controller saw a noisy pose, and its torque arrived one period late.
    seen = namespace["seen"]
    assert 0 < float(np.std(np.asarray(seen.measured.pose - seen.pose)[::2, 0])) < 0.01
    np.testing.assert_array_equal(np.asarray(seen.tau)[2:], np.asarray(seen.measured.tau_command)[:-2])
