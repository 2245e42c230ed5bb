"""The serial spy: a pseudo-terminal for a host program, every byte passed on to the arm and logged.

:class:`Spy` serves a pseudo-terminal (the machinery of :class:`sim_twin.pty_server.PtyServer`:
inotify client tracking, the slave's settings never left in a state that refuses the next client, ``--link``) and forwards
every byte a host program writes to the drive unit's port, and every byte the unit sends
back, unchanged. Both directions go into a session log (:mod:`movemaster.sessionlog`), line
by line. What the spy adds to the bytes: nothing. What it cuts: a host write that holds
several lines is passed on one line at a time (the same bytes in the same order), so that
each command's record has the time it was passed on.

* The host's framing as the host set it (the slave's termios) is reported when it first
  sends and whenever it changes it, and compared with the real port's: a baud rate, stop
  bits or flow control that differ are named (a pty forces 8N, so data bits and parity
  cannot be seen).
* A host program may close the device and open it again, as often as it likes; the real
  port stays open all the while (so the arm keeps its state, error latch included: the
  spy never sends anything of its own).
* Behind the spy, ``rvm2sim://`` stands for the real port (how the spy is tested); on a
  simulated clock the controller's replies are passed on inline, in the thread that
  passed the command on, and the log's times are the controller's.

What a pty cannot carry: modem lines. The host's RTS and DTR do not reach the arm (the
real port is opened with both raised, as the driver opens it), and the arm's CTS does not
reach the host (a host that polls CTS gets errno 25 on any pty); the log records CTS.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import serial

from movemaster.model import SerialSettings
from movemaster.serialport import framing_fields
from movemaster.sessionlog import RX, TX, LineSplitter, SessionLog, cts_reader, decode_line, port_clock
from movemaster.transport import CR_GRACE_S  # a lone CR becomes a line once no LF came for this long
from sim_twin.pty_server import PtyServer, termios_fields
from sim_twin.pty_watch import describe_termios

log = logging.getLogger(__name__)

#: Framing items a pty keeps, compared between the host's settings and the real port's.
COMPARED = ("baudrate", "stopbits", "rtscts")

Show = Callable[[str], None]


def split_pieces(data: bytes) -> list[bytes]:
    """``data`` cut after each line end (LF, CR LF, or a CR not followed by LF in ``data``)."""
    pieces: list[bytes] = []
    start = 0
    n = len(data)
    for i, b in enumerate(data):
        if b == 0x0A or (b == 0x0D and (i + 1 >= n or data[i + 1] != 0x0A)):
            pieces.append(data[start : i + 1])
            start = i + 1
    if start < n:
        pieces.append(data[start:])
    return pieces


class SpyRecorder:
    """Both directions cut into lines and logged in time order. A line waiting after a
    lone CR is logged before the other direction's next record (it came first)."""

    def __init__(self, session: SessionLog, show: Show | None = None) -> None:
        self.session = session
        self.show = show
        self._lock = threading.Lock()
        self._split = {TX: LineSplitter("first"), RX: LineSplitter("last")}
        self.client = 0
        self.lines = {TX: 0, RX: 0}

    def record(self, direction: str, data: bytes, t: float) -> None:
        """Bytes of ``direction`` passed on at ``t``."""
        other = RX if direction == TX else TX
        with self._lock:
            done = self._split[direction].feed(data, t)
            if done:
                self._emit(other, self._split[other].release())
            self._emit(direction, done)

    def tick(self, now: float) -> None:
        """Log lines whose lone CR has waited longer than the transport's CR grace (on the log's clock)."""
        with self._lock:
            for direction, splitter in self._split.items():
                since = splitter.pending_since
                if since is not None and now - since >= CR_GRACE_S:
                    self._emit(direction, splitter.release())

    def flush(self) -> None:
        """Log what is left of both directions (at a close): waiting lines, partial lines."""
        with self._lock:
            for direction, splitter in self._split.items():
                self._emit(direction, splitter.release())
                rest = splitter.take_partial()
                if rest:
                    self._emit(direction, [(rest, self.session.now())], partial=True)

    def _emit(self, direction: str, lines: list[tuple[bytes, float]], *, partial: bool = False) -> None:
        for raw, t in lines:
            self.lines[direction] += 1
            self.session.line(direction, raw, t=t, partial=partial, client=self.client)
            if self.show is not None:
                self.show(f"#{self.client} {'>' if direction == TX else '<'} {decode_line(raw)}"
                          + (" (no line end)" if partial else ""))


class Spy(PtyServer):
    """A pty for a host program in front of ``far`` (an open pyserial port), both
    directions logged to ``session``. ``framing``: the far port's (for the log and the
    comparison with the host's). ``report``: where the spy's notices go (the host's
    framing, a mismatch, a vanished port); ``show``: every line as it passes."""

    role = "rvm2 spy"

    def __init__(self, far: Any, session: SessionLog, *, framing: SerialSettings, name: str = "",
                 link: str | None = None, close_far: bool = True, report: Show | None = None,
                 show: Show | None = None) -> None:
        super().__init__(link=link)
        self.far = far
        self.name = name or str(getattr(far, "port", "") or "far port")
        self.framing = framing
        self.session = session
        self.close_far = close_far
        self.report = report or (lambda text: log.info("%s", text))
        self.recorder = SpyRecorder(session, show)
        clock = getattr(getattr(far, "controller", None), "clock", None)
        self._inline = bool(getattr(clock, "simulated", False))
        self._far_lock = threading.Lock()
        #: ``(client, framing text, mismatches)`` for each framing a host set.
        self.host_framings: list[tuple[int, str, list[str]]] = []
        self.far_vanished = False
        self._closed = False

    def start(self) -> str:
        started = bool(self._path)
        path = super().start()
        if not started:
            now = port_clock(self.far)
            self.session.use_clock(*(now or (None, "monotonic")))
            self.session.cts = cts_reader(self.far)
            self.session.event("open", port=self.name, framing=framing_fields(self.framing), pty=path,
                               link=self.link, role="spy")
            self.log.info("rvm2 spy: %s served on %s", self.name, path)
        return path

    # -- hooks ------------------------------------------------------------------------------
    def _extra_threads(self) -> list[tuple[object, str]]:
        return [] if self._inline else [(self._far_loop, "far")]

    def _host_data(self, data: bytes) -> bool:
        """Host -> arm, one line at a time, each logged with the time it was passed on."""
        for piece in split_pieces(data):
            with self._far_lock:
                self.recorder.record(TX, piece, self.session.now())  # before the reply can come
                try:
                    self.far.write(piece)
                except (serial.SerialException, OSError) as exc:
                    self._far_gone(f"write: {exc}")
                    return False
                if self._inline and not self._pump():
                    return False
        return True

    def _pump(self) -> bool:
        """Pass on what the far end has ready (simulated clock: its replies, at once)."""
        try:
            n = self.far.in_waiting
            data = self.far.read(n) if n else b""
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            self._far_gone(f"read: {exc}")
            return False
        if data:
            self._to_host(data)
        return True

    def _far_loop(self) -> None:
        """Arm -> host (real clock): whatever arrives, as it arrives."""
        while self.serving:
            try:
                n = self.far.in_waiting
                data = self.far.read(n if n > 0 else 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if self.serving:
                    self._far_gone(f"read: {exc}")
                return
            if data:
                self._to_host(data)

    def _to_host(self, data: bytes) -> None:
        self.recorder.record(RX, data, self.session.now())
        self._write_master(data, wait=self.clients_open > 0)

    def _tick(self) -> None:
        self.recorder.tick(self.session.now())

    def _far_gone(self, why: str) -> None:
        if self.far_vanished:
            return
        self.far_vanished = True
        self.session.event("vanished", port=self.name, error=why)
        self.report(f"rvm2 spy: {self.name} vanished ({why}): removing the device")
        self._ending.set()
        self._wake()

    def _client_opened(self, n: int) -> None:
        self.recorder.client = n
        self.session.event("client_open", client=n, pty=self._path)

    def _client_settings(self, n: int, attrs: list) -> None:
        host = termios_fields(attrs)
        far = framing_fields(self.framing)
        mismatches = [f"{key} {host[key]} (the arm's port: {far[key]})" for key in COMPARED if host[key] != far[key]]
        text = describe_termios(attrs)
        self.host_framings.append((n, text, mismatches))
        self.session.event("host_framing", client=n, framing=host, text=text, mismatches=mismatches)
        note = f"; differs from the arm's port: {', '.join(mismatches)}" if mismatches else ""
        self.report(f"rvm2 spy: client #{n} set {text} (data bits and parity: a pty cannot keep 7E; "
                    f"the spy passes 7-bit ASCII on unchanged){note}")

    def _client_closed(self, n: int, settings: str, remaining: int) -> None:
        self.recorder.flush()
        self.session.event("client_close", client=n, settings=settings, open=remaining)

    def _wake_readers(self) -> None:
        cancel = getattr(self.far, "cancel_read", None)
        if callable(cancel):
            try:
                cancel()
            except Exception:  # noqa: BLE001 - a port that cannot cancel a read: its timeout ends it
                pass

    def _after_close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.recorder.flush()
        self.session.event("close", port=self.name, tx_lines=self.recorder.lines[TX], rx_lines=self.recorder.lines[RX])
        if self.close_far:
            try:
                self.far.close()
            except (serial.SerialException, OSError) as exc:
                log.debug("closing %s: %s", self.name, exc)
        self.session.close()

    @property
    def vanished(self) -> bool:
        """True once the far port went away (the device is removed)."""
        return self.far_vanished


__all__ = ["Spy", "SpyRecorder", "split_pieces"]
