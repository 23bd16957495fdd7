"""Monte Carlo evaluation: scenario distributions, the per-sample rollout, the batched sharded
evaluator, chunked runs on disk, and honest statistics.

Modules:

  config      `[sampling]`, `[rare]` and `MonteCarlo` (a parsed config), `load`, `from_dict`
  scenarios   distribution tables, the canonical draw u_i of sample i, `ScenarioSpace`
  start       the initial-state box: Theorem 1's precondition, the exact z2(0) extent, the k_a limit
  sample      the pure per-sample rollout shared with tuning and falsification (`Problem`, `rollout`)
  evaluator   the jitted, vmapped, sharded batch (`Evaluator`)
  memory      what a chunk or saved trajectories take, estimated before anything is allocated
  runner      chunks on disk, resume, `summary.json`, `samples.npz`, `sample_config`
  outcomes    P(hold) by family, distributions of the outcomes, one table row (`outcome`)
  stats       binomial intervals, the certificate and the sample-size planner
  fmt         how every table prints P(violation) and its interval
  rare        cross-entropy importance sampling of P(violation)
  plots       envelopes, margin histograms, the estimate against N
  command     `omnijax mc` and `omnijax export-sample`
"""

from tuning.mc import outcomes
from tuning.mc.config import MonteCarlo, Rare, Sampling, from_dict, load
from tuning.mc.evaluator import Evaluator, flatten_summary, stack_controllers
from tuning.mc.outcomes import outcome, satisfaction
from tuning.mc.runner import evaluate, run, sample_config

__all__ = [
    "Evaluator",
    "MonteCarlo",
    "Rare",
    "Sampling",
    "evaluate",
    "flatten_summary",
    "from_dict",
    "load",
    "outcome",
    "outcomes",
    "run",
    "sample_config",
    "satisfaction",
    "stack_controllers",
]
