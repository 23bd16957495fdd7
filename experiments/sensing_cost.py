"""What sensing costs a Monte Carlo batch: the sampled rollout of the paper's scenario with each sensor
of `[sensing]` alone (pose noise, twist noise, 1024-count encoders, a delay of one period), all of them,
and none, N samples at once, timed in alternating rounds (`tuning.timing.rounds`, wall and
process CPU seconds) in one process.

    python experiments/sensing_cost.py [--n 4096] [--T 45] [--out docs/sensing_cost.json]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import omnijax as oj
from tuning import io, provenance, timing, xla

POSE, TWIST = (0.002, 0.002, 0.005), (0.01, 0.01, 0.01)
VARIANTS = {
    "true state": None,
    "pose noise": oj.Sensing(pose_noise_std=POSE),
    "twist noise": oj.Sensing(twist_noise_std=TWIST),
    "encoders": oj.Sensing(encoder_counts=1024),
    "delay 1": oj.Sensing(delay_periods=1),
    "all four": oj.Sensing(pose_noise_std=POSE, twist_noise_std=TWIST, encoder_counts=1024, delay_periods=1),
}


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
    xla.enable_multi_output_fusion()
    jax.config.update("jax_enable_x64", True)
    settings = oj.SimSettings(T=args.T, mode="sampled", control_period=0.02, dtype="float32", max_delay_periods=1)
    fns, compile_s = {}, {}
    for name, sensing in VARIANTS.items():
        fns[name] = batch_run(args.n, settings, sensing)
        _, compile_s[name] = timing.timed(fns[name])
    load = timing.load_average()
    best = timing.rounds(fns, args.repeats)
    base = best["true state"]["best_s"]
    print(f"N = {args.n}, T = {args.T} s, float32, one device, load average {load[0]} at the start")
    print("| sensors | wall [s] | CPU [s] | / true state (wall) | first call [s] |\n|---|---|---|---|---|")
    for name, b in best.items():
        b["ratio"] = b["best_s"] / base
        print(f"| {name} | {b['best_s']:.3f} | {b['cpu_s']:.3f} | {b['ratio']:.2f} | {compile_s[name]:.1f} |")
    if args.out:
        meta = {"n": args.n, "T": args.T, "machine": provenance.machine_info(), "load_average": load}
        io.write_json(args.out, {**meta, "rows": best, "first_call_s": compile_s})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
