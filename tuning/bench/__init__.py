"""`omnijax bench` (see `tuning.bench.run`)."""
