"""Programs that print figures, each run as ``python -m tools.bench.NAME`` (no pass/fail
unless it says so): campaign speed (:mod:`.speed`), the driver, the twin, vision, the
knowledge base, the marker's occlusion and wrist roll, random policies in the Gymnasium
environment beside the paper memory (:mod:`.gym`), and the acceptance figures.
"""
