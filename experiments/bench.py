"""The benchmark suite, as a script: `python -m benchmarks` (see `benchmarks` for what it measures).

    python experiments/bench.py --out runs/bench                 # the full suite (tens of minutes on 2 cores)
    python experiments/bench.py --quick --out runs/bench_quick   # every section at tiny sizes
    cp runs/bench/bench.json docs/bench.json                     # what README's Performance section shows

The same as `python -m benchmarks ...` from the clone's root; every option of `python -m benchmarks
--help` applies. The gradient, levers and mc sections run on the built-in study's configs;
docs/bench.json was measured on the paper's files instead:

    python experiments/bench.py --out runs/bench \
        --mc-config experiments/configs/mc_paper.toml --tune-config experiments/configs/tune_paper.toml
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the clone's root: `benchmarks` is not installed

from benchmarks import command

if __name__ == "__main__":
    raise SystemExit(command.main(sys.argv[1:]))
