"""Grasp campaigns on the twin: strategies side by side on the same placements.

:mod:`.run` (the configuration and the run), :mod:`.journal` (every trial on disk as it
ends), :mod:`.report` (the table, the result files and the plots), :mod:`.recording`
(the frames of chosen grasps, ``--record``).
"""
