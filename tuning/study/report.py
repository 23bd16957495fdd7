"""The Markdown of `omnijax study`: the headline table and the report, from the parts' results only."""

from __future__ import annotations

import math

from tuning.mc import fmt
from tuning.study import laws_report, robot_report, sensing_report
from tuning.study.config import LAW_LABELS
from tuning.tune import methods as _methods
from tuning.tune.report import comparison_table

_P_HEAD = "| violations / n | P(violation) [95 % Clopper-Pearson] |"


def _p(sat: dict) -> str:
    return f"{fmt.count(sat)} | {fmt.p_violation(sat)}"


def _cert(c: dict) -> str:
    verdict = "certified" if c["certified"] else "not certified"
    return (
        f"P(violation) <= {c['eps']:g} at confidence {1 - c['beta']:g}: **{verdict}** "
        f"({c['failures']} violations in {c['n']}; one-sided upper bound {fmt.bound(c['violation_upper_bound'])}; "
        f"{c['n_needed_with_zero_failures']} samples needed with zero violations)"
    )


def _tmax(t) -> str:
    return "none" if t == "inf" or (isinstance(t, float) and math.isinf(t)) else f"{float(t):g} N m"


def _baseline_label(law: str) -> str:
    return LAW_LABELS[law]


def headline(results: dict) -> str:
    """One table: each controller's P(all constraints hold), with its interval, and its tracking cost."""
    rows = _headline_rows(results)
    lines = [
        "| controller | scenarios | " + _P_HEAD[2:] + " mean RMS position error [m] | mean peak torque [N m] |",
        "|---|---|---|---|---|---|",
    ]
    for name, where, r in rows:
        lines.append(
            f"| {name} | {where} | {_p(r['satisfaction'])} | {r['rms_position_error_mean']:.4f} | {r['peak_torque_mean']:.3f} |"
        )
    return "\n".join(lines + fmt.violating_rows([(f"{name}, {where}", r) for name, where, r in rows]))


def _headline_rows(results: dict) -> list:
    """(controller, scenarios, outcome) of each headline row."""
    rows = []
    if "mc" in results:
        rows.append(("BLF, paper's gains", "the distribution", results["mc"]["outcome"]))
    if "tune" in results and "test" in results["tune"]:
        test = results["tune"]["test"]
        method = results["tune"].get("method", "adam")
        names = {"initial": "BLF, paper's gains", "tuned": f"BLF, tuned gains ({_methods.NAMES.get(method, method)})"}
        names["cma"] = "BLF, tuned gains (CMA-ES)"
        rows += [(names[label], "fresh test samples", test[label]) for label in test if label in names]
    if "baselines" in results:
        base = results["baselines"]["rows"]
        scales = sorted({r["disturbance_scale"] for r in base})
        for r in base:
            if r["disturbance_scale"] in (scales[0], scales[-1]):
                where = (
                    "the distribution" if r["disturbance_scale"] == 1 else f"disturbances x {r['disturbance_scale']:g}"
                )
                rows.append((_baseline_label(r["law"]), where, r))
    if "laws" in results:
        laws = results["laws"]
        scales = sorted({r["disturbance_scale"] for r in laws["rows"]})
        for r in laws["rows"]:
            if r["variant"].endswith("tuned") and r["disturbance_scale"] in (scales[0], scales[-1]):
                f = r["disturbance_scale"]
                where = "fresh test samples" if f == 1 else f"fresh test samples, disturbances x {f:g}"
                law = r["variant"].split("_")[0]
                kept = laws["tuning"]["laws"][law]["kept"] == "start"
                label = laws["variants"][r["variant"]] + (": its start kept" if kept else "")
                rows.append((f"{label} (part 8, through the contract)", where, r))
    return rows


def _outcome_table(rows, first_header: str, first) -> list:
    lines = [
        f"| {first_header} "
        + _P_HEAD
        + " violations z1 / z2 / pose / twist | of them at t = 0 | mean RMS position error [m] | mean final position error [m] | mean peak torque [N m] | smallest margin |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        fv = r["family_violations"]
        lines.append(
            f"| {first(r)} | {_p(r['satisfaction'])} | {fv['z1']} / {fv['z2']} / {fv['pose']} / {fv['twist']} | {r['violations_at_start']} | "
            f"{r['rms_position_error_mean']:.4f} | {r['final_position_error_mean']:.4f} | {r['peak_torque_mean']:.3f} | {r['worst_margin_min']:.3f} |"
        )
    return lines + fmt.violating_rows([(first(r), r) for r in rows])


def _grid_table(table: dict, key: str, cell) -> list:
    rn, cn = table["rows"]["name"], table["cols"]["name"]
    rv, cv = table["rows"]["values"], table["cols"]["values"]
    cells = {(c[rn], c[cn]): c for c in table["cells"]}
    lines = [f"| {rn} \\ {cn} | " + " | ".join(f"{v:g}" for v in cv) + " |", "|---" * (len(cv) + 1) + "|"]
    for a in rv:
        lines.append(f"| {a:g} | " + " | ".join(cell(cells[(a, b)][key]) for b in cv) + " |")
    return lines


def _spearman_line(table: dict) -> str:
    parts = []
    for name, s in table["spearman_final_error"].items():
        if s["rho"] is None:
            parts.append(f"{name}: constant")
        else:
            parts.append(f"{name}: rho = {s['rho']:+.2f} (p = {s['p_value']:.2g})")
    return "Spearman rank correlation of the mean final position error with " + "; ".join(parts) + "."


def _header(study, results: dict, machine: dict) -> list:
    """The title, the machine and the wall time of each part."""
    out = [
        "# omnijax study",
        "",
        f"Written by `omnijax study` at scale {study.scale:g}; every number and figure below comes from this run "
        "(its config, seed, versions and devices are in `manifest.json`, all numbers in `study.json`). "
        "Each part's config is in `configs/`, runnable alone with `omnijax simulate|mc|tune`.",
        "",
        f"Machine: {machine['cpu']}, {machine['cpu_count']} cores; JAX {machine['versions']['jax']} on {', '.join(machine['devices'])}.",
        "",
        "| part | wall time [s] | load average at its start |",
        "|---|---|---|",
    ]
    for name, r in results.items():
        load = r.get("load_average_at_start")
        out.append(f"| {name} | {r['wall_s']:.1f} | {'' if load is None else f'{load:.1f}'} |")
    out.append(f"| all | {sum(r['wall_s'] for r in results.values()):.1f} | |")
    return out + ["", "## Headline", "", headline(results), ""]


def _paper(results: dict) -> list:
    """Part 1: the paper's figures and its statements in numbers."""
    out: list = []
    c = results["paper"]["claims"]
    ok = lambda b: "**holds**" if b else "**fails**"  # noqa: E731
    settled = c["settled_error"]
    out += [
        "## 1. The paper reproduced (Sect. 4 scenario, continuous-time controller, float64)",
        "",
        "![Fig. 2](paper/fig2_errors.png)",
        "",
        "![Fig. 3](paper/fig3_tracking.png)",
        "",
        "| statement | measured | verdict |",
        "|---|---|---|",
        f"| every state stays inside its constraint (Theorem 1) | smallest margins z1 {c['min_margin']['z1']:.3f}, z2 {c['min_margin']['z2']:.3f}, pose {c['min_margin']['pose']:.3f}, twist {c['min_margin']['twist']:.3f} (>= 0: inside) | {ok(c['all_constraints_held'])} |",
        f"| the tracking error settles into a small set (Fig. 2) | max \\|z1\\| after {c['settled_after_s']:g} s: {settled[0]:.2e} m, {settled[1]:.2e} m, {settled[2]:.2e} rad = "
        f"{100 * max(c['settled_error_over_barrier']):.2f} % of the barrier | {ok(max(c['settled_error_over_barrier']) < 0.05)} (< 5 % of the barrier) |",
        "",
        f"Peak torques {', '.join(f'{v:.2f}' for v in c['peak_torque_Nm'])} N m.",
        "",
    ]
    return out


def _mc(results: dict) -> list:
    """Part 2: P(hold) by family, the certificate, the outcome distributions."""
    out: list = []
    r = results["mc"]
    o = r["outcome"]
    out += [
        "## 2. Monte Carlo of the paper's gains",
        "",
        f"{r['n']} scenarios of the study's distribution (see `configs/study_mc.toml`); numerical failures: {r['numerical_failures']}.",
        "",
        "| family | violations / n | P(violation) [95 % Clopper-Pearson] | P(violation) [95 % Wilson] | P(hold) |",
        "|---|---|---|---|---|",
    ]
    for fam, p in r["satisfaction"].items():
        hold = fmt.number(p["p_hat"], *p["clopper_pearson"])[0]
        out.append(f"| {fam} | {fmt.count(p)} | {fmt.p_violation(p)} | {fmt.p_violation(p, 'wilson')} | {hold} |")
    listed = fmt.violating_lines(
        r["violating_samples"], r["certificate"]["failures"], "omnijax export-sample OUT/mc INDEX"
    )
    out += [
        "",
        _cert(o["certificate"]),
        *(["", listed[0], ""] + [f"- {line}" for line in listed[1:]] if listed else []),
        "",
        "| outcome | mean | 5 % | median | 95 % | max |",
        "|---|---|---|---|---|---|",
    ]
    for key, d in r["distributions"].items():
        out.append(f"| {key} | {d['mean']:.4g} | {d['q05']:.4g} | {d['q50']:.4g} | {d['q95']:.4g} | {d['max']:.4g} |")
    out += [
        "",
        "![envelopes](mc/envelopes.png)",
        "",
        "![margins](mc/margins_hist.png)",
        "",
        "![estimate](mc/estimate_vs_n.png)",
        "",
    ]
    return out


def _tune(results: dict) -> list:
    """Part 3: the tuner's validation cost, and both gain sets on the fresh test samples."""
    out: list = []
    r = results["tune"]
    runs = {r["method"]: r, **({"cma": r["cma"]} if "cma" in r else {})}
    out += [
        "## 3. Tuning from the paper's gains, certified on fresh samples",
        "",
        f"The default method ({_methods.NAMES[r['method']]}) and CMA-ES on the same problem (see `configs/study_tune.toml`): "
        f"the same parameterisation (log-gains, k_a below {', '.join(f'{v:.4g}' for v in r['ka_limits'])}, the largest "
        "gains that keep every start of the initial-pose box inside the barriers), the same budget of training "
        "rollouts (a value-and-gradient of one scenario counted as "
        f"{r['grad_cost']:g} rollouts; measured here: {_measured(r)}), the same validation schedule. "
        "The wall time includes compiling: one program per batch size (L-BFGS's three training sets, CMA-ES's "
        "population batch), shared by the runs of one process; docs/tune_benchmark.md times the methods warm.",
        "",
        "| method | iterations | training rollouts | counted by the measured ratio | wall time [s] | validation cost: start -> best |",
        "|---|---|---|---|---|---|",
    ]
    for m, run in runs.items():
        out.append(
            f"| {_methods.NAMES[m]} | {run['iterations']} | {run['rollouts']:.0f} | {run['rollouts_measured']:.0f} "
            f"| {run.get('tuner_wall_s', run['wall_s']):.1f} | {run['initial_validation_cost']:.5g} -> {run['best_validation_cost']:.5g} |"
        )
    out += ["", "![validation cost against rollouts](tune/validation.png)", ""]
    if "test" in r:
        test = r["test"]
        labels = [k for k in test if k != "test_index_range"]
        out += [comparison_table(test), ""]
        out += ["| gain | " + " | ".join(labels) + " |", "|---" * (len(labels) + 1) + "|"]
        for k in test["initial"]["gains"]:
            out.append(f"| {k} | " + " | ".join(f"{test[label]['gains'][k]:.4g}" for label in labels) + " |")
        out.append("")
        shown = {"tuned": f"the tuned ({_methods.NAMES[r['method']]})", "cma": "CMA-ES's"}
        for label in labels[1:]:
            d, name = test[label]["test_cost_minus_initial"], shown.get(label, label)
            out.append(
                f"Test cost of {name} gains minus the paper's: {d['mean']:+.4g} ± {d['se']:.2g} (paired std error)."
            )
            out += ["", f"{name[0].upper() + name[1:]} gains: " + _cert(test[label]["certificate"]), ""]
        out += ["Paper's gains, same samples: " + _cert(test["initial"]["certificate"]), ""]
    return out


def _measured(r: dict) -> str:
    m = r.get("measured_grad_cost")
    return "no gradients" if m is None else f"{m:.2f}"


def _sweeps(results: dict) -> list:
    """Part 4: the eps x gamma_d and k_a x k_b grids, with rank correlations."""
    out: list = []
    r = results["sweeps"]
    out += [
        "## 4. Theorem 1's knobs",
        "",
        f"Each grid is one vmapped batch over gains ({r['n_per_point']} scenarios per point, the same scenarios at every point). "
        "The paper claims that a large eps and a small gamma_d shrink the set the tracking error converges to.",
        "",
        "![eps x gamma_d](sweeps/sweep_eps_gamma.png)",
        "",
        "Mean final position error [m]:",
        "",
        *_grid_table(r["eps_gamma"], "final_position_error_mean", lambda v: f"{v:.4f}"),
        "",
        _spearman_line(r["eps_gamma"]),
        "",
        "![ka x kb](sweeps/sweep_ka_kb.png)",
        "",
        "P(violation) [95 % Clopper-Pearson] when k_a and k_b are scaled from the paper's values:",
        "",
        *_grid_table(r["ka_kb"], "satisfaction", fmt.p_violation),
        "",
        "Violations that happen at t = 0 (a start outside a barrier: z2(0) = -J^T (x_d'(0) - k_a z1(0)) grows with k_a):",
        "",
        *_grid_table(r["ka_kb"], "violations_at_start", lambda v: f"{v}"),
        "",
        _spearman_line(r["ka_kb"]),
        "",
    ]
    return out


def _baselines(results: dict) -> list:
    """Part 5: the three laws at each disturbance factor."""
    out: list = []
    rows = results["baselines"]["rows"]
    out += [
        "## 5. Baselines and ablations",
        "",
        'The same backstepping with a quadratic Lyapunov function (`sim.law = "quadratic"`), and the BLF law '
        'without its adaptive law (`"no_adaptation"`, d_hat = 0), on the same scenarios as the paper\'s law; the '
        "disturbance bias and amplitude ranges multiplied by each factor.",
        "",
        *_outcome_table(rows, "law, disturbance x", lambda r: f"{r['law']}, x {r['disturbance_scale']:g}"),
        "",
        "![baselines](baselines/baselines.png)",
        "",
    ]
    return out


def _saturation(results: dict) -> list:
    """Part 6: the outcomes against the torque limit."""
    out: list = []
    r = results["saturation"]
    out += [
        "## 6. Input saturation",
        "",
        f"Per-wheel limits |tau_i| <= tau_max, {r['n_per_level']} scenarios per limit, all limits in one vmapped batch.",
        "",
        *_outcome_table(r["levels"], "tau_max", lambda r: _tmax(r["torque_max"])),
        "",
        "![saturation](saturation/saturation.png)",
        "",
    ]
    return out


_SECTIONS = {
    "paper": _paper,
    "mc": _mc,
    "tune": _tune,
    "sweeps": _sweeps,
    "baselines": _baselines,
    "saturation": _saturation,
    "sensing": sensing_report.section,
    "laws": laws_report.section,
    "robot": robot_report.section,
}


def report(study, results: dict, machine: dict) -> str:
    """The Markdown of report.md: the header, then one section per finished part."""
    out = _header(study, results, machine)
    for name, section in _SECTIONS.items():
        if name in results:
            out += section(results)
    return "\n".join(out) + "\n"
