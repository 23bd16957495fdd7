"""Figures of a rollout: the paper's Figs. 2 and 3 and a margin plot (matplotlib `Figure`s; the caller saves them)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

_AXES = ("x", "y", r"\theta")
_TWIST = ("v_x", "v_y", r"\omega")


def fig2_errors(traj, k1, k2, title: str = "") -> Figure:
    """Fig. 2 of the paper: z1i and z2i against time, with the barrier lines +-k1i, +-k2i."""
    t = np.asarray(traj.t)
    fig = Figure(figsize=(12, 5.5), layout="tight")
    axes = fig.subplots(2, 3, sharex=True)
    for row, (z, k, name) in enumerate(((traj.z1, k1, "z_{1%d}"), (traj.z2, k2, "z_{2%d}"))):
        z = np.asarray(z)
        for i in range(3):
            ax = axes[row, i]
            ax.plot(t, z[:, i], lw=1.2)
            for s in (1, -1):
                ax.axhline(s * float(k[i]), color="tab:red", ls="--", lw=1)
            ax.set_ylabel(f"${name % (i + 1)}$")
            ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title or "Tracking errors z1, z2 and their barriers (dashed)")
    return fig


def fig3_tracking(traj, reference_pose, title: str = "") -> Figure:
    """Fig. 3 of the paper: path against reference, torques, d_hat and alpha1."""
    t = np.asarray(traj.t)
    pose, ref = np.asarray(traj.pose), np.asarray(reference_pose)
    fig = Figure(figsize=(11, 8), layout="tight")
    axes = fig.subplots(2, 2)
    ax = axes[0, 0]
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    ax.plot(pose[:, 0], pose[:, 1], lw=1.3, label="robot")
    ax.plot(pose[0, 0], pose[0, 1], "o", color="tab:green", label="start")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.axis("equal"), ax.legend(), ax.grid(alpha=0.3)
    ax = axes[0, 1]
    for i in range(3):
        ax.plot(t, np.asarray(traj.tau)[:, i], lw=1, label=rf"$\tau_{i + 1}$")
    ax.set_xlabel("t [s]"), ax.set_ylabel("torque [N m]"), ax.legend(), ax.grid(alpha=0.3)
    ax = axes[1, 0]
    ax.plot(t, np.asarray(traj.dhat), lw=1.3)
    ax.set_xlabel("t [s]"), ax.set_ylabel(r"$\hat d$"), ax.grid(alpha=0.3)
    ax = axes[1, 1]
    for i in range(3):
        ax.plot(t, np.asarray(traj.alpha1)[:, i], lw=1, label=rf"$\alpha_{{1{i + 1}}}$")
    ax.set_xlabel("t [s]"), ax.set_ylabel(r"$\alpha_1$"), ax.legend(), ax.grid(alpha=0.3)
    fig.suptitle(title or "Tracking, torques, adaptive estimate and virtual control")
    return fig


def margins_plot(traj, title: str = "") -> Figure:
    """The normalised margin of every constraint family against time (>= 0 satisfied)."""
    t = np.asarray(traj.t)
    fig = Figure(figsize=(9, 4), layout="tight")
    ax = fig.subplots()
    for name, m in traj.margins._asdict().items():
        ax.plot(t, np.asarray(m).min(axis=1), lw=1.2, label=name)
    ax.axhline(0.0, color="tab:red", ls="--", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("min normalised margin")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title(title or "Constraint margins (below the red line: violated)")
    return fig


def sensing_plot(traj, substeps: int, zoom: float = 1.0, title: str = "") -> Figure:
    """With sensing: the measurement errors (measured - true at each sample instant, every
    `substeps` rows) of each pose and twist component, and the torque commanded against the torque
    applied over the first `zoom` seconds, where a delay shows as a shift."""
    t, m = np.asarray(traj.t), traj.measured
    fig = Figure(figsize=(12, 8), layout="tight")
    axes = fig.subplots(3, 3)
    for row, (true, seen, names, unit) in enumerate(
        ((traj.pose, m.pose, _AXES, "m, rad"), (traj.twist, m.twist, _TWIST, "m/s, rad/s"))
    ):
        err = (np.asarray(seen) - np.asarray(true))[::substeps]
        for i in range(3):
            ax = axes[row, i]
            ax.plot(t[::substeps], err[:, i], lw=0.6)
            ax.set_ylabel(f"${names[i]}$ measured - true [{unit}]")
            ax.grid(alpha=0.3)
    early = t <= zoom
    for i in range(3):
        ax = axes[2, i]
        ax.step(t[early], np.asarray(m.tau_command)[early, i], where="post", lw=1.2, label="commanded")
        ax.step(t[early], np.asarray(traj.tau)[early, i], where="post", lw=1.2, ls="--", label="applied")
        ax.set_ylabel(rf"$\tau_{i + 1}$ [N m]")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[2, 0].legend(fontsize=8)
    fig.suptitle(title or "What the controller measured (errors) and commanded, against the truth")
    return fig


def _leaves(tree) -> list[tuple[str, np.ndarray]]:
    """(name, (N+1, k) array) per leaf of a trajectory pytree, its trailing axes flattened."""
    import jax

    out = []
    for path, a in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.asarray(a)
        out.append((jax.tree_util.keystr(path), a.reshape(a.shape[0], -1)))
    return out


def system_states(traj, name: str = "system") -> Figure:
    """A user system's rollout (`omnijax.system_loop.SystemTrajectory`): every component of the
    state x, and of the command u, against time."""
    t = np.asarray(traj.t)
    fig = Figure(figsize=(9, 6), layout="tight")
    ax_x, ax_u = fig.subplots(2, 1, sharex=True)
    for ax, tree, what in ((ax_x, traj.x, "x"), (ax_u, traj.u, "u")):
        for path, a in _leaves(tree):
            for k in range(a.shape[1]):
                ax.plot(t, a[:, k], lw=1.2, label=f"{what}{path}" + (f"[{k}]" if a.shape[1] > 1 else ""))
        ax.set_ylabel(what)
        ax.legend(fontsize=8, ncols=2)
        ax.grid(alpha=0.3)
    ax_u.set_xlabel("t [s]")
    fig.suptitle(f"{name}: state and command")
    return fig


def system_margins(traj, name: str = "system") -> Figure:
    """A user system's constraint margins against time, the smallest entry of each (>= 0: held)."""
    t = np.asarray(traj.t)
    fig = Figure(figsize=(9, 4), layout="tight")
    ax = fig.subplots()
    for key, m in traj.margins.items():
        ax.plot(t, np.asarray(m).reshape(len(t), -1).min(axis=1), lw=1.2, label=key)
    ax.axhline(0.0, color="tab:red", ls="--", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("margin")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title(f"{name}: constraint margins (below the red line: violated)")
    return fig
