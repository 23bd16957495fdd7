"""omnijax's application layer: the `omnijax` command and what it runs, built on `omnijax`
(which never imports it). One subpackage per job, and the modules every job uses.
`python -m tuning` is the `omnijax` command.

Modules:

  mc             Monte Carlo evaluation: distributions, the per-sample rollout, the sharded evaluator,
                 chunked resumable runs, intervals and certificates, importance sampling
  tune           gain tuning through the simulator: the cost, the parameterisation, the tuner, baselines
  falsify        the worst scenario of a scenario set, by gradients; counterexample-guided tuning
  study          `omnijax study`: the paper reproduced and its open questions answered in one report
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
  compile_cache  JAX's persistent compilation cache, and the one listener that counts compilations
  timing         how the tuner, the falsifier and the benchmarks time calls and count compilations
  readme         the README blocks that commands write
  plots          the figures of one rollout
  optim          optax's update under strict dtype promotion
  systems        Monte Carlo, tuning and falsification of any `omnijax.system.System`, from Python
  system_batch   the batches they run: samples drawn, the system checked once, sharded summaries
  system_file    a user's system from a file (`--system FILE.py:FUNCTION`, `[system]`) and its tables
  system_commands  simulate, mc, tune and falsify of a user's system: run folders, resume, output

The benchmark harness is not here: `benchmarks/` in a clone (`python -m benchmarks`), which imports
this package and is never imported by it.
"""
