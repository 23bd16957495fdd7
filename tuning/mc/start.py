"""Theorem 1's precondition over a box of initial states: every start inside both barriers.

At t = 0 the errors are z1 = pose - x1d(0) and z2 = twist - alpha1 with
alpha1 = J(theta)^T w, w = x1d'(0) - K_a z1, theta the initial heading (the pose's third component):

    alpha1_x =  cos(theta) w_x + sin(theta) w_y,   alpha1_y = -sin(theta) w_x + cos(theta) w_y,
    alpha1_theta = w_theta = x1d'_theta(0) - k_a3 (theta - theta_d(0)).

Over a box of poses and twists (`StartBox`), |z1| is largest at a corner. For alpha1_x and alpha1_y:
at a fixed heading they are affine in (z1_x, z1_y), so their extremes lie at the four corners of
that rectangle; at a fixed corner they are A cos(theta) + B sin(theta), whose extremes over an
interval of headings lie at its ends or at the stationary points atan2(B, A) and atan2(B, A) + pi
inside it. The extremes over the box are therefore attained on a finite set of candidates (4
corners x 4 headings, twists at their ends), and `z2_extent` is exact, not a bound. Written in
NumPy: it runs on concrete values only (the config checks, the tuner's k_a limits, whose bisections
call it hundreds of times), where JAX's op-by-op dispatch cost 1.8 s per tuner.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from omnijax import reference as _reference

__all__ = ["StartBox", "feasible_scale", "ka_limits", "largest", "of_config", "start_box", "z1_extent", "z2_extent"]


class StartBox(NamedTuple):
    """A box of initial states and the reference at t = 0; each field shape=(3,).

    pose_lo, pose_hi [m, m, rad]; twist_lo, twist_hi [m/s, m/s, rad/s]; ref_pos = x1d(0);
    ref_vel = x1d'(0). A component that is not sampled has lo = hi.
    """

    pose_lo: Any
    pose_hi: Any
    twist_lo: Any
    twist_hi: Any
    ref_pos: Any
    ref_vel: Any


def start_box(pose_lo, pose_hi, twist_lo, twist_hi, reference) -> StartBox:
    """The box with the reference's x1d(0) and x1d'(0)."""
    ref = _reference.evaluate(_reference.as_reference(reference), jnp.asarray(0.0))
    arrays = (pose_lo, pose_hi, twist_lo, twist_hi, ref.pos, ref.vel)
    return StartBox(*(np.asarray(a, float) for a in arrays))


def of_config(cfg, sampled) -> StartBox:
    """The box of a Monte Carlo config's initial states: its nominal `[initial]` pose and twist,
    each sampled component (`tuning.mc.scenarios.Sampled`) spread over its support."""
    lo = {"pose": np.asarray(cfg.scenario.initial.pose, float).copy()}
    lo["twist"] = np.asarray(cfg.scenario.initial.twist, float).copy()
    hi = {k: v.copy() for k, v in lo.items()}
    for s in sampled:
        if s.section == "initial" and s.key in lo:
            lo[s.key][s.index], hi[s.key][s.index] = s.support()
    return start_box(lo["pose"], hi["pose"], lo["twist"], hi["twist"], cfg.reference)


def z1_extent(box: StartBox):
    """max |z1_i(0)| over the box, shape=(3,)."""
    pos = np.asarray(box.ref_pos)
    return np.maximum(np.abs(np.asarray(box.pose_lo) - pos), np.abs(np.asarray(box.pose_hi) - pos))


def _headings(lo, hi, a, b):
    """Candidate headings (n, 4) where a cos + b sin (a, b of shape (n,)) is extreme over [lo, hi]:
    the two ends and the two stationary points, each replaced by an end when outside the interval."""
    star = np.arctan2(b, a)
    out = [np.broadcast_to(lo, star.shape), np.broadcast_to(hi, star.shape)]
    for phase in (0.0, np.pi):
        t = star + phase
        # the representative of t + 2 pi k closest above lo
        t = lo + np.mod(t - lo, 2 * np.pi)
        out.append(np.where(t <= hi, t, lo))
    return np.stack(out, axis=-1)


def z2_extent(box: StartBox, ka):
    """max |z2_i(0)| over the box for the gains K_a = diag(ka), shape=(3,) (exact; see the module)."""
    ka = np.asarray(ka)
    lo, hi = np.asarray(box.pose_lo), np.asarray(box.pose_hi)
    pos, vel = np.asarray(box.ref_pos), np.asarray(box.ref_vel)
    # The four corners of the (z1_x, z1_y) rectangle, and w_x, w_y there.
    zx = np.stack([lo[0], hi[0], lo[0], hi[0]]) - pos[0]
    zy = np.stack([lo[1], lo[1], hi[1], hi[1]]) - pos[1]
    wx, wy = vel[0] - ka[0] * zx, vel[1] - ka[1] * zy
    extremes = []
    for a, b in ((wx, wy), (wy, -wx)):  # alpha1_x = wx cos + wy sin; alpha1_y = wy cos - wx sin
        th = _headings(lo[2], hi[2], a, b)  # (4 corners, 4 headings)
        values = a[:, None] * np.cos(th) + b[:, None] * np.sin(th)
        extremes.append((np.min(values), np.max(values)))
    w_th = vel[2] - ka[2] * (np.stack([lo[2], hi[2]]) - pos[2])
    extremes.append((np.min(w_th), np.max(w_th)))
    alpha_min = np.stack([e[0] for e in extremes])
    alpha_max = np.stack([e[1] for e in extremes])
    t_lo, t_hi = np.asarray(box.twist_lo), np.asarray(box.twist_hi)
    return np.maximum(np.abs(t_hi - alpha_min), np.abs(t_lo - alpha_max))


def feasible_scale(box: StartBox, ka, k2, s_max: float = 1e3, iterations: int = 60) -> float:
    """The largest s in [0, s_max] with max |z2(0)| < k2 over the box for the gains s * ka.

    max |z2_i(0)| is a maximum of absolute values of functions affine in s, hence convex in s, so
    the feasible s form an interval; this bisects for its upper end, starting from a feasible s
    (1 if the gains are feasible; 0 otherwise, and 0 if even s = 0 is not). Returns s_max when the
    whole range is feasible.
    """
    ka, k2 = np.asarray(ka, float), np.asarray(k2, float)

    def feasible(s):
        return bool(np.all(np.asarray(z2_extent(box, s * ka)) < k2))

    lo = 1.0 if feasible(1.0) else 0.0
    return largest(feasible, lo, s_max, iterations) if feasible(lo) else 0.0


def largest(ok, lo: float, s_max: float, iterations: int) -> float:
    """The upper end of the interval {s <= s_max: ok(s)} that holds lo (ok(lo) is true), by bisection."""
    if ok(s_max):
        return s_max
    hi = s_max
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def ka_limits(box: StartBox, k2, s_max: float = 1e3, iterations: int = 60) -> np.ndarray:
    """Upper limits (h_xy, h_xy, h_theta) of a box of gains 0 < k_a1, k_a2 <= h_xy, 0 < k_a3 <= h_theta
    whose every member keeps every start of `box` inside the z2 barrier (max |z2(0)| < k2).

    z2's x and y components depend on k_a1 and k_a2 only, its theta component on k_a3 only; each
    is a maximum of absolute values of functions affine in k_a, hence convex in k_a, so a box of
    gains is feasible if and only if its corners are. Each limit is a bisection on the corner
    (h, h) (resp. h) of the box that starts at 0; 0 if even k_a = 0 is infeasible, s_max if every
    gain up to it is feasible.
    """
    k2 = np.asarray(k2, float)

    def xy(h):
        corners = [(a, b) for a in (0.0, h) for b in (0.0, h)]
        return all(np.all(np.asarray(z2_extent(box, [a, b, 0.0]))[:2] < k2[:2]) for a, b in corners)

    def th(h):
        return all(float(np.asarray(z2_extent(box, [0.0, 0.0, c]))[2]) < k2[2] for c in (0.0, h))

    h_xy, h_th = (largest(ok, 0.0, s_max, iterations) if ok(0.0) else 0.0 for ok in (xy, th))
    return np.array([h_xy, h_xy, h_th])
