"""Falsification: the worst scenario of a scenario set, found by gradients through the simulator.

Modules:

  objective        the box in unit coordinates, the soft-minimum of the margins, the jitted PGD step
  search           `Falsifier`: gradient search, random search at the same budget, bisection over d_max
  outputs          worst.toml (replayed by `omnijax simulate`), result.json, figures
  counterexample   falsify -> tune -> falsify rounds
  plots            the best margin found against the budget
  command          `omnijax falsify`
"""

from tuning.falsify.objective import M_FLOOR, FalsifySettings, SoftMin
from tuning.falsify.search import Falsifier, load, smallest_breaking_d_max

__all__ = ["M_FLOOR", "Falsifier", "FalsifySettings", "SoftMin", "load", "smallest_breaking_d_max"]
