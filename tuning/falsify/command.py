"""`omnijax falsify`: gradient search for the worst scenario of a config's box, random search at the
same budget, bisection over an adversarial waveform's size, and counterexample-guided tuning."""

from __future__ import annotations

OPTIONS = {
    "starts": "--starts",
    "steps": "--steps",
    "restarts": "--restarts",
    "learning_rate": "--lr",
    "temperature": "--temperature",
    "family": "--family",
    "seed": "--seed",
    "d_max": "--d-max",
    "pwc_intervals": "--pwc-intervals",
    "grad_cost": "--grad-cost",
}
"""The `omnijax falsify` option of each setting."""


def add_parser(sub) -> None:
    """The `falsify` subcommand's arguments (called by `tuning.cli`)."""
    from tuning.falsify.objective import FAMILY_CHOICES, FalsifySettings

    d = FalsifySettings()
    f = sub.add_parser("falsify", help="search the scenario set for the smallest constraint margin")
    f.add_argument("--config", help="a Monte Carlo config: its distributions' ranges are the set (or --system)")
    f.add_argument("--out", default="runs/falsify", help="output folder (default: runs/falsify)")
    f.add_argument("--starts", type=int, default=d.starts, help=f"random starts per round (default {d.starts})")
    f.add_argument("--steps", type=int, default=d.steps, help=f"gradient steps per round (default {d.steps})")
    f.add_argument("--restarts", type=int, default=d.restarts, help=f"rounds of fresh starts (default {d.restarts})")
    f.add_argument("--family", default=d.family, help=f"one of {', '.join(FAMILY_CHOICES)} (default all)")
    f.add_argument("--seed", type=int, default=d.seed)
    f.add_argument("--lr", type=float, default=d.learning_rate, help=f"Adam step, unit box (default {d.learning_rate})")
    f.add_argument("--temperature", type=float, default=d.temperature, help=f"soft-min tau (default {d.temperature})")
    f.add_argument(
        "--d-max",
        type=float,
        default=d.d_max,
        help="bound of an adversarial piecewise-constant disturbance (default 0: none)",
    )
    f.add_argument(
        "--pwc-intervals", type=int, default=d.pwc_intervals, help=f"its intervals M (default {d.pwc_intervals})"
    )
    f.add_argument("--bisect", type=int, default=0, help="bisection steps for the smallest breaking d_max in [0, D]")
    f.add_argument("--grad-cost", type=int, default=d.grad_cost, help=f"rollouts per gradient (default {d.grad_cost})")
    f.add_argument(
        "--tune-rounds",
        type=int,
        default=0,
        help="falsify -> tune -> falsify rounds (the config's [tune], [cost]; default 0: no tuning)",
    )
    f.add_argument("--no-plots", action="store_true")
    f.add_argument("--quiet", action="store_true", help="no progress bar")
    f.set_defaults(func=command)


def command(args) -> int:
    """`omnijax falsify`: load, check, search, write; prints the two methods side by side."""
    from tuning import system_file

    if system_file.wanted(args, config_required=True):  # a user's system (tuning.system_commands)
        from tuning import system_commands

        return system_commands.command(args, "falsify")
    from omnijax.schema import ConfigError, Integer
    from tuning import lock
    from tuning.falsify import counterexample, outputs
    from tuning.falsify.objective import FalsifySettings, check_settings
    from tuning.falsify.search import Falsifier, load, smallest_breaking_d_max

    settings = FalsifySettings(
        starts=args.starts,
        steps=args.steps,
        restarts=args.restarts,
        learning_rate=args.lr,
        temperature=args.temperature,
        family=args.family,
        seed=args.seed,
        d_max=args.d_max,
        pwc_intervals=args.pwc_intervals,
        grad_cost=args.grad_cost,
    )
    check_settings(settings, OPTIONS)
    if args.bisect and settings.d_max == 0:
        raise ConfigError("--bisect needs --d-max > 0 (the upper end of the bisection)")
    Integer(lo=0)("--bisect", args.bisect)
    progress = not args.quiet
    if args.tune_rounds:
        return counterexample.command_rounds(
            args.config, args.out, args.tune_rounds, settings, progress, "falsify --tune-rounds"
        )
    f = Falsifier(load(args.config), settings)
    with lock.held(args.out):  # before the search: a folder in use (or a file) is refused now, not after it
        result = f.run(progress=progress)
        result["measured_grad_cost"] = f.measured_grad_cost()
        bisection = smallest_breaking_d_max(f, settings.d_max, args.bisect, progress) if args.bisect else None
        js = outputs.write(f, result, args.out, plots=not args.no_plots, bisection=bisection)
    _print(js, settings.family, bisection, args)
    return 0


def _print(js: dict, family: str, bisection, args) -> None:
    """The two methods side by side, the worst scenario, the bisection and the files written."""
    print(
        f"budget {js['budget_rollouts']} rollouts each (one gradient = {js['grad_cost']} rollouts; measured "
        f"{js['measured_grad_cost']:.2f}); smallest margin ({family}) found:"
    )
    print(f"  projected gradient: {js['gradient']['best_margin']:.5g}  ({js['gradient']['wall_s']:.1f} s)")
    print(f"  random search:      {js['random']['best_margin']:.5g}  ({js['random']['wall_s']:.1f} s)")
    w = js["worst"]
    print(
        f"worst scenario ({w['method']}): margin {w['resimulated_margin']:.5g} re-simulated, "
        + ("VIOLATED" if w["violated"] else "constraints hold")
    )
    if bisection is not None:
        b = bisection
        print(
            "smallest breaking d_max: "
            + (
                f"<= {b['upper']:.4g} (none found below {b['lower']:.4g})"
                if b["broken"]
                else f"none found up to {b['lower']:.4g}"
            )
        )
    print(
        f"wrote {args.out}/worst.toml (omnijax simulate --config {args.out}/worst.toml), result.json, manifest.json"
        + ("" if args.no_plots else ", worst_errors.png, worst_margins.png, budget.png")
    )
