"""omnijax's application layer: the `omnijax` command and what it runs, built on `omnijax`
(which never imports it). One subpackage per job, and the modules every job uses.
`python -m tuning` is the `omnijax` command.

Modules:

  mc             Monte Carlo evaluation: distributions, the per-sample rollout, the sharded evaluator,
                 chunked resumable runs, intervals and certificates, importance sampling
  tune           gain tuning through the simulator: the cost, the parameterisation, the tuner, baselines
  falsify        the worst scenario of a scenario set, by gradients; counterexample-guided tuning
  study          `omnijax study`: the paper reproduced and its open questions answered in one report
  bench          `omnijax bench`: what rollouts, gradients and Monte Carlo cost, against NumPy and scipy
  cli            the `omnijax` command: dispatch, the synopses, the process's start
  __main__       `python -m tuning`
  simulate       `omnijax simulate`, the one-run command
  xla            XLA's options, set once when a process starts (multi-output fusion)
  io             persistence: atomic writes, JSON, .npz, CSV, TOML, figures, manifests
  runs           run folders: one config per folder (`claim`), checkpoints
  provenance     what a manifest holds: git commit, machine, versions, devices
  lock           one process per run folder
  cluster        several processes: JAX's multi-process runtime, gathers, the writing process
  launch         `omnijax launch --local P`
  compile_cache  JAX's persistent compilation cache
  readme         the README blocks that commands write
  plots          the figures of one rollout
  optim          optax's update under strict dtype promotion
"""
