"""`run`: the sections of `python -m benchmarks` in order, into one JSON-able result (see `benchmarks`
for what each section measures)."""

from __future__ import annotations

import dataclasses
import resource
import time
from typing import Any

from benchmarks import forward as _forward
from benchmarks.baselines import baselines
from benchmarks.batch import draw_batch, sub_batch
from benchmarks.cache import second_runs
from benchmarks.compilation import compile_times, recompiles
from benchmarks.diffrax_baseline import diffrax_section
from benchmarks.goals import goals
from benchmarks.gradient import gradient, levers
from benchmarks.monte_carlo import monte_carlo
from benchmarks.processes import processes
from benchmarks.settings import BenchSettings
from tuning import provenance
from tuning.timing import load_average


def _sections(bs: BenchSettings, batch: dict, forward: list, bar) -> dict:
    """Every section after the forward rows, in order: its result, or None where it is not in
    `bs.sections`."""
    base_batch = sub_batch(batch, slice(0, bs.baseline_n))
    ref: dict = {}  # the baselines' DOP853 reference, which the diffrax rows reuse

    def _baselines():
        rows, ref["final"] = baselines(bs, base_batch, forward, bar.set_postfix_str)
        return rows

    plan = {
        "baselines": _baselines,
        "diffrax": lambda: diffrax_section(
            bs, base_batch, ref["final"]["final_state"] if ref else None, bar.set_postfix_str
        ),
        "gradient": lambda: gradient(bs),
        "recompiles": lambda: recompiles(bs, sub_batch(batch, slice(0, min(bs.baseline_n, 64)))),
        "scaling": lambda: _forward.scaling(bs, forward, batch),
        "levers": lambda: levers(bs, base_batch),
        "mc": lambda: monte_carlo(bs),
        "processes": lambda: processes(bs),
        "cache": lambda: second_runs(bs),
    }
    on, out = set(bs.sections), {}
    for name, fn in plan.items():
        bar.set_postfix_str(name)
        out[name] = fn() if name in on else None
        bar.update(name in on)
    return out


def run(bs: BenchSettings, progress: bool = True) -> dict:
    """Every section of `bs.sections`; returns the JSON-able result (what bench.json holds).

    The forward rows are always measured (the baselines, scaling and goals compare against them).
    """
    from tqdm import tqdm

    batch = draw_batch(max(max(bs.sizes), bs.baseline_n, bs.scaling_n), bs.seed)
    n_rows = len(bs.dtypes) * len(bs.modes) * len(bs.sizes)
    bar = tqdm(total=n_rows + 1 + len(set(bs.sections) - {"forward"}), desc="bench", unit="step", disable=not progress)
    result: dict[str, Any] = dict(
        settings=dataclasses.asdict(bs), machine=provenance.machine_info(), load_start=load_average()
    )
    t_start = time.perf_counter()
    forward = _forward.rows(bs, batch, bar)
    sections = _sections(bs, batch, forward, bar)
    bar.close()
    comp = compile_times(bs, forward, sections["gradient"], sections["mc"])
    for r in forward:  # what the baselines needed of the rows, not JSON
        r.pop("summary", None)
        r.pop("call", None)
    result.update(
        forward=forward,
        **sections,
        compile_s=comp,
        peak_rss_bytes=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        wall_s=time.perf_counter() - t_start,
        load_end=load_average(),
    )
    result["goals"] = goals(result)
    return result
