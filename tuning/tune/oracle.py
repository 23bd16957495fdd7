"""The one door every tuning method evaluates through: counted, budgeted, logged and replayed.

A method asks the `Oracle` for losses (`values`: G parameter vectors on the same samples, one
batch) or for a loss and its gradient (`value_and_grad`), and tells it when an iteration ends
(`iterate`). The oracle

  - counts what ran: forward rows (one rollout of one scenario each) and gradient rows (one
    value-and-gradient of one scenario each, per batch size), and the training rollouts they make,
    forward rows plus each gradient row times `Tuner.grad_cost` of its batch size; before an
    evaluation that would pass the budget it raises `Budget`;
  - logs every answer (the query, the result), so that the run is a pure function of its log: a
    resumed run replays the methods from the start and the oracle answers from the log, without a
    rollout, until the log is exhausted (a query that differs from the logged one is refused). The
    methods are deterministic (their randomness comes from explicit seeds), so the replay retraces
    the same path and a killed run ends with the gains an uninterrupted one finds.

The loop (`tuning.tune.loop`) validates at `iterate`, keeps the best gains and writes the log.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from omnijax.schema import ConfigError

__all__ = ["Budget", "Counts", "Oracle", "Stop"]


class Budget(Exception):
    """The next evaluation would pass the training budget."""


class Stop(Exception):
    """The loop ends the run early (patience, or an interruption asked for by a test)."""


class Counts(NamedTuple):
    """What a run has evaluated so far (a pytree of numbers)."""

    forward_rows: int  # training rollouts run forward
    gradient_rows: int  # training rows run with their gradient
    validation_rows: int  # validation rollouts (not part of the budget)
    iterations: int  # iterations the method ended


class Oracle:
    """Counts, budgets, logs and replays the evaluations of one tuning run (see the module)."""

    def __init__(self, tuner, log: list | None = None, on_iterate: Callable | None = None, mode: str | None = None):
        self.tuner = tuner
        self.mode = mode  # the gradient mode ("forward" | "reverse"; None: the tuner's)
        s = tuner.settings
        self.budget = float(s.budget)
        self.spent = 0.0  # training rollouts so far (forward rows + gradient rows at their cost)
        self.gradient_sizes: dict[int, int] = {}  # batch size -> gradient rows run at that size
        self.log: list[dict] = list(log or [])
        self.replayed = 0  # entries of the log answered so far
        self.counts = Counts(0, 0, 0, 0)
        self.on_iterate = on_iterate

    # -- accounting -----------------------------------------------------------------------------

    @property
    def replaying(self) -> bool:
        return self.replayed < len(self.log)

    def _answer(self, kind: str, query: dict, cost: float, compute: Callable[[], dict]) -> dict:
        if kind != "validation" and self.spent + cost > self.budget * (1 + 1e-12):
            raise Budget
        if self.replaying:
            entry = self.log[self.replayed]
            if entry["kind"] != kind or entry["query"] != query:
                raise ConfigError(
                    f"the tuning log does not match this run at entry {self.replayed} ({entry['kind']} there, {kind} "
                    "now): the folder holds another run's evaluations; use another --out"
                )
            self.replayed += 1
            return entry["result"]
        result = compute()
        self.log.append({"kind": kind, "query": query, "result": result})
        self.replayed = len(self.log)
        return result

    # -- what a method asks ---------------------------------------------------------------------

    def values(self, thetas, indices) -> np.ndarray:
        """The losses (G,) of thetas (G, P) on the samples `indices` (G x n forward rows)."""
        thetas = np.asarray(thetas, np.float64)
        n = len(indices)
        query = {"thetas": thetas.tolist(), "indices": [int(indices[0]), int(indices[-1]), n]}

        def compute():
            return {"values": np.asarray(self.tuner.evaluate_many(thetas, indices), np.float64).tolist()}

        out = self._answer("values", query, thetas.shape[0] * n, compute)
        self.counts = self.counts._replace(forward_rows=self.counts.forward_rows + thetas.shape[0] * n)
        self.spent += thetas.shape[0] * n
        return np.asarray(out["values"])

    def value_and_grad(self, theta, indices, multipliers=None) -> tuple[float, np.ndarray, dict]:
        """(loss, gradient (P,), aux) at theta on the samples `indices` (n gradient rows); multipliers
        (lam, rho): of the chance constraint's augmented Lagrangian."""
        theta = np.asarray(theta, np.float64)
        n = len(indices)
        query = {"theta": theta.tolist(), "indices": [int(indices[0]), int(indices[-1]), n]}
        if multipliers is not None:
            query["multipliers"] = [float(m) for m in multipliers]

        def compute():
            value, aux, grad = self.tuner.value_and_grad(theta, indices, self.mode, multipliers)
            aux = {k: float(v) for k, v in aux.items()}
            return {"value": float(value), "grad": np.asarray(grad, np.float64).tolist(), "aux": aux}

        cost = self.tuner.grad_cost(n) * n
        out = self._answer("gradient", query, cost, compute)
        self.counts = self.counts._replace(gradient_rows=self.counts.gradient_rows + n)
        self.gradient_sizes[n] = self.gradient_sizes.get(n, 0) + n
        self.spent += cost
        return out["value"], np.asarray(out["grad"]), out["aux"]

    def validate(self, theta) -> tuple[float, float | None]:
        """(the validation loss, the chance constraint's surrogate there or None) at theta (n_val
        forward rollouts, outside the training budget)."""
        theta = np.asarray(theta, np.float64)
        idx = self.tuner.val_indices()

        def compute():
            value, aux = self.tuner.evaluate(theta, idx)
            out = {"value": float(value)}
            if "constraint" in aux:
                out["constraint"] = float(aux["constraint"])
            return out

        out = self._answer("validation", {"theta": theta.tolist()}, 0.0, compute)
        self.counts = self.counts._replace(validation_rows=self.counts.validation_rows + len(idx))
        return out["value"], out.get("constraint")

    def iterate(self, theta, value: float, **extra: Any) -> None:
        """The method ended an iteration at theta (its training loss there: `value`)."""
        self.counts = self.counts._replace(iterations=self.counts.iterations + 1)
        if self.on_iterate is not None:
            self.on_iterate(np.asarray(theta, np.float64), float(value), extra)
