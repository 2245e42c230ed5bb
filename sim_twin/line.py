"""The serial line between the host and the virtual drive unit: bytes, framing, faults.

:class:`SerialLine` is the framer and transport of the virtual controller, shared by the
``rvm2sim://`` URL handler and the pseudo-terminal server (both through
:class:`~sim_twin.controller.VirtualController`). It knows nothing of commands:

* Input: host lines end with CR, LF or CR LF; empty lines are dropped (so a CR before and
  after each command, as one driver sends, is harmless). Each complete line is stamped
  with the clock time its terminator arrived; a line longer than the model's
  ``max_line_length`` is cut there and flagged (the unit rejects it at its end).
* Output: each reply line gets CR LF [multi] and is released to the host byte by byte at
  the wire's rate, after the :class:`FaultPlan`'s delay, with its drops and garbling.
* Wire time (``wire=True``): characters travel no faster than ``model.serial`` (baud and
  framing) allows, in both directions. On a simulated clock the wire time (and the
  fault delay) is added to simulated time instead of being waited for.
* The port can vanish (``FaultPlan.vanish_after``, :meth:`SerialLine.vanish`): replies
  already on their way can still be read, then every read and write fails.
"""

from __future__ import annotations

import logging
import math
import random
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

from movemaster.model import SerialSettings

from .pacing import Pacer

log = logging.getLogger(__name__)

#: Bytes that end a host line [multi]: CR, LF, and (as CR then an ignored empty line) CR LF.
LINE_END_BYTES = b"\r\n"
#: What ends every reply line [multi].
REPLY_END = b"\r\n"
#: The longest delay a fault plan may put before a reply, clock seconds: above any host's
#: reply timeout (the driver's is 2 s), and finite (``delay=inf`` froze the line).
MAX_REPLY_DELAY_S = 60.0


class PortVanishedError(OSError):
    """The (virtual) port has disappeared: every later read or write fails."""


@dataclass(frozen=True)
class FaultPlan:
    """Faults to inject: a lossy or slow line, a hardware error, a port that vanishes.

    Probabilities apply per reply byte (the CR LF included), drawn from a seeded RNG so
    runs repeat. ``delay`` (clock seconds) is added before every reply; on the simulated
    clock it advances simulated time. ``vanish_after``: the port disappears once that many
    command lines have been served (their replies can still be read; the next write, or a
    read with nothing left, fails). ``errmode1``: error mode I latched from power-on;
    ``errmode1_after``: latched after that many command lines.
    """

    drop: float = 0.0
    garble: float = 0.0
    delay: float = 0.0
    seed: int | None = None
    vanish_after: int | None = None
    errmode1: bool = False
    errmode1_after: int | None = None

    def __post_init__(self) -> None:
        for name in ("drop", "garble"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"fault probability {name}={p!r} is outside 0..1")
        if self.drop + self.garble > 1.0:
            raise ValueError("drop + garble must not exceed 1")
        if not 0.0 <= self.delay <= MAX_REPLY_DELAY_S:
            raise ValueError(f"fault delay {self.delay!r} must be 0..{MAX_REPLY_DELAY_S:g} seconds")
        for name in ("vanish_after", "errmode1_after"):
            n = getattr(self, name)
            if n is not None and n < 0:
                raise ValueError(f"{name}={n!r} must be >= 0")

    @property
    def corrupts(self) -> bool:
        return self.drop > 0.0 or self.garble > 0.0

    @classmethod
    def from_options(cls, options: Mapping[str, str]) -> FaultPlan:
        """The plan of ``{name: text}`` options named as :data:`FAULT_OPTIONS` (what an
        ``rvm2sim://`` query gives); ``ValueError`` naming an unknown option or a bad value."""
        unknown = sorted(set(options) - set(FAULT_OPTIONS))
        if unknown:
            raise ValueError(f"unknown fault option(s): {', '.join(unknown)}; known: {', '.join(FAULT_OPTIONS)}")
        return cls(
            drop=option_number("drop", options.get("drop", "0")),
            garble=option_number("garble", options.get("garble", "0")),
            delay=option_number("delay", options.get("delay", "0")),
            seed=int(option_number("seed", options["seed"], int)) if "seed" in options else None,
            vanish_after=int(option_number("vanish_after", options["vanish_after"], int)) if "vanish_after" in options else None,
            errmode1=option_flag("errmode1", options.get("errmode1", "0")),
        )

    @classmethod
    def parse(cls, text: str) -> FaultPlan:
        """The plan written as ``"drop=0.005,garble=0.005"``: comma-separated ``NAME=VALUE``
        of :data:`FAULT_OPTIONS` (``""``: no faults); ``ValueError`` naming what is wrong."""
        options: dict[str, str] = {}
        for part in (p.strip() for p in text.split(",")):
            if not part:
                continue
            name, eq, value = part.partition("=")
            name = name.strip()
            if not eq:
                raise ValueError(f"fault option {part!r} has no value: write {name}=VALUE")
            if name in options:
                raise ValueError(f"fault option {name!r} given twice")
            options[name] = value.strip()
        return cls.from_options(options)


#: The fault options by name (``rvm2sim://`` query keys, ``rvm2 campaign --faults``) and what they mean.
FAULT_OPTIONS: dict[str, str] = {
    "drop": "probability a reply byte is lost",
    "garble": "probability a reply byte is garbled",
    "delay": "seconds before each reply",
    "seed": "fault RNG seed",
    "vanish_after": "port disappears after N command lines",
    "errmode1": "1: error mode I latched from power-on",
}
_TRUE = ("1", "true", "yes", "on", "")
_FALSE = ("0", "false", "no", "off")


def option_flag(name: str, text: str) -> bool:
    """An option's ``0|1`` (or yes/no, on/off, true/false) text; ``ValueError`` naming it."""
    t = text.strip().lower()
    if t in _TRUE:
        return True
    if t in _FALSE:
        return False
    raise ValueError(f"{name}= must be 0 or 1, got {text!r}")


def option_number(name: str, text: str, kind: type = float) -> float:
    """An option's finite number (``kind``: float or int); ``ValueError`` naming it
    (``nan`` and ``inf`` included)."""
    try:
        value = kind(text)
    except ValueError:
        raise ValueError(f"{name}= must be a {'number' if kind is float else 'whole number'}, got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name}= must be a finite number, got {text!r}")
    return value


@dataclass
class _Chunk:
    """Reply bytes on their way to the host; byte i is there at ``start + (i+1)*per_char``."""

    data: bytes
    start: float
    per_char: float
    taken: int = 0

    def released(self, now: float) -> int:
        if self.per_char <= 0.0:
            return len(self.data) if now >= self.start - 1e-12 else 0
        n = math.floor((now - self.start) / self.per_char + 1e-9)
        return max(0, min(len(self.data), n))

    def time_of(self, index: int) -> float:
        """Clock time at which byte ``index`` has arrived."""
        return self.start + (index + 1) * self.per_char if self.per_char > 0.0 else self.start


@dataclass
class HostLine:
    """One command line from the host, without its line end."""

    data: bytes
    arrival: float  # clock time its terminator arrived
    overflow: bool = False


class SerialLine:
    """Both directions of the line at ``serial``'s rate (if ``wire``), on ``pacer``'s clock.

    Thread-safe: any thread may receive, emit and read.
    """

    def __init__(self, serial: SerialSettings, pacer: Pacer, *, faults: FaultPlan | None = None,
                 wire: bool = False, name: str = "rvm2sim") -> None:
        self.serial = serial
        self.name = name
        self.faults = faults or FaultPlan()
        self.wire = bool(wire)
        #: The end of the last reply emitted (what :meth:`read_line` reads up to).
        self.reply_end = REPLY_END
        self._pacer = pacer
        self._char_s = serial.wire_seconds(1)
        self._rng = random.Random(self.faults.seed)
        # -- input --
        self._rx_lock = threading.Lock()
        self._inbuf = bytearray()
        self._overflow = False
        self._rx_free = pacer.now()  # clock time the input wire is free again
        # -- output --
        self._out_cond = threading.Condition(threading.Lock())
        self._out: deque[_Chunk] = deque()
        self._tx_free = pacer.now()
        self._cancel_reads = 0
        # -- the port itself --
        self._vanish_pending = False
        self.vanished = False
        self.closed = False

    # -- the port -----------------------------------------------------------------------
    @property
    def vanishing(self) -> bool:
        """True once the port has vanished or is about to (no more commands are served)."""
        return self.vanished or self._vanish_pending

    def check_writable(self) -> None:
        """Raise :class:`PortVanishedError` if the host can no longer write."""
        if self.closed:
            raise PortVanishedError(f"{self.name}: the virtual controller is closed")
        if self.vanishing:
            self.vanished = True
            raise PortVanishedError(f"{self.name}: the port has disappeared")

    def served(self, n_lines: int) -> None:
        """``n_lines`` command lines have been served: vanish after ``faults.vanish_after``."""
        if self.faults.vanish_after is not None and n_lines >= self.faults.vanish_after:
            log.warning("%s: port vanishes after %d command lines", self.name, n_lines)
            self._vanish_pending = True
            self._notify()

    def vanish(self) -> None:
        """The port disappears now: queued output is lost, reads and writes fail."""
        log.warning("%s: port vanished", self.name)
        self.vanished = True
        with self._out_cond:
            self._out.clear()
            self._out_cond.notify_all()

    def close(self) -> None:
        """Mark the port closed and wake every reader."""
        self.closed = True
        self._notify()

    def _notify(self) -> None:
        with self._out_cond:
            self._out_cond.notify_all()

    # -- input --------------------------------------------------------------------------
    def receive(self, data: bytes) -> list[HostLine]:
        """Host bytes in; the lines they complete, stamped with their arrival times.

        On a simulated clock the wire time of ``data`` passes at once (if ``wire``).
        """
        with self._rx_lock:
            if self._pacer.simulated:
                if self.wire:
                    self._pacer.advance(self.serial.wire_seconds(len(data)))
                return self._split(data, 0.0)
            start = max(self._pacer.now(), self._rx_free)
            per = self._char_s if self.wire else 0.0
            self._rx_free = start + per * len(data)
            return self._split(data, start, per)

    def _split(self, data: bytes, start: float, per_char: float = 0.0) -> list[HostLine]:
        """Cut the input stream into complete lines, stamping each with its arrival time."""
        lines: list[HostLine] = []
        pos = 0
        maxlen = self.serial.max_line_length
        n = len(data)
        while pos < n:
            cr, lf = data.find(b"\r", pos), data.find(b"\n", pos)
            end = min((i for i in (cr, lf) if i >= 0), default=-1)
            if end < 0:
                self._append_partial(data[pos:], maxlen)
                break
            self._append_partial(data[pos:end], maxlen)
            if self._inbuf or self._overflow:
                lines.append(HostLine(bytes(self._inbuf), start + (end + 1) * per_char, self._overflow))
            self._inbuf.clear()
            self._overflow = False
            pos = end + 1
        return lines

    def _append_partial(self, part: bytes, maxlen: int) -> None:
        if self._overflow:
            return
        self._inbuf += part
        if len(self._inbuf) > maxlen:
            self._overflow = True  # the rest of the line is discarded; error II at its end
            del self._inbuf[maxlen:]

    def flush_input(self, timeout: float | None = None) -> bool:
        """Wait until every byte received so far has crossed the (emulated) wire."""
        if self._pacer.simulated:
            return True
        return self._pacer.wait_until(self._rx_free, timeout)

    # -- output -------------------------------------------------------------------------
    def emit(self, text: str, end: bytes = REPLY_END) -> None:
        """Queue one reply line (``end`` added: CR LF, or CR with SW1 bit 1 down), with
        wire time, delay and line faults."""
        self.reply_end = end
        raw = text.encode("ascii") + end
        data = self._corrupt(raw) if self.faults.corrupts else raw
        delay = self.faults.delay
        if self._pacer.simulated:
            wire = self.serial.wire_seconds(len(raw)) if self.wire else 0.0
            self._pacer.advance(delay + wire)
            chunk = _Chunk(data, self._pacer.now(), 0.0)
        else:
            per = self._char_s if self.wire else 0.0
            start = max(self._pacer.now() + delay, self._tx_free)
            self._tx_free = start + per * len(raw)
            # a dropped byte still took its time on the wire: spread the rest over it
            chunk = _Chunk(data, start, per * len(raw) / len(data) if data else 0.0)
        log.debug("%s > %r", self.name, data)
        if not data:
            return
        with self._out_cond:
            self._out.append(chunk)
            self._out_cond.notify_all()

    def _corrupt(self, raw: bytes) -> bytes:
        out = bytearray()
        drop, garble = self.faults.drop, self.faults.garble
        for b in raw:
            u = self._rng.random()
            if u < drop:
                continue
            if u < drop + garble:
                b ^= 1 << self._rng.randrange(7)  # one flipped bit of the 7-bit character
            out.append(b)
        return bytes(out)

    @property
    def in_waiting(self) -> int:
        """Reply bytes that have arrived at the host and not been read."""
        with self._out_cond:
            if self.vanished:
                raise PortVanishedError(f"{self.name}: the port has disappeared")
            now = self._pacer.now()
            return sum(c.released(now) - c.taken for c in self._out)

    def discard_output(self) -> int:
        """Drop reply bytes that have arrived (the host's reset_input_buffer); count dropped."""
        with self._out_cond:
            now = self._pacer.now()
            n = 0
            for c in self._out:
                r = c.released(now)
                n += r - c.taken
                c.taken = r
            while self._out and self._out[0].taken >= len(self._out[0].data):
                self._out.popleft()
            return n

    def cancel_read(self) -> None:
        """Wake up every blocked :meth:`read_output` (it returns what it has)."""
        with self._out_cond:
            self._cancel_reads += 1
            self._out_cond.notify_all()

    def read_output(self, size: int | None = None, timeout: float | None = 0.0, *, until: bytes | None = None) -> bytes:
        """Reply bytes for the host, as a serial port's ``read`` delivers them.

        Returns once ``size`` bytes (``None``: whatever has arrived, at least one byte
        when waiting) or the terminator ``until`` have been read, or when ``timeout`` wall
        seconds have passed (``None``: wait forever; ``0``: don't wait), with what did
        arrive. Raises :class:`PortVanishedError` when the port has gone and nothing is
        left to read.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        out = bytearray()
        with self._out_cond:
            cancel = self._cancel_reads
            while True:
                if self.vanished:
                    raise PortVanishedError(f"{self.name}: the port has disappeared")
                now = self._pacer.now()
                found = self._take(out, now, size, until)
                if found or (size is not None and len(out) >= size) or (size is None and until is None and out):
                    return bytes(out)
                if not self._out and (self._vanish_pending or self.closed):
                    if out:
                        return bytes(out)
                    if self.closed and not self._vanish_pending:
                        raise PortVanishedError(f"{self.name}: the virtual controller is closed")
                    self.vanished = True
                    raise PortVanishedError(f"{self.name}: the port has disappeared")
                if not self._wait_release(now, deadline):
                    return bytes(out)
                if self._cancel_reads != cancel:
                    return bytes(out)

    def wait_output(self, timeout: float | None = None) -> bool:
        """Block until reply bytes have arrived (True), or ``timeout`` wall seconds pass.

        Returns True at once when the port has vanished, so the caller's next read raises.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._out_cond:
            cancel = self._cancel_reads
            while True:
                if self.vanished or self.closed or (self._vanish_pending and not self._out):
                    return True
                now = self._pacer.now()
                if any(c.released(now) > c.taken for c in self._out):
                    return True
                if not self._wait_release(now, deadline):
                    return False
                if self._cancel_reads != cancel:
                    return False

    def read_line(self, timeout: float | None = 0.0) -> bytes:
        """Read up to and including the next reply end (CR LF, or CR as last emitted), or
        what arrives within ``timeout``."""
        return self.read_output(None, timeout, until=self.reply_end)

    def _wait_release(self, now: float, deadline: float | None) -> bool:
        """Wait (holding ``_out_cond``) for the next byte, a notification or ``deadline``.

        False if ``deadline`` had already passed.
        """
        wait = self._next_release_wall(now)
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            wait = left if wait is None else min(wait, left)
        self._out_cond.wait(wait)
        return True

    def _take(self, out: bytearray, now: float, size: int | None, until: bytes | None) -> bool:
        """Move released bytes into ``out``; True if ``until`` was reached."""
        while self._out:
            c = self._out[0]
            avail = c.released(now) - c.taken
            if avail <= 0:
                return False
            if size is not None:
                avail = min(avail, size - len(out))
                if avail <= 0:
                    return False
            seg = c.data[c.taken:c.taken + avail]
            if until is not None:
                look_from = max(0, len(out) - len(until) + 1)
                out += seg
                i = out.find(until, look_from)
                if i >= 0:
                    extra = len(out) - (i + len(until))
                    del out[i + len(until):]
                    c.taken += avail - extra
                    if c.taken >= len(c.data):
                        self._out.popleft()
                    return True
            else:
                out += seg
            c.taken += avail
            if c.taken >= len(c.data):
                self._out.popleft()
            else:
                return False
        return False

    def _next_release_wall(self, now: float) -> float | None:
        """Wall seconds until the next unreleased byte arrives; None if none is queued."""
        for c in self._out:
            r = c.released(now)
            if r < len(c.data):
                t = c.time_of(r)
                return max(0.0, self._pacer.wall_seconds(t - now)) + 1e-5
        return None


def line_chunks(data: bytes) -> list[bytes]:
    """``data`` cut after each run of line ends (CR, LF, CR LF): one host line per chunk,
    its end included; a trailing partial line is the last chunk. What a host held back by
    CTS gets onto the wire between two of the unit's busy spells."""
    chunks: list[bytes] = []
    start = i = 0
    n = len(data)
    while i < n:
        if data[i] in (0x0D, 0x0A):
            while i < n and data[i] in (0x0D, 0x0A):
                i += 1
            chunks.append(data[start:i])
            start = i
        else:
            i += 1
    if start < n:
        chunks.append(data[start:])
    return chunks


__all__ = ["FAULT_OPTIONS", "FaultPlan", "HostLine", "LINE_END_BYTES", "PortVanishedError", "REPLY_END", "SerialLine", "line_chunks",
           "option_flag", "option_number"]
