"""`omnijax tune`: gradient tuning of a config's gains, or counterexample rounds (falsify -> tune)."""

from __future__ import annotations

from tuning.tune.methods import METHODS


def add_parser(sub) -> None:
    t = sub.add_parser("tune", help="tune the gains through the simulator (L-BFGS by default; Adam, CMA-ES, random)")
    t.add_argument("--config", help="a Monte Carlo config with [tune] and [cost] tables (or --system)")
    t.add_argument("--out", default="runs/tune", help="output folder; a rerun resumes (default: runs/tune)")
    t.add_argument("--method", choices=list(METHODS), help="overrides [tune] method")
    t.add_argument("--budget", type=int, help="training rollouts (overrides [tune] budget)")
    t.add_argument("--seed", type=int, help="the method's and the training set's seed (overrides [tune] seed)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument(
        "--counterexample-rounds",
        type=int,
        default=0,
        metavar="R",
        help="R rounds of falsify -> tune: each adds the worst scenario found to the training set",
    )
    t.add_argument("--falsify-starts", type=int, default=32, help="random starts of each round's search (default 32)")
    t.add_argument("--falsify-steps", type=int, default=20, help="gradient steps of each round's search (default 20)")
    t.set_defaults(func=command)


def command(args) -> int:
    from tuning import system_file

    if system_file.wanted(args, config_required=True):  # a user's system (tuning.system_commands)
        from tuning import system_commands

        return system_commands.command(args, "tune")
    from tuning.tune import report
    from tuning.tune.tuner import Tuner

    if args.counterexample_rounds:  # falsify -> tune -> falsify (tuning.falsify.counterexample)
        from tuning.falsify import counterexample, search

        settings = search.FalsifySettings(starts=args.falsify_starts, steps=args.falsify_steps)
        search.check_settings(settings, {"starts": "--falsify-starts", "steps": "--falsify-steps"})
        return counterexample.command_rounds(
            args.config, args.out, args.counterexample_rounds, settings, not args.quiet, "tune --counterexample-rounds"
        )
    tuner = Tuner.load(args.config, method=args.method, budget=args.budget, seed=args.seed)
    result = tuner.run(args.out, progress=not args.quiet)
    measured = result["measured_grad_cost"]
    print(
        f"{result['method']}: validation cost {result['initial_validation_cost']:.5g} -> "
        f"{result['best_validation_cost']:.5g} in {result['iterations']} iterations"
        + (" (early stop)" if result["early_stopped"] else "")
        + f"; {result['rollouts']:.0f} training rollouts at {result['grad_cost']:g} per value-and-gradient"
        + ("" if measured is None else f", {result['rollouts_measured']:.0f} at the measured {measured:.2f}")
        + f"; {result['wall_s']:.1f} s"
    )
    if "test" in result:
        print(report.comparison_table(result["test"]))
    print(f"wrote {args.out}/gains.toml, log.csv, comparison.md, learning_curves.png, summary.json, manifest.json")
    return 0
