"""The one-scenario-at-a-time baselines of `python -m benchmarks`, on the NumPy vector field
(`benchmarks.numpy_loop`) of the same scenarios:

  * `solve_ivp_final`: scipy's `solve_ivp`;
  * `control_final`: python-control's `NonlinearIOSystem` + `input_output_response` (optional:
    `pip install omnijax[bench]`; None when python-control is not installed).
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.batch import sub_batch
from benchmarks.numpy_loop import ClosedLoop


def scenario_rhs(batch: dict, i: int):
    """(rhs(t, y) -> y' (7,), y0 (7,)) of scenario i in float64, from the NumPy vector field."""
    loop = ClosedLoop(sub_batch(batch, slice(i, i + 1)), np.float64)
    out, d = np.empty((7, 1)), np.empty((3, 1))

    def rhs(t, y):
        loop.field(loop.reference(t), loop.disturbance(t, d), y.reshape(7, 1), out)
        return out[:, 0].copy()

    return rhs, loop.y0[:, 0].copy()


def solve_ivp_final(batch: dict, indices, T: float, method: str, rtol: float, atol: float) -> dict:
    """`scipy.integrate.solve_ivp` on scenarios `indices`, one at a time; final states and timing.

    Returns dict(final_state (7, k), seconds (k,) per scenario, nfev (k,) right-hand-side calls).
    """
    from scipy.integrate import solve_ivp

    finals, secs, nfev = [], [], []
    for i in indices:
        rhs, y0 = scenario_rhs(batch, int(i))
        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0.0, T), y0, method=method, rtol=rtol, atol=atol)
        secs.append(time.perf_counter() - t0)
        if not sol.success:
            raise RuntimeError(f"solve_ivp({method}) failed on scenario {i}: {sol.message}")
        finals.append(sol.y[:, -1])
        nfev.append(sol.nfev)
    return dict(final_state=np.array(finals).T, seconds=np.array(secs), nfev=np.array(nfev))


def control_final(batch: dict, indices, T: float, rtol: float, atol: float) -> dict | None:
    """python-control's `NonlinearIOSystem` + `input_output_response` (its default solve_ivp
    method, RK45) on scenarios `indices`, one at a time; None when python-control is missing.

    The closed loop is one system with no input and the state as output, the way a user would
    wrap a closed-loop right-hand side. Returns the same dict as `solve_ivp_final` (no nfev).
    """
    try:
        import control
    except ImportError:
        return None
    finals, secs = [], []
    for i in indices:
        rhs, y0 = scenario_rhs(batch, int(i))
        sys_ = control.NonlinearIOSystem(
            lambda t, x, u, params, rhs=rhs: rhs(t, x), None, inputs=0, outputs=7, states=7
        )
        t0 = time.perf_counter()
        resp = control.input_output_response(
            sys_, timepts=np.array([0.0, T]), initial_state=y0, solve_ivp_kwargs=dict(rtol=rtol, atol=atol)
        )
        secs.append(time.perf_counter() - t0)
        finals.append(np.asarray(resp.states)[:, -1])
    return dict(final_state=np.array(finals).T, seconds=np.array(secs))
