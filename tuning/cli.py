"""The `omnijax` command line.

    omnijax simulate [--config FILE.toml] [--out DIR]

Bad input ends the command with a one-line message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _enable_x64() -> None:
    # Before any array exists: float64 configs need 64-bit JAX; float32 runs cast explicitly.
    import jax

    jax.config.update("jax_enable_x64", True)


def simulate_command(args) -> int:
    import numpy as np

    from omnijax import config as _config
    from omnijax import reference as _reference
    from tuning import outputs, plots

    cfg = _config.load(args.config) if args.config else _config.from_dict({})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    outputs.write_json(
        out / "manifest.json",
        outputs.manifest("simulate", cfg.resolved, seed=cfg.resolved["disturbance"]["noise_seed"]),
    )
    traj, summary = cfg.simulate()
    outputs.write_trajectory(out / "trajectory.npz", traj)
    outputs.write_json(out / "summary.json", outputs.to_jsonable(summary))
    if not args.no_plots:
        k1, k2 = np.asarray(cfg.controller.barrier.k1), np.asarray(cfg.controller.barrier.k2)
        ref = _reference.on_grid(cfg.reference, traj.t)
        plots.fig2_errors(traj, k1, k2, out / "errors.png")
        plots.fig3_tracking(traj, ref.pos, out / "tracking.png")
        plots.margins_plot(traj, out / "margins.png")
    if bool(summary.violated):
        which = [k for k, v in summary.family_violated._asdict().items() if bool(v)]
        which += ["numerical failure"] if bool(summary.failed) else []
        status = f"VIOLATED ({', '.join(which)}) first at t = {float(summary.first_violation_time):.3f} s"
    else:
        status = "all constraints held"
    print(
        f"{status}; worst margin {float(summary.worst_margin):.4f}; "
        f"final |z1| = {np.array2string(np.asarray(summary.final_error), precision=4)}; "
        f"peak |tau| = {np.array2string(np.asarray(summary.peak_torque), precision=3)} N m"
    )
    print(f"wrote {out}/trajectory.npz, summary.json, manifest.json" + ("" if args.no_plots else " and plots"))
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnijax", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate one closed-loop run from a TOML config")
    s.add_argument("--config", help="TOML config (default: the paper's Sect. 4 scenario)")
    s.add_argument("--out", default="runs/simulate", help="output folder (default: runs/simulate)")
    s.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    s.set_defaults(run=simulate_command)
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    _enable_x64()
    from omnijax.config import ConfigError

    try:
        return args.run(args)
    except ConfigError as e:
        print(f"omnijax {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"omnijax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
