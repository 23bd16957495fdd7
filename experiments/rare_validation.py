"""Validate the rare-event estimator on a probability known in closed form.

    python experiments/rare_validation.py [--out docs/rare_validation.json]

A constant bias b ~ N(1.0, 0.95^2) on the v_x channel (T = 2 s, dt = 0.01): the discrete loop violates
exactly when b lies beyond a threshold on either side, found by bisection on single rollouts, so
P(violation) = sf((b+ - 1)/0.95) + cdf((b- - 1)/0.95). The cross-entropy importance sampler
(`tuning.mc.rare`) estimates it; plain Monte Carlo would need (1 - p) / (p rel^2) rollouts for the same
relative error.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tuning import xla

xla.enable_multi_output_fusion()  # the command line's XLA option: before JAX starts its backend

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from tuning import io  # noqa: E402
from tuning import mc as M  # noqa: E402
from tuning.mc import fmt, rare  # noqa: E402

MEAN, STD = 1.0, 0.95
CONFIG = {
    "disturbance": {"bias": [{"normal": [MEAN, STD]}, 0.0, 0.0]},
    "sim": {"T": 2.0},
    "sampling": {"n": 10, "trajectories": 0},
}


def threshold(ev, sign, lo, hi, iters=40):
    """The bias magnitude beyond which the rollout violates on side `sign` (violated at sign * hi,
    not at sign * lo), by bisection on single rollouts."""

    def violated(magnitude):
        b = sign * magnitude
        return bool(ev.summaries_at(np.array([[(b - MEAN) / STD]]), np.zeros(1, int)).violated[0])

    if not (violated(hi) and not violated(lo)):
        raise RuntimeError(f"no threshold between {lo} and {hi} on side {sign}")
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if violated(mid) else (mid, hi)
    return sign * hi


def validate(seed=3, n_per_level=500, n_final=2000) -> dict:
    mc = M.from_dict(CONFIG)
    ev = M.Evaluator(mc)
    b_plus, b_minus = threshold(ev, +1, 3.0, 6.0), threshold(ev, -1, 3.0, 8.0)
    p_true = float(stats.norm.sf((b_plus - MEAN) / STD) + stats.norm.cdf((b_minus - MEAN) / STD))
    r = rare.cross_entropy(mc, n_per_level=n_per_level, n_final=n_final, seed=seed, evaluator=ev)
    rel = r["relative_error"]
    return {
        "thresholds": [b_minus, b_plus],
        "p_true": p_true,
        "estimate": r,
        "error_in_std_errors": (r["p_violation"] - p_true) / r["std_error"],
        "plain_mc_rollouts_for_same_error": (1 - p_true) / (p_true * rel**2),
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/rare_validation.json")
    args = p.parse_args(argv)
    result = validate()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    io.write_json(args.out, result)
    e = result["estimate"]
    print(
        f"true P(violation) = {fmt.scientific(result['p_true'])}; estimate: {fmt.rare_event(e)} "
        f"({result['error_in_std_errors']:+.2f} std errors, relative error {e['relative_error']:.1%}) "
        f"with {e['n_rollouts']} rollouts; plain MC needs ~{result['plain_mc_rollouts_for_same_error']:.2g}"
    )
    return result


if __name__ == "__main__":
    main()
