"""Cost of one tuning step: value-and-gradient against one forward evaluation, reverse vs forward.

    python experiments/bench_tune.py [--batch 256] [--T 45] [--json docs/bench_tune.json]

On the tuning config's distribution (experiments/configs/tune_paper.toml, horizon set by --T), for
one batch: the forward cost (one vmapped rollout with the running cost), the reverse-mode
value-and-gradient (jax.checkpoint on every step) and the forward-mode one (jacfwd over the
tuned parameters). Compile time apart; best of --repeats; peak memory as XLA's compiled memory
analysis reports it (arguments + outputs + temporaries of the program).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from omnijax import config as _config  # noqa: E402
from tuning import tune  # noqa: E402

HERE = Path(__file__).resolve().parent


def _time(f, *args, repeats=3):
    t0 = time.perf_counter()
    compiled = jax.jit(f).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    peak = None if mem is None else int(mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes)
    jax.block_until_ready(compiled(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return {"compile_s": compile_s, "run_s": best, "peak_bytes": peak}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(HERE / "configs" / "tune_paper.toml"))
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--T", type=float, default=45.0)
    p.add_argument("--dtype", default="float32")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    d = _config.read_toml(args.config)
    d["sim"].update(T=args.T, dtype=args.dtype)
    d["tune"]["batch"] = args.batch
    tuner = tune.Tuner.from_dict(d)
    theta = jnp.asarray(tuner.param.from_gains(tuner.mc.cfg.controller.gains), tuner.dtype)
    idx = jnp.asarray(tuner.train_indices(0))
    rows = {
        "forward_cost": _time(lambda t, i: tuner._loss_and_aux(t, i)[0], theta, idx, repeats=args.repeats),
        "reverse_value_and_grad": _time(tuner._reverse, theta, idx, repeats=args.repeats),
        "forward_mode_value_and_grad": _time(tuner._forward, theta, idx, repeats=args.repeats),
    }
    base = rows["forward_cost"]["run_s"]
    for r in rows.values():
        r["ratio_to_forward"] = r["run_s"] / base
    out = {"batch": args.batch, "T": args.T, "dt": tuner.mc.cfg.settings.dt, "dtype": args.dtype,
           "parameters": int(theta.size), "cpu_count": os.cpu_count(), "devices": [str(x) for x in jax.devices()], "results": rows}
    print(f"batch {args.batch} x {args.T:g} s, dt {out['dt']}, {args.dtype}, {theta.size} parameters, one device:")
    for name, r in rows.items():
        mem = "n/a" if r["peak_bytes"] is None else f"{r['peak_bytes'] / 2**20:.0f} MiB"
        print(f"  {name:28s} {r['run_s']:.3f} s  ({r['ratio_to_forward']:.2f}x forward)  compile {r['compile_s']:.1f} s  peak {mem}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
