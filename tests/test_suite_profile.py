"""The suite profile's summary (`benchmarks.suite_profile`) on rows whose answers are known."""

import json

from benchmarks import suite_profile as P


def _row(test, programs):
    zeros = dict.fromkeys(("wall", "cpu", "child_cpu", *P.EVENTS, P.GC), 1.0)
    return {"id": test, "slow": False, **zeros, "programs": programs}


def test_the_census_counts_recompiled_texts_and_shape_variants(tmp_path):
    rows = [
        _row("tests/test_a.py::t", [["jit(f)", 5.0, "A", "F"], ["jit(f)", 3.0, "B", "F"], ["jit(g)", 2.0, "C", "G"]]),
        _row("tests/test_b.py::t", [["jit(f)", 2.0, "A", "F"], ["jit(h)", 1.0, "D", "H"]]),
    ]
    (tmp_path / "rows_gw0.json").write_text(json.dumps(rows))
    text = P.summary(tmp_path, top=0, programs=2, census=True)
    lines = text.splitlines()
    assert lines[2].split()[0] == "2"  # the totals: two tests of 1 s
    # jit(f): 3 compilations, 10 s, in 2 files; then jit(g)
    assert lines[4].split() == ["3", "10.0", "2", "jit(f)"] and lines[5].split()[-1] == "jit(g)"
    assert "census: 5 compilations, 13 s, 4 distinct programs" in text
    assert "compiling a program compiled before: 2 s" in text  # A, in the second file
    # F was compiled as A (7 s in all) and as B (3 s): 3 s beyond the costliest
    assert "1 programs compiled at several shapes or constants: 3 s beyond the costliest" in text


def test_rows_without_hashes_say_how_to_take_a_census(tmp_path):
    (tmp_path / "rows_main.json").write_text(json.dumps([_row("tests/test_a.py::t", [["jit(f)", 1.0]])]))
    assert "OMNIJAX_SUITE_PROFILE_CENSUS=1" in P.summary(tmp_path, top=0, census=True)
