"""What a predictor over the input delay buys the BLF law: P(hold) on the study's sensing samples
against the delay, for each horizon of the controller's predictor (`[sensing] predict_periods`).

    python experiments/predictor.py --out docs/predictor [--delays 0 1 2 3 4 6 8] [--horizons 0 2 4 6 8]
        [--gains LABEL=gains.toml ...] [--readme README.md]
    python experiments/predictor.py --render docs/predictor/predictor.json [--readme README.md]

The samples, the noise and the gains are those of the study's sensing part (`tuning.study.sensing`,
the built-in study at scale 1: 400 samples of its scenario distribution, the paper's gains, exact
sensors but for the delay). For each horizon h of `--horizons`, one batch evaluates every delay of
`--delays` (the law predicts h periods ahead whatever the true delay is: h = 0 is the study's loop,
h = d is a predictor that knows the delay, h != d one that does not); each `--gains` set beside the
paper's, at every horizon. Written: `predictor.json`
(P(hold) with Clopper-Pearson intervals, tracking and barrier-term torque at every (h, d)),
`predictor.md` (the tables) and `predictor.png` (P(hold) against the delay, one line per horizon),
and a manifest; the tables and the figure are `benchmarks.predictor`'s.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax

if __name__ == "__main__":  # as the command line runs: XLA's options before JAX starts its backend
    from tuning import xla

    xla.enable_multi_output_fusion()
    jax.config.update("jax_num_cpu_devices", 2)

from tqdm import tqdm

from tuning import io, readme
from tuning.study import config as study_config
from tuning.study import sensing as study_sensing
from tuning.tune.params import read_gains_toml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the clone's root: `benchmarks` is not installed

from benchmarks.predictor import figure, report  # noqa: E402


def evaluate(study, horizon: int, delays: list[int], gain_sets: list) -> list[list[dict]]:
    """`tuning.mc.outcome` at every delay, per gain set (None: the paper's), of the BLF law
    predicting `horizon` periods ahead, on the sensing part's samples: one batch."""
    points = [(0.0, k, math.inf) for k in delays]
    sets, confidence = study_sensing.evaluate(study, "blf", gain_sets, points, predict=horizon)
    return [
        [{"delay_periods": k, **o} for k, o in zip(delays, study_sensing.outcomes(arrays, confidence))]
        for arrays in sets
    ]


def _gains(spec: str):
    """LABEL=FILE of --gains: the [gains] table of a gains.toml (as `omnijax tune` writes it)."""
    label, _, path = spec.partition("=")
    if not label or not path:
        raise SystemExit(f"--gains {spec!r} must be LABEL=FILE")
    return label, read_gains_toml(path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("runs/predictor"))
    p.add_argument("--delays", type=int, nargs="+", default=[0, 1, 2, 3, 4, 6, 8])
    p.add_argument("--horizons", type=int, nargs="+", default=[0, 2, 4, 6, 8])
    p.add_argument("--gains", action="append", default=[], metavar="LABEL=FILE",
                   help="also these gains (a gains.toml), at every horizon")  # fmt: skip
    p.add_argument("--readme", type=Path, help="also rewrite this README's predictor block")
    p.add_argument("--render", type=Path, help="only redraw the tables and the figure of this saved predictor.json")
    args = p.parse_args(argv)
    if args.render:
        return write(io.read_json(args.render), args.render.parent, args.readme)
    others = dict(_gains(g) for g in args.gains)
    study = study_config.from_dict(study_config.DEFAULT, 1.0)
    t0 = time.perf_counter()
    sets: dict[str, dict] = {"paper": {}, **{label: {} for label in others}}
    for h in tqdm(args.horizons, desc="horizons"):
        labels = ["paper", *others]
        for label, rows in zip(labels, evaluate(study, h, args.delays, [others.get(k) for k in labels])):
            sets[label][str(h)] = rows
    n = sets["paper"][str(args.horizons[0])][0]["n"]
    result = {"delays": args.delays, "n": n, "sets": sets, "wall_s": time.perf_counter() - t0}
    args.out.mkdir(parents=True, exist_ok=True)
    io.write_json(args.out / "predictor.json", result)
    config = {"delays": args.delays, "horizons": args.horizons, "gains": args.gains}
    io.write_manifest(args.out, "predictor", config, seed=0)
    return write(result, args.out, args.readme)


def write(result: dict, out: Path, readme_path: Path | None) -> int:
    """predictor.md, predictor.png and (readme_path) the README's block, from the result."""
    return readme.publish(out, "predictor", report(result), figure(result), readme_path, "predictor")


if __name__ == "__main__":
    raise SystemExit(main())
