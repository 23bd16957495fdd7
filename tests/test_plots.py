"""The figure functions, called directly on small inputs: what each figure shows (its axes, the data
of its lines, the barrier lines at +-k, its labels), not only that it draws."""

import math
import types

import numpy as np
import pytest
from scipy import stats

import omnijax as oj
from tests import helpers as H
from tuning import io
from tuning import plots as P
from tuning.falsify import plots as FP
from tuning.mc import plots as MP
from tuning.study import plots as SP
from tuning.tune import plots as TP
from tuning.tune.cost import TERMS

K1, K2 = np.array([0.6, 0.3, 0.8]), np.array([1.2, 1.2, 1.2])


@pytest.fixture(scope="module")
def traj():
    """A 1 s rollout of the paper's scenario (101 grid points)."""
    t, _ = oj.simulate(settings=oj.SimSettings(T=1.0))
    assert np.asarray(t.t).shape == (101,)
    return t


def _size(fig, name):
    assert tuple(fig.get_size_inches()) == pytest.approx(H.FIGSIZE[name]), name


def _is_hline(line, y):
    """An axhline at y: constant y over the whole axes width."""
    return np.array_equal(line.get_ydata(), [y, y]) and np.array_equal(line.get_xdata(), [0, 1])


def _barriers(ax, k):
    """The lines of ax that are not data: exactly the two barrier lines at +-k."""
    hl = [ln for ln in ax.get_lines() if np.array_equal(ln.get_xdata(), [0, 1])]
    assert len(hl) == 2 and sorted(float(ln.get_ydata()[0]) for ln in hl) == [-k, k]
    assert all(ln.get_linestyle() == "--" for ln in hl)
    return [ln for ln in ax.get_lines() if ln not in hl]


def _band(collection, x):
    """(lo, hi) of a fill_between band at the points x, from its polygon."""
    v = collection.get_paths()[0].vertices
    lo = np.array([v[v[:, 0] == xi, 1].min() for xi in x])
    hi = np.array([v[v[:, 0] == xi, 1].max() for xi in x])
    return lo, hi


def _legend(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


# -- tuning.plots: one rollout ---------------------------------------------------------------------


def test_fig2_shows_each_error_component_between_its_barriers(traj):
    fig = P.fig2_errors(traj, K1, K2)
    _size(fig, "fig2_errors")
    assert len(fig.axes) == 6
    t = np.asarray(traj.t)
    for row, (z, k, sub) in enumerate(((traj.z1, K1, 1), (traj.z2, K2, 2))):
        for i in range(3):
            ax = fig.axes[3 * row + i]
            (data,) = _barriers(ax, k[i])
            np.testing.assert_array_equal(data.get_xdata(), t)
            np.testing.assert_array_equal(data.get_ydata(), np.asarray(z)[:, i])
            assert ax.get_ylabel() == f"$z_{{{sub}{i + 1}}}$"
            assert ax.get_xlabel() == ("t [s]" if row == 1 else "")
    assert fig.get_suptitle() == "Tracking errors z1, z2 and their barriers (dashed)"
    assert P.fig2_errors(traj, K1, K2, title="worst case").get_suptitle() == "worst case"


def test_fig3_shows_the_path_against_the_reference_torques_dhat_and_alpha1(traj):
    ref = np.asarray(oj.reference.on_grid(oj.FigureEight(), traj.t).pos)
    fig = P.fig3_tracking(traj, ref)
    _size(fig, "fig3_tracking")
    assert len(fig.axes) == 4
    path, torques, dhat, alpha = fig.axes
    pose, t = np.asarray(traj.pose), np.asarray(traj.t)
    reference, robot, start = path.get_lines()
    np.testing.assert_array_equal(np.c_[reference.get_xdata(), reference.get_ydata()], ref[:, :2])
    np.testing.assert_array_equal(np.c_[robot.get_xdata(), robot.get_ydata()], pose[:, :2])
    np.testing.assert_array_equal(np.r_[start.get_xdata(), start.get_ydata()], pose[0, :2])
    assert _legend(path) == ["reference", "robot", "start"]
    assert (path.get_xlabel(), path.get_ylabel()) == ("x [m]", "y [m]")
    # The path starts off the reference: the paper's initial error (-0.5, 0.2) against x_d(0) = (0, 0).
    np.testing.assert_allclose(ref[0, :2], [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(pose[0, :2], [-0.5, 0.2])
    for ax, field, label in ((torques, "tau", "torque [N m]"), (alpha, "alpha1", r"$\alpha_1$")):
        lines = ax.get_lines()
        assert len(lines) == 3 and ax.get_ylabel() == label
        for i, ln in enumerate(lines):
            np.testing.assert_array_equal(ln.get_xdata(), t)
            np.testing.assert_array_equal(ln.get_ydata(), np.asarray(getattr(traj, field))[:, i])
    assert _legend(torques) == [r"$\tau_1$", r"$\tau_2$", r"$\tau_3$"]
    (d,) = dhat.get_lines()
    np.testing.assert_array_equal(d.get_ydata(), np.asarray(traj.dhat))
    assert dhat.get_ylabel() == r"$\hat d$"


def test_margins_plot_shows_each_familys_smallest_component_and_the_zero_line(traj):
    fig = P.margins_plot(traj)
    _size(fig, "margins_plot")
    (ax,) = fig.axes
    *families, zero = ax.get_lines()
    assert _is_hline(zero, 0.0)
    assert [ln.get_label() for ln in families] == list(oj.FAMILIES) == _legend(ax)
    for ln, m in zip(families, traj.margins):
        np.testing.assert_array_equal(ln.get_ydata(), np.asarray(m).min(axis=1))
    # The paper's run holds every constraint: every plotted margin is positive.
    assert min(ln.get_ydata().min() for ln in families) > 0
    assert ax.get_ylabel() == "min normalised margin"


# -- tuning.mc.plots: a batch of samples -----------------------------------------------------------


def test_envelopes_show_the_percentiles_of_the_batch_between_the_barriers():
    rng = np.random.default_rng(0)
    n, m = 7, 11
    t = np.tile(np.linspace(0.0, 1.0, m), (n, 1))
    z1, z2 = rng.normal(0, 0.1, (n, m, 3)), rng.normal(0, 0.3, (n, m, 3))
    fig = MP.envelopes(types.SimpleNamespace(t=t, z1=z1, z2=z2), oj.Barrier(K1, K2))
    _size(fig, "envelopes")
    assert len(fig.axes) == 6
    for row, (z, k) in enumerate(((z1, K1), (z2, K2))):
        for i in range(3):
            ax = fig.axes[3 * row + i]
            (median,) = _barriers(ax, k[i])
            np.testing.assert_array_equal(median.get_xdata(), t[0])
            np.testing.assert_allclose(median.get_ydata(), np.median(z[:, :, i], axis=0), rtol=1e-14)
            lo, hi = _band(ax.collections[0], t[0])
            np.testing.assert_allclose(lo, np.percentile(z[:, :, i], 5, axis=0), rtol=1e-14)
            np.testing.assert_allclose(hi, np.percentile(z[:, :, i], 95, axis=0), rtol=1e-14)
    assert _legend(fig.axes[0]) == ["5-95 %", "median"]
    assert fig.get_suptitle() == "Envelopes of z1, z2 over 7 sampled scenarios (barriers dashed)"


def test_margin_histograms_count_every_sample_and_give_the_violating_share():
    rng = np.random.default_rng(1)
    n = 200
    samples = {f"min_margin_{fam}": rng.normal(0.3, 0.2, (n, 3)) for fam in oj.FAMILIES}
    fig = MP.margin_histograms(samples)
    _size(fig, "margin_histograms")
    assert len(fig.axes) == 4
    for ax, fam in zip(fig.axes, oj.FAMILIES):
        m = samples[f"min_margin_{fam}"].min(axis=1)
        counts, edges = np.histogram(m, bins=40)
        np.testing.assert_array_equal([p.get_height() for p in ax.patches], counts)
        np.testing.assert_allclose([p.get_x() for p in ax.patches], edges[:-1], rtol=1e-12)
        (zero,) = ax.get_lines()
        assert np.array_equal(zero.get_xdata(), [0, 0])
        assert ax.get_title() == f"{fam}: {100 * np.sum(m < 0) / n:.2f} % < 0"
    assert fig.axes[0].get_ylabel() == "samples"


def _clopper_pearson(k, n, confidence):
    a = 1 - confidence
    lo = stats.beta.ppf(a / 2, k, n - k + 1) if k > 0 else 0.0
    hi = stats.beta.ppf(1 - a / 2, k + 1, n - k) if k < n else 1.0
    return lo, hi


@pytest.mark.parametrize("total", [300, 6])
def test_estimate_vs_n_shows_the_running_estimate_and_its_clopper_pearson_band(total):
    rng = np.random.default_rng(2)
    violated = rng.random(total) < 0.2
    fig = MP.estimate_vs_n({"violated": violated}, 0.9)
    _size(fig, "estimate_vs_n")
    (ax,) = fig.axes
    (line,) = ax.get_lines()
    ns = line.get_xdata()
    assert ns[-1] == total and np.all(np.diff(ns) > 0)
    if total < 10:
        np.testing.assert_array_equal(ns, np.arange(1, total + 1))
    else:
        assert ns[0] == 10 and 20 <= len(ns) <= 40
    ok = np.cumsum(~violated)
    np.testing.assert_allclose(line.get_ydata(), ok[ns - 1] / ns, rtol=1e-14)
    lo, hi = _band(ax.collections[0], ns)
    bounds = np.array([_clopper_pearson(int(ok[n - 1]), int(n), 0.9) for n in ns])
    np.testing.assert_allclose(lo, bounds[:, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(hi, bounds[:, 1], rtol=1e-9, atol=1e-12)
    assert ax.get_xscale() == "log" and ax.get_ylabel() == "P(all constraints hold)"
    assert _legend(ax) == ["Clopper-Pearson 90%", "estimate"]


# -- tuning.tune.plots -------------------------------------------------------------------------------


def test_learning_curves_show_loss_validation_terms_and_gains():
    steps = np.arange(1, 7)
    history = [
        {
            "iteration": int(s),
            "rollouts": 100.0 * s,
            "loss": 1.0 / s,
            "tracking": 0.5 / s,
            "barrier": 0.1 * s,
            "effort": 0.0,  # never > 0: not drawn on a log axis
            "state": 0.2,
            "violating": 0.0,
            "grad_norm": 0.3,
            **{f"ka{i}": 1.5 + 0.01 * s for i in (1, 2, 3)},
            **{f"kb{i}": 2.0 - 0.02 * s for i in (1, 2, 3)},
            "eps": 3.0,
            "gamma_d": 4.0 + 0.1 * s,
        }
        for s in steps
    ]
    val = [(0, 1.2), (300, 0.5), (600, 0.3)]
    fig = TP.learning_curves(history, val, "lbfgs")
    _size(fig, "learning_curves")
    loss_ax, terms_ax, gains_ax = fig.axes
    train, valid = loss_ax.get_lines()
    np.testing.assert_array_equal(train.get_xdata(), 100.0 * steps)  # against the training rollouts
    np.testing.assert_allclose(train.get_ydata(), 1.0 / steps, rtol=1e-15)
    np.testing.assert_array_equal(valid.get_xdata(), [0, 300, 600])
    np.testing.assert_array_equal(valid.get_ydata(), [1.2, 0.5, 0.3])
    assert loss_ax.get_yscale() == "log" and _legend(loss_ax) == ["training loss", "validation cost"]
    drawn = [t for t in TERMS if t != "effort"]
    assert [ln.get_label() for ln in terms_ax.get_lines()] == drawn
    for ln, name in zip(terms_ax.get_lines(), drawn):
        np.testing.assert_array_equal(ln.get_ydata(), [r[name] for r in history])
    gains = ["ka1", "ka2", "ka3", "kb1", "kb2", "kb3", "eps", "gamma_d"]
    assert [ln.get_label() for ln in gains_ax.get_lines()] == gains
    for ln, name in zip(gains_ax.get_lines(), gains):
        np.testing.assert_array_equal(ln.get_ydata(), [r[name] for r in history])
    assert gains_ax.get_ylabel() == "gain" and loss_ax.get_title() == "method: lbfgs"
    assert all(ax.get_xlabel() == "training rollouts" for ax in fig.axes)
    # No validation yet: the training curve alone.
    assert len(TP.learning_curves(history, []).axes[0].get_lines()[1].get_xdata()) == 0


# -- tuning.falsify.plots --------------------------------------------------------------------------


def test_budget_curves_step_through_each_methods_best_so_far_margin():
    result = {
        "family": "z1",
        "grad_cost": 5,
        "budget_rollouts": 60,
        "gradient": {"curve": [[20, 0.4], [40, 0.1], [60, -0.05]]},
        "random": {"curve": [[20, 0.5], [40, 0.45], [60, 0.45]]},
    }
    fig = FP.budget_curves(result)
    _size(fig, "budget_curves")
    (ax,) = fig.axes
    gradient, random, zero = ax.get_lines()
    for ln, name in ((gradient, "gradient"), (random, "random")):
        c = np.asarray(result[name]["curve"], float)
        assert ln.get_drawstyle() == "steps-post"
        np.testing.assert_array_equal(ln.get_xdata(), c[:, 0])
        np.testing.assert_array_equal(ln.get_ydata(), c[:, 1])
    assert _is_hline(zero, 0.0)
    assert _legend(ax) == ["projected gradient (Adam)", "random search"]
    assert ax.get_xlabel() == "rollouts spent (one gradient = 5 rollouts)"
    assert ax.get_title() == "Falsification, family z1: budget 60 rollouts"
    without = FP.budget_curves({k: v for k, v in result.items() if k != "random"})
    assert _legend(without.axes[0]) == ["projected gradient (Adam)"]


# -- tuning.study.plots ----------------------------------------------------------------------------


def _sat(k, n):
    lo, hi = _clopper_pearson(k, n, 0.95)
    return {"successes": k, "n": n, "p_hat": k / n, "clopper_pearson": [lo, hi]}


def test_heatmaps_show_the_grid_of_final_errors_and_probabilities():
    rows, cols = [0.3, 3.0], [0.5, 4.0, 16.0]
    err = np.array([[0.02, 0.03, 0.05], [0.004, 0.006, 0.01]])
    ok = np.array([[10, 9, 7], [10, 10, 8]])
    cells = [
        {"eps": a, "gamma_d": b, "n": 10, "final_position_error_mean": err[i, j], "satisfaction": _sat(ok[i, j], 10)}
        for i, a in enumerate(rows)
        for j, b in enumerate(cols)
    ]
    table = {"rows": {"name": "eps", "values": rows}, "cols": {"name": "gamma_d", "values": cols}, "cells": cells}
    fig = SP.heatmaps(table)
    _size(fig, "heatmaps")
    assert len(fig.axes) == 4  # two panels and their colour bars
    for ax, z in ((fig.axes[0], err), (fig.axes[1], ok / 10)):
        (im,) = ax.images
        np.testing.assert_array_equal(im.get_array(), z)  # rows: eps, columns: gamma_d
        assert [t.get_text() for t in ax.texts] == [f"{v:.3g}" for v in z.ravel()]
        assert [t.get_text() for t in ax.get_xticklabels()] == ["0.5", "4", "16"]
        assert [t.get_text() for t in ax.get_yticklabels()] == ["0.3", "3"]
        assert (ax.get_xlabel(), ax.get_ylabel()) == (r"$\gamma_d$", r"$\varepsilon$")
    assert fig.axes[0].images[0].norm.vmin == 0.004 and fig.axes[0].images[0].norm.vmax == 0.05
    assert fig.axes[1].images[0].get_clim() == (0.0, 1.0)
    assert fig.get_suptitle().endswith("6 gain sets x 10 scenarios, one vmapped batch")


def _outcome(k, n, rms, final=0.01):
    return {"n": n, "satisfaction": _sat(k, n), "rms_position_error_mean": rms, "final_position_error_mean": final}


def test_baselines_show_each_laws_probability_with_its_interval_and_its_error():
    labels = {"blf": "BLF", "quadratic": "quadratic", "no_adaptation": "no adaptation"}
    scales = [1.0, 3.0]
    rows = [
        {"law": law, "disturbance_scale": f, **_outcome(20 - 3 * k - 2 * j, 20, 0.01 * (1 + k + j))}
        for j, f in enumerate(scales)
        for k, law in enumerate(labels)
    ]
    fig = SP.baselines(rows, labels)
    _size(fig, "baselines")
    p_ax, err_ax = fig.axes
    assert len(p_ax.containers) == 3 and _legend(p_ax) == list(labels.values())
    for k, (law, bars) in enumerate(zip(labels, p_ax.containers)):
        mine = [r for r in rows if r["law"] == law]
        x = np.array(scales) * (1 + 0.02 * (k - 1))  # side by side around each factor
        p = [r["satisfaction"]["p_hat"] for r in mine]
        data, _, (segments,) = bars.lines
        np.testing.assert_allclose(data.get_xdata(), x, rtol=1e-15)
        np.testing.assert_array_equal(data.get_ydata(), p)
        # Each bar spans the Clopper-Pearson interval.
        spans = np.array([[s[0][1], s[1][1]] for s in segments.get_segments()])
        np.testing.assert_allclose(spans, [r["satisfaction"]["clopper_pearson"] for r in mine], atol=1e-12)
        ln = err_ax.get_lines()[k]
        np.testing.assert_array_equal(ln.get_ydata(), [r["rms_position_error_mean"] for r in mine])
    assert err_ax.get_ylabel() == "mean RMS position error [m]"


@pytest.mark.parametrize("no_limit", [math.inf, "inf"], ids=["float", "json-string"])
def test_saturation_orders_the_limits_and_draws_no_limit_at_the_right(no_limit):
    rows = [
        {"torque_max": no_limit, **_outcome(30, 30, 0.010, 0.002)},
        {"torque_max": 4.0, **_outcome(28, 30, 0.012, 0.003)},
        {"torque_max": 0.5, **_outcome(12, 30, 0.080, 0.040)},
    ]
    fig = SP.saturation(rows)
    _size(fig, "saturation")
    p_ax, err_ax = fig.axes
    (bars,) = p_ax.containers
    order = [2, 1, 0]  # 0.5, 4, then no limit drawn at 2 x the largest finite limit
    np.testing.assert_array_equal(bars.lines[0].get_xdata(), [0.5, 4.0, 8.0])
    np.testing.assert_array_equal(bars.lines[0].get_ydata(), [rows[i]["satisfaction"]["p_hat"] for i in order])
    rms, final = err_ax.get_lines()
    np.testing.assert_array_equal(rms.get_ydata(), [rows[i]["rms_position_error_mean"] for i in order])
    np.testing.assert_array_equal(final.get_ydata(), [rows[i]["final_position_error_mean"] for i in order])
    for ax in fig.axes:
        assert ax.get_xscale() == "log"
        assert [t.get_text() for t in ax.get_xticklabels()] == ["0.5", "4", "none"]
    assert err_ax.get_yscale() == "log"
    assert fig.get_suptitle() == "Input saturation |tau_i| <= tau_max, 30 scenarios per limit"


def test_a_saved_figure_is_a_png_of_its_figsize_at_the_dpi(traj, tmp_path):
    H.assert_png(io.save_figure(P.margins_plot(traj), tmp_path / "m.png"), "margins_plot")
    with pytest.raises(AssertionError):  # the check can fail: another figure's size
        H.assert_png(tmp_path / "m.png", "fig2_errors")


def _sensing_result(grid, levels):
    variants = {"blf_paper": "BLF, paper's gains", "quadratic_paper": "quadratic"}
    rows = {
        v: [
            {**_outcome(20 - k - j, 20, 0.01 * (1 + k + j)), "peak_barrier_torque_mean": 10.0**j}
            for j in range(len(levels))
        ]
        for k, v in enumerate(variants)
    }
    return {"n_per_point": 20, "variants": variants, "grids": {grid: {"levels": levels, "rows": rows}}}


@pytest.mark.parametrize(
    ("grid", "levels", "x", "labels", "scale"),
    [
        ("pose_noise_std", [0.0, 0.01, 0.1], [0.005, 0.01, 0.1], ["0", "0.01", "0.1"], "log"),
        ("delay_periods", [0, 1, 4], [0.0, 1.0, 4.0], ["0", "1", "4"], "linear"),
        ("encoder_counts", [math.inf, 256, 16], [512.0, 256.0, 16.0], ["none", "256", "16"], "log"),
    ],
)
def test_sensing_draws_each_variant_against_the_grid(grid, levels, x, labels, scale):
    # No noise at half the smallest std, no quantisation at twice the largest count (on an axis
    # that falls to the right), one line per variant side by side, P(hold) with its interval.
    result = _sensing_result(grid, levels)
    fig = SP.sensing(grid, result)
    _size(fig, "sensing")
    p_ax, err_ax, barrier_ax = fig.axes
    assert len(p_ax.containers) == 2 and _legend(p_ax) == list(result["variants"].values())
    for k, (variant, bars) in enumerate(zip(result["variants"], p_ax.containers)):
        rows = result["grids"][grid]["rows"][variant]
        xs = np.array(x) * (1 + 0.03 * (k - 1)) if scale == "log" else np.array(x) + 0.06 * (k - 1)
        data, _, (segments,) = bars.lines
        np.testing.assert_allclose(data.get_xdata(), xs, rtol=1e-12)
        np.testing.assert_array_equal(data.get_ydata(), [r["satisfaction"]["p_hat"] for r in rows])
        spans = np.array([[s[0][1], s[1][1]] for s in segments.get_segments()])
        np.testing.assert_allclose(spans, [r["satisfaction"]["clopper_pearson"] for r in rows], atol=1e-12)
        np.testing.assert_array_equal(err_ax.get_lines()[k].get_ydata(), [r["rms_position_error_mean"] for r in rows])
        np.testing.assert_array_equal(barrier_ax.get_lines()[k].get_ydata(), [1.0, 10.0, 100.0])
    for ax in fig.axes:
        assert ax.get_xscale() == scale
        assert [t.get_text() for t in ax.get_xticklabels()] == labels
        assert ax.xaxis_inverted() == (grid == "encoder_counts")
    assert barrier_ax.get_yscale() == "log"
    assert fig.get_suptitle().endswith("20 scenarios per point, the same at every point")
