"""How every table prints a probability of violation, so that a rare violation stays visible.

One rule for the terminal table of `omnijax mc`, the study's report and headline, the tuner's
comparison and the README blocks: a probability p with its interval [lo, hi] is printed

- in scientific notation with 2 significant digits ("2.0e-6 [2.4e-7, 7.2e-6]", 0 as "0") when
  p < 1e-3, else in fixed notation with 4 decimals ("0.0360 [0.0283, 0.0451]");
- with more digits (up to `MAX_SIGNIFICANT` or `MAX_DECIMALS`) until every two of p, lo, hi that
  differ print differently, and none of them prints as 0 or 1 unless it is exactly that: a P(hold)
  of 0.999998 is "0.9999980 [0.9999928, 0.9999998]", never "1.0000".

P(violation) and its intervals come from `tuning.mc.stats.proportion` (scipy's Clopper-Pearson and
Wilson) on the count of violations, n - successes: nothing here computes an interval.
"""

from __future__ import annotations

from tuning.mc import stats as _stats

__all__ = [
    "bound",
    "count",
    "interval",
    "number",
    "p_hold",
    "p_violation",
    "rare_event",
    "scientific",
    "violating_lines",
    "violating_rows",
    "violating_summary",
    "violation",
]

SCIENTIFIC_BELOW = 1e-3
MAX_SIGNIFICANT = 6
MAX_DECIMALS = 10


def _sci(x: float, significant: int) -> str:
    if x == 0:
        return "0"
    mantissa, exponent = f"{x:.{significant - 1}e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _render(values, scientific: bool, digits: int) -> list[str]:
    return [_sci(v, digits) if scientific else f"{v:.{digits}f}" for v in values]


def _distinct(values, scientific: bool, digits: int) -> bool:
    """Whether values that differ print differently, and only an exact 0 or 1 prints as one."""
    shown = _render(values, scientific, digits)
    zero, one = _render((0.0, 1.0), scientific, digits)
    for i, (a, sa) in enumerate(zip(values, shown)):
        if sa in (zero, one) and a not in (0, 1):
            return False
        if any(a != b and sa == sb for b, sb in zip(values[i + 1 :], shown[i + 1 :])):
            return False
    return True


def number(*values: float) -> list[str]:
    """`values` (probabilities in [0, 1]; the first decides the notation) printed by the rule above."""
    scientific = values[0] < SCIENTIFIC_BELOW
    first, last = (2, MAX_SIGNIFICANT) if scientific else (4, MAX_DECIMALS)
    digits = next((d for d in range(first, last + 1) if _distinct(values, scientific, d)), last)
    return _render(values, scientific, digits)


def interval(p: float, lo: float, hi: float) -> str:
    """'p [lo, hi]' by the rule above."""
    a, b, c = number(p, lo, hi)
    return f"{a} [{b}, {c}]"


def violation(sat: dict) -> dict:
    """P(violation) of a `tuning.mc.stats.proportion` dict of P(hold): the same keys, from scipy, for
    the count of violations n - successes."""
    return _stats.proportion(sat["n"] - sat["successes"], sat["n"], sat["confidence"])


def count(sat: dict) -> str:
    """'violations / n', e.g. '2 / 1000000'."""
    return f"{sat['n'] - sat['successes']} / {sat['n']}"


def p_violation(sat: dict, method: str = "clopper_pearson") -> str:
    """P(violation) with its two-sided interval (`method`: clopper_pearson or wilson)."""
    v = violation(sat)
    return interval(v["p_hat"], *v[method])


def p_hold(sat: dict) -> str:
    """P(hold) with its Clopper-Pearson interval, never 1.0000 while violations exist."""
    return interval(sat["p_hat"], *sat["clopper_pearson"])


def scientific(x: float, significant: int = 3) -> str:
    """`x` in scientific notation ('1.12e-5'; 0 as '0')."""
    return _sci(x, significant)


def bound(x: float) -> str:
    """A one-sided bound on P(violation), in scientific notation with 3 significant digits."""
    return _sci(x, 3)


def rare_event(r: dict) -> str:
    """The importance sampler's estimate: 'P(violation) = p ± se (std error), C % interval [lo, hi]'."""
    p, lo, hi = number(r["p_violation"], *r["interval"])
    return (
        f"P(violation) = {p} ± {_sci(r['std_error'], 2)} (std error), "
        f"{100 * r['confidence']:g} % normal-approximation interval [{lo}, {hi}]"
    )


def _sample(s: dict) -> str:
    what = [f"{f} at t = {t:.3f} s" for f, t in sorted(s["families"].items(), key=lambda kv: kv[1])]
    if s["numerical_failure"] or not what:
        what.append(f"numerical failure at t = {s['first_violation_time']:.3f} s")
    return f"sample {s['index']}: " + ", ".join(what)


def violating_lines(samples: list, total: int, reproduce: str | None = None) -> list[str]:
    """One line per listed violating sample (`tuning.mc.outcomes.violating_samples`): its index and
    each family it violated with the time of that family's first violation, then how many were not
    listed. `reproduce` (e.g. 'omnijax export-sample RUN INDEX') says how to rerun one."""
    lines = ["violating samples (each family at the time of its first violation):"] if samples else []
    lines += [_sample(s) for s in samples]
    if total > len(samples):
        lines.append(f"... and {total - len(samples)} more (the first {len(samples)} listed)")
    if reproduce and samples:
        lines.append(f"`{reproduce}` writes one as a config that `omnijax simulate` reproduces")
    return lines


def violating_summary(samples: list, total: int, limit: int = 3) -> str:
    """The first `limit` violating samples on one line: 'sample 12: z2 at t = 4.100 s; ...; and 69 more'."""
    shown = [_sample(s) for s in samples[:limit]]
    return "; ".join(shown + ([f"and {total - len(shown)} more"] if total > len(shown) else []))


def violating_rows(rows) -> list[str]:
    """Markdown lines below a table: for each (label, outcome) row with violations (an outcome of
    `tuning.mc.outcome`), its count and first violating samples; none when no row has one."""
    out = []
    for label, r in rows:
        total = r["n"] - r["satisfaction"]["successes"]
        if total:
            out.append(f"- {label}: {total} violating; {violating_summary(r['violating_samples'], total)}")
    return (
        ["", "The first violating samples (each family at the time of its first violation):", "", *out] if out else []
    )
