"""Serve a :class:`~sim_twin.controller.VirtualController` on a pseudo-terminal.

Any program that can open a serial device can then talk to the virtual arm::

    with PtyPort(VirtualController()) as pty:
        port = serial.Serial(pty.path, 9600, timeout=1)

Pitfalls handled here (``shared/docs/measured-pitfalls.md``): the slave is put into raw
mode right after ``openpty()`` (else our replies echo back), and one slave descriptor
stays open inside the server (else reading the master fails with EIO whenever the
client closes). Clients must still cope with the pty's own limits: no modem lines
(setting DTR/RTS or reading CTS raises ``OSError`` errno 25), and 7-bit even-parity
framing is forced to 8N by the kernel.

Host programs come and go: :class:`~sim_twin.pty_server.PtyServer` (shared with the
serial spy) watches the slave with inotify, logs each client's open, settings and close
(INFO, ``rvm2 -v virtual-port``) and leaves the slave, the moment a client has set it,
in a state the next client's settings are never refused from, at any cadence (else a
second pyserial open with 7E2 raises ``termios.error`` 22, measured: ``docs/design.md``). With ``reset_latch_on_open`` (default) a new client starts without the error
mode II an earlier one left (:meth:`VirtualController.client_opened`). ``link``: a
symlink to the slave (a stable device name), removed on close.

When the controller's port vanishes (fault injection), the pty is torn down: the
device disappears and the client's reads and writes fail, as with an unplugged adapter.

Back-pressure (``pace``, default: when the client asked for RTS/CTS, as a real line would
hold it back): on a real clock the server hands the controller one host line at a time
and stops reading the master while the unit is busy, so the host's further lines wait in
the kernel, not in the controller's queue. Approximate: the kernel takes a client's writes
into its buffer regardless (16832 bytes, about 1100 DS lines, measured on Linux 6.18 before
a non-blocking write failed), so a host's ``write`` returns at once and is held back only
once that buffer is full; what it does show is that the lines are not taken (the master's
FIONREAD, ``bytes_in``). A host's ``reset_output_buffer`` (``tcflush``) does not discard
them, unlike bytes a real UART holds back (measured: all ten lines still ran). Paced, the
master is read a byte at a time, so the read stops at a line end. On a simulated clock the
unit is never busy and everything is taken at once.
"""

from __future__ import annotations

import fcntl
import os
import struct
import termios
import threading
import time

from .controller import PortVanishedError, VirtualController
from .line import line_chunks
from .pty_server import POLL_S, READ_CHUNK, PtyServer

#: When the port vanishes, wait at most this long (wall seconds) for the client to read
#: the replies already on their way, so the commands served before it are served in full.
VANISH_LINGER_S = 1.0
#: Poll period of that wait.
_LINGER_POLL_S = 0.005
#: The client has read everything once the slave's input queue has stayed empty this long
#: (wall seconds): the kernel moves bytes written to the master over to the slave a moment
#: later, so one empty reading right after the write proves nothing.
_LINGER_SETTLE_S = 0.05


class PtyPort(PtyServer):
    """A pseudo-terminal whose far end is ``controller``. Start with :meth:`start` or ``with``."""

    role = "rvm2 virtual-port"

    def __init__(self, controller: VirtualController, *, close_controller: bool = False,
                 reset_latch_on_open: bool = True, link: str | os.PathLike[str] | None = None,
                 pace: bool | None = None) -> None:
        super().__init__(link=link)
        self.controller = controller
        #: Back-pressure: True always, False never, None when the client set RTS/CTS.
        self.pace = pace
        self._held = bytearray()  # host bytes read and not yet handed to the controller (pacing)
        self.close_controller = close_controller
        self.reset_latch_on_open = reset_latch_on_open
        self._tx_lock = threading.Lock()
        self._inline = bool(getattr(controller.clock, "simulated", False))

    @property
    def vanished(self) -> bool:
        """True once the pty has been torn down because the controller's port vanished."""
        return self._ending.is_set() and not self._stop.is_set()

    def start(self) -> str:
        """Open the pseudo-terminal and start serving; returns the slave device path."""
        started = bool(self._path)
        path = super().start()
        if not started:
            self.log.info("virtual controller %s served on %s", self.controller.name, path)
        return path

    # -- hooks ------------------------------------------------------------------------------
    def _extra_threads(self) -> list[tuple[object, str]]:
        return [(self._write_loop, "tx")]

    def _host_data(self, data: bytes) -> bool:
        """Host -> controller; on a simulated clock the replies go out at once. Paced: the
        bytes are held and handed over line by line (:meth:`_release_held`)."""
        try:
            if self._pacing():
                self._held += data
                self._release_held()
            else:
                self.controller.feed(data)
        except PortVanishedError:
            self._note_vanished()
            return False
        return not self._inline or self._deliver()

    def _pacing(self) -> bool:
        """Back-pressure now: a real clock and ``pace``, or (None) the client's RTS/CTS."""
        if self._inline:
            return False
        if self.pace is not None:
            return self.pace
        try:
            return bool(termios.tcgetattr(self._slave)[2] & termios.CRTSCTS)
        except (termios.error, OSError):
            return False

    def _release_held(self) -> None:
        """Hand held host lines to the controller, each once it is idle (CTS up)."""
        while self._held and not self.controller.busy:
            chunk = line_chunks(bytes(self._held))[0]
            del self._held[: len(chunk)]
            self.controller.feed(chunk)

    def _read_size(self) -> int:
        """Paced: one byte at a time, so the read stops at a line end and what follows it
        stays in the kernel while the line runs (a 9600-baud unit takes ~1 ms a byte)."""
        return 1 if self._pacing() else READ_CHUNK

    def _input_paused(self) -> bool:
        """Paced and the unit busy (or lines still held): read no more of the host."""
        if self._held:
            try:
                self._release_held()
            except PortVanishedError:
                self._note_vanished()
                self._wake()
                return False
            return True
        return self._pacing() and self.controller.busy

    def _client_opened(self, n: int) -> None:
        self.controller.client_opened(reset_latch=self.reset_latch_on_open)

    def _before_teardown(self) -> None:
        self._linger()

    def _wake_readers(self) -> None:
        self.controller.cancel_read()

    def _after_close(self) -> None:
        if self.close_controller:
            self.controller.close()

    # -- the controller's side ----------------------------------------------------------------
    def _linger(self) -> None:
        """Wait (bounded) until the client has read what is queued for it on the slave."""
        deadline = time.monotonic() + VANISH_LINGER_S
        empty_since: float | None = None
        while time.monotonic() < deadline and not self._stop.is_set():
            try:
                pending = struct.unpack("i", fcntl.ioctl(self._slave, termios.FIONREAD, b"\0\0\0\0"))[0]
            except OSError:
                return
            now = time.monotonic()
            if pending:
                empty_since = None
            elif empty_since is None:
                empty_since = now
            elif now - empty_since >= _LINGER_SETTLE_S:
                return
            time.sleep(_LINGER_POLL_S)

    def _write_loop(self) -> None:
        """Controller -> host, at the pace the controller releases the bytes."""
        while self.serving:
            if self.controller.wait_output(POLL_S) and not self._deliver():
                return

    def _deliver(self) -> bool:
        """Write every released reply byte to the master; False when serving must end.

        Both threads call it (the reader right after a command, so a simulated-clock reply
        goes out without a thread switch); the lock keeps the bytes in order.
        """
        with self._tx_lock:
            try:
                data = self.controller.read_output(None, 0.0)
            except PortVanishedError:
                self._note_vanished()
                self._wake()
                return False
            return self._write_master(data)

    def _note_vanished(self) -> None:
        if not self._ending.is_set() and not self._stop.is_set():
            self.log.warning("pty %s: the controller's port vanished: removing the device", self._path)
        self._ending.set()


def serve_pty(controller: VirtualController, *, close_controller: bool = False) -> PtyPort:
    """Start serving ``controller`` on a new pseudo-terminal; the caller closes it."""
    port = PtyPort(controller, close_controller=close_controller)
    port.start()
    return port


__all__ = ["READ_CHUNK", "PtyPort", "serve_pty"]
