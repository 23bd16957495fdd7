"""`python -m tuning ...` is the `omnijax` command."""

import sys

from tuning.cli import main

sys.exit(main())
