"""Batch Monte Carlo on disk: N sampled scenarios in chunks, with statistics, figures and a manifest.

    mc = tuning.mc.load("experiments/configs/mc_paper.toml")
    result = run(mc, "runs/mc")          # chunks on disk as they finish; a rerun resumes

Sample i is a pure function of (seed, i) (see `tuning.mc.scenarios`), so results do not depend on
the chunk size's timing, the device count or on interruptions. Each chunk is one call of the jitted,
vmapped `tuning.mc.evaluator.at_indices`, its sample axis sharded over the local devices; only the
per-sample `Summary` leaves the devices. A small subset of samples (the first `trajectories`
indices) is re-run with full trajectories for the envelope plots.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from omnijax.schema import ConfigError
from tuning import cluster, io, lock, runs
from tuning.mc import memory
from tuning.mc import outcomes as _outcomes
from tuning.mc import scenarios as _scenarios
from tuning.mc.config import MonteCarlo, from_dict
from tuning.mc.evaluator import Evaluator

__all__ = ["evaluate", "run", "sample_config"]


def chunk_config(mc: MonteCarlo) -> dict:
    """What the chunk files depend on: everything but n (a larger n reuses the finished chunks) and
    the `[rare]` table."""
    r = mc.resolved()
    r["sampling"] = {k: v for k, v in r["sampling"].items() if k in ("seed", "chunk_size")}
    r.pop("rare")
    return r


def _chunk_path(out: Path, k: int) -> Path:
    return out / "chunks" / f"chunk_{k:06d}.npz"


def evaluate(mc: MonteCarlo, out, devices=None, progress: bool = True, evaluator=None) -> dict[str, np.ndarray]:
    """All n per-sample outcomes, computing only the chunks that are not already in `out/chunks`
    (`out` locked against another process meanwhile, `tuning.lock`).

    Chunk k holds samples [k * chunk_size, k * chunk_size + rows), rows = min(n, chunk_size) (one
    compiled shape; a run of n < chunk_size allocates n rows, not chunk_size). A chunk file that
    cannot be read, that another config wrote (each chunk holds its config's fingerprint), or that
    holds other samples than these (a smaller n's chunk) is recomputed, with a note on stderr.
    """
    memory.check_chunk(mc, devices)
    with lock.held(out):
        return _evaluate(mc, Path(out), devices, progress, evaluator)


def _stored_chunk(out: Path, k: int, start: int, rows: int, fp: str) -> dict[str, np.ndarray] | None:
    """Chunk k as stored, if it is whole, of this config (fingerprint `fp`) and holds samples
    [start, start + rows); else None, with a note saying why (`_evaluate` removes the file)."""
    path = _chunk_path(out, k)
    try:
        chunk = io.read_npz(path)
        stored = str(chunk.pop("fingerprint"))
        index = chunk["index"]
        lengths = {len(v) for v in chunk.values()}
    except (ConfigError, KeyError, TypeError) as e:
        why = f"cannot be used ({e})"
    else:
        if stored != fp:
            why = f"was computed for another config (fingerprint {stored}, this run's {fp})"
        elif lengths == {len(index)} and np.array_equal(index[:rows], np.arange(start, start + rows)):
            return chunk
        else:
            why = f"holds {len(index)} samples from {index[0] if len(index) else '-'}, not [{start}, {start + rows})"
    if cluster.writer():
        print(f"mc: {path} {why}: computing it again", file=sys.stderr)
    return None


def _evaluate(mc: MonteCarlo, out: Path, devices, progress: bool, evaluator) -> dict[str, np.ndarray]:
    from tqdm import tqdm

    chunks_dir = out / "chunks"
    stored = {p.name for p in chunks_dir.glob("chunk_*.npz")}  # one listing, not one stat per chunk
    fp = runs.fingerprint(chunk_config(mc))  # also in each chunk: a chunk of another config is never used
    runs.claim(out, "mc", chunk_config(mc), empty=not stored)
    chunks_dir.mkdir(parents=True, exist_ok=True)
    size, n = mc.sampling.chunk_size, mc.sampling.n
    rows = memory.chunk_rows(n, size)
    n_chunks = -(-n // size)
    chunks = {}
    for k in range(n_chunks):
        if _chunk_path(out, k).name in stored and (c := _stored_chunk(out, k, k * size, rows, fp)) is not None:
            chunks[k] = c
    cluster.barrier("mc: chunks read")  # every process has read them before the first one is replaced
    if cluster.writer():
        for k in range(n_chunks):
            if k not in chunks:
                _chunk_path(out, k).unlink(missing_ok=True)  # a damaged chunk: never read again
    ev = evaluator or Evaluator(mc, devices)
    ev.chunk_s, ev.gathers_s = [], []  # seconds of each chunk computed now (the first compiles), of its gather
    with tqdm(total=n, unit="sample", desc="mc", disable=not progress, initial=min(n, len(chunks) * size)) as bar:
        for k in range(n_chunks):
            if k not in chunks:
                t0 = time.perf_counter()
                chunks[k] = ev.summaries(k * size, rows)
                ev.chunk_s.append(time.perf_counter() - t0)
                io.write_npz(_chunk_path(out, k), {**chunks[k], "fingerprint": np.array(fp)})
                bar.update(min(size, n - k * size))
    return {name: np.concatenate([chunks[k][name] for k in range(n_chunks)])[:n] for name in chunks[0]}


def run(mc: MonteCarlo, out, devices=None, progress: bool = True, plots: bool = True) -> dict:
    """Evaluate, write `summary.json`, `samples.npz`, the manifest and the figures into `out`,
    holding the folder's lock throughout. A chunk that would not fit in memory is refused before
    the folder is touched (`tuning.mc.memory`); with `progress`, the estimate is printed."""
    line = memory.check_chunk(mc, devices)
    if progress:
        print(f"mc: {line}", file=sys.stderr)
    with lock.held(out):
        return _run(mc, Path(out), devices, progress, plots)


def _run(mc: MonteCarlo, out: Path, devices, progress: bool, plots: bool) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ev = Evaluator(mc, devices)
    samples = _evaluate(mc, out, devices, progress, ev)  # checked and locked by `run`
    t_eval = time.perf_counter() - t0
    t1 = time.perf_counter()
    s = mc.sampling
    result = _outcomes.report(samples, s.confidence, (s.certify_eps, s.certify_beta))
    t_stats = time.perf_counter() - t1
    io.write_npz(out / "samples.npz", {**samples, "x_names": np.array(mc.space.names or [""])[: mc.space.dim]})
    n_traj = min(s.trajectories, s.n)
    if plots and n_traj > 0:
        from tuning.mc import plots as _plots

        traj = ev.trajectories(np.arange(n_traj))
        io.save_figure(_plots.envelopes(traj, mc.cfg.controller.barrier), out / "envelopes.png")
        io.save_figure(_plots.margin_histograms(samples), out / "margins_hist.png")
        io.save_figure(_plots.estimate_vs_n(samples, s.confidence), out / "estimate_vs_n.png")
    if mc.rare.enabled:
        from tuning.mc import rare

        options = {k: v for k, v in dataclasses.asdict(mc.rare).items() if k != "enabled"}
        result["rare_event"] = rare.cross_entropy(mc, ev, confidence=s.confidence, **options)
    result["timing"] = {
        "wall_s": time.perf_counter() - t0,
        "evaluate_s": t_eval,
        "statistics_s": t_stats,
        "sample_steps_per_s": s.n * mc.cfg.settings.n_steps / t_eval if t_eval > 0 else None,
        "chunks_s": ev.chunk_s,
        "gathers_s": ev.gathers_s,  # of each chunk: its results to the host, and across processes
        "processes": cluster.processes(),
        "devices": len(ev.devices),
    }
    io.write_json(out / "summary.json", result)
    io.write_manifest(out, "mc", mc.resolved(), seed=s.seed)
    return result


def sample_config(out, index: int) -> dict:
    """A plain config that `omnijax simulate` runs to reproduce sample `index` of the run in `out`."""
    out = Path(out)
    manifest = io.read_json(out / "manifest.json")
    mc = from_dict(manifest["config"])
    samples = io.read_npz(out / "samples.npz")
    where = np.nonzero(samples["index"] == index)[0]
    if where.size == 0:
        raise ConfigError(f"sample {index} is not in {out}/samples.npz (n = {len(samples['index'])})")
    j = int(where[0])
    if list(samples["x_names"][: mc.space.dim]) != mc.space.names:
        raise ConfigError(f"{out}/samples.npz does not match its manifest (random components differ)")
    return _scenarios.sample_config(mc.cfg.resolved, mc.space, samples["x"][j], samples["noise_seed"][j])
