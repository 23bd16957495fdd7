"""Part 8 of `omnijax study`, "laws": is the barrier worth it? The BLF law against a PID and a
sliding-mode law (`omnijax.classic`), each tuned the same way, on the same samples, all through the
system contract (`omnijax.system`, `tuning.systems`).

Variants (`VARIANTS`), each a `System` on the study's robot (nominal model, torque limit, barrier
widths, reference, bounds, 50 Hz sampling):

  blf_paper, blf_tuned         the BLF law (eqs. 10, 12): the paper's gains; tuned here
  pid_textbook, pid_tuned      the PID: its textbook start (docs/laws.md); tuned here
  smc_textbook, smc_tuned      the sliding-mode law: its textbook start; tuned here
  quadratic_paper              the quadratic-Lyapunov backstepping, the paper's gains

Tuned the same way: `tuning.systems.tune` (what `omnijax tune --system` runs, L-BFGS-B on exact
gradients) from each law's start, on the same training samples (the tune part's first
`n_laws_train`), with the same cost (`robot_system.tracking_cost` at the study's `[cost]` tracking
and effort weights, plus its barrier weight times the relaxed log-barrier of every constraint
margin), and the same budget (the tune part's training rollouts, a value-and-gradient of one sample
counted as `grad_cost` rollouts: budget / (grad_cost n_laws_train) objective evaluations), judged
before and after on the tune part's validation samples. The BLF law's k_a stays below Theorem 1's
limits (`Tuner.ka_limits`), as in the tune part.

Judged on fresh test samples (the tune part's test indices, never trained or validated on), the
same for every variant: the distribution and its disturbances scaled (`disturbance_scale`, as the
baselines part), each variant's P(every constraint holds) (z1 |x1 - x1d| < k1, pose and twist
bounds; the BLF laws also their z2 barrier), tracking error, peak and RMS torque, its own term's
RMS torque (the BLF law's barrier term, the PID's integral, the sliding-mode law's switching), and
the first violating samples; the sensing grids for the tuned laws; and the falsifier on each tuned
law over the distribution's support box (`laws_falsify_starts` x `laws_falsify_steps`).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from omnijax import classic
from omnijax import robot_system as rs
from omnijax.sensing import Sensing
from omnijax.settings import SimSettings
from tuning import io, systems
from tuning import mc as _mc
from tuning.mc import sample as _sample
from tuning.mc import stats
from tuning.mc.outcomes import MAX_LISTED
from tuning.mc.scenarios import scenario_of, with_seed
from tuning.study.config import Study
from tuning.study.sensing import GRIDS, points
from tuning.tune.cost import CostWeights
from tuning.tune.objective import TEST_OFFSET
from tuning.tune.tuner import Tuner

__all__ = ["LAWS", "VARIANTS", "law_system", "part_laws", "worlds"]

LAWS = {
    "blf": "BLF backstepping",
    "pid": "PID",
    "smc": "sliding mode",
    "quadratic": "quadratic Lyapunov",
}
VARIANTS = {
    "blf_paper": "BLF, paper's gains",
    "blf_tuned": "BLF, tuned",
    "pid_textbook": "PID, textbook start",
    "pid_tuned": "PID, tuned",
    "smc_textbook": "sliding mode, textbook start",
    "smc_tuned": "sliding mode, tuned",
    "quadratic_paper": "quadratic Lyapunov, paper's gains",
}
TUNED = ("blf", "pid", "smc")
TERM = {"blf": "barrier term", "pid": "integral", "smc": "switching term", "quadratic": "cross term"}


def law_system(mc, law: str, cost, outputs: bool = True, ka_max=None):
    """The `System` of one law on the robot of a Monte Carlo config (its controller's nominal model,
    torque limit and barrier, its reference, bounds, input matrix and control period)."""
    cfg = mc.cfg
    common = dict(
        reference=cfg.reference,
        bounds=cfg.bounds,
        input_matrix=cfg.settings.input_matrix,
        control_period=cfg.settings.control_period,
        cost=cost,
        outputs=outputs,
    )
    if law in ("blf", "quadratic"):
        d_hat0 = float(cfg.scenario.initial.d_hat)
        return rs.robot_system(cfg.controller, d_hat0=d_hat0, law=law, ka_max=ka_max, **common)
    return (classic.pid_system if law == "pid" else classic.smc_system)(cfg.controller, **common)


def worlds(mc, start: int, n: int, sensing: Sensing | None = None):
    """(x0, p) of samples start .. start + n - 1 of a Monte Carlo config, batched: the samples
    `tuning.mc` draws at those indices, with `sensing` (its seed each sample's noise seed; None:
    no sensing in p)."""
    problem = _sample.Problem.of(mc.cfg)
    dtype = jnp.dtype(mc.cfg.settings.dtype)
    space, seed = mc.space, mc.sampling.seed

    def one(i, sensors):
        u, noise_seed = _sample.draw(seed, i, space.dim, dtype)
        sc = _sample.scenario(problem, space, _sample.values(space, u), noise_seed)
        return rs.world_of(sc if sensors is None else sc._replace(sensing=with_seed(sensors, noise_seed)))

    indices = jnp.arange(start, start + n, dtype=jnp.int32)
    sensors = None if sensing is None else sensing.as_arrays(dtype)
    return jax.jit(jax.vmap(one, in_axes=(0, None)))(indices, sensors)


def _settings(mc, max_delay: int = 0) -> SimSettings:
    return dataclasses.replace(mc.cfg.settings, max_delay_periods=max_delay)


def _row(s, confidence: float, first_index: int) -> dict:
    """P(hold), per constraint, tracking, torque and the law's term of a batch of summaries."""
    n = int(np.size(s.violated))
    violated = np.asarray(s.violated, bool)
    mean, peak = s.output_mean, s.output_peak
    pos_rms = np.sqrt(np.asarray(mean["position_error_sq"], np.float64))
    which = {k: np.asarray(v, bool) for k, v in s.constraint_violated.items()}
    listed = [
        {
            "index": first_index + int(i),
            "first_violation_time": float(s.first_violation_time[i]),
            "families": {k: float(s.constraint_first_time[k][i]) for k, v in which.items() if v[i]},
            "numerical_failure": bool(s.failed[i]),
        }
        for i in np.flatnonzero(violated)[:MAX_LISTED]
    ]
    return {
        "n": n,
        "satisfaction": stats.proportion(n - int(violated.sum()), n, confidence),
        "constraint_violations": {k: int(v.sum()) for k, v in which.items()},
        "numerical_failures": int(np.sum(s.failed)),
        "violating_samples": listed,
        "rms_position_error_mean": float(pos_rms.mean()),
        "rms_torque_mean": float(np.sqrt(np.asarray(mean["torque_sq"], np.float64) / 3).mean()),
        "peak_torque_mean": float(np.asarray(peak["torque_peak"], np.float64).mean()),
        "rms_term_torque_mean": float(np.sqrt(np.asarray(mean["law_term_sq"], np.float64) / 3).mean()),
        "worst_margin_min": float(np.min(s.worst_margin)),
    }


def _cost_table(study: Study) -> dict:
    """The study's [cost] weights of tracking, effort and the barrier, and its delta (the `[cost]`
    table's defaults where it leaves one out)."""
    defaults = CostWeights()
    keys = ("tracking", "effort", "barrier", "delta")
    return {
        **{k: getattr(defaults, k) for k in keys},
        **{k: v for k, v in study.raw.get("cost", {}).items() if k in keys},
    }


def _tune_all(study: Study, tuner: Tuner, laws: dict, settings: SimSettings) -> tuple[dict, dict]:
    """Each law of `TUNED` tuned from its start as the module docstring says: (theta per law, a
    JSON-ready record). A law whose tuned gains cost more on the validation samples than its start,
    or violate there more often, keeps its start ("kept")."""
    cost_table = _cost_table(study)
    n_train = study.settings.n_laws_train
    grad_cost = float(tuner.settings.grad_cost)
    evaluations = max(2, int(tuner.settings.budget // (grad_cost * n_train)))
    train = worlds(tuner.mc, int(tuner.train_set(n_train)[0]), n_train)
    val = worlds(tuner.mc, int(tuner.val_indices()[0]), tuner.settings.n_val)
    thetas, records = {}, {}
    for law in TUNED:
        t0 = time.perf_counter()
        r = systems.tune(laws[law], settings=settings, batches=(train, val), barrier=float(cost_table["barrier"]),
                         barrier_delta=float(cost_table["delta"]), max_evaluations=evaluations)  # fmt: skip
        better = r.validation_after <= r.validation_before and r.violations_after <= r.violations_before
        kept = "tuned" if better else "start"
        thetas[law] = {k: np.asarray(v) for k, v in (r.theta if kept == "tuned" else r.theta0).items()}
        records[law] = {
            "start": {k: np.asarray(v).tolist() for k, v in r.theta0.items()},
            "tuned": {k: np.asarray(v).tolist() for k, v in r.theta.items()},
            "kept": kept,
            "validation_cost_before": r.validation_before,
            "validation_cost_after": r.validation_after,
            "validation_violations_before": r.violations_before,
            "validation_violations_after": r.violations_after,
            "evaluations": r.evaluations,
            "wall_s": time.perf_counter() - t0,
        }
    meta = {"n_train": n_train, "n_val": tuner.settings.n_val, "evaluations_allowed": evaluations,
            "budget_rollouts": tuner.settings.budget, "grad_cost": grad_cost, "cost": cost_table,
            "ka_limits": np.asarray(tuner.ka_limits).tolist()}  # fmt: skip
    return thetas, {"laws": records, **meta}


def _variants(laws: dict, thetas: dict) -> dict:
    """variant -> (System, theta): both variants of a law share its System (the gains are traced,
    so its compiled programs too)."""
    out = {}
    for v in VARIANTS:
        law, which = v.split("_", 1)
        theta = {k: np.asarray(p.default, float) for k, p in laws[law].params.items()}
        out[v] = (laws[law], thetas[law] if which == "tuned" else theta)
    return out


def _falsify(study: Study, mc, laws: dict, thetas: dict, settings: SimSettings) -> dict:
    """The falsifier on each tuned law over the support box of the distribution's random
    components, the same starts and steps for each."""
    s = study.settings
    if s.laws_falsify_starts == 0 or mc.space.dim == 0:
        return {}
    lo = np.array([x.support()[0] for x in mc.space.sampled], float)
    hi = np.array([x.support()[1] for x in mc.space.sampled], float)
    base = _sample.Problem.of(mc.cfg).scenario
    dtype = jnp.dtype(mc.cfg.settings.dtype)

    def world(v):
        return rs.world_of(scenario_of(mc.space, base, jnp.asarray(v, dtype), jnp.zeros((), jnp.int32)))

    out = {}
    for law in TUNED:
        r = systems.falsify(laws[law], thetas[law], world, lo, hi, settings,
                            starts=s.laws_falsify_starts, steps=s.laws_falsify_steps)  # fmt: skip
        out[law] = {
            "worst_margin": r.worst_margin,
            "violated": r.violated,
            "worst": {name: float(x) for name, x in zip(mc.space.names, r.v)},
            "start_margins": np.asarray(r.starts).tolist(),
        }
    return out


def part_laws(study: Study, out: Path, progress: bool) -> dict:
    from tuning.study import plots

    s = study.settings
    cost_table = _cost_table(study)
    cost = rs.tracking_cost(float(cost_table["tracking"]), float(cost_table["effort"]))
    tuner = Tuner.from_dict(study.tune_tables)
    base = _mc.from_dict(study.law_tables("blf", 1.0))
    # One System per law, the same robot at every factor (the disturbance is the world's): each law
    # compiles one forward program for its tuning's validation and the test samples, one with the
    # sensors (and the torque queue of the delay grid) for the sensing grids.
    laws = {law: law_system(base, law, cost, ka_max=tuner.ka_limits if law == "blf" else None) for law in LAWS}
    settings = _settings(base)
    thetas, tuning = _tune_all(study, tuner, laws, settings)
    variants = _variants(laws, thetas)
    n = s.scaled("n_laws", study.scale)
    rows = []
    for f in s.disturbance_scale:
        mc = _mc.from_dict(study.law_tables("blf", f))
        x0, p = worlds(mc, TEST_OFFSET, n)
        for v, (system, theta) in variants.items():
            summaries = systems.summaries(system, theta, x0, p, settings)
            rows.append({"variant": v, "disturbance_scale": f, **_row(summaries, mc.sampling.confidence, TEST_OFFSET)})
    # The sensing grids, for the tuned laws, on the same samples at every point.
    distinct, where = points(s)
    n_sensing = s.scaled("n_laws_sensing", study.scale)
    per_setting = []
    sensed = _settings(base, max(s.delay_periods))
    for pose_std, delay, counts in distinct:
        sensing = Sensing(pose_noise_std=(pose_std,) * 3, delay_periods=delay, encoder_counts=counts)
        x0, p = worlds(base, TEST_OFFSET, n_sensing, sensing)
        row = {}
        for law in TUNED:
            system, theta = variants[f"{law}_tuned"]
            row[law] = _row(systems.summaries(system, theta, x0, p, sensed), base.sampling.confidence, TEST_OFFSET)
        per_setting.append(row)
    grids = {}
    for grid in GRIDS:
        rows_of = {law: [per_setting[u][law] for u in where[grid]] for law in TUNED}
        grids[grid] = {"levels": list(getattr(s, grid)), "rows": rows_of}
    result = {
        "variants": VARIANTS,
        "n_per_point": n,
        "n_per_sensing_point": n_sensing,
        "test_index_range": [TEST_OFFSET, TEST_OFFSET + n],
        "tuning": tuning,
        "rows": rows,
        "sensing": grids,
        "falsify": _falsify(study, base, laws, thetas, settings),
    }
    io.save_figure(plots.laws_hold(rows, VARIANTS), out / "laws_hold.png")
    io.save_figure(plots.laws_front(rows, VARIANTS), out / "laws_front.png")
    for grid in GRIDS:
        io.save_figure(plots.laws_sensing(grid, grids[grid], LAWS), out / f"sensing_{grid}.png")
    return result
