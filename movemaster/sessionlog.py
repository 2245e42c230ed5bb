"""Session logs: every line that crossed a serial line, one JSON record a line, flushed at once.

One format for the driver's transport (``LineTransport(log=...)``, ``rvm2 arm --log``), the
serial spy (``rvm2 spy``) and the replay (``rvm2 replay``); ``docs/session-log.md`` is its
reference. A file starts with a header record; then, in time order:

* ``{"kind": "line", "t": 1.234567, "dir": "tx", "raw": "MJ +10.0,+0.0,+0.0,+0.0,+0.0\\r",
  "line": "MJ +10.0,+0.0,+0.0,+0.0,+0.0", "cts": true}``: one line sent (``tx``, host to
  drive unit) or received (``rx``), its raw bytes escaped (:func:`escape_bytes`), the
  decoded line without its end, the CTS line where the port has one;
* ``{"kind": "event", "t": ..., "event": "open", ...}``: open (with the framing), close,
  timeout, drain, a vanished port, a host program's open and close (the spy) ...

``t`` is seconds since the log began, on the log's clock: ``time.monotonic``, or the clock
of a port that keeps its own time (the virtual controller behind ``rvm2sim://``: a
simulated session then has the times its motions took, not the microseconds they cost).
:func:`port_clock` makes that choice, once per open; ``t`` never goes backwards.

Every record is written and flushed before the call returns, so a process that is killed
keeps its log up to the last line.
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

from .outfiles import open_output

log = logging.getLogger(__name__)

#: The format's name and version, in every header.
LOG_FORMAT = "rvm2-session-log"
LOG_VERSION = 1
#: Directions of a line record, from the host's side.
TX, RX = "tx", "rx"
#: Decimal places of ``t`` (microseconds).
TIME_DIGITS = 6

_ESCAPES = {0x5C: "\\\\", 0x0D: "\\r", 0x0A: "\\n", 0x09: "\\t"}
_UNESCAPES = {"\\": 0x5C, "r": 0x0D, "n": 0x0A, "t": 0x09}

Now = Callable[[], float]


def escape_bytes(data: bytes) -> str:
    """Raw bytes as text: printable ASCII as is, backslash doubled, ``\\r \\n \\t``, the
    rest ``\\xNN`` (inverse: :func:`unescape_bytes`)."""
    out = []
    for b in bytes(data):
        esc = _ESCAPES.get(b)
        out.append(esc if esc is not None else chr(b) if 0x20 <= b < 0x7F else f"\\x{b:02x}")
    return "".join(out)


def unescape_bytes(text: str) -> bytes:
    """The bytes :func:`escape_bytes` wrote; ``ValueError`` for a malformed escape."""
    out = bytearray()
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c != "\\":
            out.append(ord(c))
            i += 1
            continue
        if i + 1 >= n:
            raise ValueError(f"dangling backslash in {text!r}")
        e = text[i + 1]
        if e in _UNESCAPES:
            out.append(_UNESCAPES[e])
            i += 2
        elif e == "x" and i + 4 <= n:
            out.append(int(text[i + 2 : i + 4], 16))
            i += 4
        else:
            raise ValueError(f"bad escape {text[i:i + 4]!r} in {text!r}")
    return bytes(out)


def decode_line(raw: bytes) -> str:
    """The line's text without its line end; bytes that are not ASCII as ``\\xNN``."""
    body = bytes(raw).rstrip(b"\r\n")
    try:
        return body.decode("ascii")
    except UnicodeDecodeError:
        return escape_bytes(body)


def port_clock(ser: Any) -> tuple[Now, str] | None:
    """The clock of a port that keeps its own time, as ``(now, description)``, else None.

    The ``rvm2sim://`` port carries its virtual controller (``ser.controller.clock``); a
    simulated clock only moves as the controller executes, so only its readings give a
    simulated session its motion times. Found by duck typing: ``movemaster`` imports
    nothing of the simulator.
    """
    clock = getattr(getattr(ser, "controller", None), "clock", None)
    now = getattr(clock, "now", None)
    if not callable(now):
        return None
    if getattr(clock, "simulated", False):
        return now, "virtual controller (simulated)"
    return now, f"virtual controller (real x{float(getattr(clock, 'scale', 1.0)):g})"


def cts_reader(ser: Any) -> Callable[[], bool | None]:
    """A function that reads ``ser``'s CTS, or returns None for a port without modem
    lines (a pseudo-terminal raises errno 25; it is asked once)."""
    try:
        bool(ser.cts)
    except Exception:  # noqa: BLE001 - any failure means: no modem line to record
        return lambda: None

    def read() -> bool | None:
        try:
            return bool(ser.cts)
        except Exception:  # noqa: BLE001 - a port closing under us: no reading
            return None

    return read


class SessionLog:
    """A session log file (JSON lines), written record by record and flushed each time.

    ``path``: the file, created (truncated; with ``append``, added to) at the first record
    and appended to after a :meth:`close`, so one log can span several opens of a port.
    ``source`` names the writer in the header (``transport``, ``spy``, ``replay``).
    Thread-safe.
    """

    def __init__(self, path: str | os.PathLike[str], *, source: str = "transport", clock: Now | None = None,
                 clock_name: str = "monotonic", append: bool = False) -> None:
        self.path = Path(path)
        self.source = source
        self.append = append
        self._lock = threading.Lock()
        self._file: TextIO | None = None
        self._started = False
        self._now: Now = clock or time.monotonic
        self._clock_name = clock_name if clock else "monotonic"
        self._base = self._now()
        self._offset = 0.0
        self._last_t = 0.0
        #: Reads CTS for each line record (None: the port has no modem lines).
        self.cts: Callable[[], bool | None] = lambda: None
        self.records = 0

    # -- time -----------------------------------------------------------------------------
    def now(self) -> float:
        """``t`` for a record made now: seconds since the log began, never decreasing."""
        t = self._offset + (self._now() - self._base)
        return max(t, self._last_t)

    def use_clock(self, now: Now | None, name: str = "monotonic") -> None:
        """Stamp later records with ``now`` (None: ``time.monotonic``). ``t`` goes on from
        where it stands; a ``clock`` event marks the change if records were written."""
        now = now or time.monotonic
        if now == self._now:
            return
        with self._lock:
            self._offset = self.now()
            self._now, self._base = now, now()
            old, self._clock_name = self._clock_name, name if now is not time.monotonic else "monotonic"
        if self._started:
            self.event("clock", clock=self._clock_name, previous=old)

    @property
    def clock_name(self) -> str:
        return self._clock_name

    # -- records --------------------------------------------------------------------------
    def line(self, direction: str, raw: bytes, *, t: float | None = None, partial: bool = False,
             **extra: Any) -> None:
        """One line sent (``tx``) or received (``rx``), with its line end in ``raw``."""
        if direction not in (TX, RX):
            raise ValueError(f"direction must be {TX!r} or {RX!r}, got {direction!r}")
        rec: dict[str, Any] = {"kind": "line", "dir": direction, "raw": escape_bytes(raw), "line": decode_line(raw)}
        if partial:
            rec["partial"] = True
        cts = self.cts()
        if cts is not None:
            rec["cts"] = cts
        rec.update(extra)
        self._write(rec, t)

    def event(self, name: str, *, t: float | None = None, **fields: Any) -> None:
        """An event (``open``, ``close``, ``timeout``, ``drain`` ...) with its fields."""
        self._write({"kind": "event", "event": name, **fields}, t)

    def _write(self, rec: dict[str, Any], t: float | None) -> None:
        with self._lock:
            stamp = self.now() if t is None else max(float(t), self._last_t)
            self._last_t = stamp
            out = {"kind": rec.pop("kind"), "t": round(stamp, TIME_DIGITS), **rec}
            f = self._open()
            try:
                f.write(json.dumps(out, separators=(", ", ": ")) + "\n")
                f.flush()
            except OSError as exc:
                log.warning("session log %s: cannot write (%s); later records are lost", self.path, exc)
                return
            self.records += 1

    def _open(self) -> TextIO:
        if self._file is None:
            self._file = open_output(self.path, "a" if self._started or self.append else "w", encoding="ascii")
            if not self._started:
                self._started = True
                header = {"kind": "header", "t": 0.0, "format": LOG_FORMAT, "version": LOG_VERSION,
                          "source": self.source, "clock": self._clock_name, "pid": os.getpid(),
                          "wall": datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")}
                self._file.write(json.dumps(header, separators=(", ", ": ")) + "\n")
        return self._file

    def flush(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()

    def close(self) -> None:
        """Close the file (idempotent); a later record opens it again, appending."""
        with self._lock:
            f, self._file = self._file, None
        if f is not None:
            f.close()

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SessionLog({str(self.path)!r}, {self.records} records)"


def read_log(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every record of a session log (header first), with ``raw`` as bytes.

    ``ValueError`` naming the file and line for a record that is not valid JSON or not of
    this format; a last line cut short (a killed writer) is skipped with a warning.
    """
    p = Path(path)
    records: list[dict[str, Any]] = []
    lines = p.read_text(encoding="ascii", errors="replace").splitlines()
    for n, text in enumerate(lines, 1):
        if not text.strip():
            continue
        try:
            rec = json.loads(text)
        except json.JSONDecodeError as exc:
            if n == len(lines):
                log.warning("%s: last record is cut short (%s); ignored", p, exc)
                break
            raise ValueError(f"{p}:{n}: not a session-log record: {exc}") from None
        if not isinstance(rec, dict) or "kind" not in rec or "t" not in rec:
            raise ValueError(f"{p}:{n}: not a session-log record: {text[:80]!r}")
        if n == 1 and (rec.get("kind") != "header" or rec.get("format") != LOG_FORMAT):
            raise ValueError(f"{p} is not an {LOG_FORMAT} file (its first record is {text[:80]!r})")
        if rec["kind"] == "line":
            try:
                rec["raw"] = unescape_bytes(rec["raw"])
            except (KeyError, ValueError, TypeError) as exc:
                raise ValueError(f"{p}:{n}: bad raw bytes: {exc}") from None
        rec["n"] = n
        records.append(rec)
    if not records:
        raise ValueError(f"{p} is empty: not a session log")
    return records


class LineSplitter:
    """Cuts one direction's byte stream into lines, each with its line end: CR LF, LF, or
    a CR alone. A CR at the end of what has arrived may be the start of a CR LF: it waits
    for the next byte, or for :meth:`release` (a grace period passed, or the other
    direction has a record to write first).

    Each line is stamped with the time its first (``stamp="first"``) or last line-end byte
    arrived: a command starts executing at its first line-end byte, a reply is complete at
    its last.
    """

    def __init__(self, stamp: str = "last") -> None:
        if stamp not in ("first", "last"):
            raise ValueError(f"stamp must be 'first' or 'last', got {stamp!r}")
        self.stamp = stamp
        self._buf = bytearray()
        self._cr_t: float | None = None  # a line waiting after a CR: when the CR came

    @property
    def pending_since(self) -> float | None:
        """Time of a CR that waits for a possible LF, or None."""
        return self._cr_t

    @property
    def partial(self) -> bytes:
        """Bytes of a line begun and not ended."""
        return bytes(self._buf) if self._cr_t is None else b""

    def feed(self, data: bytes, t: float) -> list[tuple[bytes, float]]:
        """The lines ``data`` (arrived at ``t``) completes, as ``(raw, time)``."""
        out: list[tuple[bytes, float]] = []
        for b in bytes(data):
            if self._cr_t is not None:
                if b == 0x0A:
                    self._buf.append(b)
                    out.append((bytes(self._buf), self._cr_t if self.stamp == "first" else t))
                    self._buf.clear()
                    self._cr_t = None
                    continue
                out.extend(self.release())
            self._buf.append(b)
            if b == 0x0A:
                out.append((bytes(self._buf), t))
                self._buf.clear()
            elif b == 0x0D:
                self._cr_t = t
        return out

    def release(self) -> list[tuple[bytes, float]]:
        """The line waiting after a lone CR, if any (no LF is coming for it)."""
        if self._cr_t is None:
            return []
        line, t = bytes(self._buf), self._cr_t
        self._buf.clear()
        self._cr_t = None
        return [(line, t)]

    def take_partial(self) -> bytes:
        """The bytes of a line begun and not ended (then forgotten): at a close."""
        rest = self.partial
        if self._cr_t is None:
            self._buf.clear()
        return rest


def iter_lines(records: list[dict[str, Any]]) -> Iterator[dict[str, Any]]:
    """The line records of ``records``, in order."""
    return (r for r in records if r.get("kind") == "line")


__all__ = [
    "LOG_FORMAT", "LOG_VERSION", "LineSplitter", "RX", "SessionLog", "TX", "cts_reader", "decode_line",
    "escape_bytes", "iter_lines", "port_clock", "read_log", "unescape_bytes",
]
