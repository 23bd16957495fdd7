"""Theorem 1's precondition over a box of initial states (`tuning.mc.start`): the exact extent of
|z2(0)| against a brute-force grid of the box, the largest feasible k_a, and the refusal of a config
whose box puts a start outside the barrier."""

import math

import numpy as np
import pytest

import omnijax as oj
from omnijax.schema import ConfigError
from tuning import mc
from tuning.mc import start

# The study's initial-pose box: errors filling most of the barrier, headings over 1.3 rad.
BOX = start.start_box([-0.5, -0.25, 0.135], [0.5, 0.25, 1.435], [0.0] * 3, [0.0] * 3, oj.FigureEight())
K2 = np.array([1.2, 1.2, 1.2])


def _brute(box, ka, n=41, twist_points=3):
    """max |z2_i(0)| over a grid of the box (poses and twists), the law written out in NumPy."""
    axes = [np.linspace(box.pose_lo[i], box.pose_hi[i], n if i < 2 else 8 * n) for i in range(3)]
    axes += [np.linspace(box.twist_lo[i], box.twist_hi[i], twist_points) for i in range(3)]
    x, y, th, vx, vy, w = np.meshgrid(*axes, indexing="ij", sparse=True)
    z1 = [x - box.ref_pos[0], y - box.ref_pos[1], th - box.ref_pos[2]]
    wx, wy, wt = (box.ref_vel[i] - ka[i] * z1[i] for i in range(3))
    alpha = [np.cos(th) * wx + np.sin(th) * wy, -np.sin(th) * wx + np.cos(th) * wy, wt]
    return np.array([np.abs(t - a).max() for t, a in zip((vx, vy, w), alpha)])


@pytest.mark.parametrize("ka", [(1.5, 1.5, 1.5), (2.0, 1.0, 0.5), (0.3, 2.5, 1.0), (4.0, 0.1, 3.0)])
def test_the_exact_extent_bounds_a_fine_grid_and_is_reached_by_it(ka):
    exact = np.asarray(start.z2_extent(BOX, ka))
    grid = _brute(BOX, ka)
    # The grid never exceeds the exact maximum, and comes within its resolution of it (the extremes
    # of alpha1 over the heading are smooth maxima: second order in the grid step).
    assert np.all(grid <= exact + 1e-12)
    np.testing.assert_allclose(grid, exact, rtol=0, atol=2e-4)


def test_the_extent_is_exact_with_twists_in_the_box_too():
    box = start.start_box([-0.3, 0.0, 0.2], [0.2, 0.2, 0.9], [-0.2, 0.0, -0.1], [0.1, 0.3, 0.2], oj.FigureEight())
    exact = np.asarray(start.z2_extent(box, (1.2, 0.8, 2.0)))
    grid = _brute(box, (1.2, 0.8, 2.0), twist_points=5)
    assert np.all(grid <= exact + 1e-12)
    np.testing.assert_allclose(grid, exact, atol=2e-4)


def test_the_largest_feasible_k_a_agrees_with_a_brute_force_check():
    h = start.ka_limits(BOX, K2)
    assert h[0] == h[1] and 1.5 < h[0] < 2.0 and h[2] > 1.5
    # Just below the limits every gain of the box (its corners suffice: |z2| is convex in k_a) keeps
    # every start of the fine grid inside the barrier; just above, a start of the grid leaves it.
    for scale, inside in ((1 - 1e-3, True), (1 + 1e-3, False)):
        lim = h * scale
        corners = [(a, b, c) for a in (0.0, lim[0]) for b in (0.0, lim[1]) for c in (0.0, lim[2])]
        worst = np.max([_brute(BOX, ka, n=61) for ka in corners], axis=0)
        assert np.all(worst < K2) == inside, (scale, worst)
    # The scale along the paper's gains: the largest s with s * 1.5 feasible is the same limit.
    assert start.feasible_scale(BOX, (1.5, 1.5, 1.5), K2) * 1.5 == pytest.approx(min(h), rel=1e-9)


def test_a_box_that_makes_the_papers_k_a_infeasible_is_refused_naming_the_fields():
    wide = {"initial": {"pose": [{"uniform": [-0.58, 0.58]}, {"uniform": [-0.29, 0.29]}, {"uniform": [0.0, 1.55]}]}}
    with pytest.raises(ConfigError) as e:
        mc.from_dict(wide)
    msg = str(e.value)
    assert "initial.twist[0] with the sampled initial pose and gains.ka = [1.5, 1.5, 1.5]" in msg
    assert "barrier.k2[0] = 1.2" in msg and "Theorem 1" in msg
    scale = float(msg.rsplit("largest feasible gains.ka is ", 1)[1].split(" ")[0])
    assert 0.5 < scale < 1.0
    # The same box with the gains scaled into the feasible range is accepted.
    ka = [1.5 * scale * 0.99] * 3
    mc.from_dict({**wide, "gains": {"ka": ka}})
    assert math.isfinite(scale)
