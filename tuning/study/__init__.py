"""`omnijax study`: the paper reproduced, its open questions answered, one report.

Modules:

  config    the built-in study (`DEFAULT`), `[study]`, the configs of its parts
  parts     the nine parts: paper, mc, tune, sweeps, baselines, saturation, sensing, laws, robot
  laws      the laws part: the BLF law against a tuned PID and sliding-mode law
  laws_report     the laws part's section of the report
  sensing         the sensing part: noise, delay, encoders
  sensing_report  the sensing part's section of the report
  robot           the robot part: chance-constrained gains over sensing distributions, certified
  robot_report    the robot part's tables and section of the report
  batches   the sweep every grid uses: G points on the same samples in equal blocks
  runner    the resumable run, the report's files, the README block
  report    the Markdown of the headline and the report, from the parts' results only
  plots     sweep heatmaps, baselines, saturation, sensing, the laws and robot parts
  command   `omnijax study`
"""

from tuning.study.config import DEFAULT, PARTS, Study, StudySettings, from_dict, load
from tuning.study.runner import run, update_readme

__all__ = ["DEFAULT", "PARTS", "Study", "StudySettings", "from_dict", "load", "run", "update_readme"]
