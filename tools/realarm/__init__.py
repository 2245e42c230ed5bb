"""Tools for a real arm's serial line: what a host program says to the drive unit and when.

:mod:`.spy` (a pseudo-terminal that logs every byte), :mod:`.exchanges` (a session log
read as the unit saw it), :mod:`.replay` and :mod:`.replay_diff` (a recorded session sent
again, and what differs), :mod:`.timing` (the model's timing fitted to a session),
:mod:`.grasp` (grasping with a real arm and two cameras).
"""
