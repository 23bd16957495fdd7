"""Shared test helpers: an independent NumPy statement of the closed loop, for scipy's solve_ivp.

`numpy_closed_loop` writes eqs. (1)-(4), (10) and (12) of the seed paper again, in plain NumPy and in
matrix form (J, Jdot as 3x3 matrices, B inverted by numpy.linalg.solve), without any code of omnijax,
so that an agreement with the JAX rollout checks both against the paper rather than against itself.
"""

from __future__ import annotations

import contextlib
import math
import os
import subprocess
import sys

import numpy as np


@contextlib.contextmanager
def compiled():
    """The names of the functions XLA compiles inside the block (JAX's compile events,
    `tuning.compile_cache.COMPILE_EVENT`): a list, filled as the block runs."""
    import jax.monitoring

    from tuning import compile_cache

    names: list[str] = []

    def listener(event, duration, **kwargs):
        if event == compile_cache.COMPILE_EVENT:
            names.append(str(kwargs.get("fun_name")))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield names
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def central_differences(f, v, rel=1e-6):
    """The central finite differences of a scalar f at the vector v (a jnp array), step rel * max(1, |v_i|)."""
    import jax.numpy as jnp

    g = np.zeros(v.shape)
    for i in range(v.size):
        h = rel * max(1.0, abs(float(v[i])))
        e = jnp.zeros_like(v).at[i].set(h)
        g[i] = (float(f(v + e)) - float(f(v - e))) / (2 * h)
    return g


def coefficients(Iv, Iw, m, c, k, L, r, input_matrix="printed"):
    a1 = -3 * c / (3 * Iw + 2 * m * r**2)
    a2 = 2 * m * r**2 / (3 * Iw + 2 * m * r**2)
    a3 = -3 * c * L**2 / (3 * Iw * L**2 + Iv * r**2)
    b1 = k * r / (3 * Iw + 2 * m * r**2)
    b2 = k * r * L / (3 * Iw * L**2 + Iv * r**2)
    b13 = 2 * b2 if input_matrix == "printed" else 2 * b1
    A = np.diag([a1, a1, a3])
    B = np.array([[-b1, -b1, b13], [math.sqrt(3) * b1, -math.sqrt(3) * b1, 0.0], [b2, b2, b2]])
    return A, a2, B


def J(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def dJ_dtheta(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def S(x2):
    return np.array([x2[2] * x2[1], -x2[2] * x2[0], 0.0])


def figure_eight(t):
    """The paper's reference and its first two derivatives, by hand."""
    w1, w2, w3 = 2 * math.pi / 45, 4 * math.pi / 45, math.pi / 16
    pos = np.array([0.75 * math.sin(w1 * t), math.sin(w2 * t), math.pi / 4 * math.cos(w3 * t)])
    vel = np.array([0.75 * w1 * math.cos(w1 * t), w2 * math.cos(w2 * t), -math.pi / 4 * w3 * math.sin(w3 * t)])
    acc = np.array(
        [-0.75 * w1**2 * math.sin(w1 * t), -(w2**2) * math.sin(w2 * t), -math.pi / 4 * w3**2 * math.cos(w3 * t)]
    )
    return pos, vel, acc


def numpy_closed_loop(
    model,
    plant,
    gains,
    barrier,
    disturbance,
    reference=figure_eight,
    input_matrix="printed",
    torque_max=None,
    law="blf",
):
    """The closed-loop right-hand side f(t, [x1, x2, d_hat]) as NumPy, for solve_ivp.

    model, plant: dicts of Iv, Iw, m, c, k, L, r; gains: dict ka, kb (3,), eps, gamma_d;
    barrier: dict k1, k2; disturbance: t -> d (3,); law: "blf", or the ablations "quadratic"
    (h = J^T z1, d_hat' = sum z2 tanh(eps z2) - gamma d_hat) and "no_adaptation" (d_hat = 0).
    """
    A, a2, B = coefficients(**model, input_matrix=input_matrix)
    Ap, a2p, Bp = coefficients(**plant, input_matrix=input_matrix)
    Ka, Kb = np.diag(gains["ka"]), np.diag(gains["kb"])
    eps, gamma = gains["eps"], gains["gamma_d"]
    k1, k2 = np.asarray(barrier["k1"], float), np.asarray(barrier["k2"], float)

    def control(t, y):
        x1, x2, d_hat = y[:3], y[3:6], (0.0 if law == "no_adaptation" else y[6])
        pos, vel, acc = reference(t)
        th, w = x1[2], x2[2]
        z1 = x1 - pos
        alpha1 = J(th).T @ (vel - Ka @ z1)
        z2 = x2 - alpha1
        z1_dot = J(th) @ x2 - vel
        alpha1_dot = (w * dJ_dtheta(th)).T @ (vel - Ka @ z1) + J(th).T @ (acc - Ka @ z1_dot)
        g1, g2 = k1**2 - z1**2, k2**2 - z2**2
        c, s = math.cos(th), math.sin(th)
        h = np.array(
            [
                g2[0] * (z1[0] * c / g1[0] + z1[1] * s / g1[1]),
                g2[1] * (-z1[0] * s / g1[0] + z1[1] * c / g1[1]),
                z1[2] * g2[2] / g1[2],
            ]
        )
        if law == "quadratic":
            h = J(th).T @ z1
        v = Kb @ z2 + A @ x2 + a2 * S(x2) + d_hat * np.tanh(eps * z2) + h - alpha1_dot
        tau = -np.linalg.solve(B, v)
        if torque_max is not None:
            tau = np.clip(tau, -np.asarray(torque_max), np.asarray(torque_max))
        d_hat_dot = np.sum(z2 * np.tanh(eps * z2) / g2) - gamma * d_hat
        if law == "quadratic":
            d_hat_dot = np.sum(z2 * np.tanh(eps * z2)) - gamma * d_hat
        elif law == "no_adaptation":
            d_hat_dot = 0.0
        return tau, d_hat_dot, z1, z2

    def f(t, y):
        x1, x2 = y[:3], y[3:6]
        tau, d_hat_dot, _, _ = control(t, y)
        dx1 = J(x1[2]) @ x2
        dx2 = Ap @ x2 + a2p * S(x2) + Bp @ tau + disturbance(t)
        return np.concatenate([dx1, dx2, [d_hat_dot]])

    f.control = control
    return f


# A tuning problem whose samples include barrier-crossing ones (a bias of up to 8 N on x, starts near
# the x bound): tests/test_tune.py and tests/test_tune_fixed.py.
CROSSING_TUNE = {
    "disturbance": {"bias": [{"uniform": [0.0, 8.0]}, 0.0, 0.0]},
    "initial": {"pose": [{"uniform": [-0.55, -0.45]}, 0.2, 0.1]},
    "sim": {"T": 2.0, "integrator": "euler"},  # Euler: a third of RK4's compile; the tuner is under test
    "sampling": {"n": 10},
    "cost": {"tracking": 1.0, "barrier": 0.05, "effort": 1e-3},
}

PAPER_ROBOT = dict(Iv=11.25, Iw=0.02108, m=9.4, c=5.983e-6, k=1.0, L=0.178, r=0.0245)
PAPER_GAINS = dict(ka=[1.5, 1.5, 1.5], kb=[2.0, 2.0, 2.0], eps=3.0, gamma_d=4.0)
PAPER_BARRIER = dict(k1=[0.6, 0.3, 0.8], k2=[1.2, 1.2, 1.2])


def paper_disturbance(t):
    return np.full(3, 0.05 * math.cos(t / 50))


def rk4_step(f, t, y, dt):
    """One classical RK4 step in NumPy."""
    k1 = f(t, y)
    k2 = f(t + dt / 2, y + dt / 2 * k1)
    k3 = f(t + dt / 2, y + dt / 2 * k2)
    k4 = f(t + dt, y + dt * k3)
    return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4_numpy(f, y0, dt, n):
    """Plain RK4 in NumPy; returns the (n + 1, len(y0)) grid solution."""
    ys = [np.asarray(y0, float)]
    for i in range(n):
        ys.append(rk4_step(f, i * dt, ys[-1], dt))
    return np.array(ys)


# Figure sizes [in] of the figure functions (`tuning.plots`, `tuning.*.plots`) and the dpi of
# `tuning.io.save_figure`: a PNG written by a command must have figsize x dpi pixels.
DPI = 110
FIGSIZE = {
    "robot": (15, 4.2),
    "fig2_errors": (12, 5.5),
    "fig3_tracking": (11, 8),
    "margins_plot": (9, 4),
    "envelopes": (12, 5.5),
    "margin_histograms": (13, 3.4),
    "estimate_vs_n": (7, 4),
    "learning_curves": (14, 4),
    "validation_curves": (11, 4),
    "budget_curves": (7, 4),
    "heatmaps": (11, 4.5),
    "baselines": (11, 4.2),
    "saturation": (11, 4.2),
    "sensing": (14, 4.2),
    "laws_hold": (11, 4.2),
    "laws_front": (7, 4.5),
    "laws_sensing": (14, 4.2),
}


def assert_png(path, figure: str, dpi: int = DPI):
    """`path` is a PNG that matplotlib reads, of the pixel size of `figure`'s figsize at `dpi`, with
    something drawn on it (not a blank canvas); returns the image."""
    import matplotlib.image

    img = matplotlib.image.imread(path)
    w, h = FIGSIZE[figure]
    assert img.shape[:2] == (round(h * dpi), round(w * dpi)), (path, img.shape)
    assert (img[..., :3] < 0.5).mean() > 0.002, path  # lines, labels, text: not a blank canvas
    return img


def load_npz(path) -> dict:
    """Every array of an .npz file, the file closed again (a bare np.load leaves it open until the
    garbage collector runs, and its ResourceWarning is an error under filterwarnings = error)."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


class Killed(BaseException):
    """What a kill between two writes does to a run: raised in place of the next write, a
    BaseException so that no handler of the run catches it (a SIGKILL runs none)."""


class WriteLimit:
    """Counts the atomic writes of `tuning.io` and kills the run (`Killed`) in place of the write
    after `allowed` of them (None: never)."""

    def __init__(self, monkeypatch):
        import contextlib

        from tuning import io

        self.allowed: int | None = None
        self.writes: list[str] = []
        real = io._atomic

        @contextlib.contextmanager
        def atomic(path, mode):
            if self.allowed is not None and len(self.writes) >= self.allowed:
                raise Killed(str(path))
            with real(path, mode) as f:
                yield f
            self.writes.append(str(path))

        monkeypatch.setattr(io, "_atomic", atomic)

    def run(self, fn, allowed: int | None):
        """fn() with at most `allowed` writes: its result, or None if it was killed."""
        self.allowed, self.writes = allowed, []
        try:
            return fn()
        except Killed:
            return None
        finally:
            self.allowed = None


def kill_between_every_write(monkeypatch, run, folder, same) -> list[str]:
    """Fault injection: `run(folder(k))` killed after k writes, for every k from 0 to the number of
    writes of an uninterrupted run, then the same call again, to the end; `same(resumed, reference)`
    compares its result with the uninterrupted run's. Returns the files the uninterrupted run wrote."""
    limit = WriteLimit(monkeypatch)
    reference = limit.run(lambda: run(folder("reference")), None)
    written = list(limit.writes)
    assert len(written) >= 2
    for k in range(len(written)):
        assert limit.run(lambda k=k: run(folder(k)), k) is None, f"the run killed after {k} writes finished"
        same(limit.run(lambda k=k: run(folder(k)), None), reference)
    return written


# ----------------------------------------------------------------------------------------------------
# Processes: `omnijax launch --local P` as the tests start it.


def launch_env() -> dict:
    """The children's environment: the suite's forced host devices removed (--cpu-devices decides),
    and the session's persistent compilation cache (tests/conftest.py) for every process these
    tests start (the same programs are compiled by every launch; the cache is JAX's, keyed by
    program and devices)."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    env["JAX_COMPILATION_CACHE_DIR"] = os.environ["OMNIJAX_COMPILE_CACHE"]
    return env


def launch(*command, timeout=240, processes=2) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-m", "tuning", "launch", "--local", str(processes), "--", *command]
    argv += ["--cpu-devices", "1", "--quiet", "--cluster-timeout", "60"]
    return subprocess.run(argv, env=launch_env(), capture_output=True, text=True, timeout=timeout)
