"""Rare violations stay visible: every table prints the count of violations and P(violation) with an
interval whose two printed ends differ, each printed number within half a unit of its last digit of
scipy's value, and never P(hold) = 1.0000 while violations exist (`tuning.mc.fmt`)."""

import re

import numpy as np
import pytest

from benchmarks import tune_benchmark
from omnijax.constraints import FAMILIES
from tuning.mc import command, fmt, outcomes
from tuning.mc import stats as S
from tuning.study import report as study_report
from tuning.tune.report import comparison_table

CASES = [(0, 10**6), (2, 10**6), (500, 1000), (10**6, 10**6)]  # successes (constraints held), n
INTERVAL = re.compile(r"(?<![\w.\-])(\d[\d.e\-]*) \[(\d[\d.e\-]*), (\d[\d.e\-]*)\]")


def _unit(s: str) -> float:
    """Half of the last printed digit's unit: the rounding error a printed number may carry."""
    if s == "0":
        return 0.0
    mantissa, _, exponent = s.partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (int(exponent or 0) - decimals)


def _check_printed(s: str, true: float) -> None:
    assert abs(float(s) - true) <= _unit(s) * (1 + 1e-9) + 1e-300, (s, true)
    if float(s) in (0.0, 1.0):  # only an exact 0 or 1 prints as one
        assert true == float(s), (s, true)


def _violating(v: int) -> list:
    """The `violating_samples` of a run whose violations are samples 7, 8, ... (twist, at 12.5 s)."""
    n = min(v, 12)
    samples = {
        "violated": np.ones(n, bool),
        "failed": np.zeros(n, bool),
        "first_violation_time": np.full(n, 12.5),
        "index": 7 + np.arange(n),
        **{f"family_violated_{f}": np.full(n, f == "twist") for f in FAMILIES},
        **{f"family_first_time_{f}": np.full(n, 12.5 if f == "twist" else 45.0) for f in FAMILIES},
    }
    return outcomes.violating_samples(samples)


def _row(successes: int, n: int) -> dict:
    """One table row (`tuning.mc.outcome`'s keys) with these counts."""
    v = n - successes
    return {
        "n": n,
        "satisfaction": S.proportion(successes, n, 0.95),
        "violations_at_start": 0,
        "family_violations": {"z1": 0, "z2": 0, "pose": 0, "twist": v},
        "numerical_failures": 0,
        "violating_samples": _violating(v),
        "rms_position_error_mean": 0.0365,
        "rms_position_error_p95": 0.05,
        "final_position_error_mean": 0.01,
        "peak_torque_mean": 3.5,
        "worst_margin_min": 0.1,
        "certificate": S.certificate(v, n, 0.01, 0.001),
        "test_cost": {"mean": 0.1, "se": 0.001},
        "gains": {"ka": 1.0},
    }


def _tables(successes: int, n: int) -> dict:
    """Every table the project prints, each of rows with these counts."""
    row = _row(successes, n)
    sat = dict.fromkeys(("all", *FAMILIES), row["satisfaction"])
    mc = {"n": n, "satisfaction": sat, "numerical_failures": 0, "certificate": row["certificate"]}
    mc.update(violating_samples=row["violating_samples"], outcome=row, distributions={})
    test = {"initial": row, "tuned": {**row, "test_cost_minus_initial": {"mean": 0.0, "se": 0.0}}}
    baselines = [{**row, "law": law, "disturbance_scale": f} for f in (1.0, 6.0) for law in study_report.LAW_LABELS]
    results = {"mc": mc, "tune": {"test": test, "method": "lbfgs"}, "baselines": {"rows": baselines}}
    grid = {"rows": {"name": "ka_scale", "values": [1.0]}, "cols": {"name": "kb_scale", "values": [1.0, 2.0]}}
    grid["cells"] = [{**row, "ka_scale": 1.0, "kb_scale": b} for b in (1.0, 2.0)]
    grid["spearman_final_error"] = {"ka_scale": {"rho": None}, "kb_scale": {"rho": None}}
    sweeps = {"sweeps": {"n_per_point": n, "eps_gamma": grid, "ka_kb": grid}}
    rows = [{"torque_max": t, **row} for t in (0.3, "inf")]
    return {
        "omnijax mc": command.satisfaction_table({**mc, "rare_event": _rare()}, 0.95, "runs/mc"),
        "study headline": study_report.headline(results),
        "study Monte Carlo": "\n".join(study_report._mc(results)),
        "study sweeps": "\n".join(study_report._sweeps(sweeps)),
        "study baselines": "\n".join(study_report._baselines(results)),
        "study saturation": "\n".join(study_report._saturation({"saturation": {"n_per_level": n, "levels": rows}})),
        "comparison.md": comparison_table(test),
        "tune benchmark": tune_benchmark.p_violation_cell(row),
    }


def _rare() -> dict:
    return {
        "p_violation": 7.59e-5,
        "std_error": 3.7e-6,
        "interval": [6.86e-5, 8.32e-5],
        "confidence": 0.95,
        "n_rollouts": 3500,
        "converged": True,
    }


def _close(s: str, true: float) -> bool:
    return abs(float(s) - true) <= _unit(s) * (1 + 1e-9) + 1e-300 and (float(s) not in (0.0, 1.0) or true == float(s))


@pytest.mark.parametrize(("successes", "n"), CASES)
def test_every_table_shows_p_violation_with_an_interval_whose_ends_differ(successes, n):
    v = S.proportion(n - successes, n, 0.95)  # P(violation), from scipy
    assert v["clopper_pearson"][0] < v["clopper_pearson"][1] and v["wilson"][0] < v["wilson"][1]
    for name, text in _tables(successes, n).items():
        found = INTERVAL.findall(text)
        assert found, name
        for p, lo, hi in found:
            assert lo != hi, (name, p, lo, hi)  # the true ends differ: so do the printed ones
            _check_printed(p, v["p_hat"])
            # Each printed interval is scipy's Clopper-Pearson or (the mc tables' second) Wilson one.
            assert any(_close(lo, v[m][0]) and _close(hi, v[m][1]) for m in ("clopper_pearson", "wilson")), (
                name,
                lo,
                hi,
            )
        # The count beside it (the mc table: in its own columns; a sweep's grid: n in its text).
        assert f"{n - successes} / {n}" in text or name in ("omnijax mc", "study sweeps"), name


@pytest.mark.parametrize(("successes", "n"), CASES)
def test_p_hold_is_never_printed_as_one_while_violations_exist(successes, n):
    tables = _tables(successes, n)
    holds = re.findall(r"^\S+ +\d+ +\d+ .* (\S+)$", tables["omnijax mc"], re.M)  # the last column, P(hold)
    holds += re.findall(r"\| [\d.e\-]+ \|$", tables["study Monte Carlo"], re.M)
    assert len(holds) == 10
    for h in holds:
        _check_printed(h.strip("| "), successes / n)
    if successes < n:
        for name, text in tables.items():
            assert not re.search(r"(?<![\d.])1\.0000(?!\d)", text), name


@pytest.mark.parametrize(("successes", "n"), CASES)
def test_violating_samples_are_named_with_family_time_and_how_to_reproduce_them(successes, n):
    tables = _tables(successes, n)
    v = n - successes
    for name in ("omnijax mc", "study Monte Carlo", "study headline", "study baselines", "comparison.md"):
        text = tables[name]
        assert ("sample 7: twist at t = 12.500 s" in text) == (v > 0), name
        if v > 10:
            assert f"{v - 10} more" in text or f"{v - 3} more" in text, name
    for name in ("omnijax mc", "study Monte Carlo"):
        assert ("export-sample" in tables[name]) == (v > 0), name


def test_the_certificate_and_the_rare_event_line_are_in_scientific_notation():
    text = _tables(999998, 10**6)["omnijax mc"]
    bound = re.search(r"one-sided upper bound (\S+);", text).group(1)
    assert re.fullmatch(r"\d\.\d\de-\d+", bound)
    assert float(bound) == pytest.approx(S.violation_upper_bound(2, 10**6, 0.999), rel=5e-3)
    rare = re.search(r"P\(violation\) = (\S+) ± (\S+) .* interval \[(\S+), (\S+)\]", text)
    assert rare.groups() == ("7.6e-5", "3.7e-6", "6.9e-5", "8.3e-5")


@pytest.mark.parametrize(
    ("values", "shown"),
    [
        ((2e-6, 2.42e-7, 7.22e-6), ["2.0e-6", "2.4e-7", "7.2e-6"]),
        ((0.0, 0.0, 3.69e-6), ["0", "0", "3.7e-6"]),
        ((0.5, 0.4685, 0.5315), ["0.5000", "0.4685", "0.5315"]),
        ((0.999998, 0.9999928, 0.9999998), ["0.9999980", "0.9999928", "0.9999998"]),
        ((1e-4, 1.01e-4, 1.04e-4), ["1.00e-4", "1.01e-4", "1.04e-4"]),  # more digits until they differ
    ],
)
def test_the_rule_on_known_values(values, shown):
    assert fmt.number(*values) == shown
