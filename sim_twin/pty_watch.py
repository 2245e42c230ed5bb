"""Who has the pseudo-terminal open: inotify on the slave's path, and its termios.

A small pure-Python reader of Linux inotify (``inotify_init1``/``inotify_add_watch``
through ctypes; no dependency). :class:`SlaveWatch` counts the opens and closes of the
slave device (``IN_OPEN``, ``IN_CLOSE_WRITE``, ``IN_CLOSE_NOWRITE``) by host programs; the
server's own descriptor, opened by ``openpty()`` before the watch starts, is not counted.

Why the server cares (``shared/docs/measured-pitfalls.md``, measured again here): a pty
keeps the termios its last client set. A pyserial client that opens it with 9600 7E2
RTS/CTS a second time gets ``termios.error (22, 'Invalid argument')``; the server
changes the slave's settings a little as soon as a client has set them
(:func:`sim_twin.pty_server.disarm`) so every later open works. :func:`describe_termios` turns a termios into the text the
server logs for each client.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import logging
import os
import struct
import termios
from dataclasses import dataclass

log = logging.getLogger(__name__)

IN_CLOSE_WRITE = 0x00000008
IN_CLOSE_NOWRITE = 0x00000010
IN_OPEN = 0x00000020
IN_IGNORED = 0x00008000
IN_NONBLOCK = os.O_NONBLOCK
IN_CLOEXEC = os.O_CLOEXEC
_EVENT = struct.Struct("iIII")  # wd, mask, cookie, len (then len bytes of name)

#: termios speed constants -> baud.
_SPEEDS = {getattr(termios, f"B{b}"): b for b in (50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800,
                                                  9600, 19200, 38400, 57600, 115200, 230400) if hasattr(termios, f"B{b}")}
_SIZES = {termios.CS5: 5, termios.CS6: 6, termios.CS7: 7, termios.CS8: 8}


class InotifyUnavailable(OSError):
    """This system has no usable inotify (not Linux, or the library call failed)."""


def _libc() -> ctypes.CDLL:
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        lib = ctypes.CDLL(name, use_errno=True)
        lib.inotify_init1.argtypes = [ctypes.c_int]
        lib.inotify_add_watch.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_uint32]
    except (OSError, AttributeError) as exc:
        raise InotifyUnavailable(f"no inotify in {name}: {exc}") from exc
    return lib


@dataclass
class SlaveEvent:
    """One open or close of the slave by a host program."""

    opened: bool
    clients: int  # how many host programs have it open after the event


class SlaveWatch:
    """inotify on one device path; :meth:`events` reads what happened since the last call.

    :attr:`fd` can go into ``select``. Raises :class:`InotifyUnavailable` if inotify
    cannot be set up.
    """

    def __init__(self, path: str) -> None:
        lib = _libc()
        fd = lib.inotify_init1(IN_NONBLOCK | IN_CLOEXEC)
        if fd < 0:
            raise InotifyUnavailable(f"inotify_init1: {os.strerror(ctypes.get_errno())}")
        wd = lib.inotify_add_watch(fd, os.fsencode(path), IN_OPEN | IN_CLOSE_WRITE | IN_CLOSE_NOWRITE)
        if wd < 0:
            err = ctypes.get_errno()
            os.close(fd)
            raise InotifyUnavailable(f"inotify_add_watch {path}: {os.strerror(err)}")
        self.fd = fd
        self.path = path
        self.clients = 0

    def events(self) -> list[SlaveEvent]:
        """The opens and closes queued so far (non-blocking), in order."""
        out: list[SlaveEvent] = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                return out
            except OSError as exc:
                if exc.errno == errno.EINTR:
                    continue
                raise
            pos = 0
            while pos + _EVENT.size <= len(data):
                _, mask, _, length = _EVENT.unpack_from(data, pos)
                pos += _EVENT.size + length
                if mask & IN_OPEN:
                    self.clients += 1
                    out.append(SlaveEvent(True, self.clients))
                if mask & (IN_CLOSE_WRITE | IN_CLOSE_NOWRITE):
                    self.clients = max(0, self.clients - 1)
                    out.append(SlaveEvent(False, self.clients))

    def close(self) -> None:
        """Stop watching (idempotent)."""
        if self.fd >= 0:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = -1


def describe_termios(attrs: list) -> str:
    """``9600 8N2 RTS/CTS`` for a ``termios.tcgetattr`` list (what a client asked for,
    as far as the pty keeps it: the kernel forces 8 data bits and no parity)."""
    iflag, cflag, speed = attrs[0], attrs[2], attrs[5]
    baud = _SPEEDS.get(speed, speed)
    size = _SIZES.get(cflag & termios.CSIZE, "?")
    parity = ("O" if cflag & termios.PARODD else "E") if cflag & termios.PARENB else "N"
    stop = 2 if cflag & termios.CSTOPB else 1
    flow = [name for flag, name, word in ((termios.CRTSCTS, "RTS/CTS", cflag), (termios.IXON, "XON/XOFF", iflag))
            if word & flag]
    return f"{baud} {size}{parity}{stop}" + (" " + " ".join(flow) if flow else "")


__all__ = ["InotifyUnavailable", "SlaveEvent", "SlaveWatch", "describe_termios"]
