"""Gain tuning through the differentiable simulator.

cost        the per-sample cost: tracking, a relaxed log-barrier on the BLF margins, effort
params      theta <-> gains (log or bounded-sigmoid), which gains are tuned
objective   the minibatch loss as a pure jitted function of theta, and its gradients
tuner       `[tune]`, `TuneState` and `Tuner` (init / update / validate)
loop        the run on disk: one checkpoint per step, resume, the outputs
report      the start and tuned gains on fresh test samples
baseline    random search over the same parameterisation (a derivative-free reference)
plots       learning curves
command     `omnijax tune`
"""

from tuning.tune.tuner import TEST_OFFSET, VAL_OFFSET, Tuner, TuneSettings, TuneState

__all__ = ["TEST_OFFSET", "VAL_OFFSET", "TuneSettings", "TuneState", "Tuner"]
