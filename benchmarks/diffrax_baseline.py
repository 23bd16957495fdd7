"""The diffrax section of `python -m benchmarks` (opt-in: `--sections diffrax`): the same closed loop on
diffrax (`pip install 'omnijax[bench]'`; rows marked skipped without it).

The vector field is omnijax's continuous mode, written the way a JAX user on diffrax would write it
from omnijax's public pieces (`closed_loop`): plant (4) (`omnijax.robot`) under the BLF law (10) and
the adaptive law (12) (`omnijax.controller.blf_law`), the reference's derivatives by
`omnijax.reference.evaluate`, the scenario's disturbance, sin and cos by `omnijax.trig.sincos`
(the same polynomial as the rollout's, so that the comparison is of the integrators); the state
(pose, twist, d_hat) as a pytree of `Vec3`s, the form the pieces return; `jax.vmap` over the batch
outside `diffeqsolve`. What it leaves out of omnijax's rollout: the violation bookkeeping and the
fusion boundaries.

forward   on the baselines' batch (N = baseline_n), float32 and float64, the final state only
          (SaveAt(t1=True)): classical RK4 (a `ButcherTableau` of diffrax's `AbstractERK`) and Tsit5
          at dt0 = dt (ConstantStepSize), Tsit5 adaptive (PIDController, `ADAPTIVE_TOL`); compile
          time (ahead of time), the best of `repeats` runs, CPU/wall of the best run, steps taken,
          the final-state error against the baselines' DOP853 reference.
gradient  J(gains) = mean over grad_batch scenarios of the integral over [0, grad_T] of |z1|^2,
          float32: diffrax RK4 with the integral as an 8th state (RecursiveCheckpointAdjoint, its
          default) against `omnijax.simulate`'s `running_cost` (trapezoid rule on the grid) with
          jax.checkpoint on each step and without; forward and value-and-gradient timed in the
          same rounds, compile time, XLA's peak memory, the gradients' agreement.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import omnijax
from benchmarks import batch as _batch
from benchmarks import ivp as _ivp
from benchmarks.settings import BenchSettings
from omnijax import reference as _reference
from omnijax import robot as _robot
from omnijax import trig as _trig
from omnijax import vec3
from omnijax.controller import blf_law, saturate
from tuning.timing import aot, compiled_call, first_then_best, interleaved, load_average

SOLVERS = ("rk4", "tsit5", "tsit5_adaptive")
LABELS = {
    "rk4": "diffrax RK4 (fixed dt0)",
    "tsit5": "diffrax Tsit5 (fixed dt0)",
    "tsit5_adaptive": "diffrax Tsit5 (adaptive, PID)",
}
ADAPTIVE_TOL = dict(rtol=1e-6, atol=1e-9)
ADAPTIVE_MAX_STEPS = 4  # max_steps of the adaptive solve: this many times the grid's steps
# The two gradients integrate J by different quadratures (an RK4 state against the trapezoid rule
# on the grid) and agree to that difference: measured 4.5e-4 (largest component) over 0.5 s, where
# the trapezoid's end correction dt^2/12 (f'(T) - f'(0)) is largest, 2.3e-6 over 45 s.
GRADIENT_RTOL = 5e-3


def missing() -> str | None:
    """None when diffrax can be imported, else why not."""
    try:
        import diffrax  # noqa: F401
    except ImportError as e:
        return f"diffrax is not installed ({e}; pip install 'omnijax[bench]')"
    return None


@functools.cache
def rk4_class():
    """The classical RK4 as a diffrax solver: its Butcher tableau on diffrax's `AbstractERK`."""
    import diffrax

    class RK4(diffrax.AbstractERK):
        tableau = diffrax.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
        )
        interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    return RK4


def closed_loop(controller, scenario, reference, cost: bool = False):
    """The continuous-mode closed loop as a diffrax vector field (t, y, args) -> y', y = (pose,
    twist, d_hat) (`Vec3`, `Vec3`, ()); with `cost`, an 8th state integrating |z1|^2."""
    coef_c = _robot.coefficients(controller.model)
    coef_p = _robot.coefficients(scenario.plant)
    gains, barrier, tmax = controller.gains, controller.barrier, controller.torque_max

    def field(t, y, args):
        x1, x2, d_hat = y[:3]
        ref = _reference.evaluate(reference, t)
        sin_t, cos_t = _trig.sincos(x1.z)
        tau, d_hat_dot, e, _ = blf_law(coef_c, gains, barrier, ref, x1, x2, d_hat, cos_t, sin_t)
        dx1 = _robot.body_to_world(x2, cos_t, sin_t)
        dx2 = _robot.acceleration(coef_p, x2, saturate(tau, tmax), scenario.disturbance.components(t))
        dy = (dx1, dx2, d_hat_dot)
        return dy + ((e.z1**2).sum(),) if cost else dy

    return field


def initial_state(scenario, cost: bool = False) -> tuple:
    init = scenario.initial
    d_hat = jnp.asarray(init.d_hat)
    y0 = (vec3.of(jnp.asarray(init.pose)), vec3.of(jnp.asarray(init.twist)), d_hat)
    return y0 + (jnp.zeros_like(d_hat),) if cost else y0


def _solver(name: str):
    """(solver, step-size controller, max_steps factor) of `name` (one of `SOLVERS`)."""
    import diffrax

    if name == "rk4":
        return rk4_class()(), diffrax.ConstantStepSize(), 1
    if name == "tsit5":
        return diffrax.Tsit5(), diffrax.ConstantStepSize(), 1
    if name == "tsit5_adaptive":
        return (
            diffrax.Tsit5(),
            diffrax.PIDController(rtol=ADAPTIVE_TOL["rtol"], atol=ADAPTIVE_TOL["atol"]),
            ADAPTIVE_MAX_STEPS,
        )
    raise ValueError(f"diffrax solver must be one of {SOLVERS}, got {name!r}")


def solve(name: str, T: float, dt: float, dtype: str, controller, scenario, reference, cost: bool = False):
    """One scenario on diffrax from 0 to T (dt0 = dt), final state only: the diffrax `Solution`."""
    import diffrax

    solver, controller_, factor = _solver(name)
    t0, t1, dt0 = (jnp.asarray(v, dtype) for v in (0.0, T, dt))
    return diffrax.diffeqsolve(
        diffrax.ODETerm(closed_loop(controller, scenario, reference, cost)),
        solver,
        t0,
        t1,
        dt0,
        initial_state(scenario, cost),
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=controller_,
        max_steps=factor * round(T / dt),
    )


def flat_state(y) -> jnp.ndarray:
    """The final state (7,) of one solve (x, y, theta, vx, vy, omega, d_hat: `numpy_loop`'s order)."""
    x1, x2, d_hat = y[:3]
    return jnp.concatenate([x1.array(-1), x2.array(-1), d_hat[..., None]], axis=-1)


def batched_final(name: str, T: float, dt: float, dtype: str):
    """jit(vmap) over the batch (`batch.SCENARIO_AXES`) of `solve`: (final states (N, 7), steps
    taken (N,), rejected steps (N,))."""

    def one(controller, scenario, reference):
        sol = solve(name, T, dt, dtype, controller, scenario, reference)
        y = jax.tree_util.tree_map(lambda a: a[-1], sol.ys)
        return flat_state(y), sol.stats["num_steps"], sol.stats["num_rejected_steps"]

    return jax.jit(jax.vmap(one, in_axes=(None, _batch.SCENARIO_AXES, None)))


def reference_final(bs: BenchSettings, batch: dict) -> np.ndarray:
    """The accuracy reference (7, ivp_scenarios): `baselines.REFERENCE` (DOP853) on the first
    scenarios, what the baselines section computes (pass that one to `diffrax_section` to reuse it)."""
    from benchmarks.baselines import REFERENCE

    return _ivp.solve_ivp_final(batch, range(bs.ivp_scenarios), bs.T, **REFERENCE)["final_state"]


def forward_row(bs: BenchSettings, batch: dict, name: str, dtype: str, ref: np.ndarray) -> dict:
    """One forward row: `batched_final` of solver `name` on `batch`, compiled ahead of time, timed
    (`first_then_best`), and its final-state error against `ref` (7, k) on the first k scenarios."""
    import diffrax

    args = _batch.jax_inputs(batch, dtype)[:3]
    compiled, compile_s = aot(batched_final(name, bs.T, bs.dt, dtype), *args)
    t = first_then_best(lambda: jax.block_until_ready(compiled(*args)), bs.repeats)
    final, steps, rejected = (np.asarray(a) for a in t["result"])
    n, n_steps, k = _batch.size(batch), round(bs.T / bs.dt), ref.shape[1]
    return dict(
        **_batch.row_head(LABELS[name], dtype, n, bs.T, n_steps),
        solver=name,
        step_control="PIDController " + str(ADAPTIVE_TOL) if name == "tsit5_adaptive" else f"ConstantStepSize {bs.dt}",
        compile_s=compile_s,
        run_s=t["best_s"],
        times_s=t["times_s"],
        cpu_per_wall=t["cpu_per_wall"],
        sample_steps_per_s=n * n_steps / t["best_s"],
        steps_taken_max=int(steps.max()),
        steps_taken_mean=float(steps.mean()),
        rejected_steps_mean=float(rejected.mean()),
        final_state_error=float(np.max(np.abs(final[:k].T.astype(np.float64) - ref))),
        diffrax_version=diffrax.__version__,
        load=load_average(),
    )


def forward_rows(bs: BenchSettings, batch: dict, ref: np.ndarray, progress=lambda label: None) -> list:
    """Every solver of `SOLVERS` x dtype of `bs.dtypes` on `batch`."""
    rows = []
    for dtype in bs.dtypes:
        for name in SOLVERS:
            rows.append(forward_row(bs, batch, name, dtype, ref))
            progress(f"diffrax {name} {dtype}")
    return rows


# --------------------------------------------------------------------------------------------------
# gradient: the plain tracking cost J(gains)
# --------------------------------------------------------------------------------------------------


def tracking_integrand(rec, barrier, bounds) -> jnp.ndarray:
    """|z1|^2 at one recorded point, shape (1,): `omnijax.simulate`'s running_cost of the plain cost."""
    return jnp.stack([(rec.z1**2).sum()])


def diffrax_cost(T: float, dt: float, dtype: str):
    """J(gains, controller, scenario, reference): the mean over the batch of the integral of
    |z1|^2 over [0, T], an 8th state of diffrax's RK4 at dt0 = dt (RecursiveCheckpointAdjoint)."""

    def one(gains, controller, scenario, reference):
        sol = solve("rk4", T, dt, dtype, controller._replace(gains=gains), scenario, reference, cost=True)
        return sol.ys[3][-1]

    def cost(gains, controller, scenario, reference):
        return jnp.mean(
            jax.vmap(one, in_axes=(None, None, _batch.SCENARIO_AXES, None))(gains, controller, scenario, reference)
        )

    return cost


def omnijax_cost(T: float, dt: float, dtype: str, checkpoint: bool):
    """The same J on `omnijax.simulate`: its running_cost `tracking_integrand`, integrated by the
    trapezoid rule on the grid into `Summary.cost`."""
    settings = omnijax.SimSettings(T=T, dt=dt, dtype=dtype, checkpoint=checkpoint)

    def one(gains, controller, scenario, reference):
        c = controller._replace(gains=gains)
        _, summary = omnijax.simulate(
            c, scenario, reference, settings=settings, save_trajectory=False, running_cost=tracking_integrand
        )
        return summary.cost[0]

    def cost(gains, controller, scenario, reference):
        return jnp.mean(
            jax.vmap(one, in_axes=(None, None, _batch.SCENARIO_AXES, None))(gains, controller, scenario, reference)
        )

    return cost


def gradient_programs(T: float, dt: float, dtype: str = "float32") -> dict:
    """The jitted programs of the gradient rows, as functions of (gains, controller, scenario,
    reference): each implementation's cost, and its value-and-gradient (reverse mode)."""
    costs = {
        "diffrax RK4": diffrax_cost(T, dt, dtype),
        "omnijax checkpoint=True": omnijax_cost(T, dt, dtype, True),
        "omnijax checkpoint=False": omnijax_cost(T, dt, dtype, False),
    }
    programs = {"diffrax RK4 forward": jax.jit(costs["diffrax RK4"])}
    programs["omnijax forward"] = jax.jit(costs["omnijax checkpoint=True"])  # checkpoint acts on the gradient only
    programs |= {f"{name} value_and_grad": jax.jit(jax.value_and_grad(c)) for name, c in costs.items()}
    return programs


def flat_grad(grad) -> np.ndarray:
    """The gradient with respect to the gains as one float64 vector (ka (3), kb (3), eps, gamma_d)."""
    return np.concatenate([np.ravel(np.asarray(g, np.float64)) for g in grad])


def agreement(a: np.ndarray, b: np.ndarray) -> dict:
    """Relative differences of gradient a from gradient b: normwise and the largest componentwise."""
    return dict(
        max_relative=float(np.max(np.abs(a - b) / np.abs(b))),
        norm_relative=float(np.linalg.norm(a - b) / np.linalg.norm(b)),
    )


def _run_programs(programs: dict, args: tuple, repeats: int) -> tuple[dict, dict]:
    """(rows, gradients): each program compiled ahead of time (compile_s, peak_bytes), run once
    (value, the flat gradient), then all timed in the same rounds (run_s, ratio_to_forward: to its
    implementation's forward program)."""
    rows, calls, grads = {}, {}, {}
    for name, fn in programs.items():
        rows[name], calls[name], out = compiled_call(fn, args)
        rows[name]["value"] = float(out if name.endswith("forward") else out[0])
        if not name.endswith("forward"):
            grads[name] = flat_grad(out[1])
            rows[name]["grad_finite"] = bool(np.all(np.isfinite(grads[name])))
    best = interleaved(calls, repeats)
    for name, r in rows.items():
        forward = "diffrax RK4 forward" if name.startswith("diffrax") else "omnijax forward"
        r.update(run_s=best[name], ratio_to_forward=best[name] / best[forward], load=load_average())
    return rows, grads


def gradient(bs: BenchSettings, batch: dict) -> dict:
    """The gradient rows: each program of `gradient_programs` on the first grad_batch scenarios of
    `batch` over grad_T, float32, and the agreement of the gradients with omnijax's (checkpoint on)."""
    if _batch.size(batch) < bs.grad_batch:
        batch = _batch.draw_batch(bs.grad_batch, bs.seed)
    controller, scenario, reference, _ = _batch.jax_inputs(_batch.sub_batch(batch, slice(0, bs.grad_batch)), "float32")
    args = (controller.gains, controller, scenario, reference)
    rows, grads = _run_programs(gradient_programs(bs.grad_T, bs.dt), args, bs.repeats)
    ref = grads["omnijax checkpoint=True value_and_grad"]
    vs_diffrax = agreement(grads["diffrax RK4 value_and_grad"], ref)
    vs_diffrax["within_rtol"] = vs_diffrax["max_relative"] < GRADIENT_RTOL
    return dict(
        batch=bs.grad_batch,
        T=bs.grad_T,
        dt=bs.dt,
        dtype="float32",
        parameters=int(ref.size),
        cost="mean over the batch of the integral of |z1|^2 over [0, T], a function of the gains",
        memory="XLA compiled memory_analysis: argument + output + temp bytes of the program",
        results=rows,
        gradient_agreement={
            "diffrax RK4 vs omnijax": vs_diffrax,
            "omnijax checkpoint=False vs True": agreement(grads["omnijax checkpoint=False value_and_grad"], ref),
        },
        value_relative_difference=abs(rows["diffrax RK4 forward"]["value"] / rows["omnijax forward"]["value"] - 1),
        gradient_rtol=GRADIENT_RTOL,
    )


def diffrax_section(bs: BenchSettings, batch: dict, ref: np.ndarray | None = None, progress=lambda label: None) -> dict:
    """The diffrax section: forward rows on `batch` (the baselines' N = baseline_n scenarios) and
    the gradient rows; `ref` the DOP853 final states (7, ivp_scenarios) of its first scenarios
    (None: computed here). Rows marked skipped, with the reason, when diffrax is missing."""
    why = missing()
    if why is not None:
        return dict(forward=[dict(implementation="diffrax", skipped=True, note=why)], gradient=None, skipped=why)
    if ref is None:
        ref = reference_final(bs, batch)
        progress("diffrax reference")
    rows = forward_rows(bs, batch, ref, progress)
    return dict(forward=rows, gradient=gradient(bs, batch), adaptive_tolerances=ADAPTIVE_TOL)
