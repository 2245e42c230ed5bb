"""The driver through line faults: read-outs asked again, error mode I stops everything,
a workspace floor on the host, DJ/CR/DR, and timeouts checked before anything moves."""

from __future__ import annotations

import math

import pytest

from fakeport import FakePort
from movemaster import protocol as P
from movemaster.arm import Pose, quantize
from movemaster.driver import MovemasterArm
from movemaster.errors import ControllerError, LimitError, ProtocolError, SyncError
from movemaster.model import RV_M2
from movemaster.readout import CONFIRMATIONS, POSE_CONFIRMATIONS, READOUT_ATTEMPTS, SILENT_REPLIES
from movemaster.transport import LineTransport
from test_driver import FAST, HOME_STEPS, MJ5, NEST, OK, T5, connected, homed, moved, wh

MODE_I = b"1\r\n"


# -- read-outs are asked again before anything is declared ---------------------------------------
def test_an_impossible_pitch_is_never_accepted() -> None:
    fake = FakePort()
    arm = homed(fake)
    x, y, z, _, r = RV_M2.forward(T5)
    garbled = (P.format_pose((x, y, z, -900.0, r)) + "\r\n").encode()
    fake.add((MJ5, None), ("ER", OK), ("WH", garbled), ("WH", wh(T5)))
    arm.move_joints((5, 0, 0, 0, 0))
    assert fake.lines == [MJ5, "ER", "WH", "WH"] and arm.joints == T5
    fake.add(*[("WH", garbled)] * READOUT_ATTEMPTS)
    with pytest.raises(ProtocolError, match="pitch"):
        arm.where()  # never returned as a pose


def test_one_garbled_digit_of_wh_is_not_a_sync_error() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), ("ER", OK), ("WH", wh(T5, dz=-50.0)), ("WH", wh(T5)))  # 485 read as 435 once
    arm.move_joints((5, 0, 0, 0, 0))
    assert fake.lines.count(MJ5) == 1 and arm.joints == T5


def test_a_mismatch_that_repeats_is_a_sync_error() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), ("ER", OK), *[("WH", wh(T5, dz=8.0))] * POSE_CONFIRMATIONS)
    with pytest.raises(SyncError, match="the arm was moved"):
        arm.move_joints((5, 0, 0, 0, 0))
    assert fake.lines.count(MJ5) == 1


def test_a_garbled_er_is_not_a_false_error_mode_i() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), ("ER", MODE_I), ("ER", OK), ("WH", wh(T5)))  # '0' with one bit flipped is '1'
    arm.move_joints((5, 0, 0, 0, 0))
    assert arm.joints == T5 and arm.fatal_error is None
    fake.add(("ER", b"2\r\n"), ("ER", OK))
    assert arm.error_status() == 0


def test_counter_and_register_read_outs_are_validated_and_asked_again() -> None:
    fake = FakePort()
    arm = connected(fake)
    fake.add(("CR 3", b"4*\r\n"), ("CR 3", b"42\r\n"), ("DR", b"99999\r\n"), ("DR", b"-5\r\n"))
    assert arm.read_counter(3) == 42
    assert arm.read_register() == -5
    assert fake.mismatches == [] and fake.script == []


def test_nt_waits_the_nest_time_plus_the_reply_timeout_not_a_multiple() -> None:
    fake = FakePort()
    arm = connected(fake)
    arm.nest_seconds = lambda: 0.3  # type: ignore[method-assign]
    seen: list[float | None] = []
    barrier = arm.transport.barrier

    def spy(*, timeout: float | None = None) -> str | None:
        seen.append(timeout)
        return barrier(timeout=timeout)

    arm.transport.barrier = spy  # type: ignore[method-assign]
    fake.add(*HOME_STEPS)
    arm.home()
    assert seen[0] is not None and 0.3 <= seen[0] <= 0.3 + FAST + 0.05  # NT: bounded
    assert seen[1] is None  # TL: the ordinary deadline


# -- error mode I stops everything ---------------------------------------------------------------
def test_home_reads_er_first_and_never_sends_nt_in_error_mode_i() -> None:
    fake = FakePort()
    arm = connected(fake)
    fake.add(*[("ER", MODE_I)] * CONFIRMATIONS)
    with pytest.raises(ControllerError, match="NT was not sent") as info:
        arm.home()
    assert info.value.fatal and "NT" not in fake.lines


def test_home_in_error_mode_ii_says_reset_first() -> None:
    fake = FakePort()
    arm = connected(fake)
    fake.add(*[("ER", b"2\r\n")] * CONFIRMATIONS)
    with pytest.raises(ControllerError, match="reset") as info:
        arm.home()
    assert info.value.code == 2 and "NT" not in fake.lines


def test_once_error_mode_i_is_seen_nothing_more_is_sent_until_reconnected() -> None:
    fake = FakePort()
    arm = homed(fake)
    fake.add((MJ5, None), *[("ER", MODE_I)] * CONFIRMATIONS, ("WH", wh(T5)))
    with pytest.raises(ControllerError) as info:
        arm.move_joints((5, 0, 0, 0, 0))
    assert info.value.fatal
    fake.lines.clear()
    for call in (lambda: arm.move_joints((1, 0, 0, 0, 0)), arm.home, arm.open_gripper, lambda: arm.set_speed(3),
                 lambda: arm.move_straight(0, 0, -5), lambda: arm.turn_joint(1, 5.0)):
        with pytest.raises(ControllerError, match="power-cycle") as refused:
            call()
        assert refused.value.fatal
    assert fake.lines == []  # nothing at all went out
    fake.add(("WH", wh(T5)))
    assert arm.where().distance_mm(Pose(*RV_M2.forward(T5))) < 0.1  # read-outs still work
    fake.add(("ER", OK))
    arm.close()
    fake.add(("ER", OK), *HOME_STEPS)
    arm.connect()
    arm.home()  # after a power cycle and a new connection
    assert arm.fatal_error is None and arm.homed


def test_error_mode_i_at_connect_stops_the_arm() -> None:
    fake = FakePort([*[("ER", MODE_I)] * CONFIRMATIONS])
    arm = MovemasterArm("fake://", opener=fake.opener, reply_timeout=FAST)
    arm.connect()
    assert arm.status_on_connect == 1 and arm.fatal_error is not None
    with pytest.raises(ControllerError, match="power-cycle"):
        arm.home()
    assert fake.lines == ["ER"] * CONFIRMATIONS


# -- DJ ------------------------------------------------------------------------------------------
def test_turn_joint_sends_dj_and_follows_it() -> None:
    fake = FakePort()
    arm = homed(fake)
    target = moved(NEST, (0, 0, -5, 0, 0))
    fake.add(("DJ 3,-5.0", None), ("ER", OK), ("WH", wh(target)))
    assert arm.turn_joint("elbow", -5.04) == target
    assert fake.lines == ["DJ 3,-5.0", "ER", "WH"]
    fake.lines.clear()
    for bad in ((6, 1.0), (0, 1.0), ("hip", 1.0), (3, 96.0), (1, math.inf)):
        with pytest.raises(LimitError):
            arm.turn_joint(*bad)
    assert fake.lines == []


# -- a workspace floor and box on the host -------------------------------------------------------
def test_moves_below_the_floor_are_refused_before_anything_is_sent() -> None:
    fake = FakePort()
    arm = homed(fake)
    x, y, z, p, r = RV_M2.forward(NEST)
    below = Pose(0.0, 400.0, -50.0, -90.0, 0.0)
    pr = (P.format_pose(below.as_tuple()) + "\r\n").encode()
    fake.add(("PR 9", pr))
    for call in (lambda: arm.move_pose(below), lambda: arm.move_straight(0, 0, -z - 10),
                 lambda: arm.move_to_position(9),
                 lambda: arm.move_pose(Pose(1200.0, 0.0, 300.0, -90.0, 0.0))):
        with pytest.raises(LimitError, match="workspace"):
            call()
    assert fake.lines == ["PR 9"] and arm.joints == NEST  # PR is a read-out; no motion went out


def test_the_floor_is_a_setting() -> None:
    import dataclasses

    model = dataclasses.replace(RV_M2, workspace_floor_mm=-100.0)
    fake = FakePort()
    arm = homed(fake, model)
    goal = Pose(0.0, 400.0, -50.0, -90.0, 0.0)
    target = model.inverse(*goal.as_tuple())
    fake.add((P.encode_mp(goal), None), ("ER", OK), ("WH", wh(target)))
    arm.move_pose(goal)
    assert fake.mismatches == []
    fake.lines.clear()
    delta = (0.0, -20.0, 0.0, 20.0, 0.0)
    high = dataclasses.replace(RV_M2, workspace_floor_mm=RV_M2.forward(moved(NEST, delta))[2] + 10.0)
    arm = homed(FakePort(), high)
    with pytest.raises(LimitError, match="workspace floor"):
        arm.move_joints(delta)  # MJ: the target through forward kinematics
    with pytest.raises(ValueError, match="workspace_box_mm"):
        dataclasses.replace(RV_M2, workspace_box_mm=(1.0, 0.0, -1.0, 1.0, 100.0))


# -- the hand along a joint-interpolated path ----------------------------------------------------
# Two vertical-gripper poses whose tool points are 42 and 50 mm above the table (the
# fingertips 7 and 15 mm): MJ/MP between them turn waist, shoulder and elbow together,
# and the hand passes 50 mm below the table on the way.
LOW_A = RV_M2.vertical_joints(-60.1, -6.0, -117.3)
LOW_B = RV_M2.vertical_joints(56.9, -19.4, -11.2)


def _pose(joints) -> Pose:
    return Pose(*(round(v, 1) for v in RV_M2.forward(joints)))


def test_the_issue_case_end_poses_with_fingers_under_the_table_are_refused() -> None:
    """Tool points 10.9 and 10.6 mm above the table whose path reaches z = -40.9 mm (the
    issue's: 13.6 and 7.9 mm, -41.8 mm): the fingers hang 35 mm below the tool point."""
    a = RV_M2.vertical_joints(-45.5, -13.4, -42.6)
    b = RV_M2.vertical_joints(99.4, -22.9, -117.6)
    assert RV_M2.forward(a)[2] > 0 and RV_M2.forward(b)[2] > 0
    assert min(RV_M2.forward([u + (v - u) * i / 100 for u, v in zip(a, b)])[2] for i in range(101)) < -40
    with pytest.raises(LimitError, match="fingertips reach 35 mm beyond the tool point"):
        RV_M2.check_joint_path(a, b)


def test_a_path_under_the_table_between_clear_end_poses_is_refused_before_anything_is_sent() -> None:
    assert RV_M2.hand_low_z(LOW_A) > 0 and RV_M2.hand_low_z(LOW_B) > 0
    fake = FakePort()
    arm = homed(fake)
    a = _pose(LOW_A)
    fake.add((P.encode_mp(a), None), ("ER", OK), ("WH", wh(RV_M2.inverse(*a.as_tuple()))))
    arm.move_pose(a)
    start = arm.joints
    fake.lines.clear()
    with pytest.raises(LimitError, match=r"joint-interpolated .* z = -50\.0 mm, 50\.0 mm below the workspace floor"):
        arm.move_pose(_pose(LOW_B))
    with pytest.raises(LimitError, match="joint-interpolated"):
        arm.move_to_joints(LOW_B)  # MJ: the same path
    assert fake.lines == [] and arm.joints == start


def test_a_path_that_stays_above_the_table_passes() -> None:
    fake = FakePort()
    arm = homed(fake)
    a = _pose(LOW_A)
    fake.add((P.encode_mp(a), None), ("ER", OK), ("WH", wh(RV_M2.inverse(*a.as_tuple()))))
    arm.move_pose(a)
    target = RV_M2.vertical_joints(-40.0, 0.0, -100.0)  # 20 deg of waist, the hand 3 mm above the table at the end
    RV_M2.check_joint_path(arm.joints, target)
    delta = quantize([t - j for t, j in zip(target, arm.joints)])
    target = tuple(j + d for j, d in zip(arm.joints, delta))
    fake.add((P.encode_mj(delta), None), ("ER", OK), ("WH", wh(target)))
    arm.move_to_joints(target)
    assert fake.mismatches == [] and arm.joints == pytest.approx(target, abs=1e-6)


def test_the_path_is_sampled_finer_than_the_hand_moves_and_a_hand_below_may_climb_out() -> None:
    from movemaster.model import PATH_SAMPLE_MM

    n = RV_M2.joint_path_samples(LOW_A, LOW_B)
    step = max(math.dist(RV_M2.forward([u + (v - u) * i / n for u, v in zip(LOW_A, LOW_B)])[:3],
                         RV_M2.forward([u + (v - u) * (i + 1) / n for u, v in zip(LOW_A, LOW_B)])[:3])
               for i in range(n))
    assert step <= PATH_SAMPLE_MM
    import dataclasses

    high = dataclasses.replace(RV_M2, workspace_floor_mm=RV_M2.hand_low_z(LOW_A) + 5.0)
    up = RV_M2.vertical_joints(-60.1, 0.0, -110.0)  # 9 mm higher
    high.check_joint_path(LOW_A, up)  # starts 5 mm below the (raised) floor and goes up: allowed
    with pytest.raises(LimitError):
        high.check_joint_path(up, LOW_A)


# -- input checked before anything moves ---------------------------------------------------------
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 0.0, -1.0, "2"])
def test_non_finite_or_non_positive_timeouts_are_refused(value: object) -> None:
    fake = FakePort()
    with pytest.raises(ValueError, match="reply_timeout"):
        LineTransport("fake://", opener=fake.opener, reply_timeout=value, open=False)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="motion_timeout_factor"):
        LineTransport("fake://", opener=fake.opener, motion_timeout_factor=value, open=False)  # type: ignore[arg-type]
    t = LineTransport("fake://", opener=fake.opener)
    with pytest.raises(ValueError, match="timeout"):
        t.query("ER", timeout=value)  # type: ignore[arg-type]
    assert fake.lines == []


# -- over the virtual controller with a noisy line -----------------------------------------------
def test_a_noisy_line_costs_no_motion_twice_and_no_false_error() -> None:
    from sim_twin import sessions
    from sim_twin.backend import RecordingBackend
    from sim_twin.controller import FaultPlan

    backend = RecordingBackend()
    ctl = sessions.register("noisy-line", backend=backend, faults=FaultPlan(drop=0.005, garble=0.005, seed=11),
                            replace=True)
    try:
        arm = MovemasterArm("rvm2sim://?session=noisy-line", reply_timeout=0.2)
        with arm:
            arm.home()
            backend.calls.clear()
            for i in range(40):
                sign = 1.0 if i % 2 else -1.0
                arm.move_joints((2.0 * sign, 0.5 * sign, -0.5 * sign, 0.0, sign))
                if i % 10 == 9:
                    arm.move_straight(0.0, 0.0, -5.0)
        moves = [c for c in backend.calls if c[0] == "move"]
        mj = [c for c in moves if c[3] > 0]
        assert len(mj) >= 40 and ctl.error_status == 0
        assert arm.joints == pytest.approx(ctl.joints, abs=1e-6)  # no motion lost or made twice
    finally:
        sessions.unregister("noisy-line")
