#!/usr/bin/env bash
# The benchmark to run on a machine with a GPU, in under 5 minutes: the forward rows in float32,
# sampled mode, at N = 4096, 65536 and 10^6; one value-and-gradient row; `omnijax mc` at N = 10^6 in
# the largest chunk that fits the device's memory (`python -m benchmarks --gpu`, `benchmarks.settings.gpu`).
# It writes OUT/bench.json, OUT/table.md and OUT/manifest.json (OUT: the first argument, default
# runs/bench_gpu). Any further arguments go to `python -m benchmarks`, e.g. --sizes 4096 1000000.
# Run it from anywhere in a clone: it runs from the clone's root, where `benchmarks/` is importable.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-runs/bench_gpu}"
shift || true
python -c "import jax, sys; d = jax.devices(); print('devices:', d); sys.exit(0 if d[0].platform == 'gpu' else 1)" \
  || { echo "gpu_bench.sh: JAX sees no GPU here (pip install -U 'jax[cuda12]')" >&2; exit 1; }
exec python -m benchmarks --gpu --out "$out" --quiet "$@"
