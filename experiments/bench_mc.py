"""Monte Carlo throughput: wall time and sample-steps per second of `omnijax mc` at several N.

    python experiments/bench_mc.py [--config experiments/configs/mc_paper.toml] [--n 10000 100000]
                                   [--json docs/bench_mc.json]

Runs the whole pipeline of `tuning.montecarlo.run` (draws, sharded chunked rollouts, statistics,
files; no plots) on the config's distribution (45 s, dt = 0.01, float32, 50 Hz sampled controller by
default) in a fresh folder per N, on one JAX device per core, and reports wall time, the rollouts'
share and the statistics' share. Compilation is included in the first N only (the rest reuse it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)

from tuning import montecarlo  # noqa: E402

HERE = Path(__file__).resolve().parent


def main(argv=None) -> list:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(HERE / "configs" / "mc_paper.toml"))
    p.add_argument("--n", type=int, nargs="+", default=[10_000, 100_000])
    p.add_argument("--chunk-size", type=int, default=8192)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    rows = []
    for n in args.n:
        mc = montecarlo.load(args.config, n=n, chunk_size=min(args.chunk_size, n))
        out = Path(tempfile.mkdtemp(prefix="bench_mc_"))
        t0 = time.perf_counter()
        result = montecarlo.run(mc, out, progress=False, plots=False)
        wall = time.perf_counter() - t0
        shutil.rmtree(out)
        t = result["timing"]
        steps = mc.cfg.settings.n_steps
        rows.append({
            "n": n, "T": mc.cfg.settings.T, "dt": mc.cfg.settings.dt, "dtype": mc.cfg.settings.dtype,
            "mode": mc.cfg.settings.mode, "wall_s": wall, "evaluate_s": t["evaluate_s"],
            "statistics_s": t["statistics_s"], "statistics_share": t["statistics_s"] / wall,
            "sample_steps_per_s": n * steps / t["evaluate_s"], "p_all": result["satisfaction"]["all"]["p_hat"],
        })
        r = rows[-1]
        print(f"N = {n}: wall {wall:.1f} s, rollouts {r['evaluate_s']:.1f} s ({r['sample_steps_per_s'] / 1e6:.2f} M sample-steps/s), "
              f"statistics {r['statistics_s']:.2f} s ({100 * r['statistics_share']:.1f} %), P(all) = {r['p_all']:.4f}")
    info = {"machine": {"cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
                        "devices": [str(d) for d in jax.devices()], "jax": jax.__version__}, "results": rows}
    if args.json:
        Path(args.json).write_text(json.dumps(info, indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main()
