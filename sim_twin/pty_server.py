"""A pseudo-terminal that host programs open, close and open again: what every pty server needs.

:class:`PtyServer` is the part that the virtual port (:class:`sim_twin.pty_port.PtyPort`,
the virtual controller behind the pty) and the serial spy (``tools.spy.Spy``, a real port
behind it) share. A subclass says what to do with the host's bytes
(:meth:`PtyServer._host_data`) and may start threads of its own; this class does the rest:

* ``openpty()``, the slave put into raw mode at once (else the far end's bytes echo back),
  one slave descriptor kept open by the server (else reading the master fails with EIO
  whenever the client closes), the master non-blocking;
* host programs coming and going: the slave is watched with inotify
  (:class:`~sim_twin.pty_watch.SlaveWatch`); each client's open, the settings it asked
  for and its close are logged (INFO) and passed to hooks;
* a reopen at any cadence: a pty keeps the termios its last client set, and a
  ``tcsetattr`` that differs from them only in the bits a pty cannot keep (7 data bits,
  parity) fails with EINVAL (measured: ``docs/design.md``, "Reopening the virtual
  port"). The master is in packet mode and the slave has EXTPROC set, so every client
  ``tcsetattr`` wakes the server at once (``TIOCPKT_IOCTL``); the server then reads the
  client's settings and flips CLOCAL (:func:`disarm`), which a pty ignores and every
  serial library sets explicitly, so the next client's request always changes something
  the pty keeps. The same happens before the client's bytes are passed on, so a client
  that waits for a reply always closes a disarmed slave: no race with the watcher;
* ``link``: a symlink to the slave (a stable device name), removed when the device goes;
* writing to the master without losing bytes when the client reads slowly.

Messages go to the logger of the subclass's module, so ``rvm2 -v virtual-port`` and
``rvm2 -v spy`` each show their own.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import select
import struct
import termios
import threading
import time
import tty

from .pty_watch import _SIZES, _SPEEDS, InotifyUnavailable, SlaveWatch, describe_termios

#: Bytes read from the master at once.
READ_CHUNK = 4096
#: Wall seconds between checks for shutdown in the server threads.
POLL_S = 0.1
#: ``EXTPROC`` (``<asm-generic/termbits.h>``, not exported by Python's ``termios``): with
#: it in the slave's lflag, a packet-mode master hears of every ``tcsetattr`` on the slave.
EXTPROC = 0o200000
#: Packet-mode status bit: the slave's termios changed (``<asm-generic/ioctls.h>``).
TIOCPKT_IOCTL = 0x40
#: Wall seconds a client's settings must stay unchanged before they are reported without
#: its bytes (node-serialport sets the speed in one ``tcsetattr`` and the rest in the next).
SETTINGS_SETTLE_S = 0.02
#: Disarm attempts when a client keeps changing its settings under the server.
_DISARM_TRIES = 3
#: Wall seconds between looks while the far end takes no host bytes (:meth:`PtyServer._input_paused`):
#: how late the next line is read once it may be, and how often the slave is disarmed meanwhile.
PAUSE_POLL_S = 0.005


def disarm(attrs: list, avoid: list | None = None) -> list:
    """``attrs`` (a ``termios.tcgetattr`` list) with CLOCAL flipped: what the slave is left
    at once a client's settings have been read. If that equals ``avoid`` (the state the
    server left before), HUPCL is flipped too.

    Why CLOCAL: a pty refuses (EINVAL) a ``tcsetattr`` that changes nothing it can keep
    (7 data bits and parity it cannot), so a client that reopens and asks for the same 7E2
    again is refused while the slave still holds its earlier settings. Every serial library
    sets (or clears) CLOCAL explicitly, and a pty has no carrier to ignore, so flipping it
    makes the next request differ without changing what the client sees on the line
    (speed, raw mode, VMIN/VTIME stay as it set them).

    Why ``avoid``: the server may disarm while a client's ``tcsetattr`` is still in the
    kernel; the call then reports EINVAL if it finds the slave as it was before the call
    (measured: 1-29 of 100 immediate reopens). Never returning to the previous state rules
    that out. HUPCL means nothing on a pty the server keeps open.
    """
    out = [list(a) if isinstance(a, list) else a for a in attrs]
    out[2] ^= termios.CLOCAL
    if avoid is not None and out == avoid:
        out[2] ^= termios.HUPCL
    return out


def termios_fields(attrs: list) -> dict[str, object]:
    """What a client set in its termios (``termios.tcgetattr`` list), field by field: baud,
    data bits, parity and stop bits (as far as a pty keeps them: it forces 8N), RTS/CTS
    and XON/XOFF."""
    iflag, cflag, speed = attrs[0], attrs[2], attrs[5]
    return {
        "baudrate": _SPEEDS.get(speed, speed),
        "bytesize": _SIZES.get(cflag & termios.CSIZE, 0),
        "parity": ("O" if cflag & termios.PARODD else "E") if cflag & termios.PARENB else "N",
        "stopbits": 2 if cflag & termios.CSTOPB else 1,
        "rtscts": bool(cflag & termios.CRTSCTS),
        "xonxoff": bool(iflag & termios.IXON),
    }


class PtyServer:
    """A pseudo-terminal for host programs; subclasses handle the bytes. Start with
    :meth:`start` or ``with``; :meth:`close` ends it."""

    #: Named in messages: what serves the pty.
    role = "pty server"

    def __init__(self, *, link: str | os.PathLike[str] | None = None) -> None:
        self.link = os.fspath(link) if link is not None else None
        self.log = logging.getLogger(type(self).__module__)
        self._link_made = False
        self._watch: SlaveWatch | None = None
        self._packet = False  # master in packet mode: told of every client tcsetattr
        self._left: list | None = None  # the slave's termios as the server last left them
        self._open_unreported = False  # the current client's settings are not logged yet
        self._client_attrs: list | None = None  # the current client's settings, as it set them
        self._unreported: list | None = None  # settings read but not reported yet
        self._unreported_at = 0.0
        self._unattributed: list | None = None  # settings read at a close, before the next open
        #: Host programs that have opened the device so far, and how many have it open now.
        self.clients_seen = 0
        self.clients_open = 0
        self._master = -1
        self._slave = -1
        self._path = ""
        self._wake_r = self._wake_w = -1
        self._fd_lock = threading.Lock()
        self._stop = threading.Event()
        self._ending = threading.Event()  # the far end went away: stop serving
        self._gone = threading.Event()  # the pty descriptors are closed
        self._threads: list[threading.Thread] = []
        self.bytes_in = 0
        self.bytes_out = 0

    @property
    def path(self) -> str:
        """The slave device (``/dev/pts/N``) to hand to the client."""
        if not self._path:
            raise RuntimeError(f"the {self.role} has not been started")
        return self._path

    def start(self) -> str:
        """Open the pseudo-terminal and start serving; returns the slave device path."""
        if self._path:
            return self._path
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline on the server's side
        flags = fcntl.fcntl(master, fcntl.F_GETFL)
        fcntl.fcntl(master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        self._master, self._slave = master, slave
        self._path = os.ttyname(slave)
        self._arm_settings_watch(master, slave)
        try:
            self._watch = SlaveWatch(self._path)
        except InotifyUnavailable as exc:
            self.log.warning("pty %s: cannot watch client opens (%s): a second client that asks for 7E2 may be "
                             "refused by the kernel", self._path, exc)
        if self.link is not None:
            try:
                self._make_link()
            except OSError:
                self._close_fds()
                self._path = ""
                raise
        self._wake_r, self._wake_w = os.pipe()
        for target, name in ((self._read_loop, "rx"), *self._extra_threads()):
            t = threading.Thread(target=target, name=f"pty-{name}-{self._path}", daemon=True)
            t.start()
            self._threads.append(t)
        return self._path

    def _arm_settings_watch(self, master: int, slave: int) -> None:
        """Packet mode on the master and EXTPROC on the slave: a client's ``tcsetattr``
        then wakes the reading thread (without it, settings are read at the client's bytes)."""
        try:
            attrs = termios.tcgetattr(slave)
            attrs[3] |= EXTPROC  # raw mode: no effect on the data (it only skips line editing)
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
            fcntl.ioctl(master, termios.TIOCPKT, struct.pack("i", 1))
            self._packet = True
        except (termios.error, OSError, AttributeError) as exc:
            self.log.debug("pty: no packet mode (%s): client settings are read at their bytes", exc)
        self._left = termios.tcgetattr(slave)  # raw, 38400, 8N1, no flow control

    # -- hooks for subclasses -----------------------------------------------------------
    def _extra_threads(self) -> list[tuple[object, str]]:
        """``(target, name)`` of the subclass's own server threads."""
        return []

    def _host_data(self, data: bytes) -> bool:
        """Bytes the host wrote; False ends serving."""
        raise NotImplementedError

    def _client_opened(self, n: int) -> None:
        """Host program number ``n`` opened the device."""

    def _client_settings(self, n: int, attrs: list) -> None:
        """Host program ``n`` has set the termios ``attrs`` (at its first bytes, and on a change)."""

    def _client_closed(self, n: int, settings: str, remaining: int) -> None:
        """Host program ``n`` closed the device, whose termios were ``settings``."""

    def _before_teardown(self) -> None:
        """Called by the reading thread before it closes the pty when serving ends."""

    def _after_close(self) -> None:
        """Called at the end of :meth:`close`."""

    def _wake_readers(self) -> None:
        """Wake the subclass's threads blocked on the far end (at :meth:`close`)."""

    # -- the reading thread ---------------------------------------------------------------
    @property
    def serving(self) -> bool:
        return not self._stop.is_set() and not self._ending.is_set()

    def _read_loop(self) -> None:
        """Host -> far end. This thread alone closes the pty descriptors."""
        try:
            while self.serving:
                watch = [self._watch.fd] if self._watch is not None and self._watch.fd >= 0 else []
                wait = SETTINGS_SETTLE_S if self._unreported is not None else POLL_S
                paused = self._input_paused()
                if paused:
                    self._capture_settings(attribute=True)
                    if self._packet:  # still hear of a client's tcsetattr at once, without taking its bytes
                        self._peek_status(watch)
                        continue
                    wait = PAUSE_POLL_S
                try:
                    ready, _, _ = select.select([*([] if paused else [self._master]), self._wake_r, *watch], [], [],
                                                wait)
                except (OSError, ValueError):
                    break
                if watch and watch[0] in ready:  # opens and closes first: they came before the data
                    self._client_events()
                self._report_settled()
                self._tick()
                if self._wake_r in ready:
                    os.read(self._wake_r, 64)
                    continue
                if self._master not in ready:
                    continue
                try:
                    data = os.read(self._master, self._read_size() + (1 if self._packet else 0))
                except BlockingIOError:
                    continue
                except OSError as exc:
                    if exc.errno == errno.EIO:  # no slave open at all; cannot happen while we hold one
                        self._stop.wait(POLL_S)
                        continue
                    self.log.warning("pty %s: read failed: %s", self._path, exc)
                    break
                if self._packet and data:
                    status, data = data[0], data[1:]
                    if status & TIOCPKT_IOCTL:  # a client changed its termios
                        self._capture_settings(attribute=True)
                if not data:
                    continue
                self._capture_settings(attribute=True)  # before the reply: the client closes a disarmed slave
                self._report_settings()
                self.bytes_in += len(data)
                if not self._host_data(data):
                    break
        finally:
            if self._ending.is_set() and not self._stop.is_set():
                self._before_teardown()
            self._close_fds()
            if self._watch is not None:
                self._watch.close()
            self._remove_link()  # the device is gone: so is its stable name
            self._gone.set()

    def _tick(self) -> None:
        """Called at least every :data:`POLL_S` by the reading thread (timers of subclasses)."""

    def _peek_status(self, watch: list[int]) -> None:
        """While input is paused (packet mode): read one byte of the master, which is a
        status byte alone (a read of 1 takes no data: the kernel puts TIOCPKT_DATA first),
        so a client's ``tcsetattr`` is disarmed at once; client opens and closes too."""
        ready = self._wait_events([self._master], watch)
        if ready is None or self._master not in ready:
            return
        try:
            status = os.read(self._master, 1)
        except OSError:
            return
        if status and status[0] & TIOCPKT_IOCTL:
            self._capture_settings(attribute=True)
        elif status and status[0] == 0:
            # Data waits, so the master stays readable: do not spin on it, but wait on the
            # client watch (a close disarms the slave for the next open at once) and the
            # wake pipe, not a blind sleep that let a quick reopen find its own settings.
            if self._wait_events([], watch) is not None:
                self._capture_settings(attribute=True)

    def _wait_events(self, fds: list[int], watch: list[int]) -> list[int] | None:
        """Up to :data:`PAUSE_POLL_S` for ``fds``, the wake pipe or the client watch; the
        watch's opens and closes handled and the wake pipe drained. The ready descriptors,
        or None if select failed (the pty is going)."""
        try:
            ready, _, _ = select.select([*fds, self._wake_r, *watch], [], [], PAUSE_POLL_S)
        except (OSError, ValueError):
            return None
        if watch and watch[0] in ready:
            self._client_events()
        if self._wake_r in ready:
            os.read(self._wake_r, 64)
        return ready

    def _read_size(self) -> int:
        """Host bytes to read from the master at once (a pacing subclass reads fewer, so
        the rest stays in the kernel until the far end takes more)."""
        return READ_CHUNK

    def _input_paused(self) -> bool:
        """True while the far end takes no more host bytes: the master is not read, so
        the host's bytes wait in the kernel (back-pressure, up to the kernel's buffer)."""
        return False

    # -- clients --------------------------------------------------------------------------
    def _client_events(self) -> None:
        """Opens and closes of the slave by host programs (inotify)."""
        assert self._watch is not None
        try:
            events = self._watch.events()
        except OSError as exc:
            self.log.warning("pty %s: client watch failed: %s", self._path, exc)
            self._watch.close()
            return
        for i, event in enumerate(events):
            self.clients_open = event.clients
            if event.opened:
                self._report_settings()  # the previous client's, if still pending
                self.clients_seen += 1
                self.log.info("pty %s: client #%d opened the device (%d open)", self._path, self.clients_seen,
                              event.clients)
                self._open_unreported = True
                self._client_attrs = None
                self._client_opened(self.clients_seen)
                if self._unattributed is not None:  # set before its open was read
                    self._unreported, self._unattributed = self._unattributed, None
                    self._unreported_at = time.monotonic()
                self._capture_settings(attribute=True)
            else:
                # A late change of this client's, or the next client's (its open not read
                # yet): disarm at once either way; attribute it to this one only if no open follows.
                later_open = any(e.opened for e in events[i + 1:])
                self._capture_settings(attribute=not later_open)
                self._report_settings()
                settings = self.client_settings_text()
                self.log.info("pty %s: client #%d closed the device (it had set %s)", self._path,
                              self.clients_seen, settings)
                self._client_closed(self.clients_seen, settings, event.clients)

    def termios_text(self) -> str:
        """The slave's termios in words (``9600 8N2 RTS/CTS``), as the kernel holds them now."""
        try:
            return describe_termios(termios.tcgetattr(self._slave))
        except (termios.error, OSError) as exc:
            return f"unknown settings ({exc})"

    def client_settings_text(self) -> str:
        """The current client's settings in words, as it set them (before :func:`disarm`)."""
        if self._client_attrs is None:
            return self.termios_text()
        return describe_termios(self._client_attrs)

    def _capture_settings(self, *, attribute: bool) -> None:
        """If a client changed the slave's termios since the server last left them: keep
        them as that client's settings (reported a moment later, :meth:`_report_settings`)
        and disarm the slave at once, so the next open is never refused (:func:`disarm`).
        ``attribute=False``: kept for the next client whose open is read."""
        if self._slave < 0:
            return
        try:
            attrs = termios.tcgetattr(self._slave)
            if attrs == self._left:
                return
            client = attrs
            for _ in range(_DISARM_TRIES):
                target = disarm(client, self._left)
                termios.tcsetattr(self._slave, termios.TCSANOW, target)
                self._left = target  # computed, not read back: a read-back could be the client's next call
                now = termios.tcgetattr(self._slave)
                if now == target:
                    break
                client = now  # the client set again meanwhile (node-serialport sets twice)
        except (termios.error, OSError) as exc:
            self.log.warning("pty %s: cannot read or disarm the client's settings: %s", self._path, exc)
            return
        attrs = client
        if attribute:
            self._unreported, self._unreported_at = attrs, time.monotonic()
        else:
            self._unattributed = attrs

    def _report_settled(self) -> None:
        """Report settings that have stayed unchanged for :data:`SETTINGS_SETTLE_S`."""
        if self._unreported is not None and time.monotonic() - self._unreported_at >= SETTINGS_SETTLE_S:
            self._report_settings()

    def _report_settings(self) -> None:
        """Log the current client's settings once after its open, and every real change."""
        attrs, self._unreported = self._unreported, None
        if attrs is None or attrs == self._client_attrs:
            return
        first = self._open_unreported
        self._open_unreported = False
        self._client_attrs = attrs
        self.log.info("pty %s: client #%d %s %s (a pty carries 8 data bits without parity, whatever it "
                      "asks)", self._path, self.clients_seen, "asked for" if first else "changed to",
                      describe_termios(attrs))
        self._client_settings(self.clients_seen, attrs)

    # -- the stable name ------------------------------------------------------------------
    def _make_link(self) -> None:
        """Symlink :attr:`link` to the slave; replaces only a dangling link to a pty."""
        link = self.link
        assert link is not None
        if os.path.islink(link):
            target = os.readlink(link)
            if os.path.exists(link) or not target.startswith("/dev/"):
                raise FileExistsError(f"{link} exists and is a link to {target}, not a stale link of "
                                      f"a {self.role}: remove it or choose another --link")
            self.log.info("replacing the stale link %s -> %s", link, target)
            os.unlink(link)
        elif os.path.lexists(link):
            raise FileExistsError(f"{link} exists and is not a symlink: choose another --link")
        os.symlink(self._path, link)
        self._link_made = True
        self.log.info("pty %s is also %s", self._path, link)

    def _remove_link(self) -> None:
        if not self._link_made or self.link is None:
            return
        self._link_made = False
        try:
            if os.path.islink(self.link) and os.readlink(self.link) == self._path:
                os.unlink(self.link)
        except OSError as exc:
            self.log.warning("cannot remove the link %s: %s", self.link, exc)

    # -- writing to the host --------------------------------------------------------------
    def _write_master(self, data: bytes, *, wait: bool = True) -> bool:
        """Write all of ``data`` to the host, waiting for room (``wait=False``: what does not
        fit is dropped, for bytes nobody is reading); False when serving must end."""
        view = memoryview(data)
        while view:
            if not self.serving:
                return False
            try:
                with self._fd_lock:
                    if self._master < 0:
                        return False
                    n = os.write(self._master, view)
                self.bytes_out += n
                view = view[n:]
            except BlockingIOError:  # the client is not reading: wait for room
                if not wait:
                    self.log.debug("pty %s: nobody reads: %d bytes dropped", self._path, len(view))
                    return True
                try:
                    select.select([], [self._master], [], POLL_S)
                except (OSError, ValueError):
                    return False
            except OSError as exc:
                self.log.warning("pty %s: write failed: %s", self._path, exc)
                return False
        return True

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def _close_fds(self) -> None:
        with self._fd_lock:
            for name in ("_master", "_slave"):
                fd = getattr(self, name)
                if fd >= 0:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
                    setattr(self, name, -1)

    # -- life cycle -------------------------------------------------------------------------
    def close(self) -> None:
        """Stop serving and remove the device. Idempotent."""
        self._stop.set()
        if self._wake_w >= 0:
            self._wake()
        self._wake_readers()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        self._close_fds()
        if self._watch is not None:
            self._watch.close()
        self._remove_link()
        for name in ("_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd >= 0:
                os.close(fd)
                setattr(self, name, -1)
        self._after_close()

    def wait_gone(self, timeout: float | None = None) -> bool:
        """Block until the pty is torn down (the far end went away, or :meth:`close`)."""
        return self._gone.wait(timeout)

    def __enter__(self) -> PtyServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["POLL_S", "PtyServer", "READ_CHUNK", "disarm", "termios_fields"]
