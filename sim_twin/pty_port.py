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
"""

from __future__ import annotations

import fcntl
import os
import struct
import termios
import threading
import time

from .controller import PortVanishedError, VirtualController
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
                 reset_latch_on_open: bool = True, link: str | os.PathLike[str] | None = None) -> None:
        super().__init__(link=link)
        self.controller = controller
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
        """Host -> controller; on a simulated clock the replies go out at once."""
        try:
            self.controller.feed(data)
        except PortVanishedError:
            self._note_vanished()
            return False
        return not self._inline or self._deliver()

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
