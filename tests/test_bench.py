"""`python -m benchmarks`: one quick run through its command line, and what its JSON must say.

Timings are not asserted (the machine is shared); what is asserted: every row has a finite positive
throughput, the NumPy loop (the same RK4) agrees with omnijax and with the DOP853 reference, the
solve_ivp rows carry their accuracy, and changing gains, disturbances or initial states compiled
nothing.
"""

import json
import math

import numpy as np
import pytest

from benchmarks import command, forward
from tuning import timing


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    argv = [
        "--quick",
        "--sizes",
        "16",
        "--baseline-n",
        "16",
        "--sections",
        "baselines",
        "recompiles",
        "--out",
        str(out),
        "--quiet",
    ]
    assert command.main(argv) == 0
    return out, json.loads((out / "bench.json").read_text())


@pytest.mark.slow  # the module's one quick bench run (about 35 s)
def test_writes_json_table_and_manifest(quick):
    out, r = quick
    assert (out / "table.md").read_text().startswith("Machine: ")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "bench" and manifest["config"]["T"] == 0.5
    assert r["machine"]["cpu_count"] >= 1 and r["machine"]["versions"]["jax"]  # tuning.provenance.machine_info


@pytest.mark.slow  # the module's one quick bench run (about 35 s)
def test_every_row_has_a_finite_positive_throughput(quick):
    _, r = quick
    rows = r["forward"] + [b for b in r["baselines"] if not b.get("skipped")]
    assert {(f["dtype"], f["mode"]) for f in r["forward"]} == {
        (d, m) for d in ("float32", "float64") for m in ("continuous", "sampled")
    }
    for row in rows:
        sps = row["sample_steps_per_s"]
        assert math.isfinite(sps) and sps > 0, row["implementation"]
    assert all(f["violated"] == 0 for f in r["forward"])  # the NumPy loop's scenarios stay inside


@pytest.mark.slow  # the module's one quick bench run (about 35 s)
def test_numpy_baseline_is_the_same_rk4(quick):
    _, r = quick
    numpy_rows = [b for b in r["baselines"] if b["implementation"].startswith("numpy")]
    assert {b["dtype"] for b in numpy_rows} == {"float32", "float64"}
    for b in numpy_rows:
        tol = 1e-4 if b["dtype"] == "float32" else 1e-9
        assert max(b["max_abs_diff_vs_omnijax"].values()) < tol, b
        assert b["final_state_error"] < 1e-5  # RK4 at dt = 0.01 over 0.5 s against DOP853


@pytest.mark.slow  # the module's one quick bench run (about 35 s)
def test_solve_ivp_rows_carry_their_accuracy(quick):
    _, r = quick
    ivp = [b for b in r["baselines"] if b["implementation"].startswith("solve_ivp RK45")]
    assert [b["rtol"] for b in ivp] == [1e-3, 1e-6]
    for b in ivp:
        assert b["extrapolated"] and b["n"] == 2 and np.isfinite(b["final_state_error"])
    assert ivp[1]["final_state_error"] < ivp[0]["final_state_error"]  # tighter tolerance, smaller error
    control = [b for b in r["baselines"] if b["implementation"].startswith("python-control")]
    assert len(control) == 1 and (control[0].get("skipped") or control[0]["final_state_error"] < 1e-5)


@pytest.mark.slow  # the module's one quick bench run (about 35 s)
def test_no_recompile_when_only_traced_values_change(quick):
    rc = quick[1]["recompiles"]
    assert rc["batched"] == {"compilations": 0}
    assert rc["simulate"] == {"compilations": 0}
    goal = next(g for g in quick[1]["goals"] if g["goal"].startswith("recompiles"))
    assert goal["met"] and goal["value"] == 0


def test_compile_counter_counts_a_new_shape():
    """The recompile check can fail: a new shape is a compilation the counter sees."""
    import jax
    import jax.numpy as jnp

    counter = timing.CompileCounter()
    f = jax.jit(lambda x: jnp.sin(x) * 2.0)
    a, b, c = jnp.asarray([1.0, 2.0, 3.0]), jnp.asarray([4.0, 5.0, 6.0]), jnp.asarray([1.0, 2.0])
    f(a).block_until_ready()
    before = counter.count
    f(b).block_until_ready()  # other values: no compilation
    same = counter.count - before
    f(c).block_until_ready()  # another shape: one
    assert same == 0 and counter.count - before >= 1


def test_loglog_slope_is_one_for_linear_growth():
    assert forward.loglog_slope([1, 2, 4, 8], [3, 6, 12, 24]) == pytest.approx(1.0)
    assert forward.loglog_slope([1], [1]) is None


@pytest.mark.artifacts
def test_the_readmes_bench_block_is_what_the_saved_result_writes(tmp_path, capsys):
    """README's Performance block is `python -m benchmarks --table docs/bench.json --readme README.md`'s
    output, to the character: no number in it is typed by hand."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    readme = tmp_path / "README.md"
    readme.write_text((root / "README.md").read_text(encoding="utf-8"), encoding="utf-8")
    assert command.main(["--table", str(root / "docs" / "bench.json"), "--readme", str(readme)]) == 0
    assert readme.read_text(encoding="utf-8") == (root / "README.md").read_text(encoding="utf-8")
    text = capsys.readouterr().out
    assert text.startswith("Machine: ") and "| goal | measured | target | met |" in text
    assert "| kernels per scan step, forward float32 N=4096 |" in text  # the goals of issue 16


def test_a_readme_without_the_block_is_refused(tmp_path, capsys):
    from pathlib import Path

    saved = Path(__file__).resolve().parents[1] / "docs" / "bench.json"
    readme = tmp_path / "README.md"
    readme.write_text("# no block here\n", encoding="utf-8")
    assert command.main(["--table", str(saved), "--readme", str(readme)]) == 2
    assert "<!-- bench:begin -->" in capsys.readouterr().err
    assert readme.read_text(encoding="utf-8") == "# no block here\n"


def test_the_package_docstring_indexes_exactly_its_modules():
    """`benchmarks`' module index names every module of the folder, and no other."""
    import re
    from pathlib import Path

    import benchmarks

    folder = Path(benchmarks.__file__).parent
    index = (benchmarks.__doc__ or "").split("\nModules:\n", 1)[1]
    listed = set(re.findall(r"^  (\w+) ", index, re.M))
    assert listed == {p.stem for p in folder.glob("*.py")} - {"__init__"}
