"""The `omnijax` command line: dispatch only; each command registers its own subparser.

    omnijax simulate [--config FILE.toml] [--out DIR]
    omnijax mc --config FILE.toml [--out DIR] [--n N] [--chunk-size C] [--seed S]
    omnijax export-sample RUN_DIR INDEX [--out FILE.toml]
    omnijax tune --config FILE.toml [--out DIR] [--steps N]
    omnijax falsify --config FILE.toml [--out DIR] [--starts N] [--steps K] [--family F] [--d-max D]
    omnijax study [--config FILE.toml] [--out DIR] [--scale S] [--only PART ...] [--readme README.md]
    omnijax bench [--out DIR] [--quick] [--sizes N ...] [--mc-config F] [--tune-config F] [--table BENCH_JSON]

Bad input ends the command with a one-line message on stderr and exit status 2, never a traceback.
The command modules import JAX's heavy parts only when they run, after `_init_jax` has chosen the
devices.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Each module has add_parser(subparsers), whose subparsers set `func` to their command.
COMMANDS = (
    "tuning.simulate",
    "tuning.mc.command",
    "tuning.tune.command",
    "tuning.falsify.command",
    "tuning.study.command",
    "tuning.bench.command",
)


def _init_jax(cpu_devices: int | None) -> None:
    """Before any array exists: 64-bit JAX (float32 runs cast explicitly), and on the CPU one JAX
    device per core, so that a sharded batch uses every core (a GPU backend ignores this)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        jax.config.update("jax_num_cpu_devices", cpu_devices or os.cpu_count() or 1)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnijax", description=(__doc__ or "").splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(name).add_parser(sub)
    for sp in sub.choices.values():
        sp.add_argument("--cpu-devices", type=_positive, help="JAX devices on the CPU (default: one per core)")
    return p


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def main(argv=None) -> int:
    """Run one command: 0 on success, 2 on bad input or a failed write (one line on stderr), 130 on
    Ctrl-C (one line saying that the same command resumes the run)."""
    args = parser().parse_args(argv)
    _init_jax(args.cpu_devices)
    from omnijax.schema import ConfigError

    try:
        return args.func(args)
    except (ConfigError, OSError) as e:
        what = f"{e.filename}: {e.strerror}" if isinstance(e, OSError) and e.filename and e.strerror else str(e)
        print(f"omnijax {args.command}: error: {what}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        out = getattr(args, "out", None)
        where = (
            f"every finished step in {out} is kept, and the same command resumes from there"
            if out and os.path.isdir(out)
            else "nothing was written"
        )
        print(f"omnijax {args.command}: interrupted; {where}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
