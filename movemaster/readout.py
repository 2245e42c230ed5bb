"""Read-outs the driver can trust: validated, and asked again before anything is declared.

One lost or garbled byte of a reply must not turn a correct motion into a false
``SyncError``, a false "error mode I: power-cycle", or an accepted pose with pitch -900;
at 5 % of the reply bytes lost, not even when several replies in a row lose the same
byte. Read-outs (WH, ER, PR, CR, DR) change nothing on the unit, so they may be
repeated; motions never are. The rules:

* **Validation** (:func:`pose_problem`, :func:`word_problem`): a reply must parse (exactly
  five numbers for a pose, one integer for a counter or register, 0/1/2 for ER) and be
  plausible for the robot model: the tool point within the model's reach of the shoulder
  axis (plus :data:`REACH_SLACK_MM`), pitch within the sum of the shoulder, elbow and
  wrist-pitch ranges, roll within the roll range (each plus :data:`ANGLE_SLACK_DEG`); a
  counter or register value within a signed 16-bit word.
* **Ask again** (:func:`read_judged`): an invalid reply, a timeout, or a set of replies
  that cannot be believed yet is asked again, at most :data:`READOUT_ATTEMPTS` times,
  draining the line between; :data:`SILENT_REPLIES` timeouts in a row that brought
  nothing at all end it at once (a silent unit is not a noisy line).
* **Believe** (the judges, pure functions of the plausible replies so far): an ordinary
  reply (ER 0) is believed at once; an unusual one (ER 1 or 2) once
  :data:`CONFIRMATIONS` replies agree (:func:`judge_scalar`). A WH checked against the
  host's joint count (:func:`judge_pose`) is judged field by field, because a lost byte
  spoils one field and leaves the other four: the pose is in step when each field's
  value closest to the expected one, taken from any reply, makes a pose within the
  tolerance (at 5 % byte loss a whole 31-byte reply survives one time in five, each
  field seven times in ten); a disagreement is believed only when every field has a
  value that :data:`POSE_CONFIRMATIONS` replies agree on and no other value has as many.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Sequence
from typing import TypeVar

from .commands import WORD_RANGE
from .errors import CommunicationTimeout, ProtocolError
from .model import RobotModel
from .transport import LineTransport

log = logging.getLogger(__name__)
T = TypeVar("T")
PoseTuple = tuple[float, float, float, float, float]

#: Replies asked for one read-out at most. At 5 % of the reply bytes lost a WH checked
#: against the joint count is believed after 2.5 replies on average (50,000 of 50,000
#: read-outs within 20), and a real 8 mm disagreement is declared after 9.2 (1,994 of
#: 2,000; 3 unresolved); at 2 % lost and 2 % garbled 2 of 50,000 in-step read-outs and 17
#: of 2,000 real disagreements stay unresolved [measured: Monte Carlo of the emulator's
#: fault injection on WH replies, ``tests/test_readout.py`` runs 2,000 of them].
READOUT_ATTEMPTS = 20
#: Timeouts in a row with nothing at all received after which a read-out gives up: a
#: reply that lost bytes still brings the rest; one that brings nothing twice is silence.
SILENT_REPLIES = 2
#: Agreeing replies that make an unusual ER, CR or DR value believed. A garbled ER '0'
#: reads '1' or '2' with probability garble/7 per reply; three agreeing garbles at 2 %
#: garble are about 3e-8 per read-out.
CONFIRMATIONS = 3
#: Agreeing copies of every field that make a WH disagreeing with the joint count
#: believed. With 3, copies that lost the same byte made 33 false disagreements in 50,000
#: in-step read-outs at 5 % drop (12 replies at most); with 4, none in 50,000 at 5 % drop
#: or at 2 % drop and 2 % garble [measured as above].
POSE_CONFIRMATIONS = 4
#: How long the line must stay quiet before a read-out is asked again, seconds.
READOUT_QUIET_S = 0.05
#: A WH/PR tool point may lie this far beyond the model's reach, mm (rounding, tool length).
REACH_SLACK_MM = 5.0
#: Pitch and roll may lie this far beyond the joint ranges' sums, degrees.
ANGLE_SLACK_DEG = 1.0
#: Two pose replies within this distance are "the same reply" (WH prints 0.1 mm / deg).
SAME_REPLY_MM = 0.15
SAME_REPLY_DEG = 0.15
#: Field values are counted as equal to this many decimals (the wire prints one).
_FIELD_DECIMALS = 3


def pose_problem(model: RobotModel, pose: Sequence[float], *, allow_zero: bool = False) -> str | None:
    """Why ``pose`` (x, y, z, pitch, roll) cannot be a pose of ``model``; None if it can.

    ``allow_zero``: all zeros is acceptable (PR of an empty slot [guess]).
    """
    if len(pose) != 5 or not all(math.isfinite(v) for v in pose):
        return f"a pose needs five finite numbers, got {tuple(pose)!r}"
    x, y, z, p, r = pose
    if allow_zero and not any(pose):
        return None
    (_, _), (s_lo, s_hi), (e_lo, e_hi), (p_lo, p_hi), (r_lo, r_hi) = model.joint_limits_deg
    lo, hi = s_lo + e_lo + p_lo - ANGLE_SLACK_DEG, s_hi + e_hi + p_hi + ANGLE_SLACK_DEG
    if not lo <= p <= hi:
        return f"pitch {p:g} deg is outside what the {model.name}'s joints can make ({lo:g}..{hi:g})"
    if not r_lo - ANGLE_SLACK_DEG <= r <= r_hi + ANGLE_SLACK_DEG:
        return f"roll {r:g} deg is outside the {model.name}'s roll range ({r_lo:g}..{r_hi:g})"
    radial = math.hypot(x, y) - model.shoulder_offset_mm
    height = z - model.base_to_shoulder_mm
    reach = model.upper_arm_mm + model.forearm_mm + model.hand_mm + REACH_SLACK_MM
    far = math.hypot(radial, height)
    if far > reach:
        return f"the tool point ({x:g}, {y:g}, {z:g}) mm is {far:.0f} mm from the shoulder, beyond the " \
               f"{model.name}'s reach of {reach:.0f} mm"
    return None


def word_problem(value: int) -> str | None:
    """Why ``value`` cannot be a counter or register value; None if it can."""
    lo, hi = WORD_RANGE
    return None if lo <= value <= hi else f"{value} is outside a 16-bit word ({lo}..{hi})"


def same_pose(a: Sequence[float], b: Sequence[float]) -> bool:
    """True if two pose replies are the same reply (within the wire's rounding)."""
    mm = math.dist(a[:3], b[:3])
    deg = max(abs((u - v + 180.0) % 360.0 - 180.0) for u, v in zip(a[3:], b[3:]))
    return mm <= SAME_REPLY_MM and deg <= SAME_REPLY_DEG


# -- the judges: pure functions of the plausible replies read so far -----------------------------
def judge_scalar(values: Sequence[T], *, ordinary: Callable[[T], bool] | None = None,
                 same: Callable[[T, T], bool] | None = None, confirmations: int = CONFIRMATIONS) -> T | None:
    """The value to believe from ``values`` (oldest first), or None to ask again.

    The last value is believed at once if ``ordinary`` says so (default: always);
    otherwise a value is believed once ``confirmations`` of the values agree with it
    (``same``, default ``==``), not necessarily in a row.
    """
    if not values:
        return None
    last = values[-1]
    if ordinary is None or ordinary(last):
        return last
    same = same or (lambda a, b: a == b)
    if sum(1 for v in values if same(v, last)) >= confirmations:
        return last
    return None


def _field_gap(i: int, a: float, b: float) -> float:
    """How far apart two values of pose field ``i`` are (angles wrap at 360 degrees)."""
    return abs((a - b + 180.0) % 360.0 - 180.0) if i >= 3 else abs(a - b)


def fit_expected(poses: Sequence[Sequence[float]], expected: Sequence[float]) -> PoseTuple | None:
    """The pose made of each field's value closest to ``expected`` among ``poses``
    (None if there are none): what the replies say if the arm is where it should be.

    No count is asked of the closest value: a copy that is not the expected value nor
    close to it comes from a lost or garbled byte far more often than a real offset of a
    few tenths (letting a value confirmed by other replies outweigh it made 8 false
    disagreements in 50,000 in-step read-outs at 5 % drop instead of 1)."""
    if not poses:
        return None
    return tuple(min((p[i] for p in poses), key=lambda v: _field_gap(i, v, expected[i]))  # type: ignore[return-value]
                 for i in range(5))


def confirmed_fields(poses: Sequence[Sequence[float]], *, confirmations: int = POSE_CONFIRMATIONS) -> PoseTuple | None:
    """The pose whose every field ``confirmations`` of ``poses`` agree on (and no other
    value of that field as many), or None."""
    out: list[float] = []
    for i in range(5):
        ranked = Counter(round(p[i], _FIELD_DECIMALS) for p in poses).most_common(2)
        if not ranked or ranked[0][1] < confirmations or (len(ranked) > 1 and ranked[1][1] == ranked[0][1]):
            return None
        out.append(ranked[0][0])
    return tuple(out)  # type: ignore[return-value]


def judge_pose(poses: Sequence[Sequence[float]], expected: Sequence[Sequence[float]],
               fits: Callable[[PoseTuple, Sequence[float]], bool], *,
               confirmations: int = POSE_CONFIRMATIONS) -> PoseTuple | None:
    """The pose to believe from the plausible ``poses`` read so far, or None to ask again.

    With ``expected`` poses: the first one that :func:`fit_expected` fits (``fits(pose,
    expected)``: within the caller's tolerance), else a pose :func:`confirmed_fields`
    confirms. Without: the last pose at once (nothing to judge it by but plausibility)."""
    if not poses:
        return None
    if not expected:
        return tuple(poses[-1])  # type: ignore[return-value]
    for e in expected:
        fitted = fit_expected(poses, e)
        if fitted is not None and fits(fitted, e):
            return fitted
    return confirmed_fields(poses, confirmations=confirmations)


# -- asking ----------------------------------------------------------------------------------------
def read_judged(
    transport: LineTransport,
    line: str,
    parse: Callable[[str], T],
    judge: Callable[[list[T]], T | None],
    *,
    problem: Callable[[T], str | None] | None = None,
    attempts: int = READOUT_ATTEMPTS,
    first: T | None = None,
) -> T:
    """Ask the read-out ``line`` until ``judge`` believes the plausible replies so far.

    ``parse`` turns a reply into a value (raising :class:`ProtocolError`); ``problem``
    says why a parsed value is implausible (it is then dropped). ``first``: a value
    already read (the ER reply of a motion barrier), counted with the others. Raises the
    last :class:`CommunicationTimeout`, or a :class:`ProtocolError` saying what the
    replies were, when nothing could be believed within ``attempts`` replies, or after
    :data:`SILENT_REPLIES` timeouts in a row that brought nothing.
    """
    values: list[T] = [] if first is None else [first]
    failure: Exception | None = None
    silent = 0
    for attempt in range(1, attempts + 1):
        if attempt > 1:
            transport.drain(quiet_s=READOUT_QUIET_S)
        try:
            value = parse(transport.query(line))
            why = problem(value) if problem is not None else None
            if why is not None:
                raise ProtocolError(f"implausible reply to {line!r}: {why}", history=transport.history)
        except (CommunicationTimeout, ProtocolError) as exc:
            silent = silent + 1 if isinstance(exc, CommunicationTimeout) and not exc.partial else 0
            log.warning("%s: reply to %r not usable (%s); asking again (%d of %d)", transport.port, line,
                        exc.args[0].splitlines()[0], attempt, attempts)
            failure = exc
            if silent >= SILENT_REPLIES:
                break
            continue
        silent = 0
        values.append(value)
        believed = judge(values)
        if believed is not None:
            if len(values) > 1:
                log.info("%s: %r believed from %d replies: %r", transport.port, line, len(values), believed)
            return believed
        log.warning("%s: reply to %r (%r) not believed yet; asking again (%d of %d)", transport.port, line, value,
                    attempt, attempts)
    if silent >= SILENT_REPLIES and failure is not None:
        raise failure
    if values or failure is None:
        shown = ", ".join(repr(v) for v in values[-6:])
        failure = ProtocolError(f"the replies to {line!r} could not be believed in {attempts} replies "
                                f"({len(values)} plausible; the last: {shown})", history=transport.history)
    raise failure


def read_confirmed(
    transport: LineTransport,
    line: str,
    parse: Callable[[str], T],
    *,
    problem: Callable[[T], str | None] | None = None,
    ordinary: Callable[[T], bool] | None = None,
    same: Callable[[T, T], bool] | None = None,
    attempts: int = READOUT_ATTEMPTS,
    first: T | None = None,
    confirmations: int = CONFIRMATIONS,
) -> T:
    """:func:`read_judged` with :func:`judge_scalar`: an ``ordinary`` value at once, an
    unusual one once ``confirmations`` replies agree (``same``)."""
    return read_judged(transport, line, parse,
                       lambda values: judge_scalar(values, ordinary=ordinary, same=same, confirmations=confirmations),
                       problem=problem, attempts=attempts, first=first)


__all__ = [
    "ANGLE_SLACK_DEG", "CONFIRMATIONS", "POSE_CONFIRMATIONS", "READOUT_ATTEMPTS", "READOUT_QUIET_S", "REACH_SLACK_MM",
    "SILENT_REPLIES", "confirmed_fields", "fit_expected", "judge_pose", "judge_scalar", "pose_problem",
    "read_confirmed", "read_judged", "same_pose", "word_problem",
]
