"""``rvm2 replay LOG --against PORT``: send a recorded session's host side again, and diff.

Every line the host sent in the recorded session (a session log of ``rvm2 spy``, ``rvm2
arm --log`` or any ``LineTransport(log=...)``) goes to PORT byte for byte, line end
included, in the recorded order, over one connection (a real arm keeps its state while
host programs come and go, and so does the port here). Pacing:

* ``fast`` (default): each line as soon as the previous read-out has been answered, so as
  fast as the replies allow;
* ``recorded``: each line at the time it was sent in the recording, counted from the
  first (a host that sleeps a fixed time instead of waiting sleeps the same here).

The replies, the error latches and every motion's barrier time are compared with the
recording (:mod:`tools.realarm.replay_diff`). PORT may be the virtual controller (``rvm2sim://``)
or a real arm, which moves: then ``--yes-move-the-arm`` is required. Exit status 0 when
nothing differs, 1 when something does.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from collections.abc import Callable
from typing import Any

from movemaster.sessionlog import RX, TX, LineSplitter, SessionLog, port_clock
from movemaster.transport import CR_GRACE_S, REPLY_TIMEOUT_S

from .exchanges import Session
from .replay_diff import POSE_TOLERANCE, TIME_ABS, TIME_REL, compare, format_comparison

log = logging.getLogger(__name__)

#: A read-out's wait: the transport's reply timeout (REPLY_TIMEOUT_S) plus this multiple of
#: its recorded answer time, for a slower unit [guess].
WAIT_FACTOR = 3.0
#: After the last line: how long the line must stay quiet before the replay ends.
QUIET_S = 0.1
#: Wall seconds between polls of the port while waiting.
POLL_S = 0.001

#: Port names that need no ``--yes-move-the-arm`` (no arm moves behind them).
VIRTUAL_PREFIXES = ("rvm2sim:", "loop:")
PACES = ("fast", "recorded")


def is_virtual(port: str) -> bool:
    """True if ``port`` names the virtual controller (or a loopback), which moves no arm."""
    return port.strip().lower().startswith(VIRTUAL_PREFIXES)


class _Reader:
    """Reply bytes from the port into a session, each line stamped when its end arrived."""

    def __init__(self, ser: Any, session: Session, now: Callable[[], float], record: SessionLog | None) -> None:
        self.ser, self.session, self.now, self.record = ser, session, now, record
        self.split = LineSplitter("last")
        self._cr_wall: float | None = None  # wall time a lone CR came

    def poll(self) -> bool:
        """Read what has arrived, without waiting; True if bytes came."""
        n = self.ser.in_waiting
        data = self.ser.read(n) if n > 0 else b""
        if data:
            self._lines(self.split.feed(data, self.now()))
        wall = time.monotonic()
        if self.split.pending_since is None:
            self._cr_wall = None
        elif self._cr_wall is None:
            self._cr_wall = wall
        elif wall - self._cr_wall >= CR_GRACE_S:  # no LF came for the CR: the line ends there
            self.flush()
        return bool(data)

    def flush(self) -> None:
        self._lines(self.split.release())
        self._cr_wall = None

    def _lines(self, lines: list[tuple[bytes, float]]) -> None:
        for raw, t in lines:
            self.session.add_rx(raw, t)
            if self.record is not None:
                self.record.line(RX, raw, t=t)

    def until(self, done: Callable[[], bool], wall_deadline: float) -> bool:
        """Read until ``done()`` or the wall deadline; True if done."""
        while not done():
            left = wall_deadline - time.monotonic()
            if left <= 0:
                return False
            if not self.poll():
                time.sleep(min(POLL_S, left))
        return True


def run_replay(recorded: Session, ser: Any, *, pace: str = "fast", reply_timeout: float = REPLY_TIMEOUT_S,
               record: SessionLog | None = None) -> Session:
    """Send ``recorded``'s host lines to the open port ``ser``; the replayed session.

    Times are taken on the port's clock where it has one (the virtual controller), else
    ``time.monotonic``, as the recording's were.
    """
    if pace not in PACES:
        raise ValueError(f"pace must be one of {', '.join(PACES)}, got {pace!r}")
    clock = port_clock(ser)
    now = clock[0] if clock else time.monotonic
    if record is not None:
        record.use_clock(*(clock or (None, "monotonic")))
        record.event("open", port=str(getattr(ser, "port", "")), role="replay",
                     of=str(recorded.path) if recorded.path else None)
    t_origin = now()
    replayed = Session([{"kind": "header", "t": 0.0, "clock": clock[1] if clock else "monotonic"}])
    reader = _Reader(ser, replayed, lambda: now() - t_origin, record)
    t0 = recorded.exchanges[0].t if recorded.exchanges else 0.0
    wall0 = time.monotonic()
    for ex in recorded.exchanges:
        if pace == "recorded":
            due = wall0 + (ex.t - t0)
            reader.until(lambda: time.monotonic() >= due, due)
        t = now() - t_origin
        if record is not None:
            record.line(TX, ex.raw, t=t, partial=ex.partial)
        sent = replayed.add_tx(ex.raw, t, client=ex.client, partial=ex.partial)
        ser.write(ex.raw)
        reader.poll()
        if pace == "fast" and sent.readout:
            took = ex.replies[0].t - ex.t if ex.replies else 0.0
            if not reader.until(lambda: bool(sent.replies), time.monotonic() + reply_timeout + WAIT_FACTOR * took):
                log.warning("replay: no reply to %s within %.1f s", sent.label(), reply_timeout + WAIT_FACTOR * took)
    longest = max((b.seconds for b in recorded.barriers()), default=0.0)
    reader.until(lambda: replayed.waiting == 0, time.monotonic() + reply_timeout + WAIT_FACTOR * longest)
    reader.until(lambda: False, time.monotonic() + QUIET_S)
    reader.flush()
    if record is not None:
        record.event("close", port=str(getattr(ser, "port", "")))
    return replayed


# -- the command ------------------------------------------------------------------------------
def register(sub: argparse._SubParsersAction) -> None:
    """Add ``replay`` to ``rvm2``."""
    from tools.cli.arm import _add_line_options

    p = sub.add_parser(
        "replay", help="send a recorded session's host side to a port and diff the replies and timing",
        description="Send every host line of a session log to PORT (the virtual controller, or a real arm with "
                    "--yes-move-the-arm) and print what differs: reply formats and values, error latches, and "
                    "every motion's time until its ER barrier answered, recorded against replayed. Exit status "
                    "0: no difference; 1: differences.",
        epilog="example: rvm2 replay lab.jsonl --against 'rvm2sim://?wire=1&model=our-rvm2.toml'")
    p.add_argument("session", metavar="LOG", help="session log (rvm2 spy, rvm2 arm --log ...)")
    p.add_argument("--against", required=True, metavar="PORT", help="where to send it: rvm2sim://..., /dev/ttyUSB0 ...")
    p.add_argument("--pace", choices=PACES, default="fast",
                   help="fast: each line once the previous read-out is answered (default); recorded: as recorded")
    p.add_argument("--yes-move-the-arm", action="store_true",
                   help="PORT is a real arm and it will make every recorded motion again")
    p.add_argument("--tolerance", type=float, default=POSE_TOLERANCE, metavar="MM",
                   help=f"pose numbers within this count as equal (mm, deg; default {POSE_TOLERANCE:g})")
    p.add_argument("--time-tolerance", type=float, default=TIME_REL, metavar="FRAC",
                   help=f"barrier times within this fraction count as equal (default {TIME_REL:g})")
    p.add_argument("--time-abs", type=float, default=TIME_ABS, metavar="S",
                   help=f"... or within this many seconds (default {TIME_ABS:g})")
    p.add_argument("--only-differences", action="store_true", help="list only the motions whose times differ")
    _add_line_options(p)
    p.set_defaults(func=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    from movemaster.model import get_model
    from movemaster.serialport import framing_text, open_serial
    from tools.arms import enable_virtual_ports
    from tools.cli.arm import framing_overrides

    recorded = Session.load(args.session)
    if not recorded.exchanges:
        raise ValueError(f"{args.session} holds no host lines to replay")
    if not is_virtual(args.against) and not args.yes_move_the_arm:
        raise ValueError(f"{args.against} is not the virtual controller: replaying moves the arm through every "
                         "recorded motion; keep clear and add --yes-move-the-arm")
    enable_virtual_ports(args.against)
    base = recorded.framing or get_model(args.model).serial
    settings = dataclasses.replace(base, **framing_overrides(args))
    ser, framing, _ = open_serial(args.against, settings)
    record = SessionLog(args.log, source="replay") if args.log else None
    try:
        replayed = run_replay(recorded, ser, pace=args.pace, reply_timeout=args.timeout or REPLY_TIMEOUT_S,
                              record=record)
    finally:
        ser.close()
        if record is not None:
            record.close()
    cmp = compare(recorded, replayed, tolerance=args.tolerance, time_rel=args.time_tolerance, time_abs=args.time_abs)
    title = (f"replay of {args.session} ({recorded.clock} clock) against {args.against} at {framing_text(framing)}, "
             f"pace {args.pace}")
    print(format_comparison(cmp, title=title, all_barriers=not args.only_differences))
    if recorded.clock != replayed.clock and "simulated" in (recorded.clock + replayed.clock):
        print("note: one side's times are simulated, the other's real: barrier times compare only on like clocks",
              file=sys.stderr)
    return 0 if cmp.same else 1
