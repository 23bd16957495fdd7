"""`python -m benchmarks`: what rollouts, gradients and Monte Carlo cost on this machine, against NumPy and scipy.

    python -m benchmarks [--out runs/bench] [--quick] [--sizes 1 256 4096] [--T 45] [--repeats 3]
    python -m benchmarks --table docs/bench.json      # the tables of a saved result
    python -m benchmarks ... --readme README.md       # also rewrite the README's Performance block

Run from a clone's root (the harness is not installed with the package). The runtime options of
`omnijax` (--cpu-devices, the compile cache, the multi-process options) apply, and so do its exit
statuses (`tuning.cli.run`): 2 and one line on stderr for bad input.

Writes bench.json (`benchmarks.run.run`), table.md (`benchmarks.report.markdown`) and
manifest.json into --out, and prints the tables.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

PROG = "python -m benchmarks"


def parser() -> argparse.ArgumentParser:
    """The command line: the bench's options and `tuning.cli.add_runtime_options`."""
    from tuning import cli

    b = argparse.ArgumentParser(
        prog=PROG, description="benchmark rollouts, gradients and Monte Carlo against NumPy and scipy baselines"
    )
    add_options(b)
    cli.add_runtime_options(b)
    b.set_defaults(func=command, command="bench", prog=PROG)
    return b


def main(argv=None) -> int:
    """Parse argv and run (`tuning.cli.run`: JAX set up as for every `omnijax` command)."""
    from tuning import cli

    return cli.run(parser().parse_args(argv))


def add_options(b) -> None:
    """The bench's own options, on the parser b."""
    b.add_argument("--out", default="runs/bench", help="output folder for bench.json, table.md, manifest.json")
    b.add_argument("--quick", action="store_true", help="tiny sizes and a 0.5 s horizon (a smoke run of every section)")
    b.add_argument(
        "--gpu", action="store_true", help="the GPU preset: forward rows to N = 10^6, a gradient row, mc at 10^6"
    )
    b.add_argument("--sizes", type=int, nargs="+", help="batch sizes N of the forward rows (default 1 256 4096 65536)")
    b.add_argument("--T", type=float, help="horizon [s] of the forward rows and baselines (default 45)")
    b.add_argument("--repeats", type=int, help="timed runs per row, the best reported (default 3)")
    b.add_argument("--baseline-n", type=int, help="N of the NumPy baseline and the multi-device row (default 4096)")
    b.add_argument("--grad-batch", type=int, help="batch of the gradient measurement (default 256)")
    b.add_argument("--grad-T", type=float, help="horizon [s] of the gradient measurement (default 45)")
    b.add_argument(
        "--dtypes", nargs="+", choices=["float32", "float64"], help="dtypes of the forward rows and baselines"
    )
    b.add_argument("--modes", nargs="+", choices=["continuous", "sampled"], help="controller modes of the forward rows")
    b.add_argument(
        "--sections",
        nargs="+",
        choices=["baselines", "diffrax", "gradient", "recompiles", "scaling", "levers", "mc", "processes", "cache"],
        help="what to measure besides the forward rows (default: all but diffrax, which is opt-in)",
    )
    b.add_argument("--mc-sizes", type=int, nargs="*", help="N of the omnijax mc runs (default 10000; none: skip)")
    b.add_argument("--process-n", type=int, help="N of the processes section's mc runs (default 32768)")
    b.add_argument(
        "--mc-config", metavar="FILE", help="Monte Carlo config of the mc section (default: the built-in study's)"
    )
    b.add_argument(
        "--tune-config",
        metavar="FILE",
        help="tuning config of the gradient section and the levers (default: the built-in study's)",
    )
    b.add_argument(
        "--table", metavar="BENCH_JSON", help="print the tables of a saved bench.json (e.g. docs/bench.json) and exit"
    )
    b.add_argument(
        "--readme",
        metavar="FILE",
        help="rewrite the bench block of this README from the result (`benchmarks.headline`)",
    )
    b.add_argument("--quiet", action="store_true", help="no progress bar")


def _tuple(v):
    return None if v is None else tuple(v)


def settings(args):
    """The `BenchSettings` of the command line (--quick: `BenchSettings.quick` with the options given)."""
    from benchmarks.settings import BenchSettings

    overrides = dict(
        sizes=_tuple(args.sizes),
        T=args.T,
        repeats=args.repeats,
        baseline_n=args.baseline_n,
        grad_batch=args.grad_batch,
        grad_T=args.grad_T,
        mc_sizes=_tuple(args.mc_sizes),
        process_n=args.process_n,
        dtypes=_tuple(args.dtypes),
        modes=_tuple(args.modes),
        mc_config=args.mc_config,
        tune_config=args.tune_config,
        sections=None if args.sections is None else ("forward",) + tuple(args.sections),
    )
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if args.quick and args.gpu:
        from omnijax.schema import ConfigError

        raise ConfigError("bench: --quick and --gpu are two presets; give one")
    if args.gpu:
        from benchmarks.settings import gpu

        return gpu(**overrides)
    return BenchSettings.quick(**overrides) if args.quick else BenchSettings(**overrides)


def command(args) -> int:
    """`python -m benchmarks`: run, print the tables, write bench.json, table.md and
    manifest.json into args.out; with --table, print the tables of a saved bench.json."""
    from benchmarks.report import markdown
    from tuning import io

    if args.table:
        result = io.read_json(args.table)
        print(markdown(result), end="")
        _readme(args.readme, result)
        return 0
    from benchmarks.run import run
    from benchmarks.settings import check

    bs = settings(args)
    check(bs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    io.write_manifest(out, "bench", dataclasses.asdict(bs), seed=bs.seed)
    result = run(bs, progress=not args.quiet)
    table = markdown(result)
    io.write_json(out / "bench.json", result)
    io.write_text(out / "table.md", table)
    print(table)
    print(f"wrote {out}/bench.json, table.md, manifest.json")
    _readme(args.readme, result)
    return 0


def _readme(readme: str | None, result: dict) -> None:
    """Rewrite the README's bench block from `result`, if asked."""
    if readme:
        from benchmarks.headline import headline
        from tuning import readme as _blocks

        _blocks.replace_block(readme, "bench", headline(result))
        print(f"wrote the bench block of {readme}")
