"""``rvm2 spy``: a pty in front of a port, every byte passed on and logged; the virtual
controller stands in for the real port."""

from __future__ import annotations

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
from movemaster.sessionlog import read_log
from spy_sessions import closed, record_host_programs, start_spy
from test_host_programs import ask, plain_client, status_after, wait_for
from test_pty import stop_virtual_port
from tools.realarm.spy import split_pieces

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs Linux pseudo-terminals")

ROOT = Path(__file__).resolve().parents[1]


def test_a_host_write_is_passed_on_line_by_line_with_the_same_bytes():
    data = b"NT\rSP 5\r\nMJ +1.0,+0.0,+0.0,+0.0,+0.0\nER\r"
    assert split_pieces(data) == [b"NT\r", b"SP 5\r\n", b"MJ +1.0,+0.0,+0.0,+0.0,+0.0\n", b"ER\r"]
    assert b"".join(split_pieces(b"partial")) == b"partial"


def test_host_programs_through_the_spy_get_the_units_answers_and_every_line_is_logged(tmp_path):
    path, answers = record_host_programs(tmp_path / "hosts.jsonl")
    assert answers["open0"] == answers["open1"] == b"0\r\n"
    assert answers["er LF"] == answers["er CRLF"] == b"0\r\n"
    assert parse_pose(answers["wh LF"]) == pytest.approx(RV_M2.forward((10, 90, -90, -90, 0)), abs=0.05)
    assert answers["CR 7"] == b"42\r\n" and answers["DR"] == b"0\r\n" and answers["PR 3"] == b"+0.0,+0.0,+0.0,+0.0,+0.0\r\n"
    assert answers["bad"] == b"2\r\n" and answers["latched"] == b"2\r\n"  # a real arm keeps the latch: so does the spy
    assert answers["reset"] == answers["after"] == answers["GO"] == b"0\r\n"
    recs = read_log(path)
    tx = [r for r in recs if r.get("dir") == "tx"]
    assert {r["raw"] for r in tx} >= {b"SP 5\n", b"SP 5\r\n", b"XX 1\r", b"DJ 3, -5\r"}  # as the hosts sent them
    events = [r["event"] for r in recs if r["kind"] == "event"]
    assert events[0] == "open" and events[-1] == "close"
    assert events.count("client_open") == events.count("client_close") == 7
    framings = [r for r in recs if r.get("event") == "host_framing"]
    assert len(framings) == 7 and all(r["text"] == "9600 8N2 RTS/CTS" and not r["mismatches"] for r in framings)
    assert [r["client"] for r in tx][0] == 1 and tx[-1]["client"] == 7
    times = [r["t"] for r in recs]
    assert times == sorted(times)


def test_the_spy_names_a_host_framing_that_differs_from_the_arms(tmp_path):
    spy = start_spy("rvm2sim://", tmp_path / "f.jsonl", report=lambda text: None)
    try:
        c = serial.Serial(spy.path, 4800, timeout=1)  # 8N1, no flow control
        assert ask(c, b"ER") == b"0\r\n"
        c.baudrate = 9600  # changed while open
        assert ask(c, b"ER") == b"0\r\n"
        closed(spy, c)
    finally:
        spy.close()
    (n1, text1, bad1), (n2, text2, bad2) = spy.host_framings
    assert (n1, n2) == (1, 1) and text1 == "4800 8N1" and text2 == "9600 8N1"
    assert [m.split()[0] for m in bad1] == ["baudrate", "stopbits", "rtscts"]
    assert [m.split()[0] for m in bad2] == ["stopbits", "rtscts"]


def test_the_spy_in_real_time_survives_the_host_closing_and_reopening(tmp_path):
    path = tmp_path / "real.jsonl"
    spy = start_spy("rvm2sim://?clock=real&scale=20&wire=1", path)
    try:
        for _ in range(3):  # each client homes, so each ends at waist +5
            c = plain_client(spy.path, timeout=2.0)
            assert status_after(c, b"NT\rMJ +5.0,+0.0,+0.0,+0.0,+0.0\r") == b"0\r\n"
            assert parse_pose(ask(c, b"WH")) == pytest.approx(RV_M2.forward((5, 90, -90, -90, 0)), abs=0.05)
            closed(spy, c)
    finally:
        spy.close()
    recs = read_log(path)
    assert recs[0]["clock"] == "virtual controller (real x20)"
    assert sum(r["event"] == "client_open" for r in recs if r["kind"] == "event") == 3
    assert sum(r.get("dir") == "rx" for r in recs) == 6 and spy.clients_seen == 3


def test_a_vanishing_port_removes_the_spys_device(tmp_path):
    spy = start_spy("rvm2sim://?vanish_after=1", tmp_path / "v.jsonl", report=lambda text: None)
    try:
        c = plain_client(spy.path)
        try:
            c.write(b"NT\r")
            time.sleep(0.05)
            c.write(b"ER\r")
            assert spy.wait_gone(3.0) and spy.vanished
            assert not os.path.exists(spy.path)
        finally:
            c.close()
    finally:
        spy.close()
    assert any(r.get("event") == "vanished" for r in read_log(tmp_path / "v.jsonl"))


def test_rvm2_spy_prints_the_device_first_logs_and_exits_0_on_sigterm(tmp_path):
    link, log = tmp_path / "arm", tmp_path / "spy.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "spy", "rvm2sim://", "--link", str(link),
                             "--log", str(log), "--show"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/") and os.readlink(link) == path
        for _ in range(2):
            c = plain_client(str(link), timeout=2.0)
            try:
                assert ask(c, b"ER") == b"0\r\n"
            finally:
                c.close()
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        err = proc.stderr.read()
        assert "client #1 set 9600 8N2 RTS/CTS" in err and "#2 > ER" in err and "#2 < 0" in err
        assert not os.path.lexists(link)
        lines = [r["line"] for r in read_log(log) if r["kind"] == "line"]
        assert lines == ["ER", "0", "ER", "0"]
    finally:
        stop_virtual_port(proc)


def test_rvm2_spy_fails_clearly_on_a_port_that_does_not_open(tmp_path):
    done = subprocess.run([sys.executable, "-m", "tools.cli", "spy", str(tmp_path / "no-such-port"), "--log",
                           str(tmp_path / "x.jsonl")], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert done.returncode == 3 and "cannot open" in done.stderr and "Traceback" not in done.stderr
