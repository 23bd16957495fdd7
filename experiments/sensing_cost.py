"""What sensing costs a Monte Carlo batch: the sampled rollout of the built-in study's scenario with and
without `[sensing]` (pose and twist noise, encoders, a delay of one period), N samples at once, timed in
alternating rounds (`tuning.bench.timing.rounds`, wall and process CPU seconds) in one process.

    python experiments/sensing_cost.py [--n 4096] [--T 45] [--out docs/sensing_cost.json]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import omnijax as oj
from tuning import io
from tuning.bench import timing

SENSING = oj.Sensing(pose_noise_std=(0.002, 0.002, 0.005), twist_noise_std=(0.01, 0.01, 0.01), encoder_counts=1024,
                     delay_periods=1)  # fmt: skip


def batch_run(n: int, settings: oj.SimSettings, sensing):
    """A jitted function of nothing: n rollouts of the paper's scenario from spread initial poses."""
    dtype = jnp.dtype(settings.dtype)
    pose = np.stack([np.linspace(-0.5, 0.5, n), np.full(n, 0.2), np.full(n, 0.3)], axis=1).astype(dtype)
    seeds = np.arange(n, dtype=np.uint32)

    def one(p, seed):
        sc = oj.Scenario(initial=oj.InitialState(pose=p))
        if sensing is not None:
            sc = sc._replace(sensing=sensing._replace(seed=seed))
        return oj.simulate(oj.Controller(torque_max=4.0), sc, settings=settings, save_trajectory=False)[1].rms_error

    fn = jax.jit(jax.vmap(one))
    return lambda: jax.block_until_ready(fn(pose, seeds))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--T", type=float, default=45.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    oj.fusion.enable_multi_output_fusion()
    jax.config.update("jax_enable_x64", True)
    settings = oj.SimSettings(T=args.T, mode="sampled", control_period=0.02, dtype="float32", max_delay_periods=1)
    fns, compile_s = {}, {}
    for name, sensing in (("true state", None), ("sensing", SENSING)):
        fns[name] = batch_run(args.n, settings, sensing)
        t0 = time.perf_counter()
        fns[name]()
        compile_s[name] = time.perf_counter() - t0
    best = timing.rounds(fns, args.repeats)
    ratio = best["sensing"]["best_s"] / best["true state"]["best_s"]
    for name, b in best.items():
        print(f"{name:>10}: {b['best_s']:.3f} s wall, {b['cpu_s']:.3f} s CPU (first call {compile_s[name]:.1f} s)")
    print(f"sensing / true state: {ratio:.3f}x wall, N = {args.n}, T = {args.T} s, float32, one device")
    if args.out:
        io.write_json(args.out, {"n": args.n, "T": args.T, "rows": best, "first_call_s": compile_s, "ratio": ratio,
                                 "machine": io.machine_info(), "load_average": timing.load_average()})  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
