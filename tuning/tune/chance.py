"""The chance constraint of `[tune] max_violation`: gains that keep P(any constraint violated) <= eps,
found on training samples and certified on fresh ones.

    minimise   E[cost(theta)]   subject to   P(worst margin(theta) < 0) <= eps

**The surrogate.** A sample's worst margin m is the smallest signed margin of its rollout (>= 0:
every constraint held). The constraint is replaced on the training samples by

    g(theta) = CVaR_{1 - eps}(-m) + s <= 0

the mean of the largest eps n values of -m (the boundary value weighted by its fraction; eps n < 1:
the largest alone), plus the margin target s = `[tune] margin_target` >= 0. CVaR is at least the
value-at-risk, so g <= 0 means at most eps n training samples have m < s: P(violation) <= eps on
those samples. A violated sample counts with a margin of at most -VIOLATED whatever its frozen
state's margin (`counted_margin`: a failed rollout is a violation here too). The gradient is the
tail's mean gradient, exact by automatic differentiation (`tail_cvar`).

**The method.** An augmented Lagrangian (Powell-Hestenes-Rockafellar, for one inequality):

    L(theta; lam, rho) = f(theta) + (max(0, lam + rho g(theta))^2 - lam^2) / (2 rho)

is minimised over theta by L-BFGS-B from the previous solution (`[tune] inner_iterations` at most),
then lam <- max(0, lam + rho g) and, where the constraint is violated and g did not fall below a
quarter of its previous value (or is not finite), rho <- 10 rho; `[tune] outer_iterations` times,
on L-BFGS's training stages (outer iteration k on stage min(k, last)). The multiplier is learned,
not guessed: `[tune] penalty` is only rho's start.

**The certificate.** The candidates are the best validated iterate (the lowest validation cost
among those whose surrogate holds on the validation samples, else the least infeasible) and the
start gains, in that order: C = CANDIDATES = 2. Each is run on the same N fresh test samples
(indices the tuner never saw), and counts as certified when its one-sided Clopper-Pearson bound on
P(violation) at confidence 1 - beta/C (a union bound, so that choosing among them keeps 1 - beta)
is at most eps (`tuning.mc.stats.certificate`). N is `[tune] n_certify` or, by default, the
planner's size for zero failures, `tuning.mc.stats.samples_to_certify(eps, beta / C)` (757 for
eps = 1e-2, beta = 1e-3), and `omnijax tune` runs at least `[tune] n_test`. The first certified
candidate is kept; where none is, the run says so, with the bound reached, the samples that the
failures found would need, and the margin every sample would have to gain (`shortfall`).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from tuning.mc import stats

__all__ = [
    "CANDIDATES",
    "GROWTH",
    "augmented_lagrangian",
    "certificate_size",
    "certify",
    "counted_margin",
    "distribution",
    "lagrangian_term",
    "outer_loop",
    "resolved_table",
    "shortfall",
    "statement",
    "surrogate",
    "tail_cvar",
    "update",
]

GROWTH = 10.0  # rho's factor when the constraint did not fall enough
PROGRESS = 0.25  # ... below this fraction of its previous value
CANDIDATES = 2  # the tuned gains and the start
VIOLATED = 1e-6  # a violated sample's margin in the surrogate is at most -VIOLATED


def tail_cvar(x: jnp.ndarray, eps: float) -> jnp.ndarray:
    """CVaR_{1 - eps} of the empirical distribution of x (n,): the mean of the largest eps n values,
    the boundary one weighted by its fraction (eps n < 1: the largest). Exact, not rounded to
    whole samples, so that CVaR <= 0 implies that at most eps n of the values are > 0."""
    n = x.shape[0]
    t = max(eps * n, 1.0)
    ranks = jnp.arange(n, dtype=x.dtype)
    weights = jnp.clip(t - ranks, 0.0, 1.0) / t  # 1, ..., 1, the fraction, 0, ...: sum 1
    return jnp.sum(weights * jnp.sort(x)[::-1])


def counted_margin(margin: jnp.ndarray, violated: jnp.ndarray) -> jnp.ndarray:
    """The worst margins (n,) as the surrogate counts them: a violated sample's at most -VIOLATED
    (a failed rollout, frozen with a margin >= 0 or a non-finite one, is a violation too)."""
    finite = jnp.where(jnp.isfinite(margin), margin, -VIOLATED)
    return jnp.where(violated, jnp.minimum(finite, -VIOLATED), margin)


def surrogate(margin: jnp.ndarray, eps: float, target: float) -> jnp.ndarray:
    """g = CVaR_{1 - eps}(-margin) + target, of the worst margins (n,): <= 0 satisfies the chance
    constraint on these samples (see the module)."""
    return tail_cvar(-margin, eps) + target


def lagrangian_term(g: jnp.ndarray, multipliers: jnp.ndarray) -> jnp.ndarray:
    """(max(0, lam + rho g)^2 - lam^2) / (2 rho), multipliers = (lam, rho): the augmented
    Lagrangian's term of one inequality g <= 0 (C^1 in g)."""
    lam, rho = multipliers[0], multipliers[1]
    return (jnp.maximum(0.0, lam + rho * g) ** 2 - lam**2) / (2.0 * rho)


def update(lam: float, rho: float, g: float, g_before: float | None) -> tuple[float, float]:
    """The multiplier and the penalty after an inner solve ended with constraint value g (a
    non-finite g: the multiplier kept, the penalty grown)."""
    if not math.isfinite(g):
        return lam, rho * GROWTH
    lam_next = max(0.0, lam + rho * g)
    slow = g > 0.0 and (g_before is None or g > PROGRESS * g_before)
    return lam_next, (rho * GROWTH if slow else rho)


def resolved_table(settings) -> dict:
    """A `[tune]` dataclass as a run folder's guard records it: every field, but where there is no
    chance constraint (max_violation None) without the chance constraint's own fields (those declared
    from max_violation on), so that a folder written before they existed still resumes."""
    d = dataclasses.asdict(settings)
    if settings.max_violation is not None:
        return d
    names = [f.name for f in dataclasses.fields(settings)]
    return {k: d[k] for k in names[: names.index("max_violation")]}


def beta(confidence: float) -> float:
    return 1.0 - confidence


def certificate_size(eps: float, confidence: float, candidates: int, n_certify: int = 0) -> int:
    """N, the fresh samples of the certificate: `n_certify`, or the planner's zero-failure size at
    beta / candidates."""
    if n_certify:
        return n_certify
    return stats.samples_to_certify(eps, beta(confidence) / candidates, 0)


def shortfall(margins: np.ndarray, eps: float, beta_each: float) -> float:
    """How much every sample's worst margin would have to rise for these N samples to certify:
    0 where they do; else minus the (k+1)-th smallest margin, k the most failures N samples may
    hold and still certify (inf where even zero failures cannot: N below the planner's size)."""
    m = np.sort(np.asarray(margins, float))
    n = m.size
    allowed = -1
    while allowed + 1 < n and stats.violation_upper_bound(allowed + 1, n, 1.0 - beta_each) <= eps:
        allowed += 1
    if allowed < 0:
        return math.inf
    return max(0.0, -float(m[allowed])) if allowed < n else 0.0


def certify(eps: float, confidence: float, outcomes: list[tuple], distribution: dict) -> dict:
    """The certificate of the candidates `outcomes` ((label, violated (N,), worst margins (N,)) on the
    same fresh samples, in order of preference): each candidate's `tuning.mc.stats.certificate` at
    beta / C, its shortfall, and the label of the first certified one (None: none is)."""
    c = len(outcomes)
    beta_each = beta(confidence) / c
    rows = []
    for label, violated, margins in outcomes:
        violated = np.asarray(violated, bool)
        failures = int(np.sum(violated))
        cert = stats.certificate(failures, len(margins), eps, beta_each)
        counted = np.asarray(counted_margin(jnp.asarray(margins), jnp.asarray(violated)))
        rows.append({"label": label, **cert, "margin_shortfall": shortfall(counted, eps, beta_each)})
    kept = next((r["label"] for r in rows if r["certified"]), None)
    return {
        "eps": eps,
        "confidence": confidence,
        "beta": beta(confidence),
        "candidates": c,
        "beta_per_candidate": beta_each,
        "distribution": distribution,
        "rows": rows,
        "certified": kept is not None,
        "kept": kept,
    }


def statement(cert: dict) -> list[str]:
    """The certificate in words, one line per candidate: the claim, the distribution, the samples,
    eps, beta, the violations and the one-sided bound."""
    head = (
        f"certificate: P(any constraint violated) <= {cert['eps']:g} at confidence {cert['confidence']:g} "
        f"(beta = {cert['beta']:g}, {cert['beta_per_candidate']:g} for each of {cert['candidates']} candidates), "
        f"on fresh samples of {cert['distribution']['summary']}"
    )
    lines = [head]
    for r in cert["rows"]:
        verdict = "certified" if r["certified"] else "NOT certified"
        line = (
            f"  {r['label']}: {r['failures']} violations in {r['n']} fresh samples, one-sided Clopper-Pearson "
            f"bound {r['violation_upper_bound']:.4g}: {verdict}"
        )
        if not r["certified"]:
            line += (
                f"; it would need at least {r['n_needed_with_these_failures']} samples with no further failure"
                f" (zero failures: {r['n_needed_with_zero_failures']}), or every margin {r['margin_shortfall']:.3g}"
                " higher on these"
            )
        lines.append(line)
    kept = f"  kept: {cert['kept']}" if cert["certified"] else "  kept: none certified (the best tuned, uncertified)"
    lines.append(kept)
    return lines


def distribution(space) -> dict:
    """What the certificate's fresh samples are drawn from: every random component of the scenario
    space (`tuning.mc.scenarios.ScenarioSpace`), sensing included, and a one-line summary."""
    sampled = [{"name": c.name, "kind": c.kind, "params": list(c.params)} for c in space.sampled]
    parts = [f"{c['name']} ~ {c['kind']}{c['params']}" for c in sampled]
    if space.noise_terms:
        parts.append(f"band-limited disturbance noise ({space.noise_terms} terms) per sample")
    summary = "the config's scenarios: " + ("; ".join(parts) if parts else "no random component")
    return {"sampled": sampled, "noise_terms": space.noise_terms, "summary": summary}


def outer_loop(solve, x0, penalty: float, iterations: int):
    """The augmented Lagrangian's outer iterations, for every caller: solve(k, x, (lam, rho)) ->
    (the end point of outer iteration k's inner solve from x, the constraint g there), the
    multipliers updated after each (`update`), from lam = 0 and rho = penalty. Returns the last
    end point."""
    x, lam, rho, g_before = x0, 0.0, penalty, None
    for k in range(iterations):
        x, g = solve(k, x, (lam, rho))
        lam, rho = update(lam, rho, g, g_before)
        g_before = g
    return x


def augmented_lagrangian(oracle, tuner, theta0) -> None:
    """The chance-constrained method (see the module): outer iterations of L-BFGS-B on the augmented
    Lagrangian, on the training stages, until `outer_iterations` or the budget."""
    from scipy import optimize

    s = tuner.settings
    sizes = tuner.train_sizes()

    def solve(k, theta, multipliers):
        idx = tuner.train_set(sizes[min(k, len(sizes) - 1)])
        fun, callback, seen = _inner(oracle, idx, multipliers, k)
        theta = optimize.minimize(
            fun, theta, jac=True, method="L-BFGS-B", callback=callback,
            options={"maxcor": 10, "maxfun": 10 * s.inner_iterations, "maxiter": s.inner_iterations, "gtol": 1e-10,
                     "ftol": 1e-9},
        ).x  # fmt: skip
        aux = seen.get(theta.tobytes())
        if aux is None:  # L-BFGS-B ended on a point it did not evaluate: its constraint, once
            _, _, aux = oracle.value_and_grad(theta, idx, multipliers)
        return theta, float(aux["constraint"])

    outer_loop(solve, np.asarray(theta0, np.float64), s.penalty, s.outer_iterations)


def _inner(oracle, idx, multipliers: tuple[float, float], outer: int):
    """L-BFGS-B's loss-and-gradient and iteration callback for one inner solve, and the aux of every
    point it evaluated (by the point's bytes)."""
    seen: dict = {}

    def fun(x):
        value, grad, aux = oracle.value_and_grad(x, idx, multipliers)
        seen[np.asarray(x, np.float64).tobytes()] = aux
        if not (math.isfinite(value) and np.all(np.isfinite(grad))):  # never a NaN step (see methods.lbfgs)
            return 1e30, np.zeros_like(grad)
        return value, grad

    def callback(intermediate_result):  # scipy passes the OptimizeResult to a parameter of this name
        aux = seen.get(np.asarray(intermediate_result.x, np.float64).tobytes(), {})
        oracle.iterate(intermediate_result.x, intermediate_result.fun, n_train=len(idx), outer=outer,
                       multiplier=multipliers[0], penalty=multipliers[1], constraint=aux.get("constraint", math.nan),
                       objective=aux.get("objective", math.nan))  # fmt: skip

    return fun, callback, seen
