"""A session log read as the drive unit saw it: commands, their replies, and motion barriers.

:class:`Session` turns the records of a session log (:mod:`movemaster.sessionlog`) into
:class:`Exchange` objects, one per line the host sent, each with the reply lines it got,
and finds the barriers: for every motion, the time from sending it until the next ``ER``
answered (the ``ER`` barrier [multi]). ``rvm2 replay`` compares two sessions through
them; ``rvm2 fit-timing`` fits the robot model's timing to them.

Which reply answers which command: only read-outs reply [multi], one line each, in the
order the unit executes them, so reply lines are given to the read-outs in order (a
read-out the unit did not answer would shift the rest; the same rule on both sides of a
comparison shifts them alike). Reply lines with no read-out waiting (a program's
read-outs under ``RN``) are kept as :attr:`Session.unsolicited`.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from movemaster.errors import ProtocolError
from movemaster.model import SerialSettings
from movemaster.protocol import COMMANDS, expects_reply, parse_command, parse_error_status
from movemaster.sessionlog import RX, TX, read_log
from movemaster.transport import BARRIER_COMMAND

#: Motions whose time is the gripper's, not a joint move's [multi].
GRIPPER_COMMANDS = frozenset({"GO", "GC"})


@dataclass
class Reply:
    """One reply line: its text (no line end), raw bytes and time."""

    text: str
    raw: bytes
    t: float


@dataclass
class Exchange:
    """One line the host sent and the reply lines attributed to it."""

    index: int  # position among the session's host lines
    raw: bytes
    text: str
    t: float
    n: int | None = None  # line of the log file
    client: int | None = None
    #: SP level and acceleration (True: H) in force when it was sent, from earlier SP lines.
    level: int | None = None
    high_accel: bool | None = None
    partial: bool = False
    replies: list[Reply] = field(default_factory=list)

    @property
    def mnemonic(self) -> str | None:
        m = self.text.strip()[:2]
        return m if m in COMMANDS else None

    @property
    def motion(self) -> bool:
        m = self.mnemonic
        return m is not None and COMMANDS[m].motion

    @property
    def readout(self) -> bool:
        return not self.partial and expects_reply(self.text)

    @property
    def speed_text(self) -> str:
        """``SP 5 H``: the speed in force (``SP ?`` before the first SP)."""
        if self.level is None:
            return "SP ?"
        return f"SP {self.level} {'H' if self.high_accel in (True, None) else 'L'}"

    def label(self) -> str:
        return f"#{self.index + 1} {self.text!r}"


@dataclass
class Barrier:
    """A motion and the ER that answered after it: ``seconds`` from sending to the answer."""

    motion: Exchange
    er: Exchange
    seconds: float
    status: int | None  # the ER's code (None: not a valid status)
    #: The unit was idle when the motion was sent and no other motion came before the ER:
    #: ``seconds`` is this motion's own time plus the exchange's wire time.
    alone: bool

    @property
    def group(self) -> str:
        """What the motion's time depends on: ``GO/GC``, ``TI``, else the speed in force."""
        m = self.motion.mnemonic or "?"
        if m in GRIPPER_COMMANDS:
            return "GO/GC"
        if m == "TI":
            return "TI"
        return self.motion.speed_text


class Session:
    """The exchanges of one session log (or of a replay, built with :meth:`from_lines`)."""

    def __init__(self, records: list[dict[str, Any]], *, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.records = records
        self.header = records[0] if records and records[0].get("kind") == "header" else {}
        self.events = [r for r in records if r.get("kind") == "event"]
        self.exchanges: list[Exchange] = []
        self.unsolicited: list[tuple[int, Reply]] = []  # (index of the last host line before it, reply)
        self._pending: deque[Exchange] = deque()
        self._level: int | None = None
        self._high: bool | None = None
        for rec in records:
            if rec.get("kind") != "line":
                continue
            if rec.get("dir") == TX:
                self.add_tx(rec["raw"], rec["t"], n=rec.get("n"), client=rec.get("client"),
                            partial=bool(rec.get("partial")))
            elif rec.get("dir") == RX:
                self.add_rx(rec["raw"], rec["t"])

    @classmethod
    def load(cls, path: str | Path) -> Session:
        """Read a session log file."""
        return cls(read_log(path), path=path)

    # -- building -------------------------------------------------------------------------
    def add_tx(self, raw: bytes, t: float, *, n: int | None = None, client: int | None = None,
               partial: bool = False) -> Exchange:
        """A host line (with its line end in ``raw``), sent at ``t``."""
        text = raw.rstrip(b"\r\n").decode("ascii", "backslashreplace")
        ex = Exchange(len(self.exchanges), bytes(raw), text, float(t), n=n, client=client, level=self._level,
                      high_accel=self._high, partial=partial)
        self.exchanges.append(ex)
        if ex.mnemonic == "SP" and not partial:
            try:
                cmd = parse_command(text)
                self._level = int(cmd.args[0])
                if len(cmd.args) > 1:
                    self._high = cmd.args[1] == "H"
            except (ProtocolError, ValueError, IndexError):
                pass  # the unit rejects it too: the speed stays
        if ex.readout:
            self._pending.append(ex)
        return ex

    def add_rx(self, raw: bytes, t: float) -> None:
        """A reply line that arrived at ``t``."""
        reply = Reply(raw.rstrip(b"\r\n").decode("ascii", "backslashreplace"), bytes(raw), float(t))
        if self._pending:
            self._pending.popleft().replies.append(reply)
        else:
            self.unsolicited.append((len(self.exchanges) - 1, reply))

    @property
    def waiting(self) -> int:
        """Read-outs sent that have no reply yet."""
        return len(self._pending)

    # -- what the log says ------------------------------------------------------------------
    @property
    def clock(self) -> str:
        """The clock the times were taken on (``monotonic``, ``virtual controller ...``)."""
        clocks = [e.get("clock") for e in self.events if e.get("event") == "clock"]
        return str(clocks[-1] if clocks else self.header.get("clock", "monotonic"))

    @property
    def framing(self) -> SerialSettings | None:
        """The framing of the port at the first open event, if the log has one."""
        for e in self.events:
            if e.get("event") == "open" and isinstance(e.get("framing"), dict):
                fields = {f.name for f in dataclasses.fields(SerialSettings)}
                try:
                    return SerialSettings(**{k: v for k, v in e["framing"].items() if k in fields})
                except (TypeError, ValueError):
                    return None
        return None

    def barriers(self) -> list[Barrier]:
        """Every motion with the first answered ER sent after it (see :class:`Barrier`)."""
        out: list[Barrier] = []
        open_motions: list[tuple[Exchange, bool]] = []  # sent since the last answered ER; idle at sending?
        answered = float("-inf")  # when the last barrier answered
        for ex in self.exchanges:
            if ex.motion:
                open_motions.append((ex, not open_motions and ex.t >= answered))
            elif ex.mnemonic == BARRIER_COMMAND and ex.replies and open_motions:
                reply = ex.replies[0]
                answered = reply.t
                try:
                    status: int | None = parse_error_status(reply.text)
                except ProtocolError:
                    status = None
                alone = len(open_motions) == 1
                for motion, idle in open_motions:
                    out.append(Barrier(motion, ex, reply.t - motion.t, status, alone and idle))
                open_motions = []
        return out


__all__ = ["Barrier", "Exchange", "GRIPPER_COMMANDS", "Reply", "Session"]
