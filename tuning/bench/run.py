"""`omnijax bench`: what a batch of rollouts, a gradient and a Monte Carlo run cost on this machine,
against the tools a user would otherwise reach for, in one run.

    omnijax bench [--out runs/bench] [--quick] [--sizes 1 256 4096] [--T 45] [--repeats 3]

Sections of the result (`run`; also `bench.json` and `table.md` in --out, with `manifest.json`):

  forward    `jit(vmap(simulate))`, summary only, sample-steps/s = N * n_steps / run time, for every
             dtype x mode x N, on one JAX device; compilation timed apart (AOT lower + compile);
             a first run, then the best of `repeats` runs (when a run takes over `LONG_RUN_S`, the
             first run alone: the N = 65536 rows); the N = baseline_n batch sharded over every
             JAX device as an extra row.
  baselines  on the same scenarios (`tuning.bench_numpy`): the same RK4 loop hand-vectorised in
             NumPy over the batch (float32 and float64, at N = baseline_n); scipy's `solve_ivp`
             and python-control's `input_output_response`, one scenario at a time (a few
             scenarios timed, the per-scenario cost extrapolated to sample-steps/s at the same dt);
             each with its accuracy: the max abs final-state error against a float64 DOP853
             solution (rtol 1e-10, atol 1e-12) of the same scenarios. The NumPy loop and the
             multi-device row are timed in the same rounds as the omnijax row they are compared
             with (`interleaved`); the goals use those ratios.
  gradient   on the tuning config: one forward evaluation of the tuning cost, one reverse-mode
             value-and-gradient (`jax.checkpoint` on each step) and one forward-mode one, timed in
             the same rounds; run and compile time, and peak memory as XLA's compiled memory
             analysis reports it (arguments + outputs + temporaries of the program).
  compile    compile time of every entry point, and the recompile check: the compiled rollout is
             called again with other gains, disturbances and initial states, and the number of
             XLA compilations (`jax.monitoring`'s backend-compile events) and the size of the jit
             cache (`_cache_size()`) are counted before and after.
  scaling    run time against N (the forward rows) and against T (a few horizons at N =
             scaling_n): the log-log slope, 1 for linear.
  levers     static settings against their defaults, run in turn in the same rounds: the scan's
             unroll (forward), XLA fusion boundaries (`SimSettings.fusion_boundaries`, forward
             and reverse-mode gradient), jax.checkpoint on each step (reverse-mode gradient).
  mc         `omnijax mc` end to end (`tuning.montecarlo.run`, no plots) on the Monte Carlo config
             at a few N, and the time 10^6 scenarios would take at the largest N's throughput.
  goals      each goal of the benchmark issue against the measurement.

Absolute timings on a shared CPU are disturbed by other processes: ratios are measured side by side
in this one process and the load average is recorded with every section.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import os
import platform
import resource
import shutil
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import omnijax
from omnijax import rollout as _rollout
from tuning.bench import numpy_baseline as _bn

CONFIGS = Path(__file__).resolve().parents[1] / "experiments" / "configs"
LONG_RUN_S = 20.0  # a timed run longer than this is not repeated (the 65536 x 45 s rows)
REFERENCE = dict(method="DOP853", rtol=1e-10, atol=1e-12)  # the accuracy reference
IVP_SETTINGS = (  # solve_ivp rows: scipy's default tolerances, and tolerances near RK4's accuracy
    dict(method="RK45", rtol=1e-3, atol=1e-6),
    dict(method="RK45", rtol=1e-6, atol=1e-9),
)
MC_EXTRAPOLATE_TO = 1_000_000


@dataclasses.dataclass(frozen=True)
class BenchSettings:
    """What `run` measures. Sizes are numbers of scenarios; T, grad_T horizons [s]; dt [s]."""

    sizes: tuple = (1, 256, 4096, 65536)
    T: float = 45.0
    dt: float = 0.01
    dtypes: tuple = ("float32", "float64")
    modes: tuple = ("continuous", "sampled")
    control_period: float = 0.02  # the sampled mode's controller period [s] (50 Hz)
    repeats: int = 3
    baseline_n: int = 4096  # N of the NumPy baseline and of the 1-vs-all-devices rows
    ivp_scenarios: int = 4  # scenarios solved one at a time by solve_ivp / python-control
    grad_batch: int = 256
    grad_T: float = 45.0
    scaling_n: int = 1024
    scaling_T: tuple = (0.25, 0.5, 1.0)  # fractions of T
    mc_sizes: tuple = (10_000,)
    mc_chunk: int = 4096
    mc_config: str = str(CONFIGS / "mc_paper.toml")
    tune_config: str = str(CONFIGS / "tune_paper.toml")
    seed: int = 0
    sections: tuple = ("forward", "baselines", "gradient", "recompiles", "scaling", "levers", "mc")

    @classmethod
    def quick(cls, **overrides) -> "BenchSettings":
        """Tiny sizes and a short horizon: every section runs, in about a minute."""
        q = dict(sizes=(8, 64), T=0.5, repeats=2, baseline_n=64, ivp_scenarios=2, grad_batch=8, grad_T=0.5,
                 scaling_n=16, mc_sizes=(64,), mc_chunk=64)
        q.update(overrides)
        return cls(**q)


# --------------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------------


def best_of(fn, repeats: int, long_s: float = LONG_RUN_S) -> dict:
    """Time fn() up to `repeats` times (once more only while the runs so far took < long_s each),
    with the garbage collector off. Returns dict(result, best_s, times_s, cpu_per_wall): the last
    result, the best wall time, every wall time, and CPU seconds / wall seconds of the best run
    (how many cores the process kept busy)."""
    times, load, out = [], 0.0, None
    gc.collect()
    gc.disable()
    try:
        while len(times) < repeats and (not times or max(times) < long_s):
            r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
            out = fn()
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_SELF)
            cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            if not times or wall < min(times):
                load = cpu / wall
            times.append(wall)
    finally:
        gc.enable()
    return dict(result=out, best_s=min(times), times_s=times, cpu_per_wall=load)


def aot(fn, *args):
    """(compiled, seconds): `fn` traced, lowered and compiled ahead of time for `args`."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def peak_bytes(compiled) -> int | None:
    """Arguments + outputs + temporaries of a compiled program (XLA's memory analysis)."""
    mem = compiled.memory_analysis()
    if mem is None:
        return None
    return int(mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes)


class CompileCounter:
    """Counts XLA backend compilations, from `jax.monitoring`'s duration events.

    jax has no public way to remove a listener, so one listener is registered per process and
    every counter reads its running total.
    """

    EVENT = "/jax/core/compile/backend_compile_duration"
    _total = [0]
    _registered = [False]

    def __init__(self):
        if not self._registered[0]:
            total = self._total

            def listener(event, duration, **kwargs):
                if event == self.EVENT:
                    total[0] += 1

            jax.monitoring.register_event_duration_secs_listener(listener)
            self._registered[0] = True

    @property
    def count(self) -> int:
        return self._total[0]


def machine() -> dict:
    """CPU model, cores, versions and devices, for the table's caption."""
    import jaxlib

    cpu_model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(
        cpu_model=cpu_model or platform.processor() or platform.machine(),
        cpu_count=os.cpu_count(),
        platform=platform.platform(),
        jax_devices=[str(d) for d in jax.devices()],
        python=platform.python_version(),
        numpy=np.__version__,
        jax=jax.__version__,
        jaxlib=jaxlib.__version__,
        omnijax=omnijax.__version__,
        gpu_measured=any(d.platform == "gpu" for d in jax.devices()),
    )


def _load() -> list:
    return [round(x, 2) for x in os.getloadavg()]


# --------------------------------------------------------------------------------------------------
# forward rollouts
# --------------------------------------------------------------------------------------------------


def sim_settings(bs: BenchSettings, dtype: str, mode: str, T: float | None = None, **kw) -> omnijax.SimSettings:
    period = bs.control_period if mode == "sampled" else None
    return omnijax.SimSettings(T=bs.T if T is None else T, dt=bs.dt, dtype=dtype, mode=mode,
                               control_period=period, **kw)


def _shard_batch(args, devices):
    """Put (controller, scenario, reference, bounds) on `devices`: the scenario's batched leaves
    split along the sample axis, everything else replicated."""
    mesh = Mesh(np.array(devices), ("samples",))
    split, repl = NamedSharding(mesh, PartitionSpec("samples")), NamedSharding(mesh, PartitionSpec())
    controller, scenario, reference, bounds = args
    scenario = jtu.tree_map(
        lambda ax, x: jax.device_put(x, repl if ax is None else split),
        _bn.SCENARIO_AXES, scenario, is_leaf=lambda a: a is None,
    )
    return (jax.device_put(controller, repl), scenario, jax.device_put(reference, repl), jax.device_put(bounds, repl))


def forward_row(bs: BenchSettings, batch: dict, dtype: str, mode: str, devices, T: float | None = None, **kw) -> dict:
    """One forward measurement: compile, a warm-up call, then `best_of`."""
    settings = sim_settings(bs, dtype, mode, T, **kw)
    args = _shard_batch(_bn.jax_inputs(batch, dtype), devices)
    compiled, compile_s = aot(_bn.batched_simulate(settings), *args)
    call = lambda: jax.block_until_ready(compiled(*args))  # noqa: E731
    t = best_of(call, 1)  # the first execution (allocations): reported alone if it ran over LONG_RUN_S
    if t["best_s"] < LONG_RUN_S:
        t = best_of(call, bs.repeats)
    n = len(batch["pose"])
    _, summary = t["result"]
    return dict(
        implementation="omnijax", dtype=dtype, mode=mode, n=n, T=settings.T, n_steps=settings.n_steps,
        devices=len(devices), compile_s=compile_s, run_s=t["best_s"], times_s=t["times_s"],
        cpu_per_wall=t["cpu_per_wall"], sample_steps_per_s=n * settings.n_steps / t["best_s"],
        violated=int(np.sum(np.asarray(summary.violated))), load=_load(), **{k: v for k, v in kw.items()},
        summary=summary, call=call,
    )


def forward_final_states(bs: BenchSettings, batch: dict, dtype: str) -> np.ndarray:
    """Final states (7, k) of the first k scenarios of `batch`, continuous mode, via a trajectory."""
    settings = sim_settings(bs, dtype, "continuous")
    traj, _ = _bn.batched_simulate(settings, save_trajectory=True)(*_bn.jax_inputs(batch, dtype))
    return _bn.final_state(traj)


# --------------------------------------------------------------------------------------------------
# baselines
# --------------------------------------------------------------------------------------------------


def numpy_row(bs: BenchSettings, batch: dict, dtype: str, jax_row: dict) -> dict:
    """The hand-vectorised NumPy RK4 loop on `batch`, timed in the same rounds as omnijax's
    rollout of the same batch in the same dtype (`interleaved`, so that both see the same load),
    and its max abs differences from omnijax's summary."""
    n_steps = int(round(bs.T / bs.dt))
    _bn.numpy_rollout(batch, np.dtype(dtype), min(n_steps, 10), bs.dt)  # warm-up: allocator, imports
    out = {}

    def numpy_call():
        out["result"] = _bn.numpy_rollout(batch, np.dtype(dtype), n_steps, bs.dt)

    best = interleaved({"omnijax": jax_row["call"], "numpy": numpy_call}, bs.repeats)
    r, s = out["result"], jax_row["summary"]
    f64 = lambda a: np.asarray(a, np.float64)  # noqa: E731
    diff = dict(
        final_error=float(np.max(np.abs(f64(r["final_error"].T) - f64(s.final_error)))),
        min_margin=float(max(np.max(np.abs(f64(r["min_margin_z1"].T) - f64(s.min_margin.z1))),
                             np.max(np.abs(f64(r["min_margin_z2"].T) - f64(s.min_margin.z2))))),
        rms_error=float(np.max(np.abs(f64(r["rms_error"].T) - f64(s.rms_error)))),
    )
    n = len(batch["pose"])
    return dict(
        implementation="numpy (hand-vectorised RK4)", dtype=dtype, mode="continuous", n=n, T=bs.T,
        n_steps=n_steps, devices=1, run_s=best["numpy"], sample_steps_per_s=n * n_steps / best["numpy"],
        omnijax_run_s_same_rounds=best["omnijax"], omnijax_speedup_same_rounds=best["numpy"] / best["omnijax"],
        rounds=bs.repeats, max_abs_diff_vs_omnijax=diff, load=_load(), final_state=r["final_state"],
    )


def per_scenario_row(name: str, solved: dict, bs: BenchSettings, settings: dict) -> dict:
    """A one-scenario-at-a-time row: the mean seconds per scenario, extrapolated to sample-steps/s
    at the grid's dt (n_steps / seconds per scenario)."""
    n_steps = int(round(bs.T / bs.dt))
    per = float(np.mean(solved["seconds"]))
    row = dict(
        implementation=name, dtype="float64", mode="continuous", n=len(solved["seconds"]), T=bs.T,
        n_steps=n_steps, devices=1, seconds_per_scenario=per, times_s=[float(x) for x in solved["seconds"]],
        sample_steps_per_s=n_steps / per, extrapolated=True, load=_load(), **settings,
    )
    if "nfev" in solved:
        row["mean_rhs_evaluations"] = float(np.mean(solved["nfev"]))
    return row


def baselines(bs: BenchSettings, batch: dict, forward: list, progress) -> tuple[list, dict]:
    """Every baseline row, and the float64 DOP853 reference of the first `ivp_scenarios` scenarios.

    Accuracy of each row (`final_state_error`): the max abs difference of the final state (all 7
    components) from the reference, over the first `ivp_scenarios` scenarios of the batch.
    """
    k = bs.ivp_scenarios
    idx = range(k)
    ref = _bn.solve_ivp_final(batch, idx, bs.T, **REFERENCE)
    progress("reference")
    rows = [per_scenario_row("solve_ivp DOP853 (the accuracy reference)", ref, bs, REFERENCE)]
    err = lambda fs: float(np.max(np.abs(np.asarray(fs, np.float64)[:, :k] - ref["final_state"])))  # noqa: E731
    first = _bn.sub_batch(batch, slice(0, k))
    for dtype in bs.dtypes:
        row = next(r for r in forward if r["dtype"] == dtype and r["mode"] == "continuous"
                   and r["n"] == len(batch["pose"]) and r["devices"] == 1)
        row["final_state_error"] = err(forward_final_states(bs, first, dtype))
        npy = numpy_row(bs, batch, dtype, row)
        npy["final_state_error"] = err(npy.pop("final_state"))
        rows.append(npy)
        progress(f"numpy {dtype}")
    for s in IVP_SETTINGS:
        solved = _bn.solve_ivp_final(batch, idx, bs.T, **s)
        rows.append(per_scenario_row(f"solve_ivp {s['method']}", solved, bs, s) | {"final_state_error": err(solved["final_state"])})
        progress(f"solve_ivp {s['rtol']:g}")
    tol = IVP_SETTINGS[-1]
    solved = _bn.control_final(batch, idx, bs.T, tol["rtol"], tol["atol"])
    if solved is None:
        rows.append(dict(implementation="python-control input_output_response", skipped=True,
                         note="python-control is not installed (pip install 'omnijax[bench]')"))
    else:
        import control

        row = per_scenario_row("python-control input_output_response", solved, bs,
                               dict(method="RK45", rtol=tol["rtol"], atol=tol["atol"]))
        rows.append(row | {"final_state_error": err(solved["final_state"]), "control_version": control.__version__})
    progress("python-control")
    return rows, ref


# --------------------------------------------------------------------------------------------------
# gradient
# --------------------------------------------------------------------------------------------------


def _gradient_tuner(bs: BenchSettings):
    """The tuner of the tuning config on `grad_batch` scenarios over `grad_T`, float32, with its
    starting parameters and first minibatch: what the gradient measurements evaluate."""
    from omnijax import config as _config
    from tuning import tune

    d = _config.read_toml(bs.tune_config)
    d["sim"].update(T=bs.grad_T, dt=bs.dt, dtype="float32")
    d["tune"]["batch"] = bs.grad_batch
    tuner = tune.Tuner.from_dict(d)
    theta = jnp.asarray(tuner.param.from_gains(tuner.mc.cfg.controller.gains), tuner.dtype)
    return tuner, theta, jnp.asarray(tuner.train_indices(0))


def gradient(bs: BenchSettings) -> dict:
    """One forward evaluation of the tuning cost against one value-and-gradient, reverse and forward
    mode, on a batch of `grad_batch` scenarios of the tuning config over `grad_T`, float32."""
    tuner, theta, idx = _gradient_tuner(bs)
    entries = {
        "forward_cost": jax.jit(lambda t, i: tuner._loss_and_aux(t, i)[0]),
        "reverse_value_and_grad": jax.jit(tuner._reverse),
        "forward_mode_value_and_grad": jax.jit(tuner._forward),
    }
    rows, calls = {}, {}
    for name, fn in entries.items():
        compiled, compile_s = aot(fn, theta, idx)
        out = jax.block_until_ready(compiled(theta, idx))
        calls[name] = lambda c=compiled: jax.block_until_ready(c(theta, idx))
        value = out if name == "forward_cost" else out[0]
        rows[name] = dict(compile_s=compile_s, peak_bytes=peak_bytes(compiled), value=float(value))
        if name != "forward_cost":
            rows[name]["grad_finite"] = bool(np.all(np.isfinite(np.asarray(out[2]))))
    best = interleaved(calls, bs.repeats)  # the three in turn, so that the ratios see the same load
    for name in rows:
        rows[name].update(run_s=best[name], load=_load())
    base = rows["forward_cost"]["run_s"]
    for r in rows.values():
        r["ratio_to_forward"] = r["run_s"] / base
    return dict(batch=bs.grad_batch, T=bs.grad_T, dt=bs.dt, dtype="float32", parameters=int(theta.size),
                memory="XLA compiled memory_analysis: argument + output + temp bytes of the program",
                results=rows)


# --------------------------------------------------------------------------------------------------
# compile times and recompiles
# --------------------------------------------------------------------------------------------------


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


def recompiles(bs: BenchSettings, batch: dict) -> dict:
    """Call the batched rollout and the public `simulate` again with changed gains, disturbances and
    initial states; count XLA compilations (jax.monitoring) and jit cache entries around the calls."""
    counter = CompileCounter()
    dtype = "float32"
    settings = sim_settings(bs, dtype, "continuous")
    fn = _bn.batched_simulate(settings)
    args = _bn.jax_inputs(batch, dtype)
    jax.block_until_ready(fn(*args))
    out = {}
    c0, k0 = counter.count, fn._cache_size()
    for name, a in _perturbed(args, np.dtype(dtype)).items():
        jax.block_until_ready(fn(*a))
    out["batched"] = dict(compilations=counter.count - c0, cache_entries_added=fn._cache_size() - k0)

    # The public entry point, one scenario, Python numbers changed as a user would change them.
    s = dataclasses.replace(settings, T=min(bs.T, 1.0))
    jax.block_until_ready(omnijax.simulate(settings=s, save_trajectory=False))
    c0, k0 = counter.count, _rollout._simulate._cache_size()
    variants = [
        omnijax.Controller(gains=omnijax.Gains(ka=(1.7, 1.6, 1.5), kb=(2.5, 2.0, 2.2), eps=2.0, gamma_d=3.0)),
        omnijax.Scenario(disturbance=omnijax.Disturbance(amp=(0.1, 0.0, 0.2), freq=(0.5, 0.3, 0.1))),
        omnijax.Scenario(initial=omnijax.InitialState(pose=(-0.4, 0.1, 0.2), twist=(0.1, 0.0, 0.0), d_hat=0.1)),
    ]
    for v in variants:
        kw = {"controller": v} if isinstance(v, omnijax.Controller) else {"scenario": v}
        jax.block_until_ready(omnijax.simulate(settings=s, save_trajectory=False, **kw))
    out["simulate"] = dict(compilations=counter.count - c0, cache_entries_added=_rollout._simulate._cache_size() - k0)
    out["changed"] = ["gains (ka, kb, eps, gamma_d)", "disturbance (amp, freq)", "initial state (pose, twist, d_hat)"]
    out["method"] = f"jax.monitoring event {CompileCounter.EVENT} counted, and jit _cache_size()"
    out["total_recompiles"] = out["batched"]["compilations"] + out["simulate"]["compilations"]
    return out


def compile_times(bs: BenchSettings, forward: list, grad: dict, mc: list) -> dict:
    """Compile time per entry point [s], from the sections that compiled them (one new compile for
    `omnijax simulate`, a single scenario with its trajectory)."""
    args = tuple(_rollout._as_arrays(x, jnp.float64) for x in (omnijax.Controller(), omnijax.Scenario(),
                                                               omnijax.FigureEight(), omnijax.StateBounds()))
    _, simulate_s = aot(_rollout._simulate, *args, omnijax.SimSettings(T=bs.T, dt=bs.dt), True, None)
    out = {"simulate (one scenario, trajectory, float64)": simulate_s}
    for r in forward:
        key = f"batched forward {r['dtype']} {r['mode']} N={r['n']}"
        if r["devices"] == 1:
            out[key] = r["compile_s"]
    for name, r in (grad or {"results": {}})["results"].items():
        out[f"tuning {name}"] = r["compile_s"]
    if mc:
        out[f"omnijax mc chunk ({mc[0]['dtype']} {mc[0]['mode']}, {mc[0]['chunk']} samples)"] = mc[0]["chunk_compile_s"]
    return out


# --------------------------------------------------------------------------------------------------
# scaling
# --------------------------------------------------------------------------------------------------


def loglog_slope(x, y) -> float | None:
    """Least-squares slope of log y against log x (1 for linear growth); None with < 2 points."""
    x, y = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    if len(x) < 2:
        return None
    return float(np.polyfit(x, y, 1)[0])


def scaling(bs: BenchSettings, forward: list, batch: dict, devices) -> dict:
    """Run time against N (float32, continuous, one device, from the forward rows; N >= 256 when
    there are two such sizes, below that fixed costs dominate) and against T (at N = scaling_n)."""
    rows = sorted((r for r in forward if r["dtype"] == "float32" and r["mode"] == "continuous" and r["devices"] == 1),
                  key=lambda r: r["n"])
    big = [r for r in rows if r["n"] >= 256]
    fit = big if len(big) >= 2 else rows
    vs_n = dict(n=[r["n"] for r in rows], run_s=[r["run_s"] for r in rows],
                slope=loglog_slope([r["n"] for r in fit], [r["run_s"] for r in fit]), fitted_n=[r["n"] for r in fit])
    sub = _bn.sub_batch(batch, slice(0, bs.scaling_n))
    t_rows = []
    for f in bs.scaling_T:
        T = max(1, round(bs.T * f / bs.dt)) * bs.dt
        r = forward_row(bs, sub, "float32", "continuous", devices, T=T)
        t_rows.append(dict(T=T, run_s=r["run_s"], compile_s=r["compile_s"]))
    vs_t = dict(n=bs.scaling_n, T=[r["T"] for r in t_rows], run_s=[r["run_s"] for r in t_rows],
                slope=loglog_slope([r["T"] for r in t_rows], [r["run_s"] for r in t_rows]))
    return dict(vs_n=vs_n, vs_T=vs_t)


def devices_row(bs: BenchSettings, batch: dict, one_device_row: dict) -> list:
    """float32 continuous at N = baseline_n sharded over every JAX device, if there are several,
    timed in the same rounds as the one-device rollout of the same batch (`interleaved`)."""
    devs = jax.devices()
    if len(devs) < 2 or len(batch["pose"]) % len(devs):
        return []
    row = forward_row(bs, batch, "float32", "continuous", devs)
    best = interleaved({1: one_device_row["call"], len(devs): row["call"]}, bs.repeats)
    row.update(run_same_rounds_s=best[len(devs)], one_device_run_same_rounds_s=best[1],
               speedup_vs_one_device_same_rounds=best[1] / best[len(devs)])
    return [row]


# --------------------------------------------------------------------------------------------------
# levers: static settings measured side by side
# --------------------------------------------------------------------------------------------------


def interleaved(fns: dict, repeats: int) -> dict:
    """Best wall time of each fn() over `repeats` rounds, the fns run in turn within each round, so
    that a change of the machine's load hits every variant alike."""
    best = {k: math.inf for k in fns}
    gc.collect()
    gc.disable()
    try:
        for _ in range(repeats):
            for k, fn in fns.items():
                t0 = time.perf_counter()
                fn()
                best[k] = min(best[k], time.perf_counter() - t0)
    finally:
        gc.enable()
    return best


def levers(bs: BenchSettings, batch: dict) -> dict:
    """The static levers of the rollout, each against its default in the same rounds
    (`interleaved`): the scan's `unroll` (forward, float32, continuous, N = baseline_n), the fusion
    boundaries (forward, and the reverse-mode gradient), and `jax.checkpoint` on each step for the
    reverse-mode gradient (time and XLA's peak memory)."""
    out = {}
    args = _bn.jax_inputs(batch, "float32")
    n = len(batch["pose"])
    steps = int(round(bs.T / bs.dt))

    def forward_rows(key, values):
        fns, compile_s = {}, {}
        for v in values:
            settings = sim_settings(bs, "float32", "continuous", **{key: v})
            compiled, compile_s[v] = aot(_bn.batched_simulate(settings), *args)
            jax.block_until_ready(compiled(*args))
            fns[v] = lambda c=compiled: jax.block_until_ready(c(*args))
        best = interleaved(fns, bs.repeats)
        return [{key: v, "n": n, "run_s": best[v], "compile_s": compile_s[v],
                 "sample_steps_per_s": n * steps / best[v], "speedup": best[values[0]] / best[v]} for v in values]

    out["unroll"] = forward_rows("unroll", (1, 2, 4))
    out["fusion_boundaries_forward"] = forward_rows("fusion_boundaries", (True, False))

    def reverse_rows(key, values):
        tuner, theta, idx = _gradient_tuner(bs)
        fns, rows = {}, {}
        for v in values:
            tuner._settings = dataclasses.replace(tuner._settings, **{key: v})
            tuner._loss_and_aux = tuner._build_loss()
            compiled, c_s = aot(jax.jit(tuner._reverse), theta, idx)
            jax.block_until_ready(compiled(theta, idx))
            fns[v] = lambda c=compiled: jax.block_until_ready(c(theta, idx))
            rows[v] = {key: v, "compile_s": c_s, "peak_bytes": peak_bytes(compiled)}
        best = interleaved(fns, bs.repeats)
        return [rows[v] | dict(run_s=best[v], batch=bs.grad_batch, T=bs.grad_T) for v in rows]

    out["checkpoint"] = reverse_rows("checkpoint", (True, False))
    out["fusion_boundaries_reverse"] = reverse_rows("fusion_boundaries", (True, False))
    out["load"] = _load()
    return out


# --------------------------------------------------------------------------------------------------
# Monte Carlo end to end
# --------------------------------------------------------------------------------------------------


def monte_carlo(bs: BenchSettings) -> list:
    """`omnijax mc` (tuning.montecarlo.run, no plots, no progress bar) at each N of mc_sizes, in a
    temporary folder, on every JAX device; the first N includes compilation."""
    from omnijax import config as _config
    from tuning import montecarlo

    d = _config.read_toml(bs.mc_config)
    d["sim"].update(T=bs.T, dt=bs.dt)
    rows = []
    chunk = min(bs.mc_chunk, max(bs.mc_sizes))
    ev = montecarlo.Evaluator(montecarlo.from_dict(d, n=chunk, chunk_size=chunk))
    idx = jax.device_put(np.arange(ev.padded(chunk), dtype=np.int32), ev.sharding)
    _, chunk_compile_s = aot(ev._summaries, ev.args, idx)
    for n in bs.mc_sizes:
        mc = montecarlo.from_dict(d, n=n, chunk_size=min(bs.mc_chunk, n), trajectories=min(8, n))
        out = Path(tempfile.mkdtemp(prefix="omnijax_bench_mc_"))
        try:
            t0 = time.perf_counter()
            result = montecarlo.run(mc, out, progress=False, plots=False)
            wall = time.perf_counter() - t0
        finally:
            shutil.rmtree(out, ignore_errors=True)
        t, steps = result["timing"], mc.cfg.settings.n_steps
        sps = n * steps / t["evaluate_s"]
        rows.append(dict(
            n=n, T=mc.cfg.settings.T, dt=mc.cfg.settings.dt, dtype=mc.cfg.settings.dtype, mode=mc.cfg.settings.mode,
            devices=len(jax.devices()), wall_s=wall, evaluate_s=t["evaluate_s"], statistics_s=t["statistics_s"],
            sample_steps_per_s=sps, chunk=min(bs.mc_chunk, n), chunk_compile_s=chunk_compile_s, load=_load(),
        ))
    if rows:
        last = rows[-1]
        rows[-1]["extrapolated_1e6_s"] = last["wall_s"] / last["n"] * MC_EXTRAPOLATE_TO
    return rows


# --------------------------------------------------------------------------------------------------
# goals, table
# --------------------------------------------------------------------------------------------------


def goals(result: dict) -> list:
    """Each goal of the benchmark issue: the measured value, the target, met or not (goals whose
    section was not run are left out)."""
    fwd, base = result["forward"], result["baselines"] or []
    n = result["settings"]["baseline_n"]
    jx = next((r for r in fwd if r["dtype"] == "float32" and r["mode"] == "continuous" and r["n"] == n
               and r["devices"] == 1), None)
    npy = next((r for r in base if r.get("implementation", "").startswith("numpy") and r.get("dtype") == "float32"), None)
    ivp = [r for r in base if r.get("implementation", "").startswith("solve_ivp RK45")]
    out = []

    def add(goal, value, target, met, note=""):
        out.append(dict(goal=goal, value=value, target=target, met=bool(met), note=note))

    if jx and npy:
        ratio = npy["omnijax_speedup_same_rounds"]
        add(f"forward float32 N={n} vs hand-vectorised NumPy", ratio, ">= 20", ratio >= 20,
            f"timed in the same {npy['rounds']} rounds, best of each")
    for r in ivp if jx and npy else []:  # omnijax at its time in the NumPy rounds (the latest load)
        ratio = (n * npy["n_steps"] / npy["omnijax_run_s_same_rounds"]) / r["sample_steps_per_s"]
        add(f"forward float32 N={n} vs per-scenario solve_ivp RK45 rtol {r['rtol']:g}", ratio, ">= 1000", ratio >= 1000,
            "solve_ivp per-scenario cost extrapolated from a few scenarios")
    if result["gradient"]:
        g = result["gradient"]["results"]
        best = min(g["reverse_value_and_grad"]["ratio_to_forward"], g["forward_mode_value_and_grad"]["ratio_to_forward"])
        add("one value-and-gradient / one forward (best mode)", best, "<= 3", best <= 3)
        mem = g["reverse_value_and_grad"]["peak_bytes"]
        if mem is not None:
            b, T = result["gradient"]["batch"], result["gradient"]["T"]
            add(f"peak memory of a {b} x {T:g} s reverse-mode gradient [bytes]", mem, "< 1e9", mem < 1e9)
    if result["mc"]:
        ex = result["mc"][-1]["extrapolated_1e6_s"]
        add(f"10^6 scenarios with omnijax mc [s], extrapolated from N={result['mc'][-1]['n']}", ex, "< 300", ex < 300,
            "wall time per scenario of the largest N times 10^6")
    worst = max(result["compile_s"].values())
    add("compile time of any entry point [s]", worst, "< 10", worst < 10)
    if result["recompiles"]:
        rc = result["recompiles"]["total_recompiles"]
        add("recompiles when only gains, disturbances, initial states change", rc, "0", rc == 0)
    return out


def _fmt(x, digits=3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def markdown(result: dict) -> str:
    """The result as Markdown tables (what README's Performance section shows)."""
    m = result["machine"]
    lines = [f"Machine: {m['cpu_model']}, {m['cpu_count']} cores, JAX {m['jax']} ({', '.join(m['jax_devices'])}); "
             f"load average at start {result['load_start']}.", ""]
    lines += ["| implementation | dtype | mode | N | devices | sample-steps/s | compile [s] | run [s] | final-state error vs DOP853 |",
              "|---|---|---|---|---|---|---|---|---|"]
    base = result["baselines"] or []
    rows = result["forward"] + [r for r in base if not r.get("skipped")]
    for r in rows:
        run = r.get("run_s", r.get("seconds_per_scenario"))
        name = r["implementation"] + (f" (rtol {r['rtol']:g})" if "rtol" in r else "")
        n = f"{r['n']}" + (" (per scenario, extrapolated)" if r.get("extrapolated") else "")
        lines.append(f"| {name} | {r['dtype']} | {r['mode']} | {n} | {r['devices']} | {r['sample_steps_per_s']:.3g} "
                     f"| {_fmt(r.get('compile_s'))} | {_fmt(run)} | {_fmt(r.get('final_state_error'), 2)} |")
    for r in base:
        if r.get("skipped"):
            lines.append(f"| {r['implementation']} | skipped: {r['note']} | | | | | | | |")
    lines.append("")
    for r in base:
        if "omnijax_run_s_same_rounds" in r:
            lines.append(f"- Side by side, {r['rounds']} rounds, {r['dtype']}, N = {r['n']}: omnijax "
                         f"{r['omnijax_run_s_same_rounds']:.3g} s, NumPy {r['run_s']:.3g} s: omnijax "
                         f"{r['omnijax_speedup_same_rounds']:.2f}x NumPy.")
    for r in result["forward"]:
        if "speedup_vs_one_device_same_rounds" in r:
            lines.append(f"- Side by side, float32, N = {r['n']}: {r['devices']} devices {r['run_same_rounds_s']:.3g} s, "
                         f"one device {r['one_device_run_same_rounds_s']:.3g} s: "
                         f"{r['speedup_vs_one_device_same_rounds']:.2f}x.")
    g = result["gradient"] or {"results": {}}
    lines += [] if not g["results"] else ["", f"Tuning cost, batch {g['batch']} x {g['T']:g} s, {g['dtype']}, {g['parameters']} parameters, one device "
              "(peak memory: XLA's compiled memory analysis):", "",
              "| | run [s] | vs forward | compile [s] | peak memory [MiB] |", "|---|---|---|---|---|"]
    for name, r in g["results"].items():
        mem = "-" if r["peak_bytes"] is None else f"{r['peak_bytes'] / 2**20:.1f}"
        lines.append(f"| {name} | {r['run_s']:.3g} | {r['ratio_to_forward']:.2f}x | {r['compile_s']:.3g} | {mem} |")
    if result["mc"]:
        lines += ["", "`omnijax mc` end to end (mc config, every JAX device; the first N includes compilation):", "",
                  "| N | T [s] | dtype | mode | wall [s] | rollouts [s] | sample-steps/s |", "|---|---|---|---|---|---|---|"]
        for r in result["mc"]:
            lines.append(f"| {r['n']} | {r['T']:g} | {r['dtype']} | {r['mode']} | {r['wall_s']:.3g} | {r['evaluate_s']:.3g} "
                         f"| {r['sample_steps_per_s']:.3g} |")
    lv = result.get("levers")
    if lv:
        lines += ["", "Levers, each against its default in the same rounds:", "",
                  "| lever | value | run [s] | compile [s] | effect | peak memory [MiB] |", "|---|---|---|---|---|---|"]
        for r in lv["unroll"]:
            lines.append(f"| scan unroll (forward float32, N={r['n']}) | {r['unroll']} | {r['run_s']:.3g} | {r['compile_s']:.3g} "
                         f"| {r['speedup']:.2f}x vs unroll 1 | - |")
        for r in lv.get("fusion_boundaries_forward", []):
            lines.append(f"| fusion boundaries (forward float32, N={r['n']}) | {r['fusion_boundaries']} | {r['run_s']:.3g} "
                         f"| {r['compile_s']:.3g} | {r['speedup']:.2f}x vs on | - |")
        rev = lv.get("fusion_boundaries_reverse", [])
        for r in rev:
            base = next(x for x in rev if x["fusion_boundaries"])
            mem = "-" if r["peak_bytes"] is None else f"{r['peak_bytes'] / 2**20:.1f}"
            lines.append(f"| fusion boundaries (reverse gradient, batch {r['batch']} x {r['T']:g} s) | {r['fusion_boundaries']} "
                         f"| {r['run_s']:.3g} | {r['compile_s']:.3g} | {base['run_s'] / r['run_s']:.2f}x vs on | {mem} |")
        base_ck = next(r for r in lv["checkpoint"] if r["checkpoint"])
        for r in lv["checkpoint"]:
            mem = "-" if r["peak_bytes"] is None else f"{r['peak_bytes'] / 2**20:.1f}"
            lines.append(f"| jax.checkpoint per step (reverse gradient, batch {r['batch']} x {r['T']:g} s) | {r['checkpoint']} "
                         f"| {r['run_s']:.3g} | {r['compile_s']:.3g} | {base_ck['run_s'] / r['run_s']:.2f}x vs checkpoint | {mem} |")
    s, rc = result["scaling"], result["recompiles"]
    lines.append("")
    if s:
        lines.append(f"Scaling (float32, continuous): log-log slope of run time vs N {_fmt(s['vs_n']['slope'])} "
                     f"(N = {s['vs_n']['fitted_n']}), vs T {_fmt(s['vs_T']['slope'])} (N = {s['vs_T']['n']}, "
                     f"T = {s['vs_T']['T']}); 1 = linear.")
    if rc:
        lines.append(f"Recompiles after changing gains, disturbances, initial states: {rc['total_recompiles']} "
                     f"({rc['method']}).")
    lines.append("")
    lines += ["| goal | measured | target | met |", "|---|---|---|---|"]
    for r in result["goals"]:
        lines.append(f"| {r['goal']} | {_fmt(r['value'])} | {r['target']} | {'yes' if r['met'] else 'no'} |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------------------


SECTIONS = ("forward", "baselines", "gradient", "recompiles", "scaling", "levers", "mc")


def run(bs: BenchSettings, progress: bool = True) -> dict:
    """Every section of `bs.sections` (see the module docstring); returns the JSON-able result.

    The forward rows are always measured (the baselines, scaling and goals compare against them).
    """
    from tqdm import tqdm

    n_max = max(max(bs.sizes), bs.baseline_n, bs.scaling_n)
    batch = _bn.draw_batch(n_max, bs.seed)
    one = [jax.devices()[0]]
    plan = [(d, m, n) for d in bs.dtypes for m in bs.modes for n in bs.sizes]
    on = set(bs.sections)
    bar = tqdm(total=len(plan) + 1 + len(on - {"forward"}), desc="bench", unit="step", disable=not progress)
    result = dict(settings=dataclasses.asdict(bs), machine=machine(), load_start=_load())
    t_start = time.perf_counter()

    def section(name, fn):
        bar.set_postfix_str(name)
        value = fn() if name in on else None
        bar.update(name in on)
        return value

    forward = []
    for dtype, mode, n in plan:
        bar.set_postfix_str(f"forward {dtype} {mode} N={n}")
        forward.append(forward_row(bs, _bn.sub_batch(batch, slice(0, n)), dtype, mode, one))
        bar.update(1)
    base_batch = _bn.sub_batch(batch, slice(0, bs.baseline_n))
    for dtype in bs.dtypes:  # the baselines' and the goals' comparison rows
        if not any(r["n"] == bs.baseline_n and r["dtype"] == dtype and r["mode"] == "continuous" for r in forward):
            forward.append(forward_row(bs, base_batch, dtype, "continuous", one))
    one_f32 = next(r for r in forward if r["n"] == bs.baseline_n and r["dtype"] == "float32"
                   and r["mode"] == "continuous") if "float32" in bs.dtypes else None
    forward += devices_row(bs, base_batch, one_f32) if one_f32 else []
    bar.update(1)
    base = section("baselines", lambda: baselines(bs, base_batch, forward, bar.set_postfix_str)[0])
    grad = section("gradient", lambda: gradient(bs))
    rc = section("recompiles", lambda: recompiles(bs, _bn.sub_batch(batch, slice(0, min(bs.baseline_n, 64)))))
    sc = section("scaling", lambda: scaling(bs, forward, batch, one))
    lv = section("levers", lambda: levers(bs, base_batch))
    mc = section("mc", lambda: monte_carlo(bs))
    bar.close()
    comp = compile_times(bs, forward, grad, mc)
    for r in forward:
        r.pop("summary", None)
        r.pop("call", None)
    result.update(forward=forward, baselines=base, gradient=grad, recompiles=rc, scaling=sc, levers=lv, mc=mc, compile_s=comp,
                  peak_rss_bytes=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                  wall_s=time.perf_counter() - t_start, load_end=_load())
    result["goals"] = goals(result)
    return result


def main(args) -> int:
    """`omnijax bench` (see `tuning.cli`): run, print the tables, write bench.json, table.md and
    manifest.json into args.out."""
    from tuning import outputs

    if args.table:
        import json

        print(markdown(json.loads(Path(args.table).read_text())), end="")
        return 0
    overrides = {k: v for k, v in dict(
        sizes=None if args.sizes is None else tuple(args.sizes), T=args.T, repeats=args.repeats,
        baseline_n=args.baseline_n, grad_batch=args.grad_batch, grad_T=args.grad_T,
        mc_sizes=None if args.mc_sizes is None else tuple(args.mc_sizes),
        dtypes=None if args.dtypes is None else tuple(args.dtypes),
        modes=None if args.modes is None else tuple(args.modes),
        sections=None if args.sections is None else ("forward",) + tuple(args.sections),
    ).items() if v is not None}
    bs = BenchSettings.quick(**overrides) if args.quick else BenchSettings(**overrides)
    check(bs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    outputs.write_json(out / "manifest.json", outputs.manifest("bench", dataclasses.asdict(bs), seed=bs.seed))
    result = run(bs, progress=not args.quiet)
    table = markdown(result)
    outputs.write_json(out / "bench.json", result)
    (out / "table.md").write_text(table)
    print(table)
    print(f"wrote {out}/bench.json, table.md, manifest.json")
    return 0


def check(bs: BenchSettings) -> None:
    """Raise ConfigError naming the option if a setting is out of range (before anything runs)."""
    from omnijax.config import ConfigError

    for name in ("repeats", "baseline_n", "ivp_scenarios", "grad_batch", "scaling_n"):
        if getattr(bs, name) < 1:
            raise ConfigError(f"bench {name} = {getattr(bs, name)!r} must be >= 1")
    if not bs.sizes or min(bs.sizes) < 1:
        raise ConfigError(f"bench sizes = {bs.sizes!r} must be integers >= 1")
    if bs.ivp_scenarios > bs.baseline_n:
        raise ConfigError(f"bench ivp_scenarios = {bs.ivp_scenarios} must be <= baseline_n = {bs.baseline_n}")
    for name in ("T", "grad_T"):
        v = getattr(bs, name)
        if not (v > 0 and math.isclose(round(v / bs.control_period) * bs.control_period, v, rel_tol=1e-9)):
            raise ConfigError(f"bench {name} = {v!r} must be a positive multiple of the control period {bs.control_period}")
