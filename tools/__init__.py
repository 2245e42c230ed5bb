"""The project's programs, in sub-packages by job; they may import every other part.

* :mod:`tools.cli`: the ``rvm2`` command (``python -m tools.cli``), one module per group of
  subcommands;
* :mod:`tools.campaign`: grasp campaigns on the twin (run, journal, report, recordings);
* :mod:`tools.sweep`: matrices of campaigns (the spec, the run, the summary, the memories'
  comparison);
* :mod:`tools.realarm`: tools for a real arm's line (spy, replay, the timing fit, grasping);
* :mod:`tools.bench`: programs that print figures (benchmarks, acceptance figures).

Shared by them: :mod:`tools.arms` (the one way to get an arm), :mod:`tools.processes` (the
worker processes), :mod:`tools.rundir` (the folders runs write and their file names),
:mod:`tools.scene_doc` (``docs/scene.md``).
"""

from pathlib import Path

#: The checkout the tools run from: sweep files, docs and results are found from it.
ROOT = Path(__file__).resolve().parent.parent
