"""Gain tuning through the simulator.

Modules:

  cost        the per-sample cost: tracking, a relaxed log-barrier on the BLF margins, effort
  params      theta <-> gains (log, or bounded-sigmoid), which gains are tuned
  objective   the loss of a batch of scenarios as a pure jitted function of theta, its gradients
  tuner       `[tune]` and `Tuner`: the problem every method solves, k_a's feasibility limits
  oracle      the one door of every evaluation: counted, budgeted, logged and replayed
  methods     L-BFGS (the default), Adam, CMA-ES and random search
  chance      the chance constraint: its CVaR surrogate, the augmented Lagrangian, the certificate
  loop        the run on disk: validation, the best gains, resume, the outputs
  report      the start and the tuned gains on fresh test samples, with paired cost differences
  plots       learning curves
  command     `omnijax tune`
"""

from tuning.tune.tuner import METHODS, TEST_OFFSET, VAL_OFFSET, Tuner, TuneSettings

__all__ = ["METHODS", "TEST_OFFSET", "VAL_OFFSET", "TuneSettings", "Tuner"]
