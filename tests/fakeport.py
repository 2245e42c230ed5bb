"""A scripted stand-in for a pyserial port, for byte-exact driver and transport tests.

The script is a list of steps ``(expected_line, reply)``: each line the code under test
writes must equal the next ``expected_line`` (compared without its line end), and the
step's ``reply`` is then queued for reading:

* ``None``: no reply (a motion or set-up command, or a lost reply);
* ``bytes``: the reply as it arrives (include ``b"\\r\\n"``, or leave it out for a
  partial line);
* :class:`Later`: bytes that become readable only after some seconds;
* :data:`VANISH`: the port disappears (reads and writes raise ``SerialException``);
* a list of the above: several pieces (a reply split over time).

A line that does not match the script is recorded in ``mismatches`` and answered with
nothing, so the test sees a timeout *and* can assert on what went wrong. Use
:meth:`FakePort.opener` as the ``opener`` of a :class:`LineTransport`.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import serial

VANISH = object()


@dataclass(frozen=True)
class Later:
    """Reply bytes that arrive ``after`` seconds after the command was written."""

    data: bytes
    after: float


Step = tuple[str, "bytes | Later | object | None"]


class FakePort:
    """Enough of ``serial.Serial`` for :class:`movemaster.transport.LineTransport`."""

    def __init__(
        self,
        script: Iterable[Step] = (),
        *,
        responder: Callable[[str], bytes | None] | None = None,
        modem_lines: bool = False,
        cts_sequence: Iterable[bool] = (),
        open_error: Callable[["FakePort"], BaseException | None] | None = None,
    ) -> None:
        self.script: list[Step] = list(script)
        self.responder = responder
        self.modem_lines = modem_lines
        self.cts_sequence = list(cts_sequence)
        self.open_error = open_error
        self.written = bytearray()  # every byte written, line ends included
        self.lines: list[str] = []  # completed lines (without line end)
        self.mismatches: list[tuple[str, str | None]] = []
        self.rx: list[tuple[float, bytes]] = []  # (ready time, bytes)
        self.is_open = False
        self.vanished = False
        self.open_count = 0
        self.baudrate, self.bytesize, self.parity, self.stopbits = 9600, 8, "N", 1
        self.rtscts = False
        self.timeout: float | None = None
        self.write_timeout: float | None = None
        self._partial = b""

    # -- factory ----------------------------------------------------------------------
    def opener(self, url: str, do_not_open: bool = False) -> FakePort:
        """Stand-in for ``serial.serial_for_url``."""
        self.url = url
        if not do_not_open:
            self.open()
        return self

    def add(self, *steps: Step) -> None:
        """Append steps to the script."""
        self.script.extend(steps)

    # -- pyserial API -----------------------------------------------------------------
    def open(self) -> None:
        if self.open_error is not None:
            exc = self.open_error(self)
            if exc is not None:
                raise exc
        self.is_open = True
        self.open_count += 1

    def close(self) -> None:
        self.is_open = False

    def _check(self) -> None:
        if self.vanished:
            raise serial.SerialException("device reports readiness to read but returned no data (device disconnected?)")
        if not self.is_open:
            raise serial.PortNotOpenError()

    def write(self, data: bytes) -> int:
        self._check()
        self.written += data
        buf = self._partial + bytes(data)
        while True:
            cut = [i for i in (buf.find(b"\r"), buf.find(b"\n")) if i >= 0]
            if not cut:
                break
            i = min(cut)
            line, buf = buf[:i].decode("ascii", "replace"), buf[i + 1 :]
            if line:
                self._line(line)
        self._partial = buf
        return len(data)

    def _line(self, line: str) -> None:
        self.lines.append(line)
        if self.responder is not None:
            reply = self.responder(line)
            if reply:
                self.rx.append((time.monotonic(), reply))
            return
        if not self.script:
            self.mismatches.append((line, None))
            return
        expected, reply = self.script[0]
        if expected != line:
            self.mismatches.append((line, expected))
            return
        self.script.pop(0)
        for item in reply if isinstance(reply, list) else [reply]:
            if item is VANISH:
                self.vanished = True
            elif isinstance(item, Later):
                self.rx.append((time.monotonic() + item.after, item.data))
            elif item:
                self.rx.append((time.monotonic(), item))  # type: ignore[arg-type]
        self.rx.sort(key=lambda r: r[0])

    def _ready(self) -> bytes:
        now = time.monotonic()
        out = bytearray()
        while self.rx and self.rx[0][0] <= now:
            out += self.rx.pop(0)[1]
        if out:
            self.rx.insert(0, (now, bytes(out)))
        return bytes(out)

    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._ready())

    def read(self, size: int = 1) -> bytes:
        self._check()
        deadline = time.monotonic() + (self.timeout or 0.0)
        while True:
            ready = self._ready()
            if ready:
                data, rest = ready[:size], ready[size:]
                self.rx.pop(0)
                if rest:
                    self.rx.insert(0, (time.monotonic(), rest))
                return data
            if time.monotonic() >= deadline:
                return b""  # pyserial's silent short read
            time.sleep(0.001)

    def reset_input_buffer(self) -> None:
        self._check()
        self.rx.clear()

    @property
    def cts(self) -> bool:
        self._check()
        if not self.modem_lines:
            raise OSError(errno.ENOTTY, "Inappropriate ioctl for device")
        if self.cts_sequence:
            return self.cts_sequence.pop(0)
        return True

    @property
    def dtr(self) -> bool:
        return True

    @dtr.setter
    def dtr(self, value: bool) -> None:
        if not self.modem_lines:
            raise OSError(errno.ENOTTY, "Inappropriate ioctl for device")

    @property
    def rts(self) -> bool:
        return True

    @rts.setter
    def rts(self, value: bool) -> None:
        if not self.modem_lines:
            raise OSError(errno.ENOTTY, "Inappropriate ioctl for device")
