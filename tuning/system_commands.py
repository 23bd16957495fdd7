"""`omnijax simulate | mc | tune | falsify` on a user's system (`tuning.system_file`): the same
operations as `tuning.systems`, with a run folder each.

Every folder gets `manifest.json` (the resolved config, the file's SHA-256, seed, versions,
devices) and a JSON result; simulate a trajectory (`trajectory.npz`) and figures, mc its
per-sample verdicts (`samples.npz`) and a histogram of the worst margins.

mc writes one file per chunk as it goes (`chunks/`), and tune one line per objective evaluation
(`evaluations.jsonl`): a rerun of the same command in the same folder takes what is there, so
after a kill it resumes to the result it would have reached (L-BFGS-B is deterministic: it is
given back the values and gradients it had). `tuning.runs.claim` ties the folder to the resolved
config, the system file's hash included: an edited system is refused, not resumed.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from omnijax.schema import ConfigError
from omnijax.system_loop import SystemSummary, cast, simulate
from tuning import cluster, io, runs, systems
from tuning.mc import stats
from tuning.system_file import UserRun

__all__ = ["falsify", "mc", "simulate_one", "tune"]


def _folder(out, kind: str, run: UserRun, seed) -> Path:
    out = Path(out)
    runs.claim(out, kind, run.of(kind))
    if cluster.writer():
        io.write_manifest(out, kind, run.resolved, seed=seed)
    return out


def _named(tree, prefix: str) -> dict:
    """{prefix/path: array} of a pytree's leaves (`jax.tree_util.keystr` paths)."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {prefix + jax.tree_util.keystr(k): np.asarray(v) for k, v in leaves}


def _summary_json(s: SystemSummary) -> dict:
    return {
        "violated": bool(s.violated),
        "first_violation_time": float(s.first_violation_time),
        "failed": bool(s.failed),
        "worst_margin": float(s.worst_margin),
        "cost": float(s.cost),
        "barrier": float(s.barrier),
        "constraints": {
            k: {
                "violated": bool(s.constraint_violated[k]),
                "first_time": float(s.constraint_first_time[k]),
                "min_margin": float(s.min_margin[k]),
            }
            for k in s.constraint_violated
        },
    }


def simulate_one(run: UserRun, out, plots: bool = True) -> dict:
    """One rollout of sample [sampling] index (of seed): trajectory.npz, summary.json, figures."""
    from tuning import plots as _plots

    dtype = jnp.dtype(run.settings.dtype)
    x0, p = systems.draw(run.system.sample, 1, run.sampling.seed, run.sampling.index)
    x0, p = cast(jax.tree_util.tree_map(lambda a: a[0], (x0, p)), dtype)
    out = _folder(out, "simulate", run, run.sampling.seed)
    traj, summary = simulate(run.system, cast(run.theta, dtype), x0, p, run.settings)
    result = _summary_json(summary) | {"index": run.sampling.index, "seed": run.sampling.seed}
    io.write_npz(
        out / "trajectory.npz",
        {"t": np.asarray(traj.t)}
        | _named(traj.x, "x")
        | _named(traj.z, "z")
        | _named(traj.u, "u")
        | _named(traj.margins, "margins"),
    )
    io.write_json(out / "summary.json", result)
    if plots:
        io.save_figure(_plots.system_states(traj, run.system.name), out / "states.png")
        io.save_figure(_plots.system_margins(traj, run.system.name), out / "margins.png")
    return result


def _chunk_path(out: Path, start: int) -> Path:
    return out / "chunks" / f"samples_{start:010d}.npz"


def _template(run: UserRun, theta, n: int) -> SystemSummary:
    """Zeros shaped like a chunk of n summaries (what a chunk file must hold), traced, not run."""
    x0, p = cast(
        jax.tree_util.tree_map(lambda a: a[0], systems.draw(run.system.sample, 1, run.sampling.seed)),
        jnp.dtype(run.settings.dtype),
    )
    shapes = jax.eval_shape(lambda: simulate(run.system, theta, x0, p, run.settings, False)[1])
    return jax.tree_util.tree_map(lambda a: np.zeros((n, *a.shape), a.dtype), shapes)


def _read_chunk(path: Path, template: SystemSummary):
    """A chunk file's summaries, or None where it is missing or damaged (then it is recomputed)."""
    try:
        loaded = runs.load_checkpoint(path, template)
    except ConfigError:
        return None
    return None if loaded is None else loaded[0]


def _chunks(run: UserRun, out: Path, done) -> SystemSummary:
    """Every chunk's summaries, read back where its file is there, else computed and written;
    done(n) after each chunk of n samples."""
    s = run.sampling
    theta = systems.checked(run.system, run.theta, run.system.sample, run.settings, s.seed)
    parts, templates = [], {}  # templates: one traced shape per chunk size, not one per chunk
    for start in range(0, s.n, s.chunk_size):
        n = min(s.chunk_size, s.n - start)
        path = _chunk_path(out, start)
        if path.exists() and n not in templates:
            templates[n] = _template(run, theta, n)
        part = _read_chunk(path, templates[n]) if path.exists() else None
        if not cluster.same(int(part is not None)):  # process 0 computes it: every process does
            part = None
        elif part is None:
            raise ConfigError(f"{path}: process 0 read it, this process cannot (the folder must be shared)")
        if part is None:
            part = systems.chunk(run.system, theta, run.system.sample, start, n, s.seed, run.settings)
            if cluster.writer():
                runs.save_checkpoint(path, part, {"start": start, "n": n})
        parts.append(part)
        done(n)
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)


def mc(run: UserRun, out, progress: bool = True, plots: bool = True) -> dict:
    """P(every constraint holds) on [sampling] n samples, chunk by chunk (each chunk's file written
    as it is done, and read back on a rerun); summary.json, samples.npz and a margin histogram.
    With several processes, which chunks are done is process 0's reading, so that every process
    computes the same chunks (their programs are collective)."""
    from tqdm import tqdm

    from tuning.mc import plots as mc_plots

    s = run.sampling
    out = _folder(out, "mc", run, s.seed)
    (out / "chunks").mkdir(exist_ok=True)
    bar = tqdm(total=s.n, unit="sample", disable=not progress or not cluster.writer(), desc=f"mc {run.system.name}")
    summaries = _chunks(run, out, bar.update)
    bar.close()
    r = systems.verdicts(summaries, s.confidence)
    result = {
        "system": run.system.name,
        "n": r.n,
        "violations": r.violations,
        "numerical_failures": r.failures,
        "p_hold": r.p_hold,
        "per_constraint": r.per_constraint,
        "certificate": stats.certificate(r.violations, r.n, s.eps, s.beta),
        "violating_samples": np.flatnonzero(summaries.violated)[:20].tolist(),
        "worst_margin": float(np.min(summaries.worst_margin)),
        "mean_cost": float(np.mean(summaries.cost)),
    }
    if cluster.writer():
        io.write_npz(
            out / "samples.npz",
            {
                "violated": summaries.violated,
                "failed": summaries.failed,
                "worst_margin": summaries.worst_margin,
                "first_violation_time": summaries.first_violation_time,
                "cost": summaries.cost,
            },
        )
        io.write_json(out / "summary.json", result)
        if plots:
            fig = mc_plots.worst_margin_histogram(summaries.worst_margin, run.system.name)
            io.save_figure(fig, out / "worst_margin.png")
    return result


class _Evaluations:
    """tune's objective evaluations, one JSON line each ({"x": [...], "f": ..., "g": [...]}, floats
    written exactly by repr): a rerun is given back the evaluations a killed run made, in order,
    and computes only from the first one it does not have (a torn last line is not one)."""

    def __init__(self, path: Path):
        self.path = path
        self.done: list[dict] = []
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    self.done.append(json.loads(line))
                except json.JSONDecodeError:
                    break
            path.write_text("".join(json.dumps(e) + "\n" for e in self.done))  # the torn line dropped
        self.k = 0

    def __call__(self, fun, x):
        if self.k < len(self.done) and np.array_equal(np.asarray(self.done[self.k]["x"]), x):
            e = self.done[self.k]
            self.k += 1
            return e["f"], np.asarray(e["g"], np.float64)
        self.done, self.k = self.done[: self.k], self.k + 1  # a different path from here: recompute
        f, g = fun(x)
        entry = {"x": x.tolist(), "f": float(f), "g": np.asarray(g, np.float64).tolist()}
        self.done.append(entry)
        if cluster.writer():
            with open(self.path, "a") as fh:
                fh.write(json.dumps(entry) + "\n")
        return f, g


def tune(run: UserRun, out) -> dict:
    """`tuning.systems.tune` with [tune]'s options, its evaluations logged as they are made
    (`_Evaluations`); result.json holds the tuned and the starting theta and both verdicts."""
    t = run.tune
    out = _folder(out, "tune", run, run.sampling.seed)
    log = _Evaluations(out / "evaluations.jsonl")
    chance = None
    if t.max_violation is not None:
        chance = systems.Chance(t.max_violation, t.confidence, t.margin_target, outer_iterations=t.outer_iterations,
                                n_certify=t.n_certify)  # fmt: skip
    r = systems.tune(
        run.system,
        None,
        run.settings,
        run.theta,
        t.n_train,
        t.n_val,
        run.sampling.seed,
        t.barrier,
        t.barrier_delta,
        t.max_iter,
        evaluate=log,
        chance=chance,
    )
    result = {
        "system": run.system.name,
        "theta": {k: np.asarray(v).tolist() for k, v in r.theta.items()},
        "theta0": {k: np.asarray(v).tolist() for k, v in r.theta0.items()},
        "train_cost": r.train_cost,
        "validation": {
            "n": t.n_val,
            "before": r.validation_before,
            "after": r.validation_after,
            "violations_before": r.violations_before,
            "violations_after": r.violations_after,
        },
        "iterations": r.iterations,
        "evaluations": r.evaluations,
        "message": r.message,
        **({} if r.certificate is None else {"certificate": r.certificate, "certified": r.certificate["certified"]}),
    }
    if cluster.writer():
        io.write_json(out / "result.json", result)
        header = "[theta] of the tuned system: omnijax mc --theta tuned.toml ..."
        io.write_toml(out / "tuned.toml", {"theta": result["theta"]}, header)
    return result


def falsify(run: UserRun, out) -> dict:
    """`tuning.systems.falsify` over [falsify]'s box of world(v): result.json, the worst v found."""
    f = run.falsify
    world = run.world()
    out = _folder(out, "falsify", run, run.sampling.seed)
    r = systems.falsify(
        run.system,
        run.theta,
        world,
        f.lower,
        f.upper,
        run.settings,
        f.starts,
        f.steps,
        f.learning_rate,
        run.sampling.seed,
    )
    result = {
        "system": run.system.name,
        "world": f.world,
        "v": r.v.tolist(),
        "worst_margin": r.worst_margin,
        "violated": r.violated,
        "starts": r.starts,
    }
    if cluster.writer():
        io.write_json(out / "result.json", result)
    return result


# ----------------------------------------------------------------------------------------------------
# The command line: `omnijax simulate | mc | tune | falsify` with --system or a config's [system].

APPLIES = {
    "simulate": {"out", "no_plots"},
    "mc": {"out", "n", "chunk_size", "seed", "no_plots", "quiet"},
    "tune": {"out", "seed", "quiet"},
    "falsify": {"out", "starts", "steps", "lr", "seed", "quiet", "no_plots"},
}
"""The options of each command that a user's system takes (the others are the paper's robot's)."""


def _refuse_others(args, kind: str) -> None:
    for name, default in getattr(args, "own_defaults", {}).items():
        if name not in APPLIES[kind] | {"config", "system", "theta"} and getattr(args, name) != default:
            option = "--" + name.replace("_", "-")
            raise ConfigError(f"{option} applies to the paper's robot, not to a --system or [system] config")


def command(args, kind: str) -> int:
    """Run `kind` on the user's system that args names (--system, or --config with [system])."""
    from tuning import system_file

    _refuse_others(args, kind)
    # The options given (not at their parser's defaults, which may be the paper's commands') over the tables.
    given = {k: getattr(args, k) for k in APPLIES[kind] if getattr(args, k) != args.own_defaults.get(k)}
    overrides = {
        "sampling": {k: given.get(k) for k in ("n", "chunk_size", "seed")},
        "falsify": {"starts": given.get("starts"), "steps": given.get("steps"), "learning_rate": given.get("lr")},
    }
    run = system_file.load(args.config, args.system, overrides, args.theta)
    out, plots, name = Path(args.out), not getattr(args, "no_plots", False), run.system.name
    if kind == "simulate":
        lines = _simulate_lines(name, simulate_one(run, out, plots), plots)
    elif kind == "mc":
        lines = _mc_lines(name, mc(run, out, progress=not args.quiet, plots=plots), plots)
    elif kind == "tune":
        lines = _tune_lines(name, tune(run, out))
    else:
        r = falsify(run, out)
        verdict = "(VIOLATED)" if r["violated"] else "(constraints hold)"
        lines = [f"{name}: worst margin {r['worst_margin']:.5g} at v = {np.round(r['v'], 5).tolist()} {verdict}",
                 "wrote result.json, manifest.json"]  # fmt: skip
    if cluster.writer():  # again at the end: the compile cache's counts of the whole run
        io.write_manifest(out, kind, run.resolved, seed=run.sampling.seed)
    print("\n".join(lines[:-1] + [lines[-1].replace("wrote ", f"wrote in {out}: ")]))
    return 0


def _simulate_lines(name: str, r: dict, plots: bool) -> list[str]:
    status = "VIOLATED" if r["violated"] else "all constraints held"
    figures = ", states.png, margins.png" if plots else ""
    return [
        f"{name}, sample {r['index']}: {status}; worst margin {r['worst_margin']:.4g}; cost {r['cost']:.5g}",
        f"wrote trajectory.npz, summary.json, manifest.json{figures}",
    ]


def _mc_lines(name: str, r: dict, plots: bool) -> list[str]:
    p, c = r["p_hold"], r["certificate"]
    lo, hi = p["clopper_pearson"]
    lines = [
        f"{name}: {r['violations']} of {r['n']} samples violated a constraint ({r['numerical_failures']} "
        f"numerical failures); P(hold) = {p['p_hat']:.4f} [{lo:.4f}, {hi:.4f}] (Clopper-Pearson)"
    ]
    for key, q in r["per_constraint"].items():
        a, b = q["clopper_pearson"]
        lines.append(f"  {key}: P(hold) = {q['p_hat']:.4f} [{a:.4f}, {b:.4f}]")
    verdict = "certified" if c["certified"] else "NOT certified"
    lines.append(f"P(violation) <= {c['eps']:g} at confidence {1 - c['beta']:g}: {verdict} "
                 f"(one-sided bound {c['violation_upper_bound']:.3g})")  # fmt: skip
    return [*lines, "wrote summary.json, samples.npz, manifest.json" + (", worst_margin.png" if plots else "")]


def _tune_lines(name: str, r: dict) -> list[str]:
    from tuning.tune import chance

    v = r["validation"]
    return [
        f"{name}: validation cost {v['before']:.5g} -> {v['after']:.5g}, violations {v['violations_before']} -> "
        f"{v['violations_after']} of {v['n']}; {r['iterations']} L-BFGS-B iterations ({r['message']})",
        "theta: " + ", ".join(f"{k} = {np.round(x, 4).tolist()}" for k, x in r["theta"].items()),
        *([] if "certificate" not in r else chance.statement(r["certificate"])),
        "wrote result.json, tuned.toml (a [theta] table), evaluations.jsonl, manifest.json",
    ]
