"""The compile section of `python -m benchmarks`: the compile time of every entry point, and the
recompile check (the compiled rollout called again with other gains, disturbances and initial
states, XLA compilations counted before and after from `jax.monitoring`'s events)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import omnijax
from benchmarks import batch as _batch
from benchmarks.settings import BenchSettings, sim_settings
from tuning.timing import CompileCounter, aot


def _perturbed(args, dtype):
    """Three variants of (controller, scenario, reference, bounds): other gains, other disturbance,
    other initial states; same shapes and dtypes."""
    controller, scenario, reference, bounds = args
    g = controller.gains
    gains = g._replace(ka=(g.ka * 1.1).astype(dtype), kb=(g.kb * 0.9).astype(dtype), eps=(g.eps + 0.5).astype(dtype))
    dist = scenario.disturbance._replace(amp=(scenario.disturbance.amp * 0.5).astype(dtype))
    init = scenario.initial._replace(pose=(scenario.initial.pose + 0.01).astype(dtype))
    return {
        "gains": (controller._replace(gains=gains), scenario, reference, bounds),
        "disturbance": (controller, scenario._replace(disturbance=dist), reference, bounds),
        "initial_state": (controller, scenario._replace(initial=init), reference, bounds),
    }


def _counted(counter: CompileCounter, calls) -> dict:
    """XLA compilations while running calls()."""
    c0 = counter.count
    calls()
    return dict(compilations=counter.count - c0)


def _batched(bs: BenchSettings, batch: dict, counter: CompileCounter) -> dict:
    """The batched rollout (float32, continuous) compiled once, then called with each `_perturbed` variant."""
    dtype = "float32"
    fn = _batch.batched_simulate(sim_settings(bs, dtype, "continuous"))
    args = _batch.jax_inputs(batch, dtype)
    jax.block_until_ready(fn(*args))

    variants = list(_perturbed(args, np.dtype(dtype)).values())  # made first: their own ops compile

    def calls():
        for a in variants:
            jax.block_until_ready(fn(*a))

    return _counted(counter, calls)


def _public(bs: BenchSettings, counter: CompileCounter) -> dict:
    """The public entry point, one scenario, Python numbers changed as a user would change them."""
    s = dataclasses.replace(sim_settings(bs, "float32", "continuous"), T=min(bs.T, 1.0))
    jax.block_until_ready(omnijax.simulate(settings=s, save_trajectory=False))
    variants: list[dict[str, Any]] = [
        {
            "controller": omnijax.Controller(
                gains=omnijax.Gains(ka=(1.7, 1.6, 1.5), kb=(2.5, 2.0, 2.2), eps=2.0, gamma_d=3.0)
            )
        },
        {"scenario": omnijax.Scenario(disturbance=omnijax.Disturbance(amp=(0.1, 0.0, 0.2), freq=(0.5, 0.3, 0.1)))},
        {
            "scenario": omnijax.Scenario(
                initial=omnijax.InitialState(pose=(-0.4, 0.1, 0.2), twist=(0.1, 0.0, 0.0), d_hat=0.1)
            )
        },
    ]

    def calls():
        for kw in variants:
            jax.block_until_ready(omnijax.simulate(settings=s, save_trajectory=False, **kw))

    return _counted(counter, calls)


def recompiles(bs: BenchSettings, batch: dict) -> dict:
    """Call the batched rollout and the public `simulate` again with changed gains, disturbances and
    initial states; count XLA compilations (jax.monitoring) around the calls."""
    counter = CompileCounter()
    out: dict[str, Any] = dict(batched=_batched(bs, batch, counter), simulate=_public(bs, counter))
    out["changed"] = ["gains (ka, kb, eps, gamma_d)", "disturbance (amp, freq)", "initial state (pose, twist, d_hat)"]
    out["method"] = f"jax.monitoring event {CompileCounter.EVENT} counted"
    out["total_recompiles"] = out["batched"]["compilations"] + out["simulate"]["compilations"]
    return out


def compile_times(bs: BenchSettings, forward: list, grad: dict | None, mc: list | None) -> dict:
    """Compile time per entry point [s], from the sections that compiled them (one new compile for
    `omnijax simulate`, a single scenario with its trajectory)."""
    args = tuple(
        omnijax.as_arrays(x, jnp.float64)
        for x in (omnijax.Controller(), omnijax.Scenario(), omnijax.FigureEight(), omnijax.StateBounds())
    )
    simulate = jax.jit(omnijax.simulate, static_argnames=("settings", "save_trajectory", "running_cost"))
    _, simulate_s = aot(simulate, *args, settings=omnijax.SimSettings(T=bs.T, dt=bs.dt), save_trajectory=True)
    out = {"simulate (one scenario, trajectory, float64)": simulate_s}
    for r in forward:
        if r["devices"] == 1:
            out[f"batched forward {r['dtype']} {r['mode']} N={r['n']}"] = r["compile_s"]
    for name, r in (grad or {"results": {}})["results"].items():
        out[f"tuning {name}"] = r["compile_s"]
    if mc:
        out[f"omnijax mc chunk ({mc[0]['dtype']} {mc[0]['mode']}, {mc[0]['chunk']} samples)"] = mc[0]["chunk_compile_s"]
    return out
