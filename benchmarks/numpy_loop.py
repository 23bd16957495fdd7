"""The NumPy baseline of `python -m benchmarks`: the closed loop a user would otherwise write, on the same
scenarios (`benchmarks.batch`).

`numpy_rollout` is the same RK4 loop on omnijax's grid in plain single-threaded NumPy, vectorised
over the batch as a structure of arrays: (7, N) states with contiguous rows, the batch the minor
axis, the only Python loop over time steps. At N ~ 4096 a NumPy call costs ~1 us plus one pass over
its rows at cache bandwidth, so the loop is written for few calls and few passes:

  * buffers allocated once and written with `out=` (no temporaries in the loop), their views made
    once; scalars as 0-d arrays of the dtype (float32 stays float32); same-shape operands, no (k, 1)
    column or negative-stride ones (NumPy's slow broadcasting path), but for the clip's bounds;
  * the time-only inputs tabulated up front: the reference at every stage time in one vectorised
    call, as a (12, 4) matrix per stage time that gives z1, u = x1d' - Ka z1, w and q of the
    controller as products with (1, x) stacks; the disturbance amp cos(freq t + phase) + bias for a
    block of stage times (`BLOCK_BYTES`) in one chain of five calls;
  * cos/sin of theta once per stage, as rows (c, c) and (s, -s): a planar rotation is four calls,
    alpha1' = J^T (q + omega (w1, -w0, 0)) one rotation; z1, z2 through the barrier as one block;
  * every linear combination with constant coefficients one matrix product: tau of (10) from the
    stack of its 17 terms, the plant's x2' from 8, (12) from 4, the RK4 stage states and update
    from the slots of one (6, 7, N) buffer (y, k1..k4, stage state). The products are split into
    column chunks below OpenBLAS's threading threshold (`BLAS_MNK`; one chunk at N <= 7489): the
    process stays on one thread.

Elementwise operations keep omnijax's order (clip to the barrier, (k - |z|)(k + |z|), saturation);
the products sum in BLAS's order, so the results agree with a term-by-term loop to round-off
(~1e-15 in float64), not bit for bit. `ClosedLoop` is the vector field; `benchmarks.ivp`
integrates it one scenario at a time with scipy and python-control.
"""

from __future__ import annotations

import math

import numpy as np

import omnijax
from omnijax.barrier import MARGIN_FLOOR

BLOCK_BYTES = 1 << 18  # the disturbance is computed for as many steps' stage times as fit (>= 1 step)
BLAS_MNK = (1 << 18, 1 << 19)  # multiply-adds per product (one row, more): OpenBLAS threads from ~5e5
_S = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # S(x2) = _S @ (omega v_y, -omega v_x)


def _col(x, dtype):
    """A (k,) parameter as a (k, 1) column of dtype (converted from float64)."""
    return np.asarray(x, dtype=np.float64).reshape(-1, 1).astype(dtype)


def _matmul_chunked(a, b, out):
    """np.matmul(a, b, out=out) in column chunks of at most `BLAS_MNK` multiply-adds each."""
    step = max(1, BLAS_MNK[a.shape[0] > 1] // a.size)
    for j in range(0, b.shape[1], step):
        np.matmul(a, b[:, j : j + step], out=out[:, j : j + step])


def _matmul_for(shapes, columns: int):
    """np.matmul if products of these (rows, inner) shapes over `columns` stay within `BLAS_MNK`."""
    small = all(m * k * columns <= BLAS_MNK[m > 1] for m, k in shapes)
    return np.matmul if small else _matmul_chunked


def _coefs(params):
    """A (3,), a2, B and B^-1 of eq. (3) ("printed" input matrix), in float64."""
    Iv, Iw, m, c, k, L, r = (float(v) for v in params)
    den_t, den_r = 3.0 * Iw + 2.0 * m * r**2, 3.0 * Iw * L**2 + Iv * r**2
    a1, a2, a3 = -3.0 * c / den_t, 2.0 * m * r**2 / den_t, -3.0 * c * L**2 / den_r
    b1, b2 = k * r / den_t, k * r * L / den_r
    B = np.array([[-b1, -b1, 2.0 * b2], [math.sqrt(3.0) * b1, -math.sqrt(3.0) * b1, 0.0], [b2, b2, b2]])
    return np.array([a1, a1, a3]), a2, B, np.linalg.inv(B)


class Rows:
    """Named views of a (7, N) state-shaped array (x, y, theta, v_x, v_y, omega, d_hat), made once."""

    __slots__ = ("a", "dh", "dh_row", "om", "th", "v", "x1", "x2", "xy")

    def __init__(self, a: np.ndarray):
        self.a, self.x1, self.xy, self.th = a, a[0:3], a[0:2], a[2]
        self.x2, self.v, self.om, self.dh, self.dh_row = a[3:6], a[3:5], a[5], a[6], a[6:7]


class ClosedLoop:
    """The closed loop of a batch as NumPy functions: `field`, `reference`, `disturbance` (and their
    tabulated forms), and the initial state `y0` (7, N).

    Everything time-only -- the reference and its derivatives -- enters through one small matrix per
    stage time (`reference_table`), shared by the batch, as under omnijax's vmap. The field writes
    into scratch buffers owned by the loop (one stage at a time); its returned (z1, z2, tau) are
    views, valid until the next call. The terms of (10), of the plant and of (12) are rows of one
    stack `z` (29, N): 1, z1c, z2c (the errors clipped to the barriers), h, alpha1',
    d_hat tanh(eps z2c), x2, S(x2)'s (x, y), tau, 0, z2c tanh(eps z2c) / gap2, d_hat.
    """

    def __init__(self, batch: dict, dtype):
        self.dtype, n = dtype, len(batch["pose"])
        self.mm = _matmul_for([(4, 17), (1, 4)], n)  # the largest products: tau's, (12)'s
        self._controller(omnijax.Controller(), dtype, n)
        a_p, a2_p, b_p, _ = _coefs(omnijax.Scenario().plant)  # the true plant (= nominal here)
        self.m_plant = np.hstack([np.diag(a_p), a2_p * _S, b_p]).astype(dtype)  # @ (x2, S, tau)
        self._disturbance(batch, dtype)
        self._reference(omnijax.FigureEight())
        self._scratch(n, dtype)
        init = omnijax.InitialState()
        twist, d_hat = np.broadcast_to(_col(init.twist, np.float64), (3, n)), np.full((1, n), init.d_hat)
        self.y0 = np.concatenate([batch["pose"].T, twist, d_hat]).astype(dtype)

    def _controller(self, ctrl, dtype, n: int):
        g, vec = ctrl.gains, lambda x: np.broadcast_to(np.asarray(x, np.float64), (3,))
        a_c, a2_c, _, binv_c = _coefs(ctrl.model)  # the controller's nominal model
        eye = np.eye(3)
        # tau = -B^-1 v, v = kb z2c + h - alpha1' + d_hat tanh + A x2 + a2 S: one (3, 17) matrix.
        m_tau = -binv_c @ np.hstack([np.diag(vec(g.kb)), eye, -eye, eye, np.diag(a_c), a2_c * _S])
        self.m_tau = np.vstack([m_tau, np.zeros((1, 17))]).astype(dtype)  # 4 rows: OpenBLAS's fast kernel
        self.m_dh = np.array([[1.0, 1.0, 1.0, -float(g.gamma_d)]], dtype)  # (12): sum(p) - gamma d_hat
        self.ka, self.eps = vec(g.ka), np.array(g.eps, dtype)  # 0-d: NumPy's cheapest scalar operand
        k = np.concatenate([_col(ctrl.barrier.k1, dtype), _col(ctrl.barrier.k2, dtype)])  # (6, 1)
        self.k = np.ascontiguousarray(np.broadcast_to(k, (6, n)))  # the barriers of (z1, z2)
        self.hi = (1.0 - MARGIN_FLOOR) * k  # clip_to_barrier's bounds
        self.lo = -self.hi
        tmax = np.asarray(ctrl.torque_max, np.float64)
        self.saturate = bool(np.any(np.isfinite(tmax)))
        self.tmax = _col(np.broadcast_to(tmax, (3,)), dtype)

    def _disturbance(self, batch, dtype):
        """Per sample (3, N) blocks; the step term is unbatched (the default's is 0, no noise terms)."""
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

    def _scratch(self, n: int, dtype):
        """The field's buffers and their views (reused within a stage where lifetimes allow)."""
        e = lambda *shape: np.empty(shape + (n,), dtype)  # noqa: E731
        self.trig, self.nom = e(4), e(1)[0]  # (c, c, s, -s); -omega
        self.c2, self.ss = self.trig[0:2], self.trig[2:4]
        self.z = z = e(29)  # the stack of (10)'s, the plant's and (12)'s terms
        z[0] = 1.0
        self.ec, self.z2c, self.h, self.ad, self.dhtz = z[1:7], z[4:7], z[7:10], z[10:13], z[13:16]
        self.x2c, self.sxy, self.tau, self.tau4 = z[16:19], z[19:21], z[21:24], z[21:25]  # z[24]: 0
        self.p, self.dhc = z[25:28], z[28]
        self.ones_x = e(4)  # (1, x1) and later (1, x1'): the operands of the stage's matrices
        self.ones_x[0] = 1.0
        self.ue = e(10)  # (u2, u0, u1, u0, z1, z2): u = x1d' - Ka z1; then w, then tanh(eps z2c)
        self.e, self.wp, self.tz = self.ue[4:10], self.ue[0:2], self.ue[0:3]
        self.ab, self.gap, self.t2a, self.t2b = e(6), e(6), e(2), e(2)  # |ec| (then scratch), k^2 - z^2

    def reference_table(self, ts) -> np.ndarray:
        """The reference at every time of ts (M,) as M (12, 4) matrices acting on (1, x) stacks:
        rows 0:4 (u2, u0, u1, u0) of u = x1d' - Ka (x1 - x1d) and 4:7 z1 = x1 - x1d of (1, x1) (u0
        twice: the rotation reads (u0, u1) and (u1, u0) as positive-stride views); rows 7:9 the
        planar w = x1d' - Ka z1c of (1, z1c); rows 9:12 q = x1d'' - Ka (x1' - x1d') of (1, x1')."""
        (wx, wy, wt), (xa, ya, ta), t = self.w, self.a, np.asarray(ts, np.float64)[:, None]
        sx, cx, sy, cy = np.sin(wx * t), np.cos(wx * t), np.sin(wy * t), np.cos(wy * t)
        st, ct = np.sin(wt * t), np.cos(wt * t)
        pos = np.hstack([xa * sx, ya * sy, ta * ct])
        vel = np.hstack([xa * wx * cx, ya * wy * cy, -ta * wt * st])
        acc = np.hstack([-xa * wx * wx * sx, -ya * wy * wy * sy, -ta * wt * wt * ct])
        i, ka = np.arange(3), self.ka
        tab = np.zeros((len(pos), 12, 4))
        u_rows = np.array([2, 0, 1, 0])
        tab[:, 0:4, 0], tab[:, np.arange(4), 1 + u_rows] = (vel + ka * pos)[:, u_rows], -ka[u_rows]
        tab[:, 4 + i, 0], tab[:, 4 + i, 1 + i] = -pos, 1.0
        tab[:, 7 + i[:2], 0], tab[:, 7 + i[:2], 1 + i[:2]] = vel[:, :2], -ka[:2]
        tab[:, 9 + i, 0], tab[:, 9 + i, 1 + i] = acc + ka * vel, -ka
        return tab.astype(self.dtype)

    def reference(self, t):
        """The reference at scalar time t, one (12, 4) matrix (`reference_table`)."""
        return self.reference_table(np.array([float(t)]))[0]

    def disturbance_table(self, ts, out):
        """d(t) for every sample at every time of ts (M,) of dtype, into out (M, 3, N)."""
        np.multiply(self.freq, ts[:, None, None], out=out)
        out += self.phase
        np.cos(out, out=out)
        out *= self.amp
        out += self.bias
        if self.has_step:
            out += self.step_size * (ts >= self.step_time)[:, None, None]
        return out

    def disturbance(self, t, out):
        """d(t) for every sample at scalar time t, into out (3, N)."""
        return self.disturbance_table(np.array([t], self.dtype), out[None])[0]

    def field(self, ref, dist, y, out):
        """The closed-loop vector field at one stage: writes y' into out (7, N); returns (z1, z2,
        tau), what the summary records at a grid point (views of scratch, valid until the next call)."""
        self.field_rows(ref, dist, Rows(y), Rows(out))
        return self.e[0:3], self.e[3:6], self.tau

    def field_rows(self, ref, dist, y: Rows, out: Rows):
        """`field` on the `Rows` of y and out; ref is the stage time's (12, 4) matrix."""
        trig, e, ue = self.trig, self.e, self.ue
        np.cos(y.th, out=trig[0])  # shared by J, J^T and Jdot
        np.copyto(trig[1], trig[0])
        np.sin(y.th, out=trig[2])
        np.negative(trig[2], out=trig[3])
        np.negative(y.om, out=self.nom)
        np.multiply(y.om, y.v[1], out=self.sxy[0])  # S(x2) = (omega v_y, -omega v_x, 0)
        np.multiply(self.nom, y.v[0], out=self.sxy[1])
        np.copyto(self.x2c, y.x2)
        np.copyto(self.dhc, y.dh)
        # z1 = x1 - x1d, u = x1d' - Ka z1 (one product), alpha1 = J^T u, z2 = x2 - alpha1 (unclipped).
        np.copyto(self.ones_x[1:4], y.x1)
        self.mm(ref[0:7], self.ones_x, out=ue[0:7])
        np.multiply(self.c2, ue[1:3], out=self.t2a)  # alpha1 = (c u0 + s u1, c u1 - s u0, u2)
        np.multiply(self.ss, ue[2:4], out=self.t2b)
        self.t2a += self.t2b
        np.subtract(y.v, self.t2a, out=e[3:5])
        np.subtract(y.om, ue[0], out=e[5])
        # Barrier terms at the errors clipped to the barrier (omnijax.barrier semantics), both at once.
        ec, ab, gap = self.ec, self.ab, self.gap
        e.clip(self.lo, self.hi, out=ec)
        np.abs(ec, out=ab)
        np.subtract(self.k, ab, out=gap)
        np.add(self.k, ab, out=ab)
        gap *= ab
        # x1' = J x2, straight into out[0:3].
        np.multiply(self.c2, y.v, out=self.t2a)  # (c v_x, c v_y)
        np.multiply(trig[2], y.v[1], out=out.xy[0])  # (s v_y, -s v_x)
        np.multiply(trig[3], y.v[0], out=out.xy[1])
        np.subtract(self.t2a, out.xy, out=out.xy)
        np.copyto(out.th, y.om)
        self._alpha1_dot(ref, y, out)
        self._h_and_adaptive(out)
        # tau of (10) and the plant (4): x2' = A x2 + a2 S(x2) + B tau + d.
        self.mm(self.m_tau, self.z[4:21], out=self.tau4)
        if self.saturate:
            np.clip(self.tau, -self.tmax, self.tmax, out=self.tau)
        self.mm(self.m_plant, self.z[16:24], out=out.x2)
        out.x2 += dist

    def _rotate_t(self, a, out):
        """out = J^T a for the planar part a = (a0, a1): (c a0 + s a1, c a1 - s a0). Row by row where
        the rows swap: a (2, N) view with a negative stride would take NumPy's iterator."""
        t2a, t2b, trig = self.t2a, self.t2b, self.trig
        np.multiply(self.c2, a, out=t2a)
        np.multiply(trig[2], a[1], out=t2b[0])
        np.multiply(trig[3], a[0], out=t2b[1])
        return np.add(t2a, t2b, out=out)

    def _alpha1_dot(self, ref, y: Rows, out: Rows):
        """alpha1' = Jdot^T w + J^T q = J^T (q + omega (w1, -w0, 0)) into the stack (Jdot = omega
        dJ/dtheta), w = x1d' - Ka z1c, q = x1d'' - Ka z1', z1' = x1' - x1d'."""
        w, q, t2b = self.wp, self.ad, self.t2b  # u is dead after the errors
        self.mm(ref[7:9], self.z[0:4], out=w)
        np.copyto(self.ones_x[1:4], out.x1)
        self.mm(ref[9:12], self.ones_x, out=q)
        np.multiply(y.om, w[1], out=t2b[0])
        np.multiply(self.nom, w[0], out=t2b[1])
        q[0:2] += t2b
        self._rotate_t(q[0:2], q[0:2])

    def _h_and_adaptive(self, out: Rows):
        """h = gap2 J^T (z1c / gap1), d_hat tanh(eps z2c) and z2c tanh(eps z2c) / gap2 into the
        stack; the adaptive law (12) into out."""
        gap, h, tz, p, z2c = self.gap, self.h, self.tz, self.p, self.z2c
        np.divide(self.ec[0:3], gap[0:3], out=h)
        self._rotate_t(h[0:2], h[0:2])
        h *= gap[3:6]
        np.multiply(z2c, self.eps, out=tz)
        np.tanh(tz, out=tz)
        np.multiply(self.dhc, tz, out=self.dhtz)
        np.multiply(z2c, tz, out=p)
        p /= gap[3:6]
        self.mm(self.m_dh, self.z[25:29], out=out.dh_row)


def closed_loop(batch: dict, dtype):
    """(field, reference, disturbance, y0) of the batch (`ClosedLoop`): field(ref, dist, y, out) writes
    y' (7, N) into out and returns (z1, z2, tau); reference(t) is the (12, 4) matrix of time t;
    disturbance(t, out) writes d(t) (3, N); y0 is the initial state (7, N)."""
    loop = ClosedLoop(batch, dtype)
    return loop.field, loop.reference, loop.disturbance, loop.y0


class _Running:
    """The running summary of a batch: minimum z1 and z2 margins 1 - |z| / k (one (6, N) block), the
    sum of z1^2 and the peak |tau|, each (3, N). Its scratch is the loop's (dead between stages)."""

    def __init__(self, loop: ClosedLoop, n: int, dtype):
        self.k, self.m, self.t3 = loop.k, loop.gap, loop.tz
        self.min_m = np.full((6, n), np.inf, dtype)
        self.sq_err = np.zeros((3, n), dtype)
        self.peak_tau = np.zeros((3, n), dtype)

    def record(self, e, tau):
        """Record a grid point's errors e = (z1, z2) (6, N) and torque (3, N)."""
        m, t3 = self.m, self.t3
        np.abs(e, out=m)
        m /= self.k
        np.subtract(1.0, m, out=m)
        np.minimum(self.min_m, m, out=self.min_m)
        np.multiply(e[0:3], e[0:3], out=t3)
        self.sq_err += t3
        np.abs(tau, out=t3)
        np.maximum(self.peak_tau, t3, out=self.peak_tau)

    def summary(self, points: int) -> dict:
        """The summary over `points` recorded grid points."""
        m, rms = self.min_m, np.sqrt(self.sq_err / points)
        return dict(min_margin_z1=m[0:3], min_margin_z2=m[3:6], rms_error=rms, peak_torque=self.peak_tau)


class _RK4:
    """RK4 steps of a `ClosedLoop`, the time-only inputs tabulated at every stage time t_k, t_k + dt/2,
    t_k + dt (and T). y, k1..k4 and the stage state are the slots of one (6, 7, N) buffer (y in slot
    0 and the stage state in 5 on even steps, the other way round on odd ones): each stage state
    y + c k_i and the update y + dt (k1 + 2 k2 + 2 k3 + k4) / 6 is one product of (strided) slots."""

    def __init__(self, loop: ClosedLoop, dt: float, n_steps: int):
        dtype, n = np.dtype(loop.dtype), loop.y0.shape[1]
        self.loop, self.s = loop, np.empty((6, 7, n), dtype)
        self.s[0] = loop.y0
        self.rows = [Rows(a) for a in self.s]
        self.dt = dtype.type(dt)
        self.half = dtype.type(0.5) * self.dt
        ts = np.arange(n_steps, dtype=dtype) * self.dt  # omnijax's grid, in the same dtype
        stages = np.stack([ts, ts + self.half, ts + self.dt], axis=1).reshape(-1)
        self.times = np.concatenate([stages, np.array([n_steps * dt], dtype)])  # ..., t_N = T
        self.ref = loop.reference_table(self.times)
        steps = BLOCK_BYTES // (9 * n * dtype.itemsize)  # a step's 3 stage times x (3, N)
        self.block = 3 * max(1, min(steps, n_steps))  # stage times per disturbance block
        self.d = np.empty((self.block, 3, n), dtype)
        self.plans = {at: self._plan(at, dtype) for at in (0, 5)}
        self.mm = _matmul_for([(1, 5)], 7 * n)
        self.cur = 0  # the slot of y

    def _plan(self, at: int, dtype):
        """The matrix products of a step with y in slot `at` (0 or 5): (weights, slots) of the three
        stage states and of the update, all written into slot 5 - at (flat (1, 7 N) views)."""
        s, dt, half = self.s, float(self.dt), float(self.half)

        def flat(a):
            f = a.reshape(len(a), -1)
            assert np.shares_memory(f, s), "a slot view must not be a copy"
            return f

        pairs = [s[0 : i + 1 : i] if at == 0 else s[i :: 5 - i] for i in (1, 2, 3)]  # (y, k_i) or (k_i, y)
        ws = [[1.0, c] if at == 0 else [c, 1.0] for c in (half, half, dt)]
        w_up = [dt / 6.0, dt / 3.0, dt / 3.0, dt / 6.0]
        w_up = [1.0] + w_up if at == 0 else w_up + [1.0]
        products = [(np.array([w], dtype), flat(p)) for w, p in zip(ws, pairs, strict=True)]
        products.append((np.array([w_up], dtype), flat(s[0:5] if at == 0 else s[1:6])))
        return products, flat(s[5 - at : 6 - at])

    def step(self, k: int, record):
        """One step from t_k; the first stage, at the grid point, is its observation: `record` gets
        (z1, z2) (6, N) and tau (3, N) before the next stage overwrites them."""
        loop, ref, field, rows, mm = self.loop, self.ref, self.loop.field_rows, self.rows, self.mm
        (st1, st2, st3, up), free = self.plans[self.cur]
        ys = rows[5 - self.cur]
        j = 3 * k
        i = j % self.block
        if i == 0:  # the disturbance at this block of stage times
            ts = self.times[j : j + self.block]
            loop.disturbance_table(ts, self.d[: len(ts)])
        d = self.d
        field(ref[j], d[i], rows[self.cur], rows[1])
        record(loop.e, loop.tau)
        mm(st1[0], st1[1], out=free)
        field(ref[j + 1], d[i + 1], ys, rows[2])
        mm(st2[0], st2[1], out=free)
        field(ref[j + 1], d[i + 1], ys, rows[3])
        mm(st3[0], st3[1], out=free)
        field(ref[j + 2], d[i + 2], ys, rows[4])
        mm(up[0], up[1], out=free)  # the stage state is dead: the new y takes its slot
        self.cur = 5 - self.cur

    def observe_final(self, record):
        """Record the last grid point, t_N = T; returns its |z1| (3, N)."""
        loop = self.loop
        d = loop.disturbance(self.times[-1], np.empty_like(self.d[0]))
        loop.field_rows(self.ref[-1], d, self.rows[self.cur], self.rows[1])
        record(loop.e, loop.tau)
        return np.abs(loop.e[0:3])


def numpy_rollout(batch: dict, dtype, n_steps: int, dt: float) -> dict:
    """Roll out the batch with RK4 on omnijax's grid in NumPy (`ClosedLoop`); returns the
    per-sample summary (final |z1|, running minimum z1 and z2 margins, RMS error, peak |tau|) and
    the final state (7, N)."""
    loop = ClosedLoop(batch, dtype)
    rk4 = _RK4(loop, dt, n_steps)
    running = _Running(loop, loop.y0.shape[1], dtype)
    for k in range(n_steps):
        rk4.step(k, running.record)
    final_error = rk4.observe_final(running.record)
    return dict(final_state=rk4.s[rk4.cur].copy(), final_error=final_error, **running.summary(n_steps + 1))
