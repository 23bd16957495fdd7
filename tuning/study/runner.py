"""`omnijax study`: one command reproduces the paper, answers the questions it leaves open, and
writes a self-contained report.

    result = run(from_dict(DEFAULT), "runs/study")   # or: omnijax study --out runs/study

The config is `tuning.study.config` (`DEFAULT`, `StudySettings`); the nine parts are
`tuning.study.parts` (its docstring lists them); the report is `tuning.study.report`. Each part runs
in its own sub-folder of the output and is resumable: a finished part is not recomputed, and the
Monte Carlo chunks and the tuner's checkpoint resume within a part.

`scale` multiplies every sample count (not the tuner's steps): 0.01 for a smoke test, 100 for
10^6 Monte Carlo samples on a GPU. Every number of the report comes from the run that wrote it.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from omnijax.schema import ConfigError
from tuning import cluster, io, lock, provenance, runs
from tuning import readme as _readme
from tuning.study import report as _report
from tuning.study.config import PARTS, Study, export_configs
from tuning.study.parts import PART_FUNCTIONS

__all__ = ["readme_block", "run", "update_readme"]


def run(study: Study, out, only=None, progress: bool = True) -> dict:
    """Run the parts (all, or those in `only`) into `out` and write the report.

    Each finished part leaves `out/<part>/result.json`; a rerun with the same config and scale skips
    it, so a killed study resumes where it stopped. The report is rewritten from every finished part.
    `out` is locked against another process meanwhile (`tuning.lock`).
    """
    with lock.held(out):
        return _run(study, Path(out), only, progress)


def _run(study: Study, out: Path, only, progress: bool) -> dict:
    from tqdm import tqdm

    only = tuple(only if only else PARTS)
    for p in only:
        if p not in PARTS:
            raise ConfigError(f"--only {p!r} must be one of {PARTS}")
    runs.claim(out, "study", study.fingerprint_config(), empty=not any(out.glob("*/result.json")))
    export_configs(study, out / "configs")
    with tqdm(only, desc="study", unit="part", disable=not progress) as bar:
        for name in bar:
            bar.set_postfix_str(name)
            _run_part(study, out, name, progress)
    # The report covers every finished part, also those of earlier calls, in the order of PARTS.
    results = {
        name: io.read_json(out / name / "result.json") for name in PARTS if (out / name / "result.json").exists()
    }
    timing = {name: r.get("wall_s") for name, r in results.items()}
    machine = provenance.machine_info()
    io.write_json(out / "study.json", {"scale": study.scale, "machine": machine, "parts": results, "wall_s": timing})
    io.write_text(out / "headline.md", _report.headline(results) + "\n")
    io.write_text(out / "report.md", _report.report(study, results, machine))
    seed = study.raw.get("sampling", {}).get("seed", 0)
    io.write_manifest(out, "study", {**study.raw, "scale": study.scale}, seed=seed)
    return results


def _run_part(study: Study, out: Path, name: str, progress: bool) -> None:
    """One part into out/<name>, unless its result.json is there already (one that cannot be read,
    damaged outside the project, is set aside with a note and the part computed again)."""
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "result.json"
    cluster.barrier(f"study: {name}")  # every process decides on the same files
    if path.exists():
        try:
            io.read_json(path)
            return
        except ConfigError as e:
            if cluster.writer():
                print(f"study: {e}: computing the part {name} again", file=sys.stderr)
                path.unlink(missing_ok=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    t0 = time.perf_counter()
    r = PART_FUNCTIONS[name](study, folder, progress)
    r["wall_s"] = time.perf_counter() - t0
    r["load_average_at_start"] = load
    io.write_json(path, r)
    cluster.barrier(f"study: {name} written")  # the other processes read it only once it is there


README_BEGIN, README_END = _readme.markers("study")
README_FIGURES = (
    ("Fig. 2 regenerated", "paper/fig2_errors.png"),
    ("Monte Carlo envelopes of the paper's gains", "mc/envelopes.png"),
    ("eps x gamma_d sweep", "sweeps/sweep_eps_gamma.png"),
    ("k_a x k_b sweep", "sweeps/sweep_ka_kb.png"),
    ("baselines", "baselines/baselines.png"),
    ("input saturation", "saturation/saturation.png"),
    ("pose-measurement noise", "sensing/pose_noise_std.png"),
    ("input delay", "sensing/delay_periods.png"),
    ("the BLF law against a tuned PID and a tuned sliding-mode law", "laws/laws_hold.png"),
    ("the tuned laws under input delay", "laws/sensing_delay_periods.png"),
    ("tuned for the robot as it runs", "robot/robot.png"),
)


def _block_body(out: Path, relative_to: Path) -> str:
    rel = Path(os.path.relpath(Path(out).resolve(), Path(relative_to).resolve())).as_posix()
    lines = [(Path(out) / "headline.md").read_text().rstrip(), ""]
    lines += [f"![{alt}]({rel}/{name})" for alt, name in README_FIGURES if (Path(out) / name).exists()]
    lines += ["", f"The full report: [{rel}/report.md]({rel}/report.md)."]
    return "\n".join(lines)


def readme_block(out: Path, relative_to: Path) -> str:
    """The README's study block: the headline table and main figures of the study in `out`."""
    return f"{README_BEGIN}\n\n{_block_body(out, relative_to)}\n\n{README_END}"


def update_readme(readme, out: Path) -> None:
    """Rewrite the block between README_BEGIN and README_END of `readme` from the study in `out`."""
    _readme.replace_block(readme, "study", _block_body(out, Path(readme).parent))
