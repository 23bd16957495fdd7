"""omnijax's application layer: the `omnijax` command and what it runs, built on `omnijax`
(which never imports it). One subpackage per job:

  mc        Monte Carlo evaluation: distributions, the per-sample rollout, the sharded evaluator,
            chunked resumable runs, intervals and certificates, importance sampling
  tune      gain tuning through the simulator: the cost, the parameterisation, the tuner, baselines
  falsify   the worst scenario of a scenario set, by gradients; counterexample-guided tuning
  study     `omnijax study`: the paper reproduced and its open questions answered in one report
  bench     `omnijax bench`: what rollouts, gradients and Monte Carlo cost, against NumPy and scipy

and three modules that every job uses: `io` (atomic files, JSON, checkpoints, run-folder guards,
manifests), `plots` (the figures of one rollout) and `cli` (dispatch; `simulate` is the one-run
command). `python -m tuning` is the `omnijax` command.
"""
