"""Send a recorded session's host side again, and diff (``rvm2 replay LOG --against PORT``,
:mod:`tools.cli.replay`).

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
or a real arm, which moves: then ``--yes`` is required. Exit status 0 when
nothing differs, 1 when something does.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from movemaster.sessionlog import RX, TX, LineSplitter, SessionLog, port_clock
from movemaster.transport import CR_GRACE_S, REPLY_TIMEOUT_S

from .exchanges import Session

log = logging.getLogger(__name__)

#: A read-out's wait: the transport's reply timeout (REPLY_TIMEOUT_S) plus this multiple of
#: its recorded answer time, for a slower unit [guess].
WAIT_FACTOR = 3.0
#: After the last line: how long the line must stay quiet before the replay ends.
QUIET_S = 0.1
#: Wall seconds between polls of the port while waiting.
POLL_S = 0.001

#: Port names that need no ``--yes`` (no arm moves behind them).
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
