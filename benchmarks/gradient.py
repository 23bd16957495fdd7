"""The gradient section and the levers of `python -m benchmarks`.

gradient: on the tuning config (`settings.tune_tables`), one forward evaluation of the tuning cost
against one value-and-gradient, reverse and forward mode (`tuning.tune.objective`), timed in the
same rounds, with compile time and XLA's peak memory.

levers: static settings of the rollout against their defaults, each in the same rounds: the scan's
unroll and the fusion boundaries (forward), the fusion boundaries and jax.checkpoint on each step
(reverse-mode gradient).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import batch as _batch
from benchmarks.settings import BenchSettings, sim_settings, tune_tables
from tuning.timing import aot, compiled_call, interleaved, load_average


def gradient_tuner(bs: BenchSettings):
    """(tuner, theta, indices): the tuner of the tuning config on `grad_batch` scenarios over
    `grad_T`, float32, its starting parameters and its first minibatch."""
    from tuning.tune.tuner import Tuner

    tuner = Tuner.from_dict(tune_tables(bs))
    return tuner, tuner.theta0(), jnp.asarray(tuner.train_indices(0))


def entries(obj) -> dict:
    """The jitted entry points of the tuning objective `obj` (static), as functions of
    (theta, problem, indices): the cost, and its value-and-gradient in reverse and forward mode."""
    from tuning.tune import objective

    return {
        "forward_cost": jax.jit(lambda t, p, i: objective.loss(obj, t, p, i, None)[0]),
        "reverse_value_and_grad": jax.jit(lambda t, p, i: objective.value_and_grad(obj, t, p, i, None)),
        "forward_mode_value_and_grad": jax.jit(lambda t, p, i: objective.value_and_grad_forward(obj, t, p, i, None)),
    }


def gradient(bs: BenchSettings) -> dict:
    """One forward evaluation of the tuning cost against one value-and-gradient, reverse and forward
    mode, on a batch of `grad_batch` scenarios of the tuning config over `grad_T`, float32."""
    tuner, theta, idx = gradient_tuner(bs)
    args = (theta, tuner.problem, idx)
    rows, calls = {}, {}
    for name, fn in entries(tuner.objective).items():
        rows[name], calls[name], out = compiled_call(fn, args)
        rows[name]["value"] = float(out if name == "forward_cost" else out[0])
        if name != "forward_cost":
            rows[name]["grad_finite"] = bool(np.all(np.isfinite(np.asarray(out[2]))))
    best = interleaved(calls, bs.repeats)  # the three in turn, so that the ratios see the same load
    for name in rows:
        rows[name].update(run_s=best[name], load=load_average())
    base = rows["forward_cost"]["run_s"]
    for r in rows.values():
        r["ratio_to_forward"] = r["run_s"] / base
    return dict(
        batch=bs.grad_batch,
        T=bs.grad_T,
        dt=bs.dt,
        dtype="float32",
        parameters=int(theta.size),
        devices=1 if tuner.objective.mesh is None else tuner.objective.mesh.size,  # the tuner's split
        memory="XLA compiled memory_analysis: argument + output + temp bytes of the program",
        results=rows,
    )


# --------------------------------------------------------------------------------------------------
# levers: static settings measured side by side
# --------------------------------------------------------------------------------------------------


def forward_lever(bs: BenchSettings, batch: dict, key: str, values: tuple) -> list:
    """The forward rollout (float32, continuous) of `batch` at each value of the SimSettings field
    `key`, in the same rounds; speedup against values[0]."""
    args = _batch.jax_inputs(batch, "float32")
    n, steps = _batch.size(batch), round(bs.T / bs.dt)
    fns, compile_s = {}, {}
    for v in values:
        compiled, compile_s[v] = aot(
            _batch.batched_simulate(sim_settings(bs, "float32", "continuous", **{key: v})), *args
        )
        jax.block_until_ready(compiled(*args))
        fns[v] = lambda c=compiled: jax.block_until_ready(c(*args))
    best = interleaved(fns, bs.repeats)
    return [
        {
            key: v,
            "n": n,
            "run_s": best[v],
            "compile_s": compile_s[v],
            "sample_steps_per_s": n * steps / best[v],
            "speedup": best[values[0]] / best[v],
        }
        for v in values
    ]


def reverse_lever(bs: BenchSettings, key: str, values: tuple) -> list:
    """The reverse-mode value-and-gradient of the tuning cost at each value of the SimSettings
    field `key` (the tuner's settings otherwise: jax.checkpoint on), in the same rounds."""
    tuner, theta, idx = gradient_tuner(bs)
    args = (theta, tuner.problem, idx)
    fns, rows = {}, {}
    for v in values:
        variant = dataclasses.replace(tuner, sim=dataclasses.replace(tuner.objective.settings, **{key: v}))
        row, fns[v], _ = compiled_call(entries(variant.objective)["reverse_value_and_grad"], args)
        rows[v] = {key: v, **row}
    best = interleaved(fns, bs.repeats)
    return [rows[v] | dict(run_s=best[v], batch=bs.grad_batch, T=bs.grad_T) for v in rows]


def levers(bs: BenchSettings, batch: dict) -> dict:
    """The static levers of the rollout, each against its default in the same rounds
    (`interleaved`): the scan's `unroll` (forward, float32, continuous, N = baseline_n), the fusion
    boundaries (forward, and the reverse-mode gradient), and `jax.checkpoint` on each step for the
    reverse-mode gradient (time and XLA's peak memory)."""
    return dict(
        unroll=forward_lever(bs, batch, "unroll", (1, 2, 4)),
        fusion_boundaries_forward=forward_lever(bs, batch, "fusion_boundaries", (True, False)),
        checkpoint=reverse_lever(bs, "checkpoint", (True, False)),
        fusion_boundaries_reverse=reverse_lever(bs, "fusion_boundaries", (True, False)),
        load=load_average(),
    )
