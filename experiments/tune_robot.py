"""Tuned for the robot as it runs: chance-constrained gains over ranges of input delay, against the
paper's gains, the accuracy-tuned gains and the quadratic-Lyapunov law on the study's sensing grids.

    python experiments/tune_robot.py --out runs/tune_robot [--ranges 0 2 4 6] [--noise 0.05]
        [--study-tune docs/study/tune] [--readme README.md]

For each delay range D of `--ranges`, `omnijax tune` runs `experiments/configs/tune_robot.toml`
(the study's tuning problem under P(any constraint violated) <= 1e-2, certified at 1 - 1e-3) with
`[sensing] delay_periods = {integers = [0, D]}` and pose noise of std uniform on [0, noise D / max D]
per component, into `--out/D<D>/` (a rerun resumes each). Then every gain set is run on the study's
sensing grids (`tuning.study.sensing.evaluate`: the same 400 samples and noise as the study's part 7,
the delay grid with exact sensors and the pose-noise grid without delay): the chance-tuned sets, the
paper's gains, the accuracy-tuned gains of the study's part 3 (`--study-tune`'s result.json) and the
quadratic-Lyapunov law at the paper's gains. Written: `tune_robot.json` (every run's certificate,
wall time and gains; P(hold) with Clopper-Pearson intervals, tracking and the barrier-term torque at
every grid point), `tune_robot.md` (the tables) and `tune_robot.png` (P(hold) against the delay and
the noise; the front: tracking on the true state against the largest delay at which P(hold) stays at
least 1 - eps). The tunings, the grid, the front, the tables and the figure are the study's robot
part's (`tuning.study.robot`, `tuning.study.robot_report`, `tuning.study.plots.robot`). That part,
in `omnijax study`, tunes the same problem with the predictor over each range's largest delay and
the same noise range (0.05) for every range; at D = 6 its config is
`experiments/configs/tune_robot_predictor.toml`.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import jax

if __name__ == "__main__":  # as the command line runs: XLA's options before JAX starts its backend
    from tuning import xla

    xla.enable_multi_output_fusion()
    jax.config.update("jax_num_cpu_devices", 2)

from omnijax import config as _config
from tuning import io, readme
from tuning.study import config as study_config
from tuning.study.plots import robot as figure
from tuning.study.robot import grid, tune_range
from tuning.study.robot_report import front
from tuning.study.robot_report import tables as report
from tuning.tune.params import gains_from_columns

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "experiments" / "configs" / "tune_robot.toml"


def tables(d_max: int, noise: float) -> dict:
    """tune_robot.toml with the delay uniform on 0 .. d_max and the pose noise's std on [0, noise]."""
    d = copy.deepcopy(_config.read_toml(CONFIG))
    d["sensing"] = {"delay_periods": {"integers": [0, d_max]}}
    if noise > 0:
        d["sensing"]["pose_noise_std"] = [{"uniform": [0.0, noise]}] * 3
    return d


def tune_all(ranges, noise_max: float, out: Path) -> dict:
    runs = {}
    for d in ranges:
        noise = noise_max * d / max(max(ranges), 1)
        t0 = time.perf_counter()
        summary = tune_range(tables(d, noise), out / f"D{d}", True)
        runs[d] = {"delay_range": [0, d], "noise_std_max": noise, "command_s": time.perf_counter() - t0, **summary}
    return runs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("runs/tune_robot"))
    p.add_argument("--ranges", type=int, nargs="+", default=[0, 2, 4, 6])
    p.add_argument("--noise", type=float, default=0.05)
    p.add_argument("--study-tune", type=Path, default=ROOT / "docs" / "study" / "tune")
    p.add_argument("--readme", type=Path, help="also rewrite this README's tune-robot block")
    p.add_argument("--render", type=Path, help="only redraw the tables and the figure of this saved tune_robot.json")
    args = p.parse_args(argv)
    if args.render:
        return write(io.read_json(args.render), args.render.parent, args.readme)
    runs = tune_all(args.ranges, args.noise, args.out)
    study = study_config.from_dict(study_config.DEFAULT, 1.0)
    accuracy = io.read_json(args.study_tune / "result.json")["best_gains"]
    gain_sets = {"paper": None, "accuracy-tuned (study part 3)": gains_from_columns(accuracy)}
    for d, r in runs.items():
        gain_sets[f"chance-tuned, delay 0..{d}"] = gains_from_columns(r["gains"])
    eps = io.read_json(args.out / f"D{args.ranges[0]}" / "summary.json")["test"]["certificate"]["eps"]
    results = grid(study, gain_sets)
    result = {"eps": eps, "runs": {str(d): r for d, r in runs.items()}, "grid": results, "front": front(results, eps)}
    args.out.mkdir(parents=True, exist_ok=True)
    io.write_json(args.out / "tune_robot.json", result)
    io.write_manifest(args.out, "tune_robot", {"ranges": args.ranges, "noise": args.noise}, seed=0)
    return write(result, args.out, args.readme)


def write(result: dict, out: Path, readme_path: Path | None) -> int:
    """tune_robot.md, tune_robot.png and (readme_path) the README's block, from the result."""
    return readme.publish(out, "tune_robot", report(result), figure(result), readme_path, "tune-robot")


if __name__ == "__main__":
    sys.exit(main())
