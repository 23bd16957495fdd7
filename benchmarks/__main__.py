"""`python -m benchmarks` from a clone's root (`benchmarks.command`)."""

from benchmarks.command import main

raise SystemExit(main())
