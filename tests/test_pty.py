"""The virtual controller on a pseudo-terminal, and ``rvm2 virtual-port``."""

from __future__ import annotations

import logging
import fcntl
import os
import signal
import statistics
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest
import serial

from movemaster.clock import RealClock
from movemaster.model import RV_M1, RV_M2
from movemaster.protocol import parse_pose
from sim_twin.controller import ControllerSettings, FaultPlan, VirtualController
from sim_twin.pty_port import PtyPort

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")

NEST_WH = b"+0.0,+320.0,+485.0,-90.0,+0.0\r\n"
ROOT = Path(__file__).resolve().parents[1]
log = logging.getLogger(__name__)


def open_client(path: str, timeout: float = 1.0) -> tuple[serial.Serial, str]:
    """Open the pty as the driver opens the real port: 9600 baud 7E2.

    Linux forces a pty to 8N; the first 7E2 open works, a second one raises
    termios.error 22 (measured-pitfalls.md). Fall back to 8N2, which carries 7-bit
    ASCII just as well.
    """
    try:
        return serial.Serial(path, 9600, bytesize=7, parity="E", stopbits=2, timeout=timeout), "7E2"
    except termios.error as exc:
        log.warning("%s refuses 7E2 (%s): falling back to 8N2", path, exc)
        return serial.Serial(path, 9600, bytesize=8, parity="N", stopbits=2, timeout=timeout), "8N2"


def ask(port: serial.SerialBase, line: bytes) -> bytes:
    port.write(line + b"\r")
    return port.read_until(b"\r\n")


@pytest.fixture
def pty():
    with PtyPort(VirtualController(), close_controller=True) as p:
        yield p


def test_wh_over_the_pty_at_7e2_and_again_after_reopening(pty):
    assert pty.path.startswith("/dev/")
    framings = []
    for _ in range(2):
        client, framing = open_client(pty.path)
        framings.append(framing)
        try:
            assert ask(client, b"WH") == NEST_WH
            assert ask(client, b"ER") == b"0\r\n"
        finally:
            client.close()
    assert framings[0] == "7E2"


def test_no_echo_and_no_reply_to_motions(pty):
    client, _ = open_client(pty.path, timeout=0.1)
    try:
        client.write(b"NT\rMJ +10.0,+0.0,+0.0,+0.0,+0.0\r")
        assert client.read(64) == b""  # neither an echo of the commands nor a reply
        reply = ask(client, b"WH")
        assert parse_pose(reply) == pytest.approx(RV_M2.forward((10, 90, -90, -90, 0)), abs=0.05)
        assert client.read(64) == b""
    finally:
        client.close()


def test_a_client_closing_does_not_break_the_server(pty):
    for _ in range(3):
        client, _ = open_client(pty.path)
        client.write(b"WH\r")
        client.close()  # reply left unread; nothing sent before the next open arrives
    time.sleep(0.05)
    client, _ = open_client(pty.path)
    try:
        assert ask(client, b"ER") == b"0\r\n"
    finally:
        client.close()


def test_clean_shutdown_removes_the_device():
    ctl = VirtualController()
    pty = PtyPort(ctl, close_controller=True)
    path = pty.start()
    client, _ = open_client(path, timeout=0.2)
    assert ask(client, b"WH") == NEST_WH
    t0 = time.monotonic()
    pty.close()
    assert time.monotonic() - t0 < 1.0
    assert ctl.closed and not os.path.exists(path)
    with pytest.raises(serial.SerialException):
        client.write(b"WH\r")
        client.read(1)
    client.close()
    pty.close()  # idempotent


def test_a_vanishing_port_removes_the_device():
    pty = PtyPort(VirtualController(faults=FaultPlan(vanish_after=1)), close_controller=True)
    path = pty.start()
    client, _ = open_client(path, timeout=0.5)
    try:
        assert ask(client, b"ER") == b"0\r\n"  # the one command served in full
        assert pty.wait_gone(2.0) and pty.vanished
        assert not os.path.exists(path)
        with pytest.raises(serial.SerialException):  # as with an unplugged adapter
            client.write(b"WH\r")
            client.read(1)
    finally:
        client.close()
        pty.close()


def test_er_waits_for_the_motion_on_a_real_clock():
    scale = 20.0
    with PtyPort(VirtualController(clock=RealClock(scale)), close_controller=True) as pty:
        client, _ = open_client(pty.path, timeout=5.0)
        try:
            client.write(b"NT\rSP 0\r")
            t0 = time.monotonic()
            client.write(b"MJ +40.0,+0,+0,+0,+0\r")
            assert ask(client, b"ER") == b"0\r\n"
            assert time.monotonic() - t0 >= 0.95 * RV_M2.move_duration((40, 0, 0, 0, 0), 0) / scale
        finally:
            client.close()


def test_wire_time_over_the_pty():
    with PtyPort(VirtualController(clock=RealClock(), wire=True), close_controller=True) as pty:
        client, _ = open_client(pty.path)
        try:
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                assert ask(client, b"WH") == NEST_WH
                times.append(time.perf_counter() - t0)
            expected = RV_M2.serial.wire_seconds(3 + len(NEST_WH))
            # never faster than the wire; the slack above is for a busy machine
            assert 0.95 * expected <= min(times) and statistics.median(times) <= expected + 0.015
        finally:
            client.close()


# -- back-pressure (issue 24) --------------------------------------------------------------------
TEN_DS = b"".join(b"DS +5.0,+0,+0\r" if i % 2 == 0 else b"DS -5.0,+0,+0\r" for i in range(10))
NO_NT = ControllerSettings(motion_requires_nest=False)


def _ten_ds_seconds() -> float:
    c = VirtualController(settings=NO_NT)
    c.feed(TEN_DS)
    return c.clock.now()


def _unread(pty: PtyPort) -> int:
    """Host bytes waiting in the kernel, not read by the server yet (the master's FIONREAD)."""
    return struct.unpack("i", fcntl.ioctl(pty._master, termios.FIONREAD, b"\0\0\0\0"))[0]


@pytest.mark.parametrize("rtscts", [False, True])
def test_a_streaming_pty_host_is_paced_only_with_rtscts(rtscts):
    total = _ten_ds_seconds()
    with PtyPort(VirtualController(settings=NO_NT, clock=RealClock(1.0)), close_controller=True) as pty:
        client = serial.Serial(pty.path, 9600, timeout=5.0, rtscts=rtscts)
        try:
            t0 = time.monotonic()
            client.write(TEN_DS)
            time.sleep(0.3 * total)
            taken = pty.controller.lines_received
            if rtscts:  # the unit took only the lines it has run or is running; the rest wait in the kernel
                assert taken <= 5 and pty.bytes_in < len(TEN_DS) and _unread(pty) > 0
            else:  # all taken at once and queued in the controller
                assert pty.bytes_in == len(TEN_DS) and _unread(pty) == 0
            assert ask(client, b"ER") == b"0\r\n"
            assert time.monotonic() - t0 == pytest.approx(total, abs=0.3)
            assert pty.controller.lines_received == 11
        finally:
            client.close()


@pytest.mark.xfail(reason="timing-dependent: 15 of 15 runs alone on an idle machine pass, 4 of 8 with both cores busy, "
                          "and it failed in a full-suite run on a fresh clone (the server thread must run between a "
                          "client's close and the next open's tcsetattr: this client waits for no reply); issue 24",
                   strict=False)
def test_a_paced_pty_still_lets_a_client_reopen_during_a_motion():
    with PtyPort(VirtualController(settings=NO_NT, clock=RealClock(1.0)), close_controller=True,
                 pace=True) as pty:
        for _ in range(3):  # 7E2 reopened at once while the unit is busy and the master is not read
            client, framing = open_client(pty.path)
            client.write(b"DS +5.0,+0,+0\rDS -5.0,+0,+0\r")
            client.close()
            assert framing == "7E2"
        assert pty.controller.wait_idle(10.0)


# -- rvm2 virtual-port ------------------------------------------------------------------------
def start_virtual_port(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "virtual-port", *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    path = proc.stdout.readline().strip()
    return proc, path


def stop_virtual_port(proc: subprocess.Popen) -> None:
    """Kill ``proc`` if it still runs and close its pipes (the ``finally`` of a test)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    proc.stdout.close()
    proc.stderr.close()


@pytest.mark.parametrize("sig, args, model", [(signal.SIGINT, (), RV_M2),
                                              (signal.SIGTERM, ("--model", "RV-M1", "--clock", "real",
                                                                "--scale", "10"), RV_M1)])
def test_virtual_port_prints_the_path_first_and_exits_0_on_a_signal(sig, args, model):
    proc, path = start_virtual_port(*args)
    try:
        assert path.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else path
        client, _ = open_client(path, timeout=2.0)
        try:
            assert parse_pose(ask(client, b"WH")) == pytest.approx(model.forward(model.nest_joints_deg), abs=0.05)
        finally:
            client.close()
        proc.send_signal(sig)
        assert proc.wait(timeout=5) == 0
        assert not os.path.exists(path)
    finally:
        stop_virtual_port(proc)


def test_virtual_port_twin_without_a_factory_fails_clearly(monkeypatch, capsys):
    from sim_twin import sessions
    from tools.cli import main

    # Neither rvm2's parser nor virtual-port --twin imports the twin (which would register
    # itself into the patched factories): the command finds no twin backend.
    monkeypatch.setattr(sessions, "_factories", {})
    monkeypatch.setattr(sessions, "BACKEND_PROVIDERS", {})
    assert main(["virtual-port", "--twin"]) == 3
    out, err = capsys.readouterr()
    assert out == "" and "twin" in err and "register_backend_factory" in err
