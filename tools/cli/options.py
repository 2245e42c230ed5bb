"""The one check of every numeric option of ``rvm2``: finite and in range, or a usage error.

:func:`number` makes the argparse ``type`` of an option: ``nan``, ``inf``, a value
outside its range or no number at all is refused by argparse itself (exit 2, the
message naming the option: ``argument --tolerance: 'nan' is not a finite number``),
before anything opens a port or moves an arm. Each option's upper bound is named here
once, with its reason: a bound far above any real use, below where the program would
overflow, allocate without end or run for ever.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from sim_twin.line import MAX_REPLY_DELAY_S  # the fault plan's own bound (sim_twin is cheap: no PyBullet)

#: Seeds: numpy's legacy ``RandomState`` (the narrowest seed consumer here) takes 32 bits.
MAX_SEED = 2**32 - 1
#: Grasps of one campaign: every record is held in memory and in the journal (a million
#: records is ~1 GB); the longest campaign measured ran 600.
MAX_TRIALS = 1_000_000
#: Worker processes: each loads its own twin (~150 MB); far above this 2-core machine.
MAX_WORKERS = 256
#: SP speed levels of the Movemaster (0..9; a model may cap them lower, checked later).
SPEED_RANGE = (0, 9)
#: Seconds a command waits (a reply, a frame pair): an hour is beyond any real wait and
#: far below what ``threading``'s timeouts overflow on.
MAX_WAIT_S = 3600.0
#: A count of lines, frames or listed items: far above a session's, well inside memory.
MAX_COUNT = 1_000_000_000
#: Whole probe sessions ``fit-timing --repeat`` records: each is minutes on a real arm.
MAX_PROBE_REPEAT = 1000
#: Baud rates: RS-232 adapters stop at a few Mbaud (the Movemaster runs 9600).
MAX_BAUD = 4_000_000
#: Millimetres of a pose tolerance: the arm's whole reach is well under a metre.
MAX_TOLERANCE_MM = 1000.0
#: A relative tolerance (a fraction): 10 is ten times the value itself, anything beyond accepts everything.
MAX_FRACTION = 10.0
#: The real clock's speed-up factor of the virtual controller.
MAX_CLOCK_SCALE = 1000.0
#: Frames per second of an image folder or a request.
MAX_FPS = 1000.0
#: Seconds a recording may last: a day.
MAX_RECORD_S = 86_400.0
#: Camera indices probed by ``rvm2 cameras``.
MAX_CAMERA_INDEX = 64


def number(kind: type = float, *, ge: float | None = None, gt: float | None = None, le: float | None = None,
           lt: float | None = None, unit: str = "") -> Callable[[str], float | int]:
    """An argparse ``type``: ``kind`` (``float`` or ``int``) parsed from the text, finite,
    within the bounds given (``ge`` >=, ``gt`` >, ``le`` <=, ``lt`` <); an
    :class:`argparse.ArgumentTypeError` saying what is wanted otherwise."""
    what = ("a whole number" if kind is int else "a finite number") + (f" of {unit}" if unit else "")
    bounds = [f">= {ge:g}" if ge is not None else "", f"> {gt:g}" if gt is not None else "",
              f"<= {le:g}" if le is not None else "", f"< {lt:g}" if lt is not None else ""]
    wanted = what + (" " + " and ".join(b for b in bounds if b) if any(bounds) else "")

    def parse(text: str) -> float | int:
        try:
            value = kind(text.strip())
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        if ((ge is not None and not value >= ge) or (gt is not None and not value > gt)
                or (le is not None and not value <= le) or (lt is not None and not value < lt)):
            raise argparse.ArgumentTypeError(f"{text!r} is out of range: want {wanted}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its own messages
    parse.kind, parse.bounds = kind, {"ge": ge, "gt": gt, "le": le, "lt": lt}  # type: ignore[attr-defined] - for the tests
    return parse


#: The options several commands share.
seed = number(int, ge=0, le=MAX_SEED)
speed_level = number(int, ge=SPEED_RANGE[0], le=SPEED_RANGE[1], unit="speed level")
wait_seconds = number(float, gt=0, le=MAX_WAIT_S, unit="seconds")
workers = number(int, ge=1, le=MAX_WORKERS, unit="processes")
trials = number(int, ge=1, le=MAX_TRIALS, unit="trials")


__all__ = ["MAX_BAUD", "MAX_CAMERA_INDEX", "MAX_CLOCK_SCALE", "MAX_COUNT", "MAX_FPS", "MAX_FRACTION",
           "MAX_PROBE_REPEAT", "MAX_RECORD_S", "MAX_REPLY_DELAY_S", "MAX_SEED", "MAX_TOLERANCE_MM", "MAX_TRIALS",
           "MAX_WAIT_S", "MAX_WORKERS", "SPEED_RANGE", "number", "seed", "speed_level", "trials", "wait_seconds",
           "workers"]
