"""The tuning run on disk: one method through the oracle, validation, the best gains, the outputs.

Validation follows the budget, the same for every method: the start, then the first iterate at or
past each of `validations` equal shares of the training budget, and the last iterate. The best
validated iterate is the result; `patience` validations in a row without improvement end the run.
With a chance constraint (`[tune] max_violation`, `tuning.tune.chance`) the best is the lowest
validation cost among the iterates whose surrogate holds on the validation samples (where none
does, the smallest surrogate), patience counts only once one does, and the run ends with the
certificate of `tuning.tune.chance.certify` on the fresh test samples.

Files in the run folder: `tune_state.json` (the config the folder belongs to, `tuning.runs.claim`),
`checkpoint.npz` (the oracle's log of every evaluation and the rows so far, one atomic file,
rewritten after every iteration), `log.csv` (one row per iteration), `gains.toml` (the best
validated gains), `summary.json`, `manifest.json` and, once finished, `comparison.md` and
`learning_curves.png` (the start and the tuned gains on fresh test samples).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from omnijax.schema import ConfigError
from tuning import io, lock, runs
from tuning.tune import chance
from tuning.tune import methods as _methods
from tuning.tune import report as _report
from tuning.tune.oracle import Budget, Oracle, Stop
from tuning.tune.params import gain_columns, write_gains_toml

CHECKPOINT = "checkpoint.npz"


class _Run:
    """The bookkeeping of one run: validation schedule, best iterate, rows, checkpoints."""

    def __init__(self, tuner, out: Path, meta: dict, stop_after: int | None, bar):
        self.tuner, self.out, self.bar, self.stop_after = tuner, out, bar, stop_after
        self.base_wall = meta["wall_s"]  # seconds of the earlier calls of this run
        self.mode, self.mode_times = meta["mode"], meta["mode_times"]
        self.oracle = Oracle(tuner, meta["log"], self.on_iterate, self.mode)
        s = tuner.settings
        self.marks = [s.budget * (k + 1) / s.validations for k in range(s.validations)]
        self.rows: list[dict] = []
        self.validation: list[tuple[float, float]] = []  # (training rollouts, validation loss)
        self.constraint: list[float | None] = []  # the chance constraint's surrogate at each validation
        self.best_theta: np.ndarray | None = None
        self.best_val, self.best_key, self.bad = math.inf, (math.inf, math.inf), 0
        self.new_iterations = 0
        self.last = np.asarray(tuner.theta0(), np.float64)  # the latest iterate
        self.stopped_by = "converged"  # or "budget", "patience", "interrupted"
        self.t0 = time.perf_counter()
        self.fingerprint = meta["fingerprint"]  # of the run's config, checked against the checkpoint's

    def validate(self, theta) -> float:
        val, g = self.oracle.validate(theta)
        self.validation.append((self.oracle.spent, val))
        self.constraint.append(g)
        key = (0.0, val) if g is None or g <= 0.0 else (1.0, g)  # feasible first, then the least infeasible
        key = (key[0], math.inf if math.isnan(key[1]) else key[1])  # a NaN is never the best
        if key < self.best_key:
            self.best_theta, self.best_val, self.best_key, self.bad = np.asarray(theta), val, key, 0
        elif self.best_key[0] == 0.0:  # patience counts from the first feasible iterate: before it, the
            self.bad += 1  # augmented Lagrangian's outer iterations are still raising the penalty
        return val

    def on_iterate(self, theta, value: float, extra: dict) -> None:
        o = self.oracle
        due = bool(self.marks) and o.spent >= self.marks[0] * (1 - 1e-12)
        while self.marks and o.spent >= self.marks[0] * (1 - 1e-12):
            self.marks.pop(0)
        val = self.validate(theta) if due else None
        c = o.counts
        row = {"iteration": c.iterations, "rollouts": o.spent, "forward_rows": c.forward_rows,
               "gradient_rows": c.gradient_rows, "wall_s": self.wall_s(), "loss": value, "validation": val,
               **extra, **gain_columns(self.tuner.param.to_gains(np.asarray(theta, np.float64)))}  # fmt: skip
        self.rows.append(row)
        self.last = theta
        if not o.replaying:
            self.new_iterations += 1
            self.save()
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{value:.4g}", rollouts=f"{o.spent:.0f}")
        if self.bad >= self.tuner.settings.patience:
            raise Stop
        if self.stop_after is not None and self.new_iterations >= self.stop_after:
            raise Stop

    def save(self) -> None:
        meta = {"log": self.oracle.log, "wall_s": self.wall_s(), "mode": self.mode, "mode_times": self.mode_times,
                "fingerprint": self.fingerprint}  # fmt: skip
        runs.save_checkpoint(self.out / CHECKPOINT, [], meta)

    def wall_s(self) -> float:
        return self.base_wall + time.perf_counter() - self.t0


def run(tuner, out: Path, progress: bool, stop_after: int | None, evaluate_test: bool) -> dict:
    """`Tuner.run`: replay the log in `out`, run the method on, then write the outputs; `out` is
    locked against another process for the whole run (`tuning.lock`)."""
    with lock.held(out):
        return _run(tuner, out, progress, stop_after, evaluate_test)


def _run(tuner, out: Path, progress: bool, stop_after: int | None, evaluate_test: bool) -> dict:
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    path = out / CHECKPOINT
    runs.claim(out, "tune", tuner.guard_config(), empty=not path.exists())
    loaded = runs.load_checkpoint(path, [])
    fp = runs.fingerprint(tuner.guard_config())
    if loaded and loaded[1].get("fingerprint", fp) != fp:  # the state file replaced by hand, say
        raise ConfigError(f"{path} was written by another config than this run's (and than {out}/tune_state.json's): "
                          f"delete it to start the run afresh")  # fmt: skip
    s = tuner.settings
    theta0 = np.asarray(tuner.theta0(), np.float64)
    if loaded:
        meta = {**loaded[1], "fingerprint": fp}
    else:  # gradient = "auto": both modes timed on the first training batch, once; the choice is kept
        first = tuner.train_set() if s.method == "lbfgs" else tuner.train_indices(0)
        mode, times = tuner.choose_gradient_mode(theta0, first) if s.method in ("lbfgs", "adam") else (None, {})
        meta = {"log": [], "wall_s": 0.0, "mode": mode, "mode_times": times, "fingerprint": fp}
    with tqdm(desc=f"tune ({s.method})", unit="it", disable=not progress) as bar:
        r = _Run(tuner, out, meta, stop_after, bar)
        r.validate(theta0)
        finished = True
        method = _methods.METHODS[s.method] if s.max_violation is None else chance.augmented_lagrangian
        try:
            method(r.oracle, tuner, theta0)
        except Budget:
            r.stopped_by = "budget"
        except Stop:
            finished = r.bad >= s.patience
            r.stopped_by = "patience" if finished else "interrupted"
        if finished and r.rows and r.rows[-1]["validation"] is None:  # the last iterate, validated
            r.rows[-1]["validation"] = r.validate(r.last)
        r.save()
    return _write(tuner, out, r, finished, evaluate_test)


def _write(tuner, out: Path, r: _Run, finished: bool, evaluate_test: bool) -> dict:
    s, o = tuner.settings, r.oracle
    wall_s = r.wall_s()  # the run's seconds, without the measurement below
    # The measured cost of a gradient row at every batch size the run used (L-BFGS: one per stage).
    theta0 = tuner.theta0()
    measurement = {n: tuner.measure_grad_cost(theta0, tuner.train_set(n), r.mode) for n in sorted(o.gradient_sizes)}
    measured_rows = sum(measurement[n]["grad_cost"] * rows for n, rows in o.gradient_sizes.items())
    measured = measured_rows / o.counts.gradient_rows if o.counts.gradient_rows else None
    best = tuner.param.to_gains(np.asarray(r.best_theta, np.float64))
    c = o.counts
    result = {
        "method": s.method,
        "finished": finished,
        "stopped_by": r.stopped_by,
        "early_stopped": r.bad >= s.patience,
        "iterations": c.iterations,
        "budget": s.budget,
        "rollouts": o.spent,
        "forward_rows": c.forward_rows,
        "gradient_rows": c.gradient_rows,
        "validation_rows": c.validation_rows,
        "grad_cost": s.grad_cost,
        "grad_costs": [list(g) for g in tuner.grad_costs],
        "gradient": r.mode,
        "gradient_mode_times": r.mode_times,
        "measured_grad_cost": measured,  # the measured ratios, averaged over the run's gradient rows
        "measurement": [{"batch": n, **m} for n, m in measurement.items()],
        "gradient_rows_by_batch": [[n, r] for n, r in sorted(o.gradient_sizes.items())],
        "rollouts_measured": c.forward_rows + measured_rows,
        "wall_s": wall_s,
        "best_validation_cost": r.best_val,
        "initial_validation_cost": r.validation[0][1],
        "validation": r.validation,
        **({} if s.max_violation is None else {"validation_constraint": r.constraint}),
        "best_gains": gain_columns(best),
        "last_gains": gain_columns(tuner.param.to_gains(np.asarray(r.last, np.float64))),
        "ka_limits": tuner.ka_limits.tolist(),
        "validation_index_range": [int(tuner.val_indices()[0]), int(tuner.val_indices()[-1]) + 1],
    }
    io.write_csv(out / "log.csv", [{k: ("" if v is None else v) for k, v in row.items()} for row in r.rows])
    write_gains_toml(best, out / "gains.toml")
    if finished and evaluate_test:
        result["test"] = _report.compare_on_test_set(tuner, {"tuned": best}, _test_size(tuner))
        io.write_text(out / "comparison.md", _report.comparison_table(result["test"]) + "\n")
        if "certificate" in result["test"]:
            write_gains_toml(_kept(tuner, result, best), out / "gains.toml")
        from tuning.tune import plots

        io.save_figure(plots.learning_curves(r.rows, r.validation, s.method), out / "learning_curves.png")
    io.write_json(out / "summary.json", result)
    io.write_manifest(out, "tune", tuner.resolved(), seed=tuner.mc.sampling.seed)
    return result


def _test_size(tuner) -> int:
    """The fresh test samples: `[tune] n_test`, or with a chance constraint at least the
    certificate's (`tuning.tune.chance.certificate_size`, for the tuned gains and the start)."""
    s = tuner.settings
    if s.max_violation is None:
        return s.n_test
    return max(s.n_test, chance.certificate_size(s.max_violation, s.confidence, chance.CANDIDATES, s.n_certify))


def _kept(tuner, result: dict, best):
    """The gains a chance-constrained run keeps: the first certified candidate, else the best tuned
    (the summary says that none is certified); `result` gets "certified" and "kept_gains"."""
    cert = result["test"]["certificate"]
    result["certified"] = cert["certified"]
    if cert["kept"] == "initial":
        best = tuner.mc.cfg.controller.gains
    result["kept"] = cert["kept"]
    result["kept_gains"] = gain_columns(best)
    return best
