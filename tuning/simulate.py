"""`omnijax simulate`: one closed-loop run of a config, with its trajectory, summary, figures and
manifest."""

from __future__ import annotations

from pathlib import Path


def add_parser(sub) -> None:
    s = sub.add_parser("simulate", help="simulate one closed-loop run from a TOML config")
    s.add_argument("--config", help="TOML config (default: the paper's Sect. 4 scenario)")
    s.add_argument("--out", default="runs/simulate", help="output folder (default: runs/simulate)")
    s.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    s.set_defaults(func=command)


def status_line(summary) -> str:
    """One line: which constraints were violated and when, the worst margin, final error, peak torque."""
    import numpy as np

    if bool(summary.violated):
        which = [k for k, v in summary.family_violated._asdict().items() if bool(v)]
        which += ["numerical failure"] if bool(summary.failed) else []
        status = f"VIOLATED ({', '.join(which)}) first at t = {float(summary.first_violation_time):.3f} s"
    else:
        status = "all constraints held"
    return (
        f"{status}; worst margin {float(summary.worst_margin):.4f}; "
        f"final |z1| = {np.array2string(np.asarray(summary.final_error), precision=4)}; "
        f"peak |tau| = {np.array2string(np.asarray(summary.peak_torque), precision=3)} N m "
        f"(of which the barrier term's: {np.array2string(np.asarray(summary.peak_barrier_torque), precision=3)})"
    )


def command(args) -> int:
    from tuning import system_file

    if system_file.wanted(args, config_required=False):  # a user's system (tuning.system_commands)
        from tuning import system_commands

        return system_commands.command(args, "simulate")
    import jax
    import numpy as np

    from omnijax import config as _config
    from omnijax import reference as _reference
    from tuning import io, plots
    from tuning.mc import memory

    cfg = _config.load(args.config) if args.config else _config.from_dict({})
    memory.check_trajectories(cfg.settings, 1, jax.devices()[:1], "omnijax simulate")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    io.write_manifest(out, "simulate", cfg.resolved, seed=cfg.resolved["disturbance"]["noise_seed"])
    traj, summary = cfg.simulate()
    io.write_trajectory(out / "trajectory.npz", traj)
    io.write_json(out / "summary.json", summary)
    if not args.no_plots:
        k1, k2 = np.asarray(cfg.controller.barrier.k1), np.asarray(cfg.controller.barrier.k2)
        ref = _reference.on_grid(cfg.reference, traj.t)
        io.save_figure(plots.fig2_errors(traj, k1, k2), out / "errors.png")
        io.save_figure(plots.fig3_tracking(traj, ref.pos), out / "tracking.png")
        io.save_figure(plots.margins_plot(traj), out / "margins.png")
        if traj.measured is not None:
            io.save_figure(plots.sensing_plot(traj, cfg.settings.substeps), out / "sensing.png")
    print(status_line(summary))
    print(f"wrote {out}/trajectory.npz, summary.json, manifest.json" + ("" if args.no_plots else " and plots"))
    return 0
