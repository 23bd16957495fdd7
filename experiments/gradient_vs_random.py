"""The value of gradients: validation cost against training rollouts, gradient descent vs random search.

    python experiments/gradient_vs_random.py [--config experiments/configs/tune_paper.toml]
                                             [--steps 40] [--json docs/gradient_vs_random.json]

Both start from the config's (the paper's) gains and see the same minibatches and validation set;
random search (`tuning.tune.baseline`) gets the same budget of training rollouts that the gradient
tuner's `steps` x `batch` uses. A value-and-gradient costs more than one forward rollout, so wall
times are reported too.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from omnijax import config as _config  # noqa: E402
from tuning import io  # noqa: E402
from tuning.tune import baseline  # noqa: E402
from tuning.tune.tuner import Tuner  # noqa: E402

HERE = Path(__file__).resolve().parent


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(HERE / "configs" / "tune_paper.toml"))
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    d = _config.read_toml(args.config)
    d["tune"]["val_every"] = 1
    d["tune"]["patience"] = 10**6
    tuner = Tuner.from_dict(d, steps=args.steps)
    t0 = time.perf_counter()
    g = tuner.run(tempfile.mkdtemp(prefix="gvr_"), progress=False, evaluate_test=False)
    g_wall = time.perf_counter() - t0
    batch = tuner.settings.batch
    g_curve = [(step * batch, cost) for step, cost in g["validation"]]
    budget = args.steps * batch
    r = baseline.random_search(tuner, budget)
    target = g["best_validation_cost"]
    reached = next((n for n, c in r["curve"] if c <= target), None)
    result = {
        "budget_rollouts": budget,
        "initial_validation_cost": g_curve[0][1],
        "gradient": {
            "final_validation_cost": g_curve[-1][1],
            "best_validation_cost": target,
            "wall_s": g_wall,
            "curve": g_curve,
        },
        "random_search": {
            "final_validation_cost": r["curve"][-1][1],
            "best_validation_cost": min(c for _, c in r["curve"]),
            "wall_s": r["wall_s"],
            "curve": r["curve"],
            "rollouts_to_reach_gradient_best": reached,
        },
    }
    print(f"budget {budget} training rollouts; validation cost from {g_curve[0][1]:.5g}:")
    print(f"  gradient (Adam):  best {target:.5g}  ({g_wall:.1f} s, compile included)")
    print(
        f"  random search:    best {result['random_search']['best_validation_cost']:.5g}  ({r['wall_s']:.1f} s); "
        f"reached the gradient's best: {'after ' + str(reached) + ' rollouts' if reached else 'no'}"
    )
    if args.json:
        io.write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
