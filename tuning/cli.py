"""The `omnijax` command line: dispatch only; each command registers its own subparser.

`omnijax --help` lists every command's synopsis, generated from its parser (`synopses`), and
`omnijax COMMAND --help` its options. Every command but launch also takes --cpu-devices, the
compile-cache options and the multi-process options of `tuning.cluster` (`add_runtime_options`).

The benchmark harness is not a command of the package: from a clone's root, `python -m benchmarks`
(the `benchmarks/` folder, which runs through `add_runtime_options` and `run` here).

Bad input ends the command with a one-line message on stderr and exit status 2, never a traceback.
The command modules import JAX's heavy parts only when they run, after `_init_jax` has chosen the
devices.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

# Each module has add_parser(subparsers), whose subparsers set `func` to their command.
COMMANDS = (
    "tuning.simulate",
    "tuning.mc.command",
    "tuning.tune.command",
    "tuning.falsify.command",
    "tuning.study.command",
    "tuning.launch",
)

SYSTEM_COMMANDS = ("simulate", "mc", "tune", "falsify")
"""The commands that take a user's system (--system FILE.py:FUNCTION, or a config's [system])."""


def _init_jax(args) -> None:
    """Before any array exists: 64-bit JAX (float32 runs cast explicitly), on the CPU one JAX
    device per core, so that a sharded batch uses every core (a GPU backend ignores this), and the
    multi-process runtime where the options ask for it (`tuning.cluster.initialize`), and XLA's
    multi-output fusion on the CPU (`tuning.xla`, the process-start hook)."""
    from tuning import xla

    if args.cpus is not None:  # before JAX's backend starts its threads: they inherit the set
        os.sched_setaffinity(0, args.cpus)
    xla.enable_multi_output_fusion()  # read when JAX starts its backend: before any array
    import jax

    from tuning import cluster, compile_cache

    jax.config.update("jax_enable_x64", True)
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        jax.config.update("jax_num_cpu_devices", args.cpu_devices or os.cpu_count() or 1)
    compile_cache.configure(args.compile_cache, args.no_compile_cache)
    c = cluster.Cluster(args.coordinator, args.num_processes, args.process_id, args.cluster, args.cluster_timeout)
    cluster.initialize(c)
    if not cluster.writer():  # the first process prints results and progress; every process its errors
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - for the rest of the process
        args.quiet = True


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="omnijax",
        description=(__doc__ or "").splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(name).add_parser(sub)
    for name in SYSTEM_COMMANDS:
        sub.choices[name].add_argument(
            "--system",
            metavar="FILE.py:FUNCTION",
            help="a user's system, which FILE.py's FUNCTION returns (docs/systems.md)",
        )
        sub.choices[name].add_argument(
            "--theta", metavar="TOML", help="a user's system's [theta] from this file (e.g. tune's tuned.toml)"
        )
    p.epilog = synopses(p)  # before the options every command shares, which it names once
    for name, sp in sub.choices.items():
        # The command's own options and their defaults: a user's system refuses those of the paper's
        # robot that were given (`tuning.system_commands`).
        sp.set_defaults(own_defaults={a.dest: a.default for a in sp._actions if a.option_strings and a.dest != "help"})
        if name != "launch":
            add_runtime_options(sp)
    return p


def _subparsers(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    return next(a.choices for a in p._actions if isinstance(a, argparse._SubParsersAction))


def synopses(p: argparse.ArgumentParser) -> str:
    """Every command's usage line as its parser prints it: the synopses are never written by hand."""
    indent = len("usage: ")
    lines = [
        line[indent:] if k else line.removeprefix("usage: ")
        for sp in _subparsers(p).values()
        for k, line in enumerate(sp.format_usage().rstrip().splitlines())
    ]
    return (
        "commands (`omnijax COMMAND --help` for the options):\n\n  "
        + "\n  ".join(lines)
        + "\n\nEvery command but launch also takes --cpu-devices N, --compile-cache DIR, --no-compile-cache"
        + "\nand the multi-process options --coordinator HOST:PORT --num-processes P --process-id I"
        + "\n--cluster-timeout S, or --cluster (docs/cluster.md)."
    )


def option_strings(p: argparse.ArgumentParser) -> set[str]:
    """Every option string (`--out`, `-h`, ...) of `p` and of all its subparsers."""
    out = {s for a in p._actions for s in a.option_strings}
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            out = out.union(*(option_strings(sp) for sp in a.choices.values()))
    return out


def add_runtime_options(sp) -> None:
    """--cpu-devices, the compile cache's options and the multi-process options, on the (sub)parser sp."""
    sp.add_argument("--cpu-devices", type=positive, help="JAX devices on the CPU (default: one per core)")
    sp.add_argument("--cpus", type=cpu_list, metavar="LIST",
                    help="run on these CPUs only, e.g. 0-3 or 0,2 (what launch gives each process; Linux)")  # fmt: skip
    sp.add_argument("--compile-cache", metavar="DIR", help="folder of compiled programs (default ~/.cache/omnijax/jax)")
    sp.add_argument("--no-compile-cache", action="store_true", help="compile every program anew")
    g = sp.add_argument_group("several processes (docs/cluster.md)")
    g.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address: starts JAX's multi-process runtime")
    g.add_argument("--num-processes", type=positive, metavar="P", help="processes of the run (with --coordinator)")
    g.add_argument("--process-id", type=nonnegative, metavar="I", help="this process, 0 ... P - 1")
    g.add_argument("--cluster", action="store_true", help="let JAX detect the cluster (SLURM, Open MPI, Kubernetes)")
    g.add_argument("--cluster-timeout", type=positive, default=60, metavar="S",
                   help="seconds to reach the coordinator and for every process to join (default 60)")  # fmt: skip


def _integer(text: str, lo: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < lo:
        raise argparse.ArgumentTypeError(f"{value} must be >= {lo}")
    return value


def cpu_list(text: str) -> set[int]:
    """An argparse type: CPUs as 0-3,6 (ranges and numbers), each one this process may run on."""
    cpus: set[int] = set()
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a list of CPUs such as 0-3,6") from None
        cpus.update(range(a, b + 1))
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
    if not cpus or not cpus <= allowed:
        raise argparse.ArgumentTypeError(f"{text!r} names CPUs this process cannot run on (it may: {sorted(allowed)})")
    return cpus


def positive(text: str) -> int:
    """An argparse type: an integer >= 1 (argparse names the option and the value when it is not)."""
    return _integer(text, 1)


def nonnegative(text: str) -> int:
    """An argparse type: an integer >= 0."""
    return _integer(text, 0)


def main(argv=None) -> int:
    """Run one command: 0 on success, 2 on bad input or a failed write (one line on stderr), 130 on
    Ctrl-C (one line saying that the same command resumes the run)."""
    return run(parser().parse_args(argv))


def run(args) -> int:
    """Run the parsed command `args` (its `func`; `prog`, else "omnijax `command`", names it in
    messages) the way `main` does: JAX set up first (but for launch), the same exit statuses."""
    rc = _main(args)
    if rc and (getattr(args, "coordinator", None) or getattr(args, "cluster", False)):
        # One process of several failed: end now. JAX's exit handler would wait for the others at its
        # shutdown barrier, and they wait for this one in their next collective.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


def _main(args) -> int:
    from omnijax.schema import ConfigError

    name = getattr(args, "prog", None) or f"omnijax {args.command}"  # what the messages call the command
    try:
        if args.command != "launch":
            _init_jax(args)
        return args.func(args)
    except (ConfigError, OSError) as e:
        what = f"{e.filename}: {e.strerror}" if isinstance(e, OSError) and e.filename and e.strerror else str(e)
        print(f"{name}: error: {what}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        out = getattr(args, "out", None)
        where = (
            f"every finished step in {out} is kept, and the same command resumes from there"
            if out and os.path.isdir(out)
            else "nothing was written"
        )
        print(f"{name}: interrupted; {where}", file=sys.stderr)
        return 130
    except Exception:
        if not (getattr(args, "coordinator", None) or getattr(args, "cluster", False)):
            raise
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())
