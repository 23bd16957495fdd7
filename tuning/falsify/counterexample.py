"""Counterexample-guided tuning: falsify -> tune -> falsify.

Each round searches the scenario set for the worst scenario of the current gains (the gradient
search of `tuning.falsify.search`), adds it to the tuner's fixed scenarios (`Tuner.fixed`: every
minibatch is averaged with them) and tunes from the current gains.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from omnijax.schema import Integer
from tuning import io, lock
from tuning.falsify.objective import FalsifySettings
from tuning.falsify.outputs import jsonable_best
from tuning.falsify.search import Falsifier
from tuning.tune.objective import Fixed
from tuning.tune.params import gain_columns, read_gains_toml
from tuning.tune.tuner import Tuner

__all__ = ["command_rounds", "counterexample_tuning", "with_counterexamples"]


def with_counterexamples(tuner: Tuner, counterexamples, pwc_interval: float) -> Tuner:
    """The tuner with fixed scenarios ((x (dim,), pwc (3, M), noise_seed), ...) averaged into every
    minibatch (`tuning.tune.objective.Fixed`; needs risk = "mean")."""
    dt = tuner.dtype
    fixed = Fixed(
        x=jnp.asarray(np.stack([np.asarray(c[0], float) for c in counterexamples]), dt),
        pwc=jnp.asarray(np.stack([np.asarray(c[1], float) for c in counterexamples]), dt),
        noise_seed=jnp.asarray([c[2] for c in counterexamples], jnp.int32),
        pwc_interval=jnp.asarray(pwc_interval, dt),
    )
    return dataclasses.replace(tuner, fixed=fixed)


def counterexample_tuning(tuner: Tuner, settings: FalsifySettings, rounds: int, out, progress=False) -> dict:
    """falsify -> tune -> falsify, `rounds` times: each round adds the worst scenario found (by the
    gradient search) to the tuner's training set and tunes from the current gains.

    tuner: a `tuning.tune.Tuner` (its [tune] settings, cost and scenario set; risk = "mean");
    writes each round's tuning outputs to out/round_<k>. Returns the worst-case margin found before
    and after, per round, with the gains.
    """
    Integer(lo=1)("--tune-rounds", rounds)
    out = Path(out)
    f = Falsifier(tuner.mc, settings)
    gains = tuner.mc.cfg.controller.gains
    history, found = [], []
    for k in range(rounds + 1):
        controller = tuner.mc.cfg.controller._replace(gains=gains)
        best = f.gradient_search(progress=progress, controller=controller)["best"]
        history.append(
            {"round": k, "gains": gain_columns(gains), "worst_margin": best["margin"], "worst": jsonable_best(f, best)}
        )
        if k == rounds:
            break
        found.append((best["x"], best["pwc"], best["noise_seed"]))
        t = with_counterexamples(
            dataclasses.replace(tuner, mc=tuner.mc.with_controller(controller)), found, f.pwc_interval
        )
        t.run(out / f"round_{k}", progress=progress, evaluate_test=False)
        gains = read_gains_toml(out / f"round_{k}" / "gains.toml")
    return {
        "rounds": history,
        "worst_margin_before": history[0]["worst_margin"],
        "worst_margin_after": history[-1]["worst_margin"],
        "counterexamples": len(found),
    }


def command_rounds(config, out, rounds: int, settings: FalsifySettings, progress: bool, command: str) -> int:
    """`omnijax falsify --tune-rounds R` and `omnijax tune --counterexample-rounds R`: the rounds of
    `counterexample_tuning` on a tuning config, written to `out` with a manifest, and printed."""
    Integer(lo=1)(command.split()[-1], rounds)  # the option as the user typed it, before any work
    tuner = Tuner.load(config)
    out = Path(out)
    with lock.held(out):
        r = counterexample_tuning(tuner, settings, rounds, out, progress)
        io.write_json(out / "tune_rounds.json", r)
        resolved = tuner.resolved()
        resolved["falsify"] = dataclasses.asdict(settings)
        io.write_manifest(out, command, resolved, seed=settings.seed)
    for h in r["rounds"]:
        print(f"round {h['round']}: worst-case margin found {h['worst_margin']:.5g} with gains {h['gains']}")
    print(
        f"worst-case margin {r['worst_margin_before']:.5g} before, {r['worst_margin_after']:.5g} after "
        f"{rounds} round(s) of tuning with counterexamples; wrote {out}/tune_rounds.json, round_*/"
    )
    return 0
