"""Baselines of `omnijax bench`: the closed loop a user would otherwise write, on the same scenarios.

  * `numpy_rollout`: the same RK4 loop on omnijax's grid, hand-vectorised in NumPy as a structure
    of arrays (every state component an (N,) array, the batch the minor axis, the only Python loop
    over time steps);
  * `solve_ivp_final`: scipy's `solve_ivp`, one scenario at a time, on the same vector field;
  * `control_final`: python-control's `NonlinearIOSystem` + `input_output_response`, one scenario at
    a time (optional: `pip install omnijax[bench]`; None when python-control is not installed).

The scenarios (`draw_batch`) are the paper's robot (continuous mode, figure-eight reference, BLF
controller (10), (12), plant = the nominal model) with a per-sample initial pose and disturbance
bias + amp cos(freq t + phase). They are drawn to stay inside the barriers, so that the NumPy loop,
which does not implement omnijax's violation freezing or non-finite refusal, is the same
computation. The full-state families (pose, twist) are unbounded (margins identically 1) and are
not tracked here.
"""

from __future__ import annotations

import math
import time

import jax
import numpy as np

import omnijax
from omnijax.barrier import MARGIN_FLOOR


# --------------------------------------------------------------------------------------------------
# The batch of scenarios, shared by every implementation
# --------------------------------------------------------------------------------------------------


def draw_batch(n: int, seed: int) -> dict:
    """Per-sample draws (float64, shape (n, 3)): initial poses around the paper's (-0.5, 0.2, 0.1)
    and disturbance parameters. The perturbations keep every initial error inside the barriers
    (worst initial margin of the paper's pose is 0.14; +-0.05 leaves >= 0.07)."""
    rng = np.random.default_rng(seed)
    pose = np.array([-0.5, 0.2, 0.1]) + rng.uniform(-0.05, 0.05, (n, 3))
    return dict(
        pose=pose,
        bias=rng.uniform(-0.02, 0.02, (n, 3)),  # [m/s^2, m/s^2, rad/s^2]
        amp=rng.uniform(0.0, 0.2, (n, 3)),  # same units
        freq=rng.uniform(0.02, 1.0, (n, 3)),  # [rad/s]; the paper's is 0.02
        phase=rng.uniform(0.0, 2.0 * math.pi, (n, 3)),  # [rad]
    )


def sub_batch(batch: dict, idx) -> dict:
    """The scenarios `idx` (a slice or index array) of a batch."""
    return {k: v[idx] for k, v in batch.items()}


def _arrays(tree, dtype):
    """Every leaf of a (nested) NamedTuple as a NumPy array of `dtype`, so that vmap sees one array
    per field (a tuple default like (0.0, 0.0, 0.0) would otherwise be three pytree leaves, and
    ((), (), ()) none at all)."""
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        return type(tree)(*(_arrays(v, dtype) for v in tree))
    return np.asarray(tree, dtype=dtype)


SCENARIO_AXES = omnijax.Scenario(
    plant=None,
    disturbance=omnijax.Disturbance(0, 0, 0, 0, None, None, None, None, None, None, None),
    initial=omnijax.InitialState(pose=0, twist=None, d_hat=None),
)  # vmap in_axes of `jax_inputs`' scenario: only the drawn leaves are batched


def jax_inputs(batch: dict, dtype):
    """(controller, scenario, reference, bounds) of the batch for omnijax, as NumPy arrays of dtype.

    Batched leaves (initial pose, disturbance bias/amp/freq/phase) carry a leading axis of size N
    (vmap in_axes `SCENARIO_AXES`); everything else is unbatched and stays so inside the rollout.
    """
    scenario = _arrays(omnijax.Scenario(), dtype)
    scenario = scenario._replace(
        disturbance=scenario.disturbance._replace(
            **{k: batch[k].astype(dtype) for k in ("bias", "amp", "freq", "phase")}
        ),
        initial=scenario.initial._replace(pose=batch["pose"].astype(dtype)),
    )
    controller = _arrays(omnijax.Controller(), dtype)
    return controller, scenario, _arrays(omnijax.FigureEight(), dtype), _arrays(omnijax.StateBounds(), dtype)


def batched_simulate(settings: omnijax.SimSettings, save_trajectory: bool = False):
    """jit(vmap(simulate)) over the scenario (`SCENARIO_AXES`); controller, reference and bounds
    are shared by the batch."""

    def one(controller, scenario, reference, bounds):
        return omnijax.simulate(controller, scenario, reference, bounds, settings, save_trajectory)

    return jax.jit(jax.vmap(one, in_axes=(None, SCENARIO_AXES, None, None)))


def final_state(traj) -> np.ndarray:
    """The final state (7, n) of a batched `Trajectory`, in `closed_loop`'s row order."""
    return np.concatenate(
        [np.asarray(traj.pose[:, -1]), np.asarray(traj.twist[:, -1]), np.asarray(traj.dhat[:, -1, None])], axis=1
    ).T.astype(np.float64)


# --------------------------------------------------------------------------------------------------
# NumPy: the same closed loop, hand-vectorised (structure of arrays, batch as the minor axis)
# --------------------------------------------------------------------------------------------------


def _col(x, dtype):
    """A (3,) parameter as a (3, 1) column that broadcasts against (3, N) blocks."""
    return np.asarray(x, dtype=np.float64).reshape(3, 1).astype(dtype)


def closed_loop(batch: dict, dtype):
    """The closed loop of the batch as NumPy functions: (field, reference, disturbance, y0).

    field(ref, dist, y, out) writes y' (7, N) into out and returns (z1, z2, tau) of that state;
    reference(t) is (pos, vel, acc) as one (3, 3, 1) array; disturbance(t, out) writes d(t) (3, N);
    y0 is the initial state (7, N). Layout: the state is one (7, N) array whose rows are x, y,
    theta, v_x, v_y, omega, d_hat; rows are contiguous (N,) arrays, so per-component arithmetic
    (rotations) works on rows and component-wise arithmetic on (3, N) blocks with (3, 1)
    coefficient columns, one NumPy call each. Everything time-only -- the reference and its
    derivatives -- is a scalar per stage time, shared by the whole batch, as under omnijax's vmap.
    """
    dt_ = np.dtype(dtype).type
    ctrl = omnijax.Controller()
    fig8 = omnijax.FigureEight()
    dist0 = omnijax.Disturbance()
    init = omnijax.InitialState()

    # ---- constants, hoisted out of the time loop -------------------------------------------------
    def coefs(params):
        """A (3, 1), a2, B and B^-1 of eq. (3) ("printed" input matrix), computed in float64."""
        Iv, Iw, m, c, k, L, r = (float(v) for v in params)
        den_t, den_r = 3.0 * Iw + 2.0 * m * r**2, 3.0 * Iw * L**2 + Iv * r**2
        a1, a2, a3 = -3.0 * c / den_t, 2.0 * m * r**2 / den_t, -3.0 * c * L**2 / den_r
        b1, b2 = k * r / den_t, k * r * L / den_r
        B = np.array([[-b1, -b1, 2.0 * b2], [math.sqrt(3.0) * b1, -math.sqrt(3.0) * b1, 0.0], [b2, b2, b2]])
        return _col([a1, a1, a3], dtype), dt_(a2), B.astype(dtype), np.linalg.inv(B)

    A_c, a2_c, _, Binv_c = coefs(ctrl.model)  # the controller's nominal model
    A_p, a2_p, B_p, _ = coefs(omnijax.Scenario().plant)  # the true plant (= nominal here)
    neg_Binv = (-Binv_c).astype(dtype)  # tau = -B^-1 v: the sign is folded in (exact)
    ka, kb = _col(ctrl.gains.ka, dtype), _col(ctrl.gains.kb, dtype)
    eps, gamma = dt_(ctrl.gains.eps), dt_(ctrl.gains.gamma_d)
    k1, k2 = _col(ctrl.barrier.k1, dtype), _col(ctrl.barrier.k2, dtype)
    hi1, hi2 = (1.0 - MARGIN_FLOOR) * k1, (1.0 - MARGIN_FLOOR) * k2  # clip_to_barrier's bounds
    lo1, lo2 = -hi1, -hi2
    tmax = np.asarray(ctrl.torque_max, np.float64)
    saturate = bool(np.any(np.isfinite(tmax)))
    tmax = _col(tmax, dtype)

    # Disturbance, per sample: (3, N) blocks. The step term is unbatched (a scalar test per stage
    # time); the default has step_size 0 and no noise terms, exactly zero in omnijax too.
    bias, amp, freq, phase = (np.ascontiguousarray(batch[k].T, dtype=dtype) for k in ("bias", "amp", "freq", "phase"))
    step_time = float(dist0.step_time)
    step_size = _col(dist0.step_size, dtype)
    has_step = bool(np.any(step_size != 0))
    assert np.size(dist0.noise_amp) == 0, "the NumPy baseline has no band-limited noise terms"

    # Reference: the paper's figure eight and its two derivatives, by hand.
    wx, wy, wt = (2.0 * math.pi / float(p) for p in (fig8.x_period, fig8.y_period, fig8.theta_period))
    xa, ya, ta = float(fig8.x_amp), float(fig8.y_amp), float(fig8.theta_amp)

    def reference(t):
        """(pos, vel, acc) at scalar time t, as one (3, 3, 1) array: ref[0] = pos, etc."""
        t = float(t)
        sx, cx, sy, cy = math.sin(wx * t), math.cos(wx * t), math.sin(wy * t), math.cos(wy * t)
        st, ct = math.sin(wt * t), math.cos(wt * t)
        return np.array(
            [
                [[xa * sx], [ya * sy], [ta * ct]],
                [[xa * wx * cx], [ya * wy * cy], [-ta * wt * st]],
                [[-xa * wx * wx * sx], [-ya * wy * wy * sy], [-ta * wt * wt * ct]],
            ],
            dtype=dtype,
        )

    def disturbance(t, out):
        """d(t) for every sample, into out (3, N)."""
        np.multiply(freq, t, out=out)
        out += phase
        np.cos(out, out=out)
        out *= amp
        out += bias
        if has_step and t >= step_time:
            out += step_size
        return out

    n = bias.shape[1]

    def field(ref, dist, y, out):
        """The closed-loop vector field at one stage: writes y' into out (7, N); returns
        (z1, z2, tau), what the summary records at a grid point."""
        pos, vel, acc = ref
        x1, x2 = y[0:3], y[3:6]
        th, vx, vy, om, dh = y[2], y[3], y[4], y[5], y[6]
        c, s = np.cos(th), np.sin(th)  # shared by J, J^T and Jdot

        # Errors: z1 = x1 - x1d, alpha1 = J^T (x1d' - Ka z1), z2 = x2 - alpha1 (unclipped).
        z1 = x1 - pos
        u = vel - ka * z1
        z2 = np.empty_like(z1)
        np.subtract(vx, c * u[0] + s * u[1], out=z2[0])
        np.subtract(vy, c * u[1] - s * u[0], out=z2[1])
        np.subtract(om, u[2], out=z2[2])

        # Barrier terms at the errors clipped to the barrier (omnijax.barrier semantics).
        z1c = np.clip(z1, lo1, hi1)
        z2c = np.clip(z2, lo2, hi2)
        a = np.abs(z1c)
        gap1 = (k1 - a) * (k1 + a)
        a = np.abs(z2c)
        gap2 = (k2 - a) * (k2 + a)

        # Kinematics x1' = J x2, written straight into the output; z1' = x1' - x1d'.
        cvx, svx, cvy, svy = c * vx, s * vx, c * vy, s * vy
        np.subtract(cvx, svy, out=out[0])
        np.add(svx, cvy, out=out[1])
        out[2] = om

        # alpha1' = Jdot^T w + J^T (x1d'' - Ka z1'), w = x1d' - Ka z1 (clipped), Jdot = omega dJ/dtheta.
        w = vel - ka * z1c
        q = acc - ka * (out[0:3] - vel)
        ad = np.empty_like(z1)
        np.add(om * (c * w[1] - s * w[0]), c * q[0] + s * q[1], out=ad[0])
        np.subtract(c * q[1] - s * q[0], om * (c * w[0] + s * w[1]), out=ad[1])
        ad[2] = q[2]

        # h of (10) and the bracket v of (10), accumulated in omnijax's order.
        r = z1c / gap1
        tz = np.tanh(eps * z2c)
        wvy, wvx = om * vy, om * vx  # S(x2) = (omega v_y, -omega v_x, 0), shared with the plant
        v = kb * z2c
        v += A_c * x2
        v[0] += a2_c * wvy
        v[1] -= a2_c * wvx
        v += dh * tz
        v[0] += gap2[0] * (c * r[0] + s * r[1])
        v[1] += gap2[1] * (c * r[1] - s * r[0])
        v[2] += gap2[2] * r[2]
        v -= ad
        tau = neg_Binv @ v  # (10)
        if saturate:
            np.clip(tau, -tmax, tmax, out=tau)

        # Adaptive law (12).
        p = z2c * tz
        p /= gap2
        np.add(p[0], p[1], out=out[6])
        out[6] += p[2]
        out[6] -= gamma * dh

        # Plant (4): x2' = A x2 + a2 S(x2) + B tau + d.
        x2d = out[3:6]
        np.multiply(A_p, x2, out=x2d)
        x2d[0] += a2_p * wvy
        x2d[1] -= a2_p * wvx
        x2d += B_p @ tau
        x2d += dist
        return z1, z2, tau

    y = np.empty((7, n), dtype)
    y[0:3] = batch["pose"].T
    y[3:6] = _col(init.twist, dtype)
    y[6] = dt_(init.d_hat)
    return field, reference, disturbance, y


def numpy_rollout(batch: dict, dtype, n_steps: int, dt: float) -> dict:
    """Roll out the batch with RK4 on omnijax's grid in NumPy (`closed_loop`); returns the
    per-sample summary (final |z1|, running minimum z1 and z2 margins, RMS error, peak |tau|) and
    the final state (7, N)."""
    field, reference, disturbance, y = closed_loop(batch, dtype)
    dt_ = np.dtype(dtype).type
    k1, k2 = (_col(k, dtype) for k in (omnijax.Controller().barrier.k1, omnijax.Controller().barrier.k2))
    n = y.shape[1]

    # ---- buffers and running summary ----------------------------------------------------------------
    k_1, k_2, k_3, k_4, ys, tmp = (np.empty_like(y) for _ in range(6))
    d_buf = np.empty((3, n), dtype)

    min_m1 = np.full((3, n), np.inf, dtype)  # running min of the z1 margin 1 - |z1| / k1
    min_m2 = np.full((3, n), np.inf, dtype)  # and of the z2 margin
    sq_err = np.zeros((3, n), dtype)
    peak_tau = np.zeros((3, n), dtype)

    def record(z1, z2, tau):
        m = np.abs(z1)
        m /= k1
        np.subtract(1.0, m, out=m)
        np.minimum(min_m1, m, out=min_m1)
        m = np.abs(z2)
        m /= k2
        np.subtract(1.0, m, out=m)
        np.minimum(min_m2, m, out=min_m2)
        np.add(sq_err, z1 * z1, out=sq_err)
        np.maximum(peak_tau, np.abs(tau), out=peak_tau)

    # ---- the time loop: RK4, first stage at the grid point doubles as its observation ---------------
    dt_s = dt_(dt)
    half = dt_(0.5) * dt_s
    ts = np.arange(n_steps, dtype=dtype) * dt_s  # omnijax's grid, in the same dtype
    for k in range(n_steps):
        t = ts[k]
        t_half, t_full = t + half, t + dt_s
        z1, z2, tau = field(reference(t), disturbance(t, d_buf), y, k_1)
        record(z1, z2, tau)
        ref_h, d_h = reference(t_half), disturbance(t_half, d_buf)  # shared by stages 2 and 3
        np.multiply(k_1, half, out=tmp)
        np.add(y, tmp, out=ys)
        field(ref_h, d_h, ys, k_2)
        np.multiply(k_2, half, out=tmp)
        np.add(y, tmp, out=ys)
        field(ref_h, d_h, ys, k_3)
        np.multiply(k_3, dt_s, out=tmp)
        np.add(y, tmp, out=ys)
        field(reference(t_full), disturbance(t_full, d_buf), ys, k_4)
        # y += dt (k1 + 2 (k2 + k3) + k4) / 6, in omnijax's order of operations.
        np.add(k_2, k_3, out=tmp)
        tmp *= 2.0
        tmp += k_1
        tmp += k_4
        tmp /= 6.0
        tmp *= dt_s
        y += tmp

    # The last grid point, t = T.
    T = dt_(n_steps * dt)
    z1, z2, tau = field(reference(T), disturbance(T, d_buf), y, k_1)
    record(z1, z2, tau)
    return dict(
        final_state=y,
        final_error=np.abs(z1),
        min_margin_z1=min_m1,
        min_margin_z2=min_m2,
        rms_error=np.sqrt(sq_err / (n_steps + 1)),
        peak_torque=peak_tau,
    )




# --------------------------------------------------------------------------------------------------
# One scenario at a time: scipy's solve_ivp and python-control
# --------------------------------------------------------------------------------------------------


def scenario_rhs(batch: dict, i: int):
    """(rhs(t, y) -> y' (7,), y0 (7,)) of scenario i in float64, from the NumPy vector field."""
    field, reference, disturbance, y0 = closed_loop(sub_batch(batch, slice(i, i + 1)), np.float64)
    out, d = np.empty((7, 1)), np.empty((3, 1))

    def rhs(t, y):
        field(reference(t), disturbance(t, d), y.reshape(7, 1), out)
        return out[:, 0].copy()

    return rhs, y0[:, 0].copy()


def solve_ivp_final(batch: dict, indices, T: float, method: str, rtol: float, atol: float) -> dict:
    """`scipy.integrate.solve_ivp` on scenarios `indices`, one at a time; final states and timing.

    Returns dict(final_state (7, k), seconds (k,) per scenario, nfev (k,) right-hand-side calls).
    """
    from scipy.integrate import solve_ivp

    finals, secs, nfev = [], [], []
    for i in indices:
        rhs, y0 = scenario_rhs(batch, int(i))
        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0.0, T), y0, method=method, rtol=rtol, atol=atol)
        secs.append(time.perf_counter() - t0)
        if not sol.success:
            raise RuntimeError(f"solve_ivp({method}) failed on scenario {i}: {sol.message}")
        finals.append(sol.y[:, -1])
        nfev.append(sol.nfev)
    return dict(final_state=np.array(finals).T, seconds=np.array(secs), nfev=np.array(nfev))


def control_final(batch: dict, indices, T: float, rtol: float, atol: float) -> dict | None:
    """python-control's `NonlinearIOSystem` + `input_output_response` (its default solve_ivp
    method, RK45) on scenarios `indices`, one at a time; None when python-control is missing.

    The closed loop is one system with no input and the state as output, the way a user would
    wrap a closed-loop right-hand side. Returns the same dict as `solve_ivp_final` (no nfev).
    """
    try:
        import control
    except ImportError:
        return None
    finals, secs = [], []
    for i in indices:
        rhs, y0 = scenario_rhs(batch, int(i))
        sys_ = control.NonlinearIOSystem(lambda t, x, u, params: rhs(t, x), None, inputs=0, outputs=7, states=7)
        t0 = time.perf_counter()
        resp = control.input_output_response(
            sys_, timepts=np.array([0.0, T]), initial_state=y0, solve_ivp_kwargs=dict(rtol=rtol, atol=atol)
        )
        secs.append(time.perf_counter() - t0)
        finals.append(np.asarray(resp.states)[:, -1])
    return dict(final_state=np.array(finals).T, seconds=np.array(secs))
