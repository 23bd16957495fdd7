"""Regenerate the seed paper's Figs. 2 and 3 and check its claims on its own scenario.

    python experiments/paper_figures.py [--config experiments/configs/paper.toml] [--out docs/figures]

Writes fig2_errors.png (z1, z2 with their barriers), fig3_tracking.png (path against reference,
torques, d_hat, alpha1), fig_margins.png, and paper_claims.json with the numbers behind the checks:
every z inside its barrier over the horizon, and the position errors settled to millimetres.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from omnijax import config as _config  # noqa: E402
from omnijax import reference as _reference  # noqa: E402
from tuning import outputs, plots  # noqa: E402

HERE = Path(__file__).resolve().parent
SETTLED_AFTER = 10.0  # [s] the transient is over well before (Fig. 2)


def paper_claims(traj, summary) -> dict:
    """The paper's statements in numbers: barrier margins, and the error after SETTLED_AFTER s."""
    t = np.asarray(traj.t)
    late = np.abs(np.asarray(traj.z1))[t >= SETTLED_AFTER]
    return {
        "all_z_inside_barrier": not bool(summary.family_violated.z1 or summary.family_violated.z2),
        "min_margin_z1": float(np.min(summary.min_margin.z1)),
        "min_margin_z2": float(np.min(summary.min_margin.z2)),
        "max_position_error_after_10s_m": float(late[:, :2].max()),
        "max_heading_error_after_10s_rad": float(late[:, 2].max()),
        "final_error": np.asarray(summary.final_error).tolist(),
        "peak_torque_Nm": np.asarray(summary.peak_torque).tolist(),
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(HERE / "configs" / "paper.toml"))
    p.add_argument("--out", default="docs/figures")
    args = p.parse_args(argv)
    cfg = _config.load(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    traj, summary = cfg.simulate()
    k1, k2 = np.asarray(cfg.controller.barrier.k1), np.asarray(cfg.controller.barrier.k2)
    plots.fig2_errors(traj, k1, k2, out / "fig2_errors.png", "Fig. 2: tracking errors z1, z2 and barriers (dashed)")
    ref = _reference.on_grid(cfg.reference, traj.t)
    plots.fig3_tracking(traj, ref.pos, out / "fig3_tracking.png", "Fig. 3: tracking, torques, d_hat, alpha1")
    plots.margins_plot(traj, out / "fig_margins.png")
    claims = paper_claims(traj, summary)
    outputs.write_json(out / "paper_claims.json", claims)
    for k, v in claims.items():
        print(f"{k}: {v}")
    return claims


if __name__ == "__main__":
    main()
