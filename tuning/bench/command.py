"""`omnijax bench`: what rollouts, gradients and Monte Carlo cost on this machine, against NumPy and scipy."""

from __future__ import annotations


def add_parser(sub) -> None:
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
    b.set_defaults(func=command)


def command(args) -> int:
    from tuning.bench import run

    return run.main(args)
