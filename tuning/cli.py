"""The `omnijax` command line.

    omnijax simulate [--config FILE.toml] [--out DIR]
    omnijax mc [--config FILE.toml] [--out DIR] [--n N] [--chunk-size C] [--seed S]
    omnijax export-sample RUN_DIR INDEX [--out FILE.toml]
    omnijax tune --config FILE.toml [--out DIR] [--steps N]
    omnijax study [--config FILE.toml] [--out DIR] [--scale S] [--only PART ...] [--readme README.md]
    omnijax falsify --config FILE.toml [--out DIR] [--starts N] [--steps K] [--family F] [--d-max D]
    omnijax bench [--out DIR] [--quick] [--sizes N ...] [--T SECONDS] [--repeats K]

Bad input ends the command with a one-line message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _init_jax(cpu_devices: int | None) -> None:
    """Before any array exists: 64-bit JAX (float32 runs cast explicitly), and on the CPU one JAX
    device per core, so that a sharded batch uses every core (a GPU backend ignores this)."""
    import os

    import jax

    jax.config.update("jax_enable_x64", True)
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        jax.config.update("jax_num_cpu_devices", cpu_devices or os.cpu_count() or 1)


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


def mc_command(args) -> int:
    import numpy as np

    from tuning import montecarlo

    overrides = dict(n=args.n, chunk_size=args.chunk_size, seed=args.seed)
    mc = montecarlo.load(args.config, **overrides)
    result = montecarlo.run(mc, args.out, progress=not args.quiet, plots=not args.no_plots)
    sat = result["satisfaction"]
    print(f"{'family':8s} {'holds':>9s} {'n':>9s} {'p_hat':>8s}  Clopper-Pearson {mc.sampling.confidence:.0%}   Wilson")
    for name, r in sat.items():
        cp, wi = r["clopper_pearson"], r["wilson"]
        print(f"{name:8s} {r['successes']:9d} {r['n']:9d} {r['p_hat']:8.4f}  [{cp[0]:.4f}, {cp[1]:.4f}]  [{wi[0]:.4f}, {wi[1]:.4f}]")
    cert = result["certificate"]
    verdict = "certified" if cert["certified"] else "NOT certified"
    print(
        f"P(violation) <= {cert['eps']:g} at confidence {1 - cert['beta']:g}: {verdict} "
        f"(upper bound {cert['violation_upper_bound']:.3g}; {cert['n_needed_with_zero_failures']} samples "
        f"needed with zero failures); numerical failures: {result['numerical_failures']}"
    )
    if "rare_event" in result:
        r = result["rare_event"]
        print(
            f"rare event (cross-entropy IS, {r['n_rollouts']} rollouts): P(violation) = {r['p_violation']:.3g} "
            f"+- {r['std_error']:.2g} (std error), {r['confidence']:.0%} interval [{r['interval'][0]:.3g}, {r['interval'][1]:.3g}]"
            + ("" if r["converged"] else "; NOT converged: no level reached the failure region")
        )
    t = result["timing"]
    print(f"{np.format_float_positional(t['sample_steps_per_s'], precision=3)} sample-steps/s; wrote {args.out}/summary.json, samples.npz, manifest.json")
    return 0


def export_command(args) -> int:
    from tuning import montecarlo

    d = montecarlo.sample_config(args.run, args.index)
    out = args.out or f"{args.run}/sample_{args.index}.toml"
    montecarlo.write_toml(d, out)
    print(f"wrote {out}: omnijax simulate --config {out}")
    return 0


def tune_command(args) -> int:
    from tuning import tune

    if args.counterexample_rounds:  # falsify -> tune -> falsify (tuning.falsify.counterexample_tuning)
        from tuning import falsify

        settings = falsify.FalsifySettings(starts=args.falsify_starts, steps=args.falsify_steps)
        falsify.check_settings(settings)
        return falsify.counterexample_command(args.config, args.out, args.counterexample_rounds, settings,
                                              not args.quiet, "tune --counterexample-rounds")
    tuner = tune.Tuner.load(args.config, steps=args.steps)
    result = tuner.run(args.out, progress=not args.quiet)
    print(
        f"gradient mode {result['gradient_mode']}; validation cost {result['initial_validation_cost']:.5g} -> "
        f"{result['best_validation_cost']:.5g} after {result['steps']} steps"
        + (" (early stop)" if result["early_stopped"] else "")
    )
    if "test" in result:
        print(tune.comparison_table(result["test"]))
    print(f"wrote {args.out}/gains.toml, log.csv, comparison.md, learning_curves.png, summary.json, manifest.json")
    return 0


def study_command(args) -> int:
    from tuning import study

    st = study.load(args.config, args.scale) if args.config else study.from_dict(study.DEFAULT, args.scale)
    if args.export_configs:
        study.export_configs(st, args.export_configs)
        print(f"wrote {args.export_configs}/study.toml and the configs of its parts")
        return 0
    study.run(st, args.out, only=args.only, progress=not args.quiet)
    print((Path(args.out) / "headline.md").read_text(), end="")
    if args.readme:
        study.update_readme(args.readme, Path(args.out))
        print(f"updated the study block of {args.readme}")
    print(f"wrote {args.out}/report.md, headline.md, study.json, manifest.json and the figures")
    return 0


def bench_command(args) -> int:
    from tuning import bench

    return bench.main(args)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnijax", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate one closed-loop run from a TOML config")
    s.add_argument("--config", help="TOML config (default: the paper's Sect. 4 scenario)")
    s.add_argument("--out", default="runs/simulate", help="output folder (default: runs/simulate)")
    s.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    s.set_defaults(func=simulate_command)
    m = sub.add_parser("mc", help="Monte Carlo over sampled scenarios, with confidence intervals")
    m.add_argument("--config", required=True, help="TOML config with distribution tables and [sampling]")
    m.add_argument("--out", default="runs/mc", help="output folder; a rerun resumes (default: runs/mc)")
    m.add_argument("--n", type=int, help="number of samples (overrides [sampling] n)")
    m.add_argument("--chunk-size", type=int, help="samples per compiled batch (overrides [sampling])")
    m.add_argument("--seed", type=int, help="overrides [sampling] seed")
    m.add_argument("--no-plots", action="store_true")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=mc_command)
    e = sub.add_parser("export-sample", help="write one Monte Carlo sample as a config for simulate")
    e.add_argument("run", help="the --out folder of an mc run")
    e.add_argument("index", type=int)
    e.add_argument("--out", help="TOML file to write (default: RUN/sample_INDEX.toml)")
    e.set_defaults(func=export_command)
    t = sub.add_parser("tune", help="tune the gains by gradient descent through the simulator")
    t.add_argument("--config", required=True, help="a Monte Carlo config with [tune] and [cost] tables")
    t.add_argument("--out", default="runs/tune", help="output folder; a rerun resumes (default: runs/tune)")
    t.add_argument("--steps", type=int, help="optimiser steps (overrides [tune] steps)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--counterexample-rounds", type=int, default=0, metavar="R",
                   help="R rounds of falsify -> tune: each adds the worst scenario found to the training set")
    t.add_argument("--falsify-starts", type=int, default=32, help="random starts of each round's search (default 32)")
    t.add_argument("--falsify-steps", type=int, default=20, help="gradient steps of each round's search (default 20)")
    t.set_defaults(func=tune_command)
    st = sub.add_parser("study", help="reproduce the paper and answer its open questions; writes a report")
    st.add_argument("--config", help="a study TOML (default: the built-in study, experiments/configs/study/study.toml)")
    st.add_argument("--out", default="runs/study", help="output folder; a rerun resumes (default: runs/study)")
    st.add_argument("--scale", type=float, default=1.0, help="multiplies every sample count (default 1)")
    st.add_argument("--only", nargs="+", metavar="PART", help="run only these parts: paper mc tune sweeps baselines saturation")
    st.add_argument("--readme", help="also rewrite the study block of this README from the report")
    st.add_argument("--export-configs", metavar="DIR", help="write the study config and each part's config into DIR, run nothing")
    st.add_argument("--quiet", action="store_true", help="no progress bars")
    st.set_defaults(func=study_command)
    b = sub.add_parser("bench", help="benchmark rollouts, gradients and Monte Carlo against NumPy and scipy baselines")
    b.add_argument("--out", default="runs/bench", help="output folder for bench.json, table.md, manifest.json")
    b.add_argument("--quick", action="store_true", help="tiny sizes and a 0.5 s horizon (a smoke run of every section)")
    b.add_argument("--sizes", type=int, nargs="+", help="batch sizes N of the forward rows (default 1 256 4096 65536)")
    b.add_argument("--T", type=float, help="horizon [s] of the forward rows and baselines (default 45)")
    b.add_argument("--repeats", type=int, help="timed runs per row, the best reported (default 3)")
    b.add_argument("--baseline-n", type=int, help="N of the NumPy baseline and the multi-device row (default 4096)")
    b.add_argument("--grad-batch", type=int, help="batch of the gradient measurement (default 256)")
    b.add_argument("--grad-T", type=float, help="horizon [s] of the gradient measurement (default 45)")
    b.add_argument("--dtypes", nargs="+", choices=["float32", "float64"], help="dtypes of the forward rows and baselines")
    b.add_argument("--modes", nargs="+", choices=["continuous", "sampled"], help="controller modes of the forward rows")
    b.add_argument("--sections", nargs="+", choices=["baselines", "gradient", "recompiles", "scaling", "levers", "mc"],
                   help="what to measure besides the forward rows (default: all)")
    b.add_argument("--mc-sizes", type=int, nargs="*", help="N of the omnijax mc runs (default 10000; none: skip)")
    b.add_argument("--table", metavar="BENCH_JSON", help="print the tables of a saved bench.json (e.g. docs/bench.json) and exit")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=bench_command)
    for sp in (s, m, e, t, st, b):
        sp.add_argument("--cpu-devices", type=int, help="JAX devices on the CPU (default: one per core)")
    from tuning import falsify  # its own arguments (tuning.falsify.add_parser)

    falsify.add_parser(sub)
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    _init_jax(args.cpu_devices)
    from omnijax.config import ConfigError

    try:
        return args.func(args)
    except ConfigError as e:
        print(f"omnijax {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"omnijax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
