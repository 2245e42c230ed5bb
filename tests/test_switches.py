"""DIP switch SW1 of the virtual drive unit: reply end (bit 1) and HO allowed (bit 4)."""

from __future__ import annotations

import subprocess
import sys

import pytest
import serial

from movemaster.driver import MovemasterArm
from sim_twin.controller import VirtualController
from sim_twin.pty_port import PtyPort
from sim_twin.switches import apply_sw1, parse_sw1
from sim_twin.unit import ControllerSettings
from test_pty import ROOT, start_virtual_port, stop_virtual_port


def test_parse_sw1_reads_bits_and_positions():
    assert parse_sw1("1=down, 4=UP") == {1: False, 4: True}
    assert parse_sw1("") == {}


@pytest.mark.parametrize("text, words", [("2=up", "no source describes it"), ("1", "BIT=up|down"),
                                         ("x=up", "must be a number"), ("1=sideways", "not up or down"),
                                         ("1=up,1=down", "given twice")])
def test_parse_sw1_refuses_what_it_does_not_know(text, words):
    with pytest.raises(ValueError, match=words):
        parse_sw1(text)


def test_apply_sw1_sets_the_reply_end_and_ho():
    base = ControllerSettings()
    assert (base.reply_end, base.ho_allowed) == ("\r\n", True)  # the defaults: bit 1 and bit 4 up
    down = apply_sw1(base, "1=down,4=down")
    assert (down.reply_end, down.ho_allowed) == ("\r", False)
    assert apply_sw1(down, "1=up").reply_end == "\r\n"


def test_a_reply_end_other_than_cr_or_crlf_is_refused():
    with pytest.raises(ValueError, match="CR or CR LF"):
        ControllerSettings(reply_end="\n")


def exchange(ctl: VirtualController, line: bytes) -> bytes:
    ctl.feed(line + b"\r")
    return ctl.read_line(1.0)


def test_bit_1_down_ends_every_reply_with_cr_alone():
    ctl = VirtualController(settings=apply_sw1(ControllerSettings(), "1=down"))
    try:
        assert exchange(ctl, b"ER") == b"0\r"
        assert exchange(ctl, b"NT") == b""  # motions still reply nothing
        assert exchange(ctl, b"WH") == b"+0.0,+320.0,+485.0,-90.0,+0.0\r"
    finally:
        ctl.close()


def test_bit_4_down_refuses_ho_with_error_mode_ii():
    ctl = VirtualController(settings=apply_sw1(ControllerSettings(), "4=down"))
    try:
        exchange(ctl, b"NT")
        assert exchange(ctl, b"HO") == b"" and exchange(ctl, b"ER") == b"2\r\n"
        assert "SW1 bit 4" in ctl.last_error
    finally:
        ctl.close()
    ctl = VirtualController()  # the default: HO works
    try:
        exchange(ctl, b"NT")
        assert exchange(ctl, b"HO") == b"" and exchange(ctl, b"ER") == b"0\r\n"
    finally:
        ctl.close()


def test_the_driver_reads_cr_only_replies_over_the_pty():
    ctl = VirtualController(settings=apply_sw1(ControllerSettings(), "1=down"))
    with PtyPort(ctl, close_controller=True) as port, MovemasterArm(port.path, ctl.model) as arm:
        arm.home()
        arm.move_joints((10.0, 0.0, 0.0, 0.0, 0.0))
        pose = arm.where()
        assert pose.distance_mm(type(pose)(*ctl.model.forward(arm.joints))) < 0.2


def test_virtual_port_sw1_option_and_a_clear_error():
    proc, path = start_virtual_port("--sw1", "1=down")
    try:
        assert path.startswith("/dev/"), path
        with serial.Serial(path, 9600, timeout=2.0) as client:
            client.write(b"ER\r")
            assert client.read_until(b"\r") == b"0\r"
            client.timeout = 0.2
            assert client.read(1) == b""  # no LF follows
    finally:
        stop_virtual_port(proc)
    done = subprocess.run([sys.executable, "-m", "tools.cli", "virtual-port", "--sw1", "3=up"], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and "SW1 bit 3" in done.stderr and "Traceback" not in done.stderr
    done = subprocess.run([sys.executable, "-m", "tools.cli", "virtual-port", "--og", "home"], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and "--og='home'" in done.stderr and "Traceback" not in done.stderr
