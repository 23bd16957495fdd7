"""Benchmark: omnijax's vmapped rollout against the same closed loop hand-vectorised in NumPy.

What it measures
----------------
Sample-steps per second, N * n_steps / seconds, of a batch of N closed-loop rollouts of the seed
paper's robot (continuous mode, RK4, figure-eight reference, BLF controller (10), (12), plant = the
nominal model, disturbance bias + amp cos(freq t + phase) drawn per sample), for

  omnijax   `jax.jit(jax.vmap(omnijax.simulate))` with `save_trajectory=False` (summary only);
  NumPy     the same loop written by hand in NumPy as a structure of arrays: every state component
            is an (N,) array, the batch is the minor axis, the only Python loop is over time steps;

each in float32 and float64, at N = 4096, T = 45 s, dt = 0.01 s by default. Compilation is timed
apart from running (AOT `lower().compile()`, then a warm-up call); each timing is the best of
`--repeats` runs, the JAX ones ended by `block_until_ready`, with the garbage collector off. Each
row also reports CPU time / wall time of its best run: NumPy keeps one core busy, XLA's CPU runtime
runs a thread pool, so the ratio is per process, not per core.

Speed is printed next to accuracy so that a fast-but-wrong row cannot win: for the same scenarios the
NumPy results are compared with omnijax's, per dtype, on
  * |z1(T)| of all N samples (omnijax's `Summary.final_error`),
  * the running minimum of the z1 and z2 barrier margins of all N samples (`Summary.min_margin`),
  * the final state (pose, twist, d_hat) of the first 8 samples (a `save_trajectory=True` rollout).

Run it from the repository root:

    python experiments/bench_rollout.py                      # N = 4096, T = 45 s (~4 min on 2 cores)
    python experiments/bench_rollout.py --n 256 --T 5        # quick mode (well under a minute)
    python experiments/bench_rollout.py --json bench.json    # also write results + machine info

The NumPy loop does the work a summary-only rollout does (final state, running minimum margins of the
two barrier families, sum of z1^2 for the RMS error, peak |tau|, final |z1|). It does not implement
omnijax's violation freezing or non-finite refusal, so the script checks that no sample of the batch
violates a barrier (the drawn scenarios are chosen to stay inside them), which makes both loops the
same computation. The full-state families (pose, twist) are unbounded here (margins identically 1)
and are not tracked on the NumPy side.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import resource
import sys
import time
from pathlib import Path

import jax

# float64 rollouts need 64-bit JAX; float32 rollouts are cast explicitly by SimSettings(dtype=...).
jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

import omnijax  # noqa: E402
from omnijax.barrier import MARGIN_FLOOR  # noqa: E402

N_CHECK = 8  # samples whose final state is compared through a saved trajectory


def best_of(fn, repeats: int):
    """Run fn() `repeats` times with the garbage collector off (as timeit does).

    Returns (last result, wall-clock seconds of each run, CPU seconds / wall seconds of the best run:
    how many cores the process kept busy, XLA's thread pool included).
    """
    walls, load, out = [], 0.0, None
    gc.collect()
    gc.disable()
    try:
        for _ in range(repeats):
            r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
            out = fn()
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_SELF)
            cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            if not walls or wall < min(walls):
                load = cpu / wall
            walls.append(wall)
    finally:
        gc.enable()
    return out, walls, load


# --------------------------------------------------------------------------------------------------
# The batch of scenarios, shared by both implementations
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


def _arrays(tree, dtype):
    """Every leaf of a (nested) NamedTuple as a NumPy array of `dtype`, so that vmap sees one array
    per field (a tuple default like (0.0, 0.0, 0.0) would otherwise be three pytree leaves, and
    ((), (), ()) none at all)."""
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        return type(tree)(*(_arrays(v, dtype) for v in tree))
    return np.asarray(tree, dtype=dtype)


def jax_inputs(batch: dict, dtype):
    """(controller, scenario, reference, bounds) and the scenario's vmap in_axes.

    Batched leaves (initial pose, disturbance bias/amp/freq/phase) carry a leading axis of size N;
    everything else is unbatched (in_axes None) and stays so inside the rollout.
    """
    scenario = _arrays(omnijax.Scenario(), dtype)
    scenario = scenario._replace(
        disturbance=scenario.disturbance._replace(
            **{k: batch[k].astype(dtype) for k in ("bias", "amp", "freq", "phase")}
        ),
        initial=scenario.initial._replace(pose=batch["pose"].astype(dtype)),
    )
    axes = omnijax.Scenario(
        plant=None,
        disturbance=omnijax.Disturbance(0, 0, 0, 0, None, None, None, None, None, None, None),
        initial=omnijax.InitialState(pose=0, twist=None, d_hat=None),
    )
    statics = (
        _arrays(omnijax.Controller(), dtype),
        _arrays(omnijax.FigureEight(), dtype),
        _arrays(omnijax.StateBounds(), dtype),
    )
    return statics[0], scenario, statics[1], statics[2], axes


def take(scenario, axes, idx):
    """The sub-batch `idx` of a batched scenario (batched leaves only)."""
    return jax.tree_util.tree_map(
        lambda ax, x: x if ax is None else x[idx], axes, scenario, is_leaf=lambda a: a is None
    )


# --------------------------------------------------------------------------------------------------
# omnijax: jit(vmap(simulate))
# --------------------------------------------------------------------------------------------------


def batched_simulate(settings: omnijax.SimSettings, axes, save_trajectory: bool):
    """jit(vmap(simulate)) over the scenario; controller, reference and bounds are shared."""

    def one(controller, scenario, reference, bounds):
        return omnijax.simulate(controller, scenario, reference, bounds, settings, save_trajectory)

    return jax.jit(jax.vmap(one, in_axes=(None, axes, None, None)))


def bench_jax(batch, dtype, settings, repeats):
    controller, scenario, reference, bounds, axes = jax_inputs(batch, dtype)
    args = jax.device_put((controller, scenario, reference, bounds))
    fn = batched_simulate(settings, axes, save_trajectory=False)

    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0

    jax.block_until_ready(compiled(*args))  # warm-up: first execution, allocations
    (_, summary), times, load = best_of(lambda: jax.block_until_ready(compiled(*args)), repeats)
    summary = jax.tree_util.tree_map(np.asarray, summary)

    # A saved trajectory for the first N_CHECK samples: their final state.
    sub = take(args[1], axes, slice(0, N_CHECK))
    traj, _ = batched_simulate(settings, axes, save_trajectory=True)(args[0], sub, args[2], args[3])
    final = np.concatenate(
        [np.asarray(traj.pose[:, -1]), np.asarray(traj.twist[:, -1]), np.asarray(traj.dhat[:, -1, None])], axis=1
    ).T  # (7, N_CHECK), the NumPy side's layout
    return dict(compile_s=compile_s, run_s=min(times), times=times, load=load, summary=summary, final_state=final)


# --------------------------------------------------------------------------------------------------
# NumPy: the same closed loop, hand-vectorised (structure of arrays, batch as the minor axis)
# --------------------------------------------------------------------------------------------------


def _col(x, dtype):
    """A (3,) parameter as a (3, 1) column that broadcasts against (3, N) blocks."""
    return np.asarray(x, dtype=np.float64).reshape(3, 1).astype(dtype)


def numpy_rollout(batch: dict, dtype, n_steps: int, dt: float) -> dict:
    """Roll out the batch with RK4 in NumPy; returns the per-sample summary and final state.

    Layout: the state is one (7, N) array whose rows are x, y, theta, v_x, v_y, omega, d_hat; rows
    are contiguous (N,) arrays, so per-component arithmetic (rotations) works on rows and
    component-wise arithmetic on (3, N) blocks with (3, 1) coefficient columns, one NumPy call each.
    Everything time-only -- the reference and its derivatives -- is a scalar per stage time, shared
    by the whole batch, as under omnijax's vmap.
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

    # ---- state, buffers and running summary --------------------------------------------------------
    y = np.empty((7, n), dtype)
    y[0:3] = batch["pose"].T
    y[3:6] = _col(init.twist, dtype)
    y[6] = dt_(init.d_hat)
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


def bench_numpy(batch, dtype, n_steps, dt, repeats):
    numpy_rollout(batch, dtype, min(n_steps, 10), dt)  # warm-up: allocator, caches, lazy imports
    out, times, load = best_of(lambda: numpy_rollout(batch, dtype, n_steps, dt), repeats)
    return dict(run_s=min(times), times=times, load=load, result=out)


# --------------------------------------------------------------------------------------------------
# Comparison, report
# --------------------------------------------------------------------------------------------------


def compare(jx: dict, npy: dict) -> dict:
    """Max abs differences NumPy vs omnijax for the same scenarios, in the same dtype."""
    s, r = jx["summary"], npy["result"]
    f64 = lambda a: np.asarray(a, np.float64)  # noqa: E731
    return dict(
        final_state=float(np.max(np.abs(f64(r["final_state"][:, :N_CHECK]) - f64(jx["final_state"])))),
        final_error=float(np.max(np.abs(f64(r["final_error"].T) - f64(s.final_error)))),
        min_margin=float(
            max(
                np.max(np.abs(f64(r["min_margin_z1"].T) - f64(s.min_margin.z1))),
                np.max(np.abs(f64(r["min_margin_z2"].T) - f64(s.min_margin.z2))),
            )
        ),
        rms_error=float(np.max(np.abs(f64(r["rms_error"].T) - f64(s.rms_error)))),
        peak_torque_rel=float(np.max(np.abs(f64(r["peak_torque"].T) - f64(s.peak_torque)) / f64(s.peak_torque))),
    )


def machine_info() -> dict:
    import jaxlib

    cpu_model = ""
    try:  # platform.processor() is often empty on Linux
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(
        processor=platform.processor(),
        cpu_model=cpu_model,
        machine=platform.machine(),
        platform=platform.platform(),
        cpu_count=os.cpu_count(),
        jax_devices=[str(d) for d in jax.devices()],
        python=platform.python_version(),
        numpy=np.__version__,
        jax=jax.__version__,
        jaxlib=jaxlib.__version__,
        omnijax=omnijax.__version__,
    )


def markdown_table(rows: list[dict]) -> str:
    head = (
        "| dtype | omnijax [sample-steps/s] | NumPy [sample-steps/s] | ratio jax/numpy "
        "| omnijax compile [s] | omnijax run [s] | NumPy run [s] "
        "| max abs diff final state (8) | max abs diff abs(z1(T)) (N) | max abs diff min margin (N) |"
    )
    lines = [head, "|" + "---|" * head.count(" | ") + "---|"]
    for r in rows:
        d = r["max_abs_diff"]
        lines.append(
            f"| {r['dtype']} | {r['jax_sps']:.3e} | {r['numpy_sps']:.3e} | {r['ratio']:.2f} "
            f"| {r['jax_compile_s']:.2f} | {r['jax_run_s']:.3f} | {r['numpy_run_s']:.3f} "
            f"| {d['final_state']:.1e} | {d['final_error']:.1e} | {d['min_margin']:.1e} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=4096, help="batch size N (default 4096)")
    p.add_argument("--T", type=float, default=45.0, help="horizon [s] (default 45)")
    p.add_argument("--dt", type=float, default=0.01, help="step [s] (default 0.01)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per row; the best is reported (default 3)")
    p.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario draws (default 0)")
    p.add_argument("--json", metavar="PATH", help="also write the results and machine info as JSON")
    args = p.parse_args(argv)
    if args.n < N_CHECK:
        p.error(f"--n must be >= {N_CHECK}")

    batch = draw_batch(args.n, args.seed)
    info = machine_info()
    print(
        f"N = {args.n}, T = {args.T} s, dt = {args.dt} s, best of {args.repeats}; "
        f"{info['cpu_model'] or info['processor'] or info['machine']}, {info['cpu_count']} CPUs, JAX devices {info['jax_devices']}; "
        f"numpy {info['numpy']}, jax {info['jax']}",
        flush=True,
    )

    rows = []
    for dtype in args.dtypes:
        settings = omnijax.SimSettings(T=args.T, dt=args.dt, dtype=dtype)
        steps = settings.n_steps
        jx = bench_jax(batch, dtype, settings, args.repeats)
        s = jx["summary"]
        if s.final_error.dtype != np.dtype(dtype):
            print(f"warning: omnijax {dtype} returned {s.final_error.dtype}", file=sys.stderr)
        n_viol = int(np.sum(s.violated))
        if n_viol:  # the NumPy loop does not freeze violated samples: the rows would differ
            print(f"warning: {n_viol} of {args.n} samples violate a constraint ({dtype})", file=sys.stderr)
        print(
            f"  omnijax {dtype}: compile {jx['compile_s']:.2f} s, run {jx['run_s']:.3f} s "
            f"(cpu/wall {jx['load']:.2f})",
            flush=True,
        )
        npy = bench_numpy(batch, np.dtype(dtype), steps, args.dt, args.repeats)
        print(f"  numpy   {dtype}: run {npy['run_s']:.3f} s (cpu/wall {npy['load']:.2f})", flush=True)
        work = args.n * steps
        rows.append(
            dict(
                dtype=dtype,
                n=args.n,
                n_steps=steps,
                jax_sps=work / jx["run_s"],
                numpy_sps=work / npy["run_s"],
                ratio=npy["run_s"] / jx["run_s"],
                jax_compile_s=jx["compile_s"],
                jax_run_s=jx["run_s"],
                jax_times_s=jx["times"],
                jax_cpu_per_wall=jx["load"],
                numpy_run_s=npy["run_s"],
                numpy_times_s=npy["times"],
                numpy_cpu_per_wall=npy["load"],
                violated=n_viol,
                worst_margin=float(np.min(s.worst_margin)),
                max_abs_diff=compare(jx, npy),
            )
        )

    print()
    print(markdown_table(rows))
    print(
        "\nsample-steps/s = N * n_steps / best run time; ratio = omnijax / NumPy sample-steps/s. "
        f"Differences are NumPy vs omnijax in the same dtype (final state: first {N_CHECK} samples)."
    )
    if args.json:
        out = dict(args=vars(args), machine=info, results=rows)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
