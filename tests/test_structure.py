"""The compiled program's structure: what depends on time only is computed once for the batch."""

from collections import Counter

import jax
import jax.numpy as jnp
from jax.extend import core as jcore

import omnijax as oj

N = 7


def _sub_jaxprs(params):
    for p in params.values():
        for q in p if isinstance(p, (list, tuple)) else [p]:
            if isinstance(q, jcore.ClosedJaxpr):
                yield q.jaxpr
            elif isinstance(q, jcore.Jaxpr):
                yield q


def _is_trig_sincos(e):
    """A custom_jvp call of `omnijax.trig.sincos` (recognised by its range reduction: round)."""
    return " round[" in str(e.params["call_jaxpr"]) or " round(" in str(e.params["call_jaxpr"])


def _trig_shapes(jaxpr, counts, depth=0):
    for e in jaxpr.eqns:
        batched = bool(e.outvars) and bool(e.outvars[0].aval.shape) and e.outvars[0].aval.shape[0] == N
        if e.primitive.name in ("sin", "cos"):
            counts[(depth, e.primitive.name, batched)] += 1
        elif e.primitive.name == "custom_jvp_call" and _is_trig_sincos(e):
            # omnijax.trig.sincos: one (sin, cos) pair computed by polynomial
            counts[(depth, "sin", batched)] += 1
            counts[(depth, "cos", batched)] += 1
            continue
        for sub in _sub_jaxprs(e.params):
            _trig_shapes(sub, counts, depth + 1)
    return counts


def test_reference_is_unbatched_inside_the_vmapped_time_loop():
    base = oj.as_arrays(oj.Scenario(), jnp.float64)

    def run(pose):
        sc = base._replace(initial=base.initial._replace(pose=pose))
        return oj.simulate(scenario=sc, settings=oj.SimSettings(T=0.1), save_trajectory=False)[1]

    jaxpr = jax.make_jaxpr(jax.vmap(run))(jnp.tile(jnp.array([-0.5, 0.2, 0.1]), (N, 1)))
    counts = _trig_shapes(jaxpr.jaxpr, Counter())
    body = max(d for d, _, _ in counts)  # the scan body is the deepest level
    # Per RK4 step and sample: sin(theta) and cos(theta) once per stage, shared by kinematics and law.
    assert counts[(body, "sin", True)] == 4 and counts[(body, "cos", True)] == 4
    # The reference's trigonometry runs on scalars: once per step for the whole batch.
    assert counts[(body, "sin", False)] > 0 and counts[(body, "cos", False)] > 0
