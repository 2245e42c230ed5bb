"""Host programs that close the virtual port and open it again at once (issue 24).

A pty keeps the termios its last client set, and a ``tcsetattr`` whose only differences
from what the slave holds are the bits a pty cannot keep (7 data bits, parity) fails with
EINVAL (measured, ``docs/design.md``). The server must leave the slave in a state that
refuses nobody, at any cadence: these tests reopen with no gap at all.

Client patterns (written from scratch, after the libraries' open sequences):

* pyserial 9600 7E2 RTS/CTS, as third-party Python hosts open it (one ``tcsetattr``, and
  only if the settings differ from what it reads back);
* pyserial 9600 8N1 (a host that leaves the framing at its default);
* node-serialport's order: open non-blocking, set the speed in one ``tcsetattr``, then
  size, parity, stop bits, flow control and raw mode in a second, then ``flock``.
"""

from __future__ import annotations

import fcntl
import logging
import os
import select
import sys
import termios
import time

import pytest
import serial

from sim_twin.controller import VirtualController
from sim_twin.pty_port import PtyPort
from sim_twin.pty_server import disarm
from test_host_programs import wait_for
from test_pty import start_virtual_port, stop_virtual_port

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs Linux pseudo-terminals")

#: Open/ER/close cycles per pattern (the acceptance figure of issue 24).
REOPEN_CYCLES = 100
#: Wall seconds a client waits for the ER reply.
REPLY_TIMEOUT_S = 2.0


def pyserial_7e2(path: str) -> None:
    """One cycle of a pyserial host at 9600 7E2 RTS/CTS: open, ER, close."""
    with serial.Serial(path, 9600, bytesize=serial.SEVENBITS, parity=serial.PARITY_EVEN,
                       stopbits=serial.STOPBITS_TWO, rtscts=True, timeout=REPLY_TIMEOUT_S) as port:
        port.write(b"ER\r")
        assert port.read_until(b"\r\n") == b"0\r\n"


def pyserial_8n1(path: str) -> None:
    """One cycle of a pyserial host left at 8N1."""
    with serial.Serial(path, 9600, timeout=REPLY_TIMEOUT_S) as port:
        port.write(b"ER\r")
        assert port.read_until(b"\r\n") == b"0\r\n"


def node_open(path: str, *, baud: int = termios.B9600, seven_e2: bool = True, rtscts: bool = True) -> int:
    """Open ``path`` the way node-serialport's unix backend does; returns the descriptor."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        attrs = termios.tcgetattr(fd)  # first: the speed alone
        attrs[4] = attrs[5] = baud
        attrs[2] = (attrs[2] & ~termios.CBAUD) | baud
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
        attrs = termios.tcgetattr(fd)  # then everything else, on what it reads back
        cflag = (attrs[2] & ~(termios.CSIZE | termios.PARENB | termios.PARODD | termios.CSTOPB | termios.CRTSCTS))
        cflag |= termios.CLOCAL | termios.CREAD
        cflag |= (termios.CS7 | termios.PARENB | termios.CSTOPB) if seven_e2 else termios.CS8
        cflag |= termios.CRTSCTS if rtscts else 0
        attrs[2] = cflag
        attrs[0] = (attrs[0] & ~(termios.IXON | termios.IXOFF | termios.IXANY)) | termios.IGNPAR
        attrs[1] = attrs[3] = 0
        attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 1, 0
        termios.tcflush(fd, termios.TCIFLUSH)
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BaseException:
        os.close(fd)
        raise
    return fd


def node_er(fd: int) -> bytes:
    """ER and its reply line, read as node-serialport does (non-blocking, until CR LF)."""
    os.write(fd, b"ER\r")
    reply, deadline = b"", time.monotonic() + REPLY_TIMEOUT_S
    while not reply.endswith(b"\r\n") and time.monotonic() < deadline:
        if select.select([fd], [], [], 0.05)[0]:
            reply += os.read(fd, 64)
    return reply


def node_7e2(path: str) -> None:
    """One cycle of a node-serialport host at 9600 7E2 RTS/CTS (non-blocking reads)."""
    fd = node_open(path)
    try:
        assert node_er(fd) == b"0\r\n"
    finally:
        os.close(fd)


PATTERNS = {"pyserial-7E2-rtscts": pyserial_7e2, "pyserial-8N1": pyserial_8n1, "node-serialport-7E2": node_7e2}


def reopen_cycles(path: str, cycle, n: int) -> list[str]:
    """Run ``n`` cycles back to back (no gap); the failures, as text."""
    failures = []
    for i in range(n):
        try:
            cycle(path)
        except (OSError, termios.error, serial.SerialException, AssertionError) as exc:
            failures.append(f"cycle {i}: {exc!r}")
    return failures


@pytest.fixture
def pty():
    with PtyPort(VirtualController(), close_controller=True) as p:
        yield p


@pytest.mark.parametrize("name", sorted(PATTERNS))
def test_reopen_at_once_never_fails(pty, name):
    failures = reopen_cycles(pty.path, PATTERNS[name], REOPEN_CYCLES)
    assert failures == [], f"{len(failures)} of {REOPEN_CYCLES} {name} cycles failed: {failures[:3]}"


def test_patterns_taking_turns_at_once_never_fail(pty):
    """Different host programs one after another: each finds a slave it can set."""
    cycles = [PATTERNS[name] for name in sorted(PATTERNS)] * (REOPEN_CYCLES // len(PATTERNS))
    failures = [f"{cycle.__name__}: {exc!r}" for cycle in cycles for exc in _failure(pty.path, cycle)]
    assert failures == []


def _failure(path: str, cycle) -> list[BaseException]:
    try:
        cycle(path)
    except (OSError, termios.error, serial.SerialException, AssertionError) as exc:
        return [exc]
    return []


def test_each_quick_client_is_logged_with_its_own_settings(pty, caplog):
    """The log reads a client's settings after it set them, never the previous client's or
    the pty's defaults (it once said "asked for 38400 8N1" of a 9600 7E2 client)."""
    n = 20
    with caplog.at_level(logging.INFO, logger="sim_twin.pty_port"):
        for i in range(n):
            (pyserial_7e2 if i % 2 else pyserial_8n1)(pty.path)
        assert wait_for(lambda: caplog.text.count("closed the device") == n)
    asked = [line for line in caplog.text.splitlines() if "asked for" in line]
    assert len(asked) == n
    for i, line in enumerate(asked):
        assert f"client #{i + 1} asked for" in line
        assert ("9600 8N2 RTS/CTS" if i % 2 else "9600 8N1 (") in line, line


def test_a_client_keeps_what_it_set_except_clocal(pty):
    """After the server has read a client's settings it flips CLOCAL only: the speed, raw
    mode and VMIN/VTIME the client set stay (a pty ignores CLOCAL)."""
    fd = node_open(pty.path)  # sets CLOCAL, 9600, 2 stop bits, RTS/CTS, raw, VMIN 1 VTIME 0
    try:
        assert node_er(fd) == b"0\r\n"
        iflag, oflag, cflag, lflag, ispeed, ospeed, cc = termios.tcgetattr(fd)
        assert not cflag & termios.CLOCAL  # flipped by the server
        assert cflag & termios.CSTOPB and cflag & termios.CRTSCTS and ispeed == ospeed == termios.B9600
        assert (oflag, lflag, cc[termios.VMIN], cc[termios.VTIME]) == (0, 0, 1, 0)
        assert iflag & termios.IGNPAR
    finally:
        os.close(fd)


def test_the_virtual_port_process_takes_every_pattern_at_once():
    """``rvm2 virtual-port`` in its own process, as the issue measured it."""
    proc, path = start_virtual_port()
    try:
        assert path.startswith("/dev/"), path
        for name in sorted(PATTERNS):
            failures = reopen_cycles(path, PATTERNS[name], REOPEN_CYCLES)
            assert failures == [], f"{len(failures)} of {REOPEN_CYCLES} {name} cycles failed: {failures[:3]}"
    finally:
        stop_virtual_port(proc)


def test_disarm_flips_clocal_and_never_returns_to_the_state_it_must_avoid():
    attrs = [0, 0, termios.B9600 | termios.CS8 | termios.CLOCAL | termios.CREAD, 0, termios.B9600,
             termios.B9600, [b"\0"] * 32]
    out = disarm(attrs)
    assert out[2] == attrs[2] & ~termios.CLOCAL and out[:2] + out[3:] == attrs[:2] + attrs[3:]
    assert attrs[2] & termios.CLOCAL  # the client's list is not changed
    again = disarm(attrs, avoid=out)  # the slave was left at `out` before this client's call
    assert again != out and again[2] == out[2] ^ termios.HUPCL
