"""Kernels and element-ops per scan step, counted from a compiled program's optimised HLO.

On XLA's CPU backend every fusion, copy or other non-trivial instruction of a loop body is one
kernel launched per iteration, so their count per step of the rollout's `lax.scan` (the largest
`while` body of the program) is what the forward row's time per step is made of. The element-ops
of a step are the instructions inside its fusions: each is applied once per element of its fusion's
output, so for a batched rollout they are the arithmetic done per sample and step, producers that
XLA cloned into several consumers counted once per clone.
"""

from __future__ import annotations

import re
from collections import Counter

# Instructions that move no data: they name, group or reinterpret buffers.
FREE = frozenset({"parameter", "constant", "get-tuple-element", "tuple", "bitcast"})
FUSED_FREE = FREE | {"broadcast"}  # inside a fusion, a broadcast is an index mapping

_HEADER = re.compile(r"^(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_OPCODE = re.compile(r"=\s.*?\s([a-z][\w\-]*)\(")
_CALLS = re.compile(r"calls=%?([\w.\-]+)")
_BODY = re.compile(r"\bbody=%?([\w.\-]+)")
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")
_TRIPS = re.compile(r'"known_trip_count":\{"n":"(\d+)"\}')
_TRUE_FALSE = re.compile(r"true_computation=%?([\w.\-]+),\s*false_computation=%?([\w.\-]+)")


def computations(hlo: str) -> dict[str, list[str]]:
    """The instruction lines of every computation of an HLO module's text, by name."""
    comps: dict[str, list[str]] = {}
    current = None
    for line in hlo.splitlines():
        m = _HEADER.match(line)
        if m and not line.startswith(" "):
            current = m.group(1)
            comps[current] = []
        elif line.startswith("}"):
            current = None
        elif current is not None and "=" in line:
            comps[current].append(line)
    return comps


def opcode(line: str) -> str | None:
    m = _OPCODE.search(line)
    return m.group(1) if m else None


def _branches(line: str) -> list[str]:
    m = _BRANCHES.search(line)
    if m:
        return [b.strip().lstrip("%") for b in m.group(1).split(",")]
    m = _TRUE_FALSE.search(line)
    return list(m.groups()) if m else []


def _fused_ops(comps: dict, name: str) -> int:
    """Non-free instructions of a fused computation, nested fusions included."""
    total = 0
    for line in comps.get(name, []):
        op = opcode(line)
        if op == "fusion":
            total += _fused_ops(comps, _CALLS.search(line).group(1))  # type: ignore[union-attr]
        elif op is not None and op not in FUSED_FREE:
            total += 1
    return total


def count(comps: dict, name: str) -> Counter:
    """Kernels, element-ops and the kernels by kind of one execution of computation `name`. A
    conditional is a kernel and adds its costlier branch (which one runs is data); a nested loop
    is a kernel and adds its body times its trip count (once where XLA does not know it)."""
    c: Counter = Counter()
    for line in comps[name]:
        op = opcode(line)
        if op is None or op in FREE:
            continue
        if op == "conditional":
            c["conditionals"] += 1
            c["kernels"] += 1  # the predicate's read and the dispatch
            costliest: Counter = Counter()
            for branch in _branches(line):
                b = count(comps, branch)
                costliest = b if b["kernels"] > costliest["kernels"] else costliest
            c += costliest
        elif op == "while":
            trips = _TRIPS.search(line)
            c["loops"] += 1
            c["kernels"] += 1
            body = count(comps, _BODY.search(line).group(1))  # type: ignore[union-attr]
            for _ in range(int(trips.group(1)) if trips else 1):
                c += body
        else:
            c["kernels"] += 1
            c[op + "s"] += 1
            if op == "fusion":
                c["element_ops"] += _fused_ops(comps, _CALLS.search(line).group(1))  # type: ignore[union-attr]
    return c


def per_step(hlo: str) -> dict:
    """Kernels and element-ops of one step of the program's time loop: the `while` loop with the
    most trips (the rollout's scan; of the sampled mode, one control period), its nested loops
    and taken branches included."""
    comps = computations(hlo)
    loops = [
        (int(t.group(1)) if (t := _TRIPS.search(line)) else 0, len(comps[m.group(1)]), m.group(1))
        for lines in comps.values()
        for line in lines
        if (m := _BODY.search(line))
    ]
    if not loops:
        raise ValueError("the program has no while loop")
    c = count(comps, max(loops)[2])
    return dict(
        kernels=c["kernels"],
        fusions=c["fusions"],
        copies=c["copys"],
        conditionals=c["conditionals"],
        element_ops=c["element_ops"],
        other=c["kernels"] - c["fusions"] - c["copys"] - c["conditionals"],
    )
