"""The NumPy baseline of `omnijax bench`: the closed loop a user would otherwise write, on the same
scenarios (`tuning.bench.batch`).

`numpy_rollout` is the same RK4 loop on omnijax's grid, hand-vectorised in NumPy as a structure of
arrays (every state component an (N,) array, the batch the minor axis, the only Python loop over
time steps). `ClosedLoop` is its vector field; `tuning.bench.ivp` integrates the same field one
scenario at a time with scipy and python-control.
"""

from __future__ import annotations

import math

import numpy as np

import omnijax
from omnijax.barrier import MARGIN_FLOOR


def _col(x, dtype):
    """A (3,) parameter as a (3, 1) column that broadcasts against (3, N) blocks."""
    return np.asarray(x, dtype=np.float64).reshape(3, 1).astype(dtype)


def _coefs(params, dtype):
    """A (3, 1), a2, B and B^-1 of eq. (3) ("printed" input matrix), computed in float64."""
    Iv, Iw, m, c, k, L, r = (float(v) for v in params)
    den_t, den_r = 3.0 * Iw + 2.0 * m * r**2, 3.0 * Iw * L**2 + Iv * r**2
    a1, a2, a3 = -3.0 * c / den_t, 2.0 * m * r**2 / den_t, -3.0 * c * L**2 / den_r
    b1, b2 = k * r / den_t, k * r * L / den_r
    B = np.array([[-b1, -b1, 2.0 * b2], [math.sqrt(3.0) * b1, -math.sqrt(3.0) * b1, 0.0], [b2, b2, b2]])
    return _col([a1, a1, a3], dtype), np.dtype(dtype).type(a2), B.astype(dtype), np.linalg.inv(B)


class ClosedLoop:
    """The closed loop of a batch as NumPy functions: `field`, `reference`, `disturbance`, and the
    initial state `y0` (7, N).

    Layout: the state is one (7, N) array whose rows are x, y, theta, v_x, v_y, omega, d_hat; rows
    are contiguous (N,) arrays, so per-component arithmetic (rotations) works on rows and
    component-wise arithmetic on (3, N) blocks with (3, 1) coefficient columns, one NumPy call
    each. Everything time-only -- the reference and its derivatives -- is a scalar per stage time,
    shared by the whole batch, as under omnijax's vmap. Constants are hoisted out of the time loop.
    """

    def __init__(self, batch: dict, dtype):
        self.dtype = dtype
        self._controller(omnijax.Controller(), dtype)
        self.A_p, self.a2_p, self.B_p, _ = _coefs(omnijax.Scenario().plant, dtype)  # the true plant (= nominal here)
        self._disturbance(batch, dtype)
        self._reference(omnijax.FigureEight())
        init = omnijax.InitialState()
        self.y0 = np.empty((7, len(batch["pose"])), dtype)
        self.y0[0:3] = batch["pose"].T
        self.y0[3:6] = _col(init.twist, dtype)
        self.y0[6] = np.dtype(dtype).type(init.d_hat)

    # ---- constants --------------------------------------------------------------------------------

    def _controller(self, ctrl, dtype):
        dt_ = np.dtype(dtype).type
        self.A_c, self.a2_c, _, Binv_c = _coefs(ctrl.model, dtype)  # the controller's nominal model
        self.neg_Binv = (-Binv_c).astype(dtype)  # tau = -B^-1 v: the sign is folded in (exact)
        self.ka, self.kb = _col(ctrl.gains.ka, dtype), _col(ctrl.gains.kb, dtype)
        self.eps, self.gamma = dt_(ctrl.gains.eps), dt_(ctrl.gains.gamma_d)
        self.k1, self.k2 = _col(ctrl.barrier.k1, dtype), _col(ctrl.barrier.k2, dtype)
        self.hi1, self.hi2 = (1.0 - MARGIN_FLOOR) * self.k1, (1.0 - MARGIN_FLOOR) * self.k2  # clip_to_barrier's bounds
        self.lo1, self.lo2 = -self.hi1, -self.hi2
        tmax = np.asarray(ctrl.torque_max, np.float64)
        self.saturate = bool(np.any(np.isfinite(tmax)))
        self.tmax = _col(tmax, dtype)

    def _disturbance(self, batch, dtype):
        """Per sample: (3, N) blocks. The step term is unbatched (a scalar test per stage time); the
        default has step_size 0 and no noise terms, exactly zero in omnijax too."""
        dist0 = omnijax.Disturbance()
        self.bias, self.amp, self.freq, self.phase = (
            np.ascontiguousarray(batch[k].T, dtype=dtype) for k in ("bias", "amp", "freq", "phase")
        )
        self.step_time = float(np.asarray(dist0.step_time))
        self.step_size = _col(dist0.step_size, dtype)
        self.has_step = bool(np.any(self.step_size != 0))
        assert np.size(dist0.noise_amp) == 0, "the NumPy baseline has no band-limited noise terms"

    def _reference(self, fig8):
        """The paper's figure eight and its two derivatives, by hand."""
        self.w = tuple(2.0 * math.pi / float(p) for p in (fig8.x_period, fig8.y_period, fig8.theta_period))
        self.a = (float(fig8.x_amp), float(fig8.y_amp), float(fig8.theta_amp))

    # ---- time-only inputs -----------------------------------------------------------------------

    def reference(self, t):
        """(pos, vel, acc) at scalar time t, as one (3, 3, 1) array: ref[0] = pos, etc."""
        (wx, wy, wt), (xa, ya, ta), t = self.w, self.a, float(t)
        sx, cx, sy, cy = math.sin(wx * t), math.cos(wx * t), math.sin(wy * t), math.cos(wy * t)
        st, ct = math.sin(wt * t), math.cos(wt * t)
        return np.array(
            [
                [[xa * sx], [ya * sy], [ta * ct]],
                [[xa * wx * cx], [ya * wy * cy], [-ta * wt * st]],
                [[-xa * wx * wx * sx], [-ya * wy * wy * sy], [-ta * wt * wt * ct]],
            ],
            dtype=self.dtype,
        )

    def disturbance(self, t, out):
        """d(t) for every sample, into out (3, N)."""
        np.multiply(self.freq, t, out=out)
        out += self.phase
        np.cos(out, out=out)
        out *= self.amp
        out += self.bias
        if self.has_step and t >= self.step_time:
            out += self.step_size
        return out

    # ---- the vector field -----------------------------------------------------------------------

    def field(self, ref, dist, y, out):
        """The closed-loop vector field at one stage: writes y' into out (7, N); returns
        (z1, z2, tau), what the summary records at a grid point."""
        pos, vel, acc = ref
        th, om, dh = y[2], y[5], y[6]
        c, s = np.cos(th), np.sin(th)  # shared by J, J^T and Jdot
        z1, z2 = self._errors(pos, vel, y, c, s)
        # Barrier terms at the errors clipped to the barrier (omnijax.barrier semantics).
        z1c = np.clip(z1, self.lo1, self.hi1)
        z2c = np.clip(z2, self.lo2, self.hi2)
        a = np.abs(z1c)
        gap1 = (self.k1 - a) * (self.k1 + a)
        a = np.abs(z2c)
        gap2 = (self.k2 - a) * (self.k2 + a)
        self._kinematics(y, c, s, out)
        ad = self._alpha1_dot(vel, acc, z1c, om, c, s, out[0:3])
        tz = np.tanh(self.eps * z2c)
        wvy, wvx = om * y[4], om * y[3]  # S(x2) = (omega v_y, -omega v_x, 0), shared with the plant
        tau = self._torque(y[3:6], dh, c, s, z1c / gap1, z2c, gap2, tz, ad, wvy, wvx)
        # Adaptive law (12).
        p = z2c * tz
        p /= gap2
        np.add(p[0], p[1], out=out[6])
        out[6] += p[2]
        out[6] -= self.gamma * dh
        self._plant(y[3:6], tau, dist, wvy, wvx, out[3:6])
        return z1, z2, tau

    def _errors(self, pos, vel, y, c, s):
        """z1 = x1 - x1d, alpha1 = J^T (x1d' - Ka z1), z2 = x2 - alpha1 (unclipped)."""
        z1 = y[0:3] - pos
        u = vel - self.ka * z1
        z2 = np.empty_like(z1)
        np.subtract(y[3], c * u[0] + s * u[1], out=z2[0])
        np.subtract(y[4], c * u[1] - s * u[0], out=z2[1])
        np.subtract(y[5], u[2], out=z2[2])
        return z1, z2

    @staticmethod
    def _kinematics(y, c, s, out):
        """x1' = J x2, written straight into out[0:3]."""
        vx, vy = y[3], y[4]
        cvx, svx, cvy, svy = c * vx, s * vx, c * vy, s * vy
        np.subtract(cvx, svy, out=out[0])
        np.add(svx, cvy, out=out[1])
        out[2] = y[5]

    def _alpha1_dot(self, vel, acc, z1c, om, c, s, x1_dot):
        """alpha1' = Jdot^T w + J^T (x1d'' - Ka z1'), w = x1d' - Ka z1 (clipped), Jdot = omega
        dJ/dtheta, z1' = x1' - x1d'."""
        w = vel - self.ka * z1c
        q = acc - self.ka * (x1_dot - vel)
        ad = np.empty_like(z1c)
        np.add(om * (c * w[1] - s * w[0]), c * q[0] + s * q[1], out=ad[0])
        np.subtract(c * q[1] - s * q[0], om * (c * w[0] + s * w[1]), out=ad[1])
        ad[2] = q[2]
        return ad

    def _torque(self, x2, dh, c, s, r, z2c, gap2, tz, ad, wvy, wvx):
        """tau of (10): h and the bracket v of (10), accumulated in omnijax's order (r = z1c / gap1)."""
        v = self.kb * z2c
        v += self.A_c * x2
        v[0] += self.a2_c * wvy
        v[1] -= self.a2_c * wvx
        v += dh * tz
        v[0] += gap2[0] * (c * r[0] + s * r[1])
        v[1] += gap2[1] * (c * r[1] - s * r[0])
        v[2] += gap2[2] * r[2]
        v -= ad
        tau = self.neg_Binv @ v  # (10)
        if self.saturate:
            np.clip(tau, -self.tmax, self.tmax, out=tau)
        return tau

    def _plant(self, x2, tau, dist, wvy, wvx, x2_dot):
        """Plant (4): x2' = A x2 + a2 S(x2) + B tau + d, into x2_dot."""
        np.multiply(self.A_p, x2, out=x2_dot)
        x2_dot[0] += self.a2_p * wvy
        x2_dot[1] -= self.a2_p * wvx
        x2_dot += self.B_p @ tau
        x2_dot += dist


def closed_loop(batch: dict, dtype):
    """(field, reference, disturbance, y0) of the batch (`ClosedLoop`).

    field(ref, dist, y, out) writes y' (7, N) into out and returns (z1, z2, tau) of that state;
    reference(t) is (pos, vel, acc) as one (3, 3, 1) array; disturbance(t, out) writes d(t) (3, N);
    y0 is the initial state (7, N).
    """
    loop = ClosedLoop(batch, dtype)
    return loop.field, loop.reference, loop.disturbance, loop.y0


# --------------------------------------------------------------------------------------------------
# The rollout: RK4 on omnijax's grid, with omnijax's running summary
# --------------------------------------------------------------------------------------------------


class _Running:
    """The running summary of a batch: minimum z1 and z2 margins 1 - |z| / k, the sum of z1^2 and
    the peak |tau|, each (3, N)."""

    def __init__(self, k1, k2, n: int, dtype):
        self.k1, self.k2 = k1, k2
        self.min_m1 = np.full((3, n), np.inf, dtype)
        self.min_m2 = np.full((3, n), np.inf, dtype)
        self.sq_err = np.zeros((3, n), dtype)
        self.peak_tau = np.zeros((3, n), dtype)

    def record(self, z1, z2, tau):
        m = np.abs(z1)
        m /= self.k1
        np.subtract(1.0, m, out=m)
        np.minimum(self.min_m1, m, out=self.min_m1)
        m = np.abs(z2)
        m /= self.k2
        np.subtract(1.0, m, out=m)
        np.minimum(self.min_m2, m, out=self.min_m2)
        np.add(self.sq_err, z1 * z1, out=self.sq_err)
        np.maximum(self.peak_tau, np.abs(tau), out=self.peak_tau)

    def summary(self, points: int) -> dict:
        """The summary over `points` recorded grid points."""
        return dict(
            min_margin_z1=self.min_m1,
            min_margin_z2=self.min_m2,
            rms_error=np.sqrt(self.sq_err / points),
            peak_torque=self.peak_tau,
        )


class _RK4:
    """RK4 steps of a `ClosedLoop` in place on its state, with preallocated stage buffers."""

    def __init__(self, loop: ClosedLoop, dt: float):
        self.loop, self.y = loop, loop.y0
        self.k_1, self.k_2, self.k_3, self.k_4, self.ys, self.tmp = (np.empty_like(self.y) for _ in range(6))
        self.d_buf = np.empty((3, self.y.shape[1]), self.y.dtype)
        self.dt = np.dtype(loop.dtype).type(dt)
        self.half = np.dtype(loop.dtype).type(0.5) * self.dt

    def observe(self, t):
        """(z1, z2, tau) of the state at time t (the field at t, into k_1)."""
        loop = self.loop
        return loop.field(loop.reference(t), loop.disturbance(t, self.d_buf), self.y, self.k_1)

    def step(self, t):
        """One step from t; the first stage, at the grid point, doubles as its observation (returned)."""
        loop, y, tmp, ys, half = self.loop, self.y, self.tmp, self.ys, self.half
        t_half, t_full = t + half, t + self.dt
        observed = self.observe(t)
        ref_h, d_h = loop.reference(t_half), loop.disturbance(t_half, self.d_buf)  # shared by stages 2 and 3
        np.multiply(self.k_1, half, out=tmp)
        np.add(y, tmp, out=ys)
        loop.field(ref_h, d_h, ys, self.k_2)
        np.multiply(self.k_2, half, out=tmp)
        np.add(y, tmp, out=ys)
        loop.field(ref_h, d_h, ys, self.k_3)
        np.multiply(self.k_3, self.dt, out=tmp)
        np.add(y, tmp, out=ys)
        loop.field(loop.reference(t_full), loop.disturbance(t_full, self.d_buf), ys, self.k_4)
        # y += dt (k1 + 2 (k2 + k3) + k4) / 6, in omnijax's order of operations.
        np.add(self.k_2, self.k_3, out=tmp)
        tmp *= 2.0
        tmp += self.k_1
        tmp += self.k_4
        tmp /= 6.0
        tmp *= self.dt
        y += tmp
        return observed


def numpy_rollout(batch: dict, dtype, n_steps: int, dt: float) -> dict:
    """Roll out the batch with RK4 on omnijax's grid in NumPy (`ClosedLoop`); returns the
    per-sample summary (final |z1|, running minimum z1 and z2 margins, RMS error, peak |tau|) and
    the final state (7, N)."""
    loop = ClosedLoop(batch, dtype)
    rk4 = _RK4(loop, dt)
    running = _Running(loop.k1, loop.k2, loop.y0.shape[1], dtype)
    ts = np.arange(n_steps, dtype=dtype) * rk4.dt  # omnijax's grid, in the same dtype
    for k in range(n_steps):
        running.record(*rk4.step(ts[k]))
    z1, z2, tau = rk4.observe(np.dtype(dtype).type(n_steps * dt))  # the last grid point, t = T
    running.record(z1, z2, tau)
    return dict(final_state=rk4.y, final_error=np.abs(z1), **running.summary(n_steps + 1))
