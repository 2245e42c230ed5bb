"""``rvm2 replay``: a session recorded through the spy, sent again, and the diff."""

from __future__ import annotations

import dataclasses
import sys

import pytest

from movemaster.model import RV_M2
from movemaster.protocol import format_number
from movemaster.serialport import open_serial
from movemaster.sessionlog import SessionLog
from movemaster.transport import LineTransport
from sim_twin import sessions
from sim_twin.controller import VirtualController
from sim_twin.unit import DriveUnit
from spy_sessions import RECORDED_ON, record_host_programs, start_spy
from test_host_programs import plain_client, status_after
from tools.cli import main
from tools.realarm.exchanges import Session
from tools.realarm.replay import run_replay
from tools.realarm.replay_diff import compare, format_comparison, shape

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs Linux pseudo-terminals")


@pytest.fixture(scope="module")
def host_log(tmp_path_factory):
    path, _ = record_host_programs(tmp_path_factory.mktemp("replay") / "hosts.jsonl")
    return path


class TwoDecimalUnit(DriveUnit):
    """A unit that prints WH with two decimals and no plus signs (a reply format changed)."""

    def _cmd_wh(self) -> str:
        return ",".join(f"{v:.2f}" for v in self.pose)


def replay_against(log_path, controller: VirtualController, name: str):
    sessions.register(name, controller=controller, replace=True)
    try:
        recorded = Session.load(log_path)
        ser, _, _ = open_serial(f"rvm2sim://?session={name}", RV_M2.serial)
        try:
            replayed = run_replay(recorded, ser)
        finally:
            ser.close()
        return recorded, replayed, compare(recorded, replayed)
    finally:
        sessions.unregister(name)


def test_shapes_tell_formats_apart_but_not_values():
    assert shape("+320.0,-12.5") == shape("+0.0,+1.5") != shape("320.00,-12.50")
    assert shape("+320.0") != shape("+320.00") and shape("42") == shape("7")


def test_a_recorded_host_session_replays_on_a_fresh_controller_without_difference(host_log, capsys):
    recorded = Session.load(host_log)
    ser, _, _ = open_serial(RECORDED_ON, RV_M2.serial)
    try:
        replayed = run_replay(recorded, ser)
    finally:
        ser.close()
    cmp = compare(recorded, replayed)
    assert cmp.same, format_comparison(cmp)
    assert len(cmp.barriers) >= 15 and cmp.replies == sum(len(e.replies) for e in recorded.exchanges)
    assert main(["replay", str(host_log), "--against", RECORDED_ON]) == 0
    out = capsys.readouterr().out
    assert "no difference" in out and "seconds until the ER barrier answered" in out


def test_a_changed_timing_setting_and_reply_format_are_named_and_nothing_else(host_log, capsys):
    fractions = list(RV_M2.speed_fractions)
    fractions[5] = 0.75  # SP 5: 0.6 -> 0.75 of the top speed (the MJ +60 cruises; the short moves do not)
    ctl = VirtualController(dataclasses.replace(RV_M2, speed_fractions=tuple(fractions)), wire=True)
    ctl._unit.__class__ = TwoDecimalUnit
    _, _, cmp = replay_against(host_log, ctl, "replay-changed")
    text = format_comparison(cmp, title="replay against a controller with SP 5 faster and WH in another format")
    print(text)
    assert cmp.named() == {("format", "WH"), ("timing", "SP 5 H")}, text
    summary = text.split("summary:")[1]
    assert "reply format: WH" in summary and "barrier time at SP 5 H" in summary and summary.count("\n  ") == 2


def test_a_changed_gripper_time_is_named_as_the_gripper(host_log):
    ctl = VirtualController(dataclasses.replace(RV_M2, gripper_seconds=0.8), wire=True)
    _, _, cmp = replay_against(host_log, ctl, "replay-gripper")
    assert cmp.named() == {("timing", "GO/GC")}, format_comparison(cmp)


def test_a_command_that_latches_on_one_side_only_is_named(tmp_path):
    path = tmp_path / "latch.jsonl"
    with LineTransport("rvm2sim://?wire=1", log=path) as t:
        t.send("NT")
        assert t.query("ER") == "0"
        t.send("MJ +140.0,+0.0,+0.0,+0.0,+0.0")
        assert t.query("ER") == "0"
        t.query("WH")
    narrow = dataclasses.replace(RV_M2, joint_limits_deg=((-130.0, 130.0), *RV_M2.joint_limits_deg[1:]))
    _, _, cmp = replay_against(path, VirtualController(narrow, wire=True), "replay-latch")
    latch = [f for f in cmp.findings if f.kind == "latch"]
    assert len(latch) == 1 and latch[0].what == "MJ +140.0,+0.0,+0.0,+0.0,+0.0" and "replayed side" in latch[0].note
    assert ("value", "WH") in cmp.named()  # the arm did not move on the replay
    assert {k for k, _ in cmp.named()} <= {"latch", "value", "timing"}


def test_recorded_pacing_keeps_a_sleeping_hosts_times_on_a_real_clock(tmp_path):
    path = tmp_path / "real.jsonl"
    # NT takes the limit-switch search's time (9.4 s from the nest, docs/protocol.md): an
    # arm ten times as fast keeps the session short on the real clock.
    fast = tmp_path / "fast.toml"
    fast.write_text('base = "RV-M2"\nnest_search_fraction = 1.0\nnest_z_backoff_deg = 0.1\nnest_z_speed_deg_s = 100.0\n'
                    'joint_speed_deg_s = [1400.0, 790.0, 1400.0, 1630.0, 2230.0]\n'
                    'joint_accel_deg_s2 = [40000.0, 25000.0, 40000.0, 50000.0, 70000.0]\n')
    url = f"rvm2sim://?clock=real&wire=1&model={fast}"
    spy = start_spy(url, path)
    try:
        c = plain_client(spy.path, timeout=2.0)
        try:
            for _ in range(2):
                assert status_after(c, b"NT\rSP 9\r") == b"0\r\n"
                assert status_after(c, b"MJ +10.0,+0.0,+0.0,+0.0,+0.0\r") == b"0\r\n"
        finally:
            c.close()
    finally:
        spy.close()
    recorded = Session.load(path)
    named = {}
    for pace in ("recorded", "fast"):
        ser, _, _ = open_serial(url, RV_M2.serial)
        try:
            replayed = run_replay(recorded, ser, pace=pace, record=SessionLog(tmp_path / f"{pace}.jsonl"))
        finally:
            ser.close()
        cmp = compare(recorded, replayed)
        named[pace] = cmp.named(), format_comparison(cmp)
        assert Session.load(tmp_path / f"{pace}.jsonl").exchanges[-1].replies  # the replay's own log
    assert named["recorded"][0] == set(), named["recorded"][1]
    # as fast as the replies allow, the ER after each MJ (70 ms on this fast arm) comes without
    # the host's 0.1 s sleep; each NT (0.4 s, longer than the sleep) is timed alike
    assert named["fast"][0] == {("timing", "SP 9 H")}, named["fast"][1]


def test_replay_asks_before_moving_a_real_arm(host_log, capsys):
    assert main(["replay", str(host_log), "--against", "/dev/ttyUSB9"]) == 3
    assert "add --yes" in capsys.readouterr().err


def test_format_number_and_the_twin_agree_on_the_recorded_format():
    assert shape(",".join(format_number(v) for v in (1.0, -2.5))) == "±9.d,±9.d"
