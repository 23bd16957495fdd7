"""omnijax's application layer: the `omnijax` command and what it runs, built on `omnijax`
(which never imports it). One subpackage per job:

  mc        Monte Carlo evaluation: distributions, the per-sample rollout, the sharded evaluator,
            chunked resumable runs, intervals and certificates, importance sampling
  tune      gain tuning through the simulator: the cost, the parameterisation, the tuner, baselines
  falsify   the worst scenario of a scenario set, by gradients; counterexample-guided tuning
  study     `omnijax study`: the paper reproduced and its open questions answered in one report

and the modules that every job uses: `io` (atomic files, JSON, checkpoints, run-folder guards,
manifests), `plots` (the figures of one rollout), `timing` (how the tuner, the falsifier and the
benchmarks time and count compilations) and `cli` (dispatch; `simulate` is the one-run command).
`python -m tuning` is the `omnijax` command. The benchmark harness is not here: `benchmarks/` in a
clone (`python -m benchmarks`), which imports this package and is never imported by it.
"""
