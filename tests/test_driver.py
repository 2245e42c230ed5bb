"""MovemasterArm against a scripted fake port: exactly what is written, what comes back.

About 500 lines: one test per command and per way a reply can go wrong."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import pytest

from fakeport import VANISH, FakePort
from movemaster import protocol as P
from movemaster.arm import Pose, quantize
from movemaster.driver import MovemasterArm
from movemaster.errors import (
    CommunicationTimeout,
    ControllerError,
    LimitError,
    NotConnectedError,
    NotHomedError,
    ProtocolError,
    SyncError,
)
from movemaster.model import RV_M1, RV_M2, RobotModel
from movemaster.readout import CONFIRMATIONS, POSE_CONFIRMATIONS, READOUT_ATTEMPTS, SILENT_REPLIES

FAST = 0.1
OK = b"0\r\n"
NEST = quantize(RV_M2.nest_joints_deg)


def wh(joints: Sequence[float], model: RobotModel = RV_M2, *, dz: float = 0.0) -> bytes:
    x, y, z, p, r = model.forward(joints)
    return (P.format_pose((x, y, z + dz, p, r)) + "\r\n").encode()


def connected(fake: FakePort, model: RobotModel = RV_M2, **kw) -> MovemasterArm:
    fake.add(("ER", OK))
    arm = MovemasterArm("fake://", model, opener=fake.opener, reply_timeout=FAST, **kw)
    arm.connect()
    return arm


HOME_STEPS = [("ER", OK), ("NT", None), ("ER", OK), ("TL +100.0", None), ("ER", OK), ("SP 4,H", None), ("ER", OK), ("WH", wh(NEST))]


def homed(fake: FakePort, model: RobotModel = RV_M2, **kw) -> MovemasterArm:
    arm = connected(fake, model, **kw)
    fake.add(*(HOME_STEPS if kw.get("verify", True) else HOME_STEPS[:-1]))
    arm.home()
    assert fake.mismatches == []
    fake.lines.clear()
    return arm


def moved(start: Sequence[float], delta: Sequence[float]) -> tuple[float, ...]:
    return quantize([a + b for a, b in zip(start, delta)])


# -- connect and home -----------------------------------------------------------------------
def test_connect_reads_er_only_and_never_moves() -> None:
    fake = FakePort()
    arm = connected(fake)
    assert fake.lines == ["ER"]
    assert bytes(fake.written) == b"ER\r"
    assert arm.connected and not arm.homed and arm.status_on_connect == 0


def test_connect_without_probe_writes_nothing() -> None:
    fake = FakePort()
    arm = MovemasterArm("fake://", opener=fake.opener, reply_timeout=FAST, probe=False)
    arm.connect()
    assert fake.lines == [] and arm.connected


def test_connect_to_a_silent_controller_fails_and_releases_the_port() -> None:
    fake = FakePort()
    fake.add(("ER", None))
    arm = MovemasterArm("fake://", opener=fake.opener, reply_timeout=FAST)
    with pytest.raises(CommunicationTimeout):
        arm.connect()
    assert not arm.connected and not fake.is_open


def test_latched_error_at_connect_is_reported(caplog: pytest.LogCaptureFixture) -> None:
    fake = FakePort([*[("ER", b"2\r\n")] * CONFIRMATIONS])  # an error status counts when it repeats
    with caplog.at_level(logging.WARNING, logger="movemaster.driver"):
        arm = MovemasterArm("fake://", opener=fake.opener, reply_timeout=FAST)
        arm.connect()
    assert arm.status_on_connect == 2
    assert any("error mode II" in r.getMessage() for r in caplog.records)


def test_motions_before_home_are_refused_and_nothing_is_written() -> None:
    fake = FakePort()
    arm = connected(fake)
    fake.lines.clear()
    for call in (
        lambda: arm.move_joints((1, 0, 0, 0, 0)),
        lambda: arm.move_vertical(1, 1, 1),
        lambda: arm.move_pose(Pose(0, 300, 300, -90, 0)),
        lambda: arm.move_straight(0, 0, 1),
        lambda: arm.move_to_position(1),
        lambda: arm.store_here(1),
    ):
        with pytest.raises(NotHomedError):
            call()
    assert fake.lines == []


def test_home_is_nt_then_tool_length_and_speed_then_a_wh_check() -> None:
    fake = FakePort()
    arm = connected(fake)
    fake.add(*HOME_STEPS)
    assert arm.home() == NEST
    assert fake.lines == ["ER", "ER", "NT", "ER", "TL +100.0", "ER", "SP 4,H", "ER", "WH"]
    assert fake.mismatches == []
    assert arm.joints == NEST


def test_home_with_wrong_nest_pose_is_a_sync_error() -> None:
    fake = FakePort()
    arm = connected(fake)
    fake.add(*HOME_STEPS[:-1], *[("WH", wh(NEST, dz=25.0))] * POSE_CONFIRMATIONS)  # asked until confirmed
    with pytest.raises(SyncError, match="after 'NT'"):
        arm.home()


# -- relative moves ------------------------------------------------------------------------------
def test_move_joints_exchange_is_byte_exact() -> None:
    fake = FakePort()
    arm = homed(fake)
    target = moved(NEST, (10, 0, -2.5, 0, 0))
    fake.add(("MJ +10.0,+0.0,-2.5,+0.0,+0.0", None), ("ER", OK), ("WH", wh(target)))
    sent = arm.move_joints((10, 0, -2.54, 0, 0.01))
    assert sent == (10.0, 0.0, -2.5, 0.0, 0.0)
    assert fake.lines == ["MJ +10.0,+0.0,-2.5,+0.0,+0.0", "ER", "WH"]
    assert fake.mismatches == []
    assert arm.joints == target


def test_vertical_helper_sends_the_compensating_pitch() -> None:
    fake = FakePort()
    arm = homed(fake)
    target = moved(NEST, (2, 3, -5, 2, 0))
    fake.add(("MJ +2.0,+3.0,-5.0,+2.0,+0.0", None), ("ER", OK), ("WH", wh(target)))
    arm.move_vertical(2, 3, -5)
    assert fake.mismatches == []
    assert RV_M2.forward(arm.joints)[3] == pytest.approx(-90.0)


def test_verify_off_skips_wh() -> None:
    fake = FakePort()
    arm = homed(fake, verify=False)
    fake.add(("MJ +1.0,+0.0,+0.0,+0.0,+0.0", None), ("ER", OK))
    arm.move_joints((1, 0, 0, 0, 0))
    assert fake.lines == ["MJ +1.0,+0.0,+0.0,+0.0,+0.0", "ER"]


def test_wh_disagreeing_with_the_joint_count_is_a_sync_error() -> None:
    fake = FakePort()
    arm = homed(fake)
    target = moved(NEST, (5, 0, 0, 0, 0))
    fake.add(("MJ +5.0,+0.0,+0.0,+0.0,+0.0", None), ("ER", OK),
             *[("WH", wh(target, dz=3.0))] * POSE_CONFIRMATIONS)  # a mismatch is declared only when it repeats
    with pytest.raises(SyncError, match=r"3\.0 mm") as info:
        arm.move_joints((5, 0, 0, 0, 0))
    assert "> MJ +5.0,+0.0,+0.0,+0.0,+0.0" in info.value.history
    assert arm.joints == target  # the host count is what was sent


def test_check_sync_within_tolerance_passes() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add(("WH", wh(NEST, dz=0.6)))
    assert arm.check_sync().z == pytest.approx(RV_M2.forward(NEST)[2] + 0.6, abs=0.06)
    fake.add(*[("WH", wh(NEST, dz=1.5))] * POSE_CONFIRMATIONS)
    with pytest.raises(SyncError):
        arm.check_sync()


def test_limit_violations_write_nothing() -> None:
    fake = FakePort()
    arm = homed(fake)
    for call in (
        lambda: arm.move_joints((0, 0, 0, 0, 200)),  # beyond the cap
        lambda: arm.move_joints((0, 0, 95, 0, 0)),  # elbow past 0
        lambda: arm.move_joints((1, 2, 3)),
        lambda: arm.move_pose(Pose(0, 3000, 0, -90, 0)),
        lambda: arm.set_speed(10),
        lambda: arm.set_grip_force(0, 0, 100),
        lambda: arm.set_tool_length(400),
        lambda: arm.define_position(630, (0, 0, 0, 0, 0)),
        lambda: arm.read_program_line(0),
    ):
        with pytest.raises(LimitError):
            call()
    assert fake.lines == []
    assert arm.joints == NEST


# -- a failed relative move is never re-sent -----------------------------------------------------
MJ5 = "MJ +5.0,+0.0,+0.0,+0.0,+0.0"
T5 = moved(NEST, (5, 0, 0, 0, 0))


SILENT_ER = [("ER", None)] * (1 + SILENT_REPLIES)  # the barrier, then silence ends the read-out


def test_a_lost_barrier_reply_is_asked_again_and_the_move_stands() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), ("ER", None), ("ER", OK), ("WH", wh(T5)))
    assert arm.move_joints((5, 0, 0, 0, 0)) == (5.0, 0.0, 0.0, 0.0, 0.0)
    assert fake.lines == [MJ5, "ER", "ER", "WH"] and fake.mismatches == []
    assert arm.joints == T5


def test_a_silent_controller_resyncs_and_the_arm_did_not_move() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), *SILENT_ER, ("ER", OK), ("WH", wh(NEST)))
    with pytest.raises(CommunicationTimeout) as info:
        arm.move_joints((5, 0, 0, 0, 0))
    assert fake.lines == [MJ5] + ["ER"] * (2 + SILENT_REPLIES) + ["WH"]
    assert fake.lines.count(MJ5) == 1
    assert "was not re-sent" in str(info.value) and "did not move" in str(info.value)
    assert info.value.command == "ER"
    assert arm.joints == NEST


def test_a_silent_controller_resyncs_and_the_arm_reached_the_target() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), ("ER", b"0"), *SILENT_ER[1:], ("ER", OK), ("WH", wh(T5)))  # ER reply lacks its line end
    with pytest.raises(CommunicationTimeout, match="reached the target"):
        arm.move_joints((5, 0, 0, 0, 0))
    assert fake.lines.count(MJ5) == 1
    assert arm.joints == T5


def test_resync_to_an_unexpected_pose_forgets_the_joint_count() -> None:
    fake = FakePort()
    arm = homed(fake)
    lost = wh(NEST, dz=-40.0)
    fake.add((MJ5, None), *SILENT_ER, ("ER", OK), *[("WH", lost)] * POSE_CONFIRMATIONS)  # confirmed by agreeing WHs
    with pytest.raises(CommunicationTimeout, match="home the arm again"):
        arm.move_joints((5, 0, 0, 0, 0))
    assert not arm.homed
    with pytest.raises(NotHomedError):
        arm.move_joints((5, 0, 0, 0, 0))
    assert fake.lines.count(MJ5) == 1


def test_garbled_barrier_reply_is_asked_again_and_the_move_stands() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), ("ER", b"\xf0\r\n"), ("ER", b"#\r\n"), ("ER", OK), ("WH", wh(T5)))
    arm.move_joints((5, 0, 0, 0, 0))
    assert fake.lines == [MJ5, "ER", "ER", "ER", "WH"]
    assert arm.joints == T5


def test_port_vanishing_during_a_move_leaves_the_joint_count_unknown() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, VANISH))
    with pytest.raises(NotConnectedError, match="was not re-sent") as info:
        arm.move_joints((5, 0, 0, 0, 0))
    assert "joint count unknown" in str(info.value)
    assert not arm.homed
    assert fake.lines.count(MJ5) == 1
    arm.close()  # safe on a vanished port
    assert not arm.connected


def test_rejected_move_raises_controller_error_and_reports_the_pose() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), *[("ER", b"2\r\n")] * CONFIRMATIONS, ("WH", wh(NEST)))
    with pytest.raises(ControllerError) as info:
        arm.move_joints((5, 0, 0, 0, 0))
    assert info.value.code == 2 and not info.value.fatal
    assert "did not move" in str(info.value)
    assert fake.lines == [MJ5] + ["ER"] * CONFIRMATIONS + ["WH"]
    assert arm.joints == NEST


# -- gripper and settings ------------------------------------------------------------------------
def test_gripper_speed_tool_and_force_exchanges() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add(("GO", None), ("ER", OK), ("GC", None), ("ER", OK), ("GP 10,5,20", None), ("ER", OK),
             ("SP 2,L", None), ("ER", OK), ("TL +120.0", None), ("ER", OK))
    arm.open_gripper()
    arm.close_gripper()
    arm.set_grip_force(10, 5, 20)
    arm.set_speed(2, high_accel=False)
    arm.set_tool_length(120.04)
    assert fake.mismatches == [] and fake.script == []
    assert arm.speed_level == 2 and arm.model.tool_length_mm == 120.0


def test_fatal_error_after_a_setup_command() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add(("SP 9,H", None), *[("ER", b"1\r\n")] * CONFIRMATIONS)
    with pytest.raises(ControllerError) as info:
        arm.set_speed(9)
    assert info.value.fatal and "power-cycle" in str(info.value)
    assert arm.speed_level == 4  # not changed


def test_read_outs_and_reset() -> None:
    fake = FakePort()
    arm = connected(fake)
    fake.add(("WH", b"+250.0,-12.5,+300.0,-90.0,+0.0\r\n"), *[("ER", b"2\r\n")] * CONFIRMATIONS, ("RS", None),
             ("ER", OK))
    assert arm.where() == Pose(250.0, -12.5, 300.0, -90.0, 0.0)
    assert arm.error_status() == 2
    arm.reset()
    assert fake.mismatches == [] and fake.script == []


def test_reset_that_does_not_clear_is_an_error() -> None:
    fake = FakePort()
    arm = connected(fake)
    fake.add(("RS", None), *[("ER", b"1\r\n")] * CONFIRMATIONS)
    with pytest.raises(ControllerError) as info:
        arm.reset()
    assert info.value.code == 1


def test_pose_and_straight_moves() -> None:
    fake = FakePort()
    arm = homed(fake)
    goal_joints = moved(NEST, (-4, 3, -3, 0, -5))
    goal = Pose(*RV_M2.forward(goal_joints))
    fake.add((P.encode_mp(goal), None), ("ER", OK), ("WH", wh(goal_joints)))
    arm.move_pose(goal)
    assert fake.lines[0] == P.encode_mp(goal) and fake.lines[0].startswith("MP ")
    assert arm.joints == pytest.approx(goal_joints, abs=0.11)
    start = arm.joints
    x, y, z, p, r = RV_M2.forward(start)
    # The drive unit computes a Cartesian move's joints at its own resolution: the host
    # keeps them unrounded (rounding to 0.1 deg would drift ~1 mm from WH over moves).
    target = RV_M2.inverse(x, y, z - 10, p, r)
    fake.add(("DS +0.0,+0.0,-10.0", None), ("ER", OK), ("WH", wh(target)))  # DS is the straight line
    arm.move_straight(0, 0, -10)
    assert fake.mismatches == [] and fake.script == []
    assert arm.joints == pytest.approx(target, abs=1e-6)
    assert RV_M2.forward(arm.joints)[2] == pytest.approx(z - 10, abs=1e-6)


def test_stored_positions() -> None:
    fake = FakePort()
    arm = homed(fake)
    target = moved(NEST, (10, -5, 5, 0, 0))
    pose = Pose(*RV_M2.forward(target))
    pr = (P.format_pose(pose.as_tuple()) + "\r\n").encode()
    fake.add(
        (P.encode_pd(5, pose), None), ("ER", OK),
        ("PR 5", pr),
        ("PR 5", pr), ("MO 5,C", None), ("ER", OK), ("WH", wh(target)),
        ("HE 6", None), ("ER", OK),
        ("PC 1,9", None), ("ER", OK),
        ("PR 7", b"+0.0,+0.0,+0.0,+0.0,+0.0\r\n"),
        ("LR 12", b"MJ +1.0,+0.0,+0.0,+0.0,+0.0\r\n"),
    )
    arm.define_position(5, pose)
    assert arm.read_position(5).distance_mm(pose) < 0.1
    arm.move_to_position(5, "C")
    assert arm.joints == pytest.approx(target, abs=0.11)
    arm.store_here(6)
    arm.clear_positions(1, 9)
    with pytest.raises(LimitError, match="empty"):
        arm.move_to_position(7)
    assert arm.read_program_line(12) == "MJ +1.0,+0.0,+0.0,+0.0,+0.0"
    assert fake.mismatches == [] and fake.script == []


# -- close ----------------------------------------------------------------------------------------
def test_close_waits_for_standstill_then_closes_once() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add(("ER", OK))
    arm.close()
    assert fake.lines == ["ER"] and not fake.is_open and not arm.connected
    arm.close()
    assert fake.lines == ["ER"]
    with pytest.raises(NotConnectedError):
        arm.where()


def test_close_with_a_dead_controller_does_not_raise() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add(("ER", None))
    arm.close()
    assert not fake.is_open and not arm.connected


def test_rv_m1_model_is_used_for_limits_and_sync() -> None:
    fake = FakePort()
    nest = quantize(RV_M1.nest_joints_deg)
    arm = connected(fake, RV_M1)
    fake.add(("ER", OK), ("NT", None), ("ER", OK), ("TL +100.0", None), ("ER", OK), ("SP 4,H", None), ("ER", OK),
             ("WH", wh(nest, RV_M1)))
    arm.home()
    with pytest.raises(LimitError):
        arm.move_joints((0, 0, -25, 25, 0))  # RV-M1 elbow ends at -110
    assert fake.mismatches == []


# -- the `rvm2 arm` / `rvm2 term` commands drive the same code ---------------------------------------
def test_cli_arm_actions_over_the_virtual_controller(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("sim_twin")
    from tools.cli import main

    assert main(["arm", "rvm2sim://", "home", "jog", "waist", "10", "where", "open", "close", "speed", "3",
                 "errors", "reset"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "homed; joints +0.0 +90.0 -90.0 -90.0 +0.0"
    assert out[1] == "joints +10.0 +90.0 -90.0 -90.0 +0.0"
    assert out[2] == "WH " + P.format_pose(RV_M2.forward((10, 90, -90, -90, 0)))
    assert out[-3:] == ["speed 3", "ER 0: ok", "reset; ER 0"]


def test_cli_jog_without_home_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("sim_twin")
    from tools.cli import main

    assert main(["arm", "rvm2sim://", "jog", "waist", "10"]) == 3
    assert "jog needs `home` first" in capsys.readouterr().err


def test_cli_action_parser() -> None:
    from tools.cli.arm import parse_actions

    assert parse_actions(["home", "jog", "elbow", "-5", "speed", "2"]) == [
        ("home", ()), ("jog", ("elbow", "-5")), ("speed", ("2",))]
    with pytest.raises(ValueError, match="unknown action"):
        parse_actions(["fly"])
    with pytest.raises(ValueError, match="needs 2"):
        parse_actions(["jog", "waist"])


@pytest.mark.parametrize("tokens, words", [
    (["home", "jog", "waist", "inf"], "not a finite number"),
    (["home", "jog", "waist", "1e400"], "not a finite number"),
    (["home", "jog", "waist", "nan"], "not a finite number"),
    (["home", "jog", "waist", "ten"], "not a number"),
    (["home", "jog", "hip", "5"], "unknown joint"),
    (["home", "speed", "fast"], "not a speed level"),
])
def test_cli_bad_arguments_are_refused_before_the_port_opens(tokens: list[str], words: str,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("sim_twin")
    from sim_twin import sessions
    from tools.cli import main

    ctl = sessions.register("cli-bad-args", replace=True)
    try:
        assert main(["arm", "rvm2sim://?session=cli-bad-args", *tokens]) == 3
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err
        assert ctl.lines_received == 0 and not ctl.homed  # nothing was sent, NT included
    finally:
        sessions.unregister("cli-bad-args")


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0", "soon"])
def test_cli_timeout_must_be_finite_and_positive(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main

    with pytest.raises(SystemExit) as info:
        main(["arm", "rvm2sim://", "where", "--timeout", value])
    assert info.value.code == 2 and "--timeout" in capsys.readouterr().err


def test_cli_term_sends_lines_and_prints_replies(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("sim_twin")
    import io

    from tools.cli import main

    monkeypatch.setattr("sys.stdin", io.StringIO("WH\nNT\nXX 1\nER\n"))
    assert main(["term", "rvm2sim://", "--check"]) == 0
    out = capsys.readouterr().out.splitlines()
    # power-on posture of the emulator: the nest [guess]; XX latches error mode II
    assert out == [P.format_pose(RV_M2.forward(NEST)), "ER 0", "ER 2", "2"]


def test_a_failed_rehome_forgets_the_old_joint_count() -> None:
    fake = FakePort()
    arm = homed(fake)
    arm.nest_seconds = lambda: 0.05  # type: ignore[method-assign] # NT's real allowance is ~20 s
    fake.add(("ER", OK), ("NT", None), *SILENT_ER, ("ER", OK), ("WH", wh(NEST)))
    with pytest.raises(CommunicationTimeout, match="'NT' was not re-sent"):
        arm.home()
    assert not arm.homed
    assert fake.lines.count("NT") == 1
