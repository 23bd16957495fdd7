"""The tuning run on disk: the loop over `Tuner.update`, one checkpoint per step, the outputs.

Files in the run folder: `tune_state.json` (the config the folder belongs to, `tuning.io.claim`),
`checkpoint.npz` (the `TuneState` and the loop's log, one atomic file), `log.csv`, `gains.toml`
(the best gains on the validation set), `summary.json`, `manifest.json` and, once finished,
`comparison.md` and `learning_curves.png` (the start and the tuned gains on fresh test samples).
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp

from tuning import io
from tuning.tune import report as _report
from tuning.tune.params import gain_columns, write_gains_toml

CHECKPOINT = "checkpoint.npz"


def _start(tuner, out: Path):
    """(state, log) from the checkpoint in `out`, or a fresh start (which validates theta0 once)."""
    theta0 = tuner.theta0()
    path = out / CHECKPOINT
    io.claim(out, "tune", tuner.guard_config(), empty=not path.exists())
    loaded = io.load_checkpoint(path, tuner.init(theta0, 0.0))
    if loaded is not None:
        state, log = loaded
        log["val_history"] = [tuple(v) for v in log["val_history"]]
        return state, log
    val0, _ = tuner.evaluate(theta0, tuner.val_indices())
    log = {"history": [], "val_history": [(0, float(val0))], "mode": None, "mode_times": {}}
    return tuner.init(theta0, val0), log


def run(tuner, out: Path, progress: bool, stop_after: int | None, evaluate_test: bool) -> dict:
    """`Tuner.run`: tune from the checkpoint in `out` (or the start), then write the outputs."""
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    s = tuner.settings
    state, log = _start(tuner, out)
    if log["mode"] is None:
        log["mode"], log["mode_times"] = tuner.choose_gradient_mode(state.theta, tuner.train_indices(0))
    done_here = 0
    with tqdm(total=s.steps, initial=int(state.step), desc="tune", disable=not progress) as bar:
        while int(state.step) < s.steps and int(state.bad) < s.patience:
            if stop_after is not None and done_here >= stop_after:
                break
            state, row = tuner.update(state, log["mode"])
            log["history"].append(row)
            step = int(state.step)
            if step % s.val_every == 0 or step == s.steps:
                state, val = tuner.validate(state)
                log["val_history"].append((step, val))
            io.save_checkpoint(out / CHECKPOINT, state, log)
            bar.set_postfix(loss=f"{row['loss']:.4g}", grad=f"{row['grad_norm']:.2g}", viol=int(row["violating"]))
            bar.update(1)
            done_here += 1
    return _write(tuner, out, state, log, evaluate_test)


def _write(tuner, out: Path, state, log: dict, evaluate_test: bool) -> dict:
    s = tuner.settings
    steps = int(state.step)
    finished = steps >= s.steps or int(state.bad) >= s.patience
    best = tuner.param.to_gains(jnp.asarray(state.best_theta))
    last_train = max(int(tuner.train_indices(k).max()) for k in range(max(steps, 1)))
    result = {
        "finished": finished,
        "steps": steps,
        "early_stopped": int(state.bad) >= s.patience,
        "gradient_mode": log["mode"],
        "gradient_mode_times_s": log["mode_times"],
        "best_validation_cost": float(state.best_val),
        "initial_validation_cost": log["val_history"][0][1],
        "validation": log["val_history"],
        "best_gains": gain_columns(best),
        "train_index_range": [0, last_train + 1],
        "validation_index_range": [int(tuner.val_indices()[0]), int(tuner.val_indices()[-1]) + 1],
    }
    io.write_csv(out / "log.csv", log["history"])
    write_gains_toml(best, out / "gains.toml")
    if finished and evaluate_test:
        result["test"] = _report.compare_on_test_set(tuner, best)
        io.write_text(out / "comparison.md", _report.comparison_table(result["test"]) + "\n")
        from tuning.tune import plots

        io.save_figure(plots.learning_curves(log["history"], log["val_history"]), out / "learning_curves.png")
    io.write_json(out / "summary.json", result)
    io.write_manifest(out, "tune", tuner.resolved(), seed=tuner.mc.sampling.seed)
    return result
