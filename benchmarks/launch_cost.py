"""What `omnijax launch --local P` costs per sample against one process, and where it goes: the
same `omnijax mc` run at two sizes as

  single      one process with one CPU device per core (`--cpu-devices` = cores)
  pinned      P processes, each pinned to its own share of the CPUs (what `launch` does)
  unpinned    P processes left to the scheduler (`launch --no-pin`)
  one_thread  P unpinned processes with XLA's Eigen thread pool off
              (`--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`)

The CPU time (user and system, of the children) and wall time per sample are the differences
between the two sizes over the difference in samples, so that start-up and compilation cancel;
the context switches tell oversubscription (involuntary ones: a thread preempted).

    python -m benchmarks.launch_cost [--config experiments/configs/mc_paper.toml]
                                     [--sizes 16384 65536] [--processes 2] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

from tuning import launch
from tuning.timing import load_average

VARIANTS = ("single", "pinned", "unpinned", "one_thread")
ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def _usage() -> tuple[float, float, int, int]:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime, r.ru_stime, r.ru_nvcsw, r.ru_nivcsw


def run(variant: str, config: str, n: int, processes: int, out: str) -> dict:
    """One command of `variant` at size n; its children's CPU seconds, wall seconds and switches."""
    rest = ["mc", "--config", config, "--n", str(n), "--out", out, "--quiet", "--no-plots", "--no-compile-cache"]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if variant == "single":
        cmds = [[sys.executable, "-m", "tuning", *rest, "--cpu-devices", str(os.cpu_count() or 1)]]
    else:
        cmds = launch.commands(["--", *rest], processes, launch.free_port(), pin=variant == "pinned")
    if variant == "one_thread":
        env["XLA_FLAGS"] = ONE_THREAD
    u0, t0 = _usage(), time.perf_counter()
    procs = [subprocess.Popen(c, env=env, stdout=subprocess.DEVNULL) for c in cmds]
    codes = [p.wait() for p in procs]
    wall, u1 = time.perf_counter() - t0, _usage()
    if any(codes):
        raise RuntimeError(f"launch_cost: {variant} at n = {n} exited {codes}")
    return dict(variant=variant, n=n, wall_s=wall, user_s=u1[0] - u0[0], sys_s=u1[1] - u0[1],
                voluntary_switches=u1[2] - u0[2], involuntary_switches=u1[3] - u0[3], load=load_average())  # fmt: skip


def per_sample(rows: list[dict]) -> dict:
    """ms per sample of CPU (user + system), user, system and wall, from the two sizes."""
    a, b = sorted(rows, key=lambda r: r["n"])
    dn = b["n"] - a["n"]
    ms = {k: (b[k] - a[k]) / dn * 1e3 for k in ("user_s", "sys_s", "wall_s")}
    return dict(cpu_ms=ms["user_s"] + ms["sys_s"], user_ms=ms["user_s"], sys_ms=ms["sys_s"], wall_ms=ms["wall_s"],
                involuntary_switches=b["involuntary_switches"])  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.launch_cost", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="experiments/configs/mc_paper.toml", help="the mc config")
    ap.add_argument("--sizes", type=int, nargs=2, default=[16384, 65536], metavar="N", help="the two sizes")
    ap.add_argument("--processes", type=int, default=2, help="processes of the launched variants (default 2)")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS), help="which to run")
    ap.add_argument("--out", help="write the rows and the per-sample table here (JSON)")
    args = ap.parse_args(argv)
    rows, table = [], {}
    with tempfile.TemporaryDirectory(prefix="omnijax_launch_cost_") as tmp:
        for v in args.variants:
            mine = [run(v, args.config, n, args.processes, f"{tmp}/{v}{n}") for n in args.sizes]
            rows += mine
            table[v] = per_sample(mine)
            t = table[v]
            line = f"CPU {t['cpu_ms']:.3f} ms/sample (user {t['user_ms']:.3f}, system {t['sys_ms']:.3f})"
            print(
                f"{v:10s}  {line}  wall {t['wall_ms']:.3f} ms/sample  involuntary switches {t['involuntary_switches']}"
            )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(config=args.config, sizes=args.sizes, processes=args.processes, cores=os.cpu_count(),
                           rows=rows, per_sample=table), f, indent=1)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
