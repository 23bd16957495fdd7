"""What the paper's specialised rollout buys over the same closed loop written in the public system
contract: `omnijax.simulate` (the structure-of-arrays time loop, `omnijax.vec3`) against
`omnijax.system_loop.simulate` of `omnijax.robot_system.robot_system()` (the paper's robot and
BLF law through the contract, equal to 1e-12: tests/test_system.py), on the same batch, in one
process, in alternating rounds (`tuning.timing.rounds`):

  forward   the batch's summaries, vmapped, jitted
  gradient  d(sum of the batch's worst margins)/d(gains), reverse mode, vmapped, jitted

Reported per variant: the best wall time and that run's process CPU time, compile seconds
(trace, lower, compile: `tuning.timing.aot`), sample-steps per second, and the ratio of the
contract's time to the fast path's.

`--hlo` prints instead a hash of the fast path's lowered programs (StableHLO without debug
information; forward and gradient of the tuning cost, continuous and sampled): run in two
checkouts, equal hashes say that a change left the paper's programs as they were, so their speed
too.

    python -m benchmarks.system_cost [--n 1024] [--T 10] [--repeats 5] [--out FILE.json] [--hlo]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import sys

from tuning import xla

xla.enable_multi_output_fusion()  # as the command line does, before JAX starts its backend

import jax  # noqa: E402 - after the XLA options
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from tuning import timing  # noqa: E402


def _batch(n: int, seed: int = 0):
    """n scenarios: the paper's, its initial pose and twist perturbed (x0 (n, 3) each)."""
    rng = np.random.default_rng(seed)
    pose = np.asarray([0.2, -0.1, 0.05]) + rng.uniform(-0.05, 0.05, (n, 3))
    twist = rng.uniform(-0.05, 0.05, (n, 3))
    return jnp.asarray(pose), jnp.asarray(twist)


def programs(n: int, T: float):
    """{(path, what): (jitted fn, args)} for the four rows."""
    import omnijax as oj
    from omnijax import robot_system as R
    from omnijax import system_loop

    settings = oj.SimSettings(T=T, dt=0.01)
    scenario, controller = oj.Scenario(), oj.Controller()
    system = R.robot_system(controller)
    _, p = R.world_of(scenario)
    pose, twist = _batch(n)
    gains = oj.rollout.as_arrays(controller.gains, jnp.float64)

    def fast(gains, pose, twist):
        c = controller._replace(gains=gains)
        s = scenario._replace(initial=scenario.initial._replace(pose=pose, twist=twist))
        return oj.simulate(c, s, settings=settings, save_trajectory=False)[1].worst_margin

    def contract(gains, pose, twist):
        theta = R.theta_of(gains)
        return system_loop.simulate(system, theta, (pose, twist), p, settings, False)[1].worst_margin

    out = {}
    for name, f in (("fast path", fast), ("contract", contract)):
        batched = jax.vmap(f, in_axes=(None, 0, 0))
        total = functools.partial(lambda b, g, x, y: jnp.sum(b(g, x, y)), batched)
        out[(name, "forward")] = (jax.jit(batched), (gains, pose, twist))
        out[(name, "gradient")] = (jax.jit(jax.grad(total)), (gains, pose, twist))
    return out, settings.n_steps


def program_hashes() -> dict:
    """{"<mode> <forward|gradient>": sha256 prefix} of the fast path's lowered programs (2 s)."""
    import hashlib

    import omnijax as oj
    from tuning.tune.cost import CostWeights

    W = CostWeights()
    out = {}
    for mode in ("continuous", "sampled"):
        s = oj.SimSettings(T=2.0, dt=0.01, mode=mode, control_period=0.02 if mode == "sampled" else None)
        c = oj.Controller()

        def cost(gains, s=s, c=c):
            _, summary = oj.simulate(c._replace(gains=gains), settings=s, save_trajectory=False, running_cost=W)
            return summary.cost.sum()

        gains = oj.rollout.as_arrays(c.gains, jnp.float64)
        for what, fn in (("forward", jax.jit(cost)), ("gradient", jax.jit(jax.grad(cost)))):
            text = fn.lower(gains).as_text(debug_info=False)
            out[f"{mode} {what}"] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return out


def measure(n: int, T: float, repeats: int) -> dict:
    progs, steps = programs(n, T)
    compiled, compile_s, fns = {}, {}, {}
    for key, (fn, args) in progs.items():
        compiled[key], compile_s[key] = timing.aot(fn, *args)
        fns[key] = lambda c=compiled[key], a=args: jax.block_until_ready(c(*a))
        fns[key]()  # the first run: allocations
    best = timing.rounds(fns, repeats)
    rows = []
    for (path, what), b in best.items():
        rows.append({"path": path, "what": what, "wall_s": b["best_s"], "cpu_s": b["cpu_s"],
                     "compile_s": compile_s[(path, what)], "sample_steps_per_s": n * steps / b["best_s"]})  # fmt: skip
    ratios = {
        what: best[("contract", what)]["best_s"] / best[("fast path", what)]["best_s"]
        for what in ("forward", "gradient")
    }
    return {"n": n, "T": T, "steps": steps, "repeats": repeats, "rows": rows, "contract_over_fast": ratios}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.system_cost", description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1024)
    p.add_argument("--T", type=float, default=10.0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", help="JSON file to write")
    p.add_argument("--hlo", action="store_true", help="print the fast path's program hashes instead")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    if args.hlo:
        for k, v in program_hashes().items():
            print(f"{k:20s} {v}")
        return 0
    result = measure(args.n, args.T, args.repeats)
    result["machine"] = {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "load_average": timing.load_average(),
    }
    for r in result["rows"]:
        print(f"{r['path']:9s} {r['what']:8s} wall {r['wall_s']:.4f} s  cpu {r['cpu_s']:.4f} s  "
              f"compile {r['compile_s']:.1f} s  {r['sample_steps_per_s']:.3g} sample-steps/s")  # fmt: skip
    print("contract / fast path: " + ", ".join(f"{k} {v:.2f}x" for k, v in result["contract_over_fast"].items()))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
