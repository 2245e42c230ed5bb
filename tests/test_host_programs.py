"""Host programs written for a real RV-M1/RV-M2 against the virtual port, as they use it.

The usage patterns of third-party Movemaster host programs (written from scratch here):
plain pyserial opened at 9600 7E2 with RTS/CTS and no fallback, opened again and again;
LF-only and CR-LF line ends; fixed sleeps instead of waiting for replies; DJ, DS, CR and
DR; a client that leaves error mode II behind, followed by another client.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from movemaster.model import RV_M2
from movemaster.protocol import parse_pose
from sim_twin.controller import VirtualController
from sim_twin.pty_port import PtyPort
from test_pty import start_virtual_port, stop_virtual_port

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs Linux pseudo-terminals")

ROOT = Path(__file__).resolve().parents[1]
#: What the third-party programs sleep after a command instead of waiting for its reply.
FIXED_SLEEP_S = 0.1


def plain_client(path: str, timeout: float = 1.0) -> serial.Serial:
    """What a third-party Python host does: 9600 7E2 with RTS/CTS, nothing else."""
    return serial.Serial(path, 9600, bytesize=serial.SEVENBITS, parity=serial.PARITY_EVEN,
                         stopbits=serial.STOPBITS_TWO, rtscts=True, timeout=timeout)


def ask(port: serial.Serial, command: bytes, end: bytes = b"\r") -> bytes:
    """Send, sleep a fixed time, then read one reply line (the weakest hosts' style)."""
    port.reset_input_buffer()
    port.write(command + end)
    time.sleep(FIXED_SLEEP_S)
    return port.read_until(b"\r\n")


def status_after(port: serial.Serial, lines: bytes) -> bytes:
    """Write command lines, sleep the fixed time, then read ER."""
    port.write(lines)
    time.sleep(FIXED_SLEEP_S)
    return ask(port, b"ER")


@pytest.fixture
def pty():
    with PtyPort(VirtualController(), close_controller=True) as p:
        yield p


def wait_for(predicate, timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_a_plain_pyserial_client_opens_the_port_again_and_again(pty):
    for _ in range(4):
        client = plain_client(pty.path)  # no fallback: a second open raised termios.error 22 before
        try:
            assert ask(client, b"ER") == b"0\r\n"
        finally:
            client.close()
        assert wait_for(lambda: pty.clients_open == 0)
    assert pty.clients_seen == 4


@pytest.mark.parametrize("end", [b"\n", b"\r\n"])
def test_lf_only_and_cr_lf_lines_with_fixed_sleeps(pty, end):
    client = plain_client(pty.path)
    try:
        for line in (b"NT", b"SP 5", b"MJ +10.0,+0.0,+0.0,+0.0,+0.0"):  # no reply expected: just sleep
            client.write(line + end)
            time.sleep(FIXED_SLEEP_S)
        assert parse_pose(ask(client, b"WH", end)) == pytest.approx(RV_M2.forward((10, 90, -90, -90, 0)), abs=0.05)
        assert ask(client, b"ER", end) == b"0\r\n"
    finally:
        client.close()


def test_dj_ds_cr_dr_as_third_party_hosts_send_them(pty):
    client = plain_client(pty.path)
    try:
        for line in (b"NT", b"DJ 1,10.0", b"DJ 3, -5", b"DS 0.0,0.0,-20.0", b"SC 7,42"):
            client.write(line + b"\r")
            time.sleep(FIXED_SLEEP_S)
        assert ask(client, b"ER") == b"0\r\n"
        x, y, z, p, r = parse_pose(ask(client, b"WH"))
        before = RV_M2.forward((10, 90, -95, -90, 0))
        assert (x, y, z - (before[2] - 20.0)) == pytest.approx((before[0], before[1], 0.0), abs=0.1)
        assert ask(client, b"CR 7") == b"42\r\n"
        assert ask(client, b"DR") == b"0\r\n"
    finally:
        client.close()


def leave_error_mode_ii(pty: PtyPort) -> None:
    """A host program that ends with a command the unit rejects, and closes the port."""
    first = plain_client(pty.path)
    try:
        assert status_after(first, b"NT\rXX 1\r") == b"2\r\n"
    finally:
        first.close()
    assert wait_for(lambda: pty.clients_open == 0)


def test_a_client_that_ends_in_error_mode_ii_does_not_block_the_next(pty, caplog):
    leave_error_mode_ii(pty)
    second = plain_client(pty.path)
    try:
        with caplog.at_level(logging.WARNING, logger="sim_twin"):
            assert status_after(second, b"NT\rMJ +5.0,+0.0,+0.0,+0.0,+0.0\r") == b"0\r\n"
        assert parse_pose(ask(second, b"WH"))[0] == pytest.approx(RV_M2.forward((5, 90, -90, -90, 0))[0], abs=0.05)
        assert "cleared" in caplog.text
    finally:
        second.close()


def test_keeping_the_latch_is_a_setting_and_every_dropped_command_is_logged(caplog):
    with PtyPort(VirtualController(), close_controller=True, reset_latch_on_open=False) as pty:
        leave_error_mode_ii(pty)
        second = plain_client(pty.path)
        try:
            with caplog.at_level(logging.WARNING, logger="sim_twin"):
                assert status_after(second, b"MJ +5.0,+0.0,+0.0,+0.0,+0.0\r") == b"2\r\n"
            assert pty.controller.joints[0] == 0.0 and pty.controller.lines_dropped == 1
            assert "MJ +5.0" in caplog.text and "error mode II is latched" in caplog.text
            assert ask(second, b"RS") == b"" and ask(second, b"ER") == b"0\r\n"
        finally:
            second.close()


def test_each_client_is_logged_with_its_settings(pty, caplog):
    with caplog.at_level(logging.INFO, logger="sim_twin.pty_port"):
        client = plain_client(pty.path)
        try:
            assert ask(client, b"ER") == b"0\r\n"
        finally:
            client.close()
        assert wait_for(lambda: "closed the device" in caplog.text)
    text = caplog.text
    assert "client #1 opened" in text and "client #1 asked for 9600 8N2 RTS/CTS" in text
    assert "client #1 closed the device (it had set 9600 8N2 RTS/CTS)" in text


def test_lower_case_input_is_rejected_with_a_message_that_says_so(pty, caplog):
    client = plain_client(pty.path)
    try:
        with caplog.at_level(logging.WARNING, logger="sim_twin"):
            assert status_after(client, b"nt\rmj 10,0,0,0,0\r") == b"2\r\n"
        assert "lower-case" in caplog.text
        assert not pty.controller.homed
    finally:
        client.close()


def test_debug_logs_a_command_when_it_arrives_and_when_it_runs(caplog):
    ctl = VirtualController()
    with caplog.at_level(logging.DEBUG, logger="sim_twin"):
        ctl.feed(b"NT\r")
    assert "arrived" in caplog.text and "runs" in caplog.text
    ctl.close()


# -- a stable device name -------------------------------------------------------------------
def test_link_points_at_the_device_and_goes_with_it(tmp_path):
    link = tmp_path / "rvm2"
    with PtyPort(VirtualController(), close_controller=True, link=link) as pty:
        assert os.readlink(link) == pty.path
        client = plain_client(str(link))
        try:
            assert ask(client, b"ER") == b"0\r\n"
        finally:
            client.close()
    assert not os.path.lexists(link)


def test_link_refuses_a_path_that_is_not_our_stale_link(tmp_path):
    taken = tmp_path / "file"
    taken.write_text("keep me")
    with pytest.raises(FileExistsError, match="not a symlink"):
        PtyPort(VirtualController(), close_controller=True, link=taken).start()
    assert taken.read_text() == "keep me"
    other = tmp_path / "other"
    other.symlink_to(taken)
    with pytest.raises(FileExistsError, match="not a stale link"):
        PtyPort(VirtualController(), close_controller=True, link=other).start()
    stale = tmp_path / "stale"
    stale.symlink_to("/dev/pts/99999")
    with PtyPort(VirtualController(), close_controller=True, link=stale) as pty:
        assert os.readlink(stale) == pty.path


def test_virtual_port_link_option_and_a_clear_error(tmp_path):
    link = tmp_path / "arm"
    proc, path = start_virtual_port("--link", str(link))
    try:
        assert path.startswith("/dev/") and os.readlink(link) == path
        client = plain_client(str(link), timeout=2.0)
        try:
            assert ask(client, b"ER") == b"0\r\n"
        finally:
            client.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        assert not os.path.lexists(link)
    finally:
        stop_virtual_port(proc)
    blocked = tmp_path / "blocked"
    blocked.write_text("")
    done = subprocess.run([sys.executable, "-m", "tools.cli", "virtual-port", "--link", str(blocked)], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 3 and "not a symlink" in done.stderr and "Traceback" not in done.stderr
