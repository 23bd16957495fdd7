"""The benchmark harness: what a batch of rollouts, a gradient and a Monte Carlo run cost on this
machine, against the tools a user would otherwise reach for, in one run. Not installed with the
package (the wheel holds `omnijax` and `tuning`); run it from a clone's root:

    python -m benchmarks [--out runs/bench] [--quick] [--gpu] [--sizes 1 256 4096 65536] [--T 45]
                         [--repeats 3] [--baseline-n 4096] [--grad-batch 256] [--grad-T 45]
                         [--mc-sizes 10000] [--process-n 32768] [--sections S ...]
                         [--mc-config FILE] [--tune-config FILE] [--readme README.md] [--quiet]
    python -m benchmarks --table docs/bench.json [--readme README.md]   # the tables of a saved result

(the defaults shown; --quick: N = 8 and 64, T = 0.5 s, `BenchSettings.quick`). The runtime options
of `omnijax` apply too (--cpu-devices, --compile-cache, --no-compile-cache, the multi-process
options). `benchmarks` may import `tuning` and `omnijax`; they import nothing of it
(tests/test_layout.py). How it times (best-of, side-by-side rounds, AOT compilation, peak memory,
the compilation counter, the load average) is `tuning.timing`, shared with the tuner and the
falsifier.

Sections of the result (`run.run`; also `bench.json` and `table.md` in --out, with `manifest.json`):

  forward    `jit(vmap(simulate))`, summary only, sample-steps/s = N * n_steps / run time, for every
             dtype x mode x N, on one JAX device; compilation timed apart (AOT lower + compile);
             a first run, then the best of `repeats` runs (when a run takes over
             `tuning.timing.LONG_RUN_S`, the first run alone: the N = 65536 rows); the N =
             baseline_n batch sharded over every JAX device as an extra row.
  baselines  on the same scenarios (`batch`): the same RK4 loop hand-vectorised in NumPy over the
             batch (`numpy_loop`, float32 and float64, at N = baseline_n); scipy's `solve_ivp` and
             python-control's `input_output_response`, one scenario at a time (`ivp`; a few
             scenarios timed, the per-scenario cost extrapolated to sample-steps/s at the same dt);
             each with its accuracy: the max abs final-state error against a float64 DOP853
             solution (rtol 1e-10, atol 1e-12) of the same scenarios. The NumPy loop and the
             multi-device row are timed in the same rounds as the omnijax row they are compared
             with (`rounds`: wall time and the process's CPU time); the goals use those ratios.
  diffrax    opt-in (--sections diffrax; the optional extra, skipped rows without it): the same
             closed loop on diffrax, on the baselines' batch (`diffrax_baseline`): RK4 and Tsit5 at
             dt0 = dt, Tsit5 adaptive, float32 and float64, with compile and run time, CPU/wall,
             steps taken and the accuracy against the DOP853 reference; and a plain tracking
             cost's value-and-gradient with respect to the gains, diffrax RK4 against omnijax
             (checkpoint on and off), each against its own forward evaluation in the same rounds,
             with XLA's peak memory and the two gradients' agreement.
  gradient   on the tuning config (--tune-config, default the built-in study's): one forward
             evaluation of the tuning cost, one reverse-mode value-and-gradient (two-level
             checkpointing) and one forward-mode one, timed in the same rounds; run and compile
             time, and peak memory as XLA's compiled memory analysis reports it (arguments +
             outputs + temporaries of the program).
  compile    compile time of every entry point, and the recompile check: the compiled rollout is
             called again with other gains, disturbances and initial states, and the XLA
             compilations (`jax.monitoring`'s backend-compile events, `tuning.timing.CompileCounter`)
             are counted before and after.
  scaling    run time against N (the forward rows) and against T (a few horizons at N =
             scaling_n): the log-log slope, 1 for linear.
  levers     static settings against their defaults, run in turn in the same rounds: the scan's
             unroll (forward), XLA fusion boundaries (`SimSettings.fusion_boundaries`, forward
             and reverse-mode gradient), two-level checkpointing (reverse-mode gradient).
  mc         `omnijax mc` end to end (`tuning.mc.run`, no plots) on the Monte Carlo config
             (--mc-config, default the built-in study's) at a few N, and the time 10^6 scenarios
             would take at the largest N's throughput.
  processes  the same `omnijax mc` run as 1 process with every core's device, 1 process per core,
             and 1 process per core with every core's device (`omnijax launch --local`; `processes`).
  cache      `omnijax simulate`, `mc` and `tune` run twice as fresh processes on one new persistent
             compilation cache: wall, compile seconds, hits and misses of each run (`cache`).
  goals      each goal of the benchmark issues against the measurement (`goals`).

Every forward row also holds `per_step`: the kernels and element-ops of one step of its compiled
scan (`kernels`).

Absolute timings on a shared CPU are disturbed by other processes: ratios are measured side by side
in this one process and the load average is recorded with every section.

Modules:

  launch_cost  `python -m benchmarks.launch_cost`: launch's CPU per sample, pinned and not, against one process
  system_cost  `python -m benchmarks.system_cost`: the paper's fast path against the loop through the contract
  suite_profile  a pytest plugin: each test's wall, CPU, child CPU, tracing, lowering and compile seconds
  settings     `BenchSettings` (and its `quick` preset), `gpu` (the GPU preset), `check`, the configs the
               sections run on (`mc_tables`, `tune_tables`, `mc_chunk`)
  kernels      kernels and element-ops per scan step, from a compiled program's HLO
  batch        the scenarios every implementation rolls out (`draw_batch`), omnijax's batched rollout
  numpy_loop   the hand-vectorised NumPy RK4 loop (`ClosedLoop`, `numpy_rollout`)
  ivp          solve_ivp and python-control, one scenario at a time
  forward      the forward rows, the multi-device row, scaling
  baselines    the baselines section: NumPy, solve_ivp and python-control rows with their accuracy
  diffrax_baseline  the diffrax section: the closed loop as a diffrax vector field, its rows
  gradient     the gradient section and the levers
  compilation  compile times and the recompile check
  monte_carlo  the mc section
  processes    the processes section: 1 process against several (`omnijax launch --local`)
  cache        the cache section: first and second runs on one persistent compilation cache
  goals        each goal against the measurement
  report       the Markdown tables (`markdown`, also of an older saved bench.json)
  headline     the README's Performance block (`headline`)
  run          `run`: the sections in order
  command      the command line (`parser`, `settings`, `command`, `main`)
  __main__     `python -m benchmarks`
  tune_benchmark  the tuning benchmark's bookkeeping, goals, tables and figure
               (`experiments/tune_benchmark.py` runs it)
  predictor    the tables and the figure of the BLF law's predictor over the input delay
               (`experiments/predictor.py` runs it)
"""
