"""The virtual controller speaks the protocol of rvm2-protocol.md, byte for byte.

About 500 lines: one test per command family of the protocol document."""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest

from movemaster.arm import quantize
from movemaster.clock import RealClock, SimulatedClock
from movemaster.model import RV_M1, RV_M2, nest_search_phases, nest_search_seconds
from movemaster.protocol import format_pose, parse_pose
from sim_twin.backend import KinematicBackend, RecordingBackend
from sim_twin.controller import ControllerSettings, FaultPlan, PortVanishedError, VirtualController

NEST_WH = b"+0.0,+320.0,+485.0,-90.0,+0.0\r\n"  # RV-M2 forward kinematics of the nest posture


def send(c: VirtualController, data: bytes, timeout: float = 0.0) -> bytes:
    """Feed bytes and return every reply byte there is (simulated clock: all at once)."""
    c.feed(data)
    return c.read_output(None, timeout)


def wh(c: VirtualController) -> tuple[float, ...]:
    return parse_pose(send(c, b"WH\r"))


@pytest.fixture
def ctl() -> VirtualController:
    c = VirtualController()
    yield c
    c.close()


@pytest.fixture
def homed(ctl: VirtualController) -> VirtualController:
    assert send(ctl, b"NT\r") == b""
    return ctl


# -- replies ----------------------------------------------------------------------------
def test_wh_reply_is_the_forward_kinematics_with_cr_lf(ctl):
    assert send(ctl, b"WH\r") == NEST_WH
    assert NEST_WH == (format_pose(RV_M2.forward(RV_M2.nest_joints_deg)) + "\r\n").encode()


def test_er_reply(ctl):
    assert send(ctl, b"ER\r") == b"0\r\n"


@pytest.mark.parametrize(
    "line",
    [b"NT", b"MJ +10.0,+0.0,+0.0,+0.0,+0.0", b"MJ 0,5,-5,0,0", b"MP +250.0,+300.0,+300.0,-90.0,+0.0",
     b"DW +0.0,+0.0,-10.0", b"SP 7", b"SP 3,L", b"TL +120.0", b"GO", b"GC", b"GP 10,5,20",
     b"PD 1,+250.0,+300.0,+300.0,-90.0,+0.0", b"HE 2", b"MO 1", b"MO 1,C", b"MS 2,3", b"MS 1,2,O",
     b"MC 1,2", b"PC 2", b"PC 1,2", b"OG", b"RS"],
)
def test_motion_and_setup_commands_get_no_reply(ctl, line):
    send(ctl, b"NT\rPD 1,+250.0,+300.0,+300.0,-90.0,+0.0\rHE 2\r")
    ctl.feed(line + b"\r")
    assert ctl.read_output(None, 0.0) == b""
    assert ctl.in_waiting == 0
    assert send(ctl, b"ER\r") == b"0\r\n", ctl.last_error  # the command was valid and executed


@pytest.mark.parametrize("end", [b"\r", b"\n", b"\r\n"])
def test_line_ends_cr_lf_and_crlf_are_one_line_end(ctl, end):
    out = send(ctl, b"WH" + end + b"ER" + end)
    assert out == NEST_WH + b"0\r\n"


def test_empty_lines_and_a_cr_before_and_after_each_command_are_ignored(ctl):
    assert send(ctl, b"\r\r\n\n\rWH\r\rER\r\r\n") == NEST_WH + b"0\r\n"
    assert ctl.error_status == 0
    assert ctl.lines_received == 2


def test_a_line_split_across_writes_and_a_crlf_split_between_writes(ctl):
    for b in b"WH\r":
        assert send(ctl, bytes([b])) == (NEST_WH if b == 13 else b"")
    assert send(ctl, b"\n") == b""  # the LF of a CR LF pair: no second line
    assert send(ctl, b"E") == b""
    assert send(ctl, b"R\r\n") == b"0\r\n"


def test_commands_execute_strictly_in_order(homed):
    out = send(homed, b"MJ +10.0,+0,+0,+0,+0\rWH\rMJ -20.0,+0,+0,+0,+0\rWH\rER\r")
    lines = out.split(b"\r\n")
    assert lines[-1] == b"" and len(lines) == 4
    j1 = (10.0, 90.0, -90.0, -90.0, 0.0)
    j2 = (-10.0, 90.0, -90.0, -90.0, 0.0)
    assert lines[0] == format_pose(RV_M2.forward(j1)).encode()
    assert lines[1] == format_pose(RV_M2.forward(j2)).encode()
    assert lines[2] == b"0"


def test_spaces_after_comma_and_no_space_after_mnemonic_are_tolerated(homed):
    assert send(homed, b"MJ10, 0, 0, 0, 0\rER\r") == b"0\r\n"
    assert homed.joints[0] == 10.0


# -- error mode II -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "line",
    [b"XX", b"wh", b"MJ 1,2,3", b"MJ 1,2,3,4,5,6", b"MJ a,0,0,0,0", b"MJ 1..0,0,0,0,0",
     b"MJ +160.0,+0,+0,+0,+0", b"MJ +0,+20.0,+0,+0,+0", b"MP +0.0,+1000.0,+0.0,-90.0,+0.0",
     b"MP +300.0,+100.0,+300.0,-90.0,+0.0", b"DW +0,+0,-600", b"MO 5", b"MC 1,3", b"MS 7,2", b"SP 10",
     b"SP 5,X", b"PD 630,+1,+1,+1,+1,+1", b"PD 0,+1,+1,+1,+1,+1", b"TL +400.0", b"GP 16,0,0", b"PR 0",
     b"NT 1", b"MJ " + b"1" * 200],
)
def test_a_bad_command_is_silent_moves_nothing_and_latches_error_mode_ii(homed, line):
    send(homed, b"PD 1,+250.0,+300.0,+300.0,-90.0,+0.0\rPD 2,+200.0,+350.0,+300.0,-90.0,+0.0\r")
    before, clock_before = homed.joints, homed.clock.now()
    assert send(homed, line + b"\r") == b""
    assert homed.joints == before
    assert homed.backend.joints == before
    assert homed.clock.now() == clock_before
    assert send(homed, b"ER\r") == b"2\r\n"
    assert homed.last_error


def test_error_mode_ii_ignores_commands_until_rs(homed):
    send(homed, b"XX\r")
    assert send(homed, b"MJ +10.0,+0,+0,+0,+0\rGC\rSP 9\r") == b""
    assert homed.joints[0] == 0.0 and homed.gripper_open and homed.speed_level == 4
    assert send(homed, b"WH\rPR 1\r") == NEST_WH + b"+0.0,+0.0,+0.0,+0.0,+0.0\r\n"  # read-outs still work
    assert send(homed, b"ER\r") == b"2\r\n"
    assert send(homed, b"RS\r") == b""
    assert send(homed, b"ER\r") == b"0\r\n"
    send(homed, b"MJ +10.0,+0,+0,+0,+0\r")
    assert homed.joints[0] == 10.0


def test_latching_policy_is_a_setting():
    c = VirtualController(settings=ControllerSettings(ignore_while_latched=False))
    send(c, b"NT\rXX\rMJ +10.0,+0,+0,+0,+0\r")
    assert c.joints[0] == 10.0
    assert send(c, b"ER\r") == b"2\r\n"  # still latched until RS


def test_motion_before_nt_is_refused_by_default(ctl):
    assert send(ctl, b"MJ +10.0,+0,+0,+0,+0\rER\r") == b"2\r\n"
    assert ctl.joints == quantize(RV_M2.nest_joints_deg) and not ctl.homed
    c = VirtualController(settings=ControllerSettings(motion_requires_nest=False))
    send(c, b"MJ +10.0,+0,+0,+0,+0\r")
    assert c.joints[0] == 10.0


def test_a_mj_leaving_a_joint_range_is_rejected_whole(homed):
    # elbow -90 -> -125 is outside -120..0 while the waist part alone would be fine
    assert send(homed, b"MJ +30.0,+0.0,-35.0,+0.0,+0.0\rER\r") == b"2\r\n"
    assert homed.joints == quantize(RV_M2.nest_joints_deg)


def test_joint_limits_are_the_models_not_the_drivers_margin(homed):
    send(homed, b"MJ +150.0,+0,+0,+0,+0\rER\r")  # exactly at the limit: the unit accepts it
    assert homed.joints[0] == 150.0 and homed.error_status == 0


# -- error mode I ------------------------------------------------------------------------
def test_error_mode_i_from_the_fault_plan_is_not_cleared_by_rs():
    c = VirtualController(faults=FaultPlan(errmode1=True))
    assert send(c, b"ER\r") == b"1\r\n"
    assert send(c, b"RS\rER\r") == b"1\r\n"
    send(c, b"NT\rMJ +10.0,+0,+0,+0,+0\r")
    assert c.joints[0] == 0.0 and not c.homed
    assert send(c, b"WH\r") == NEST_WH


def test_error_mode_i_on_demand_and_after_n_lines(homed):
    homed.inject_error_mode_1()
    assert send(homed, b"RS\rER\r") == b"1\r\n"
    c = VirtualController(faults=FaultPlan(errmode1_after=2))
    assert send(c, b"ER\r") == b"0\r\n"
    send(c, b"NT\r")
    assert send(c, b"ER\r") == b"1\r\n"


def test_a_backend_failure_is_a_hardware_error():
    class Broken(KinematicBackend):
        def move(self, start, target, duration):
            raise RuntimeError("motor driver fault")

    c = VirtualController(backend=Broken(RV_M2))
    assert send(c, b"NT\rMJ +10.0,+0,+0,+0,+0\rER\r") == b"1\r\n"


# -- position memory ---------------------------------------------------------------------
def test_position_memory_pd_pr_he_pc(homed):
    assert send(homed, b"PD 1,+250.0,+300.0,+300.0,-90.0,+5.0\rPR 1\r") == b"+250.0,+300.0,+300.0,-90.0,+5.0\r\n"
    assert send(homed, b"PR 2\r") == b"+0.0,+0.0,+0.0,+0.0,+0.0\r\n"  # empty slot [guess]
    send(homed, b"MJ +20.0,+0,+0,+0,+0\rHE 629\r")
    assert send(homed, b"PR 629\r") == send(homed, b"WH\r")
    send(homed, b"PD 3,+1,+2,+3,+4,+5\rPC 1\r")
    assert send(homed, b"PR 1\r") == b"+0.0,+0.0,+0.0,+0.0,+0.0\r\n"
    send(homed, b"PC 629,3\r")
    assert homed.positions == {}
    assert send(homed, b"ER\r") == b"0\r\n"


def test_mo_moves_to_a_stored_position_and_sets_the_hand(homed):
    send(homed, b"PD 1,+250.0,+300.0,+300.0,-90.0,+0.0\rMO 1,C\r")
    assert wh(homed) == pytest.approx((250.0, 300.0, 300.0, -90.0, 0.0), abs=0.15)
    assert not homed.gripper_open and homed.backend.gripper_open is False
    send(homed, b"MO 1,O\r")
    assert homed.gripper_open


def test_empty_position_policy_is_a_setting():
    c = VirtualController(settings=ControllerSettings(empty_position_reads_zero=False))
    assert send(c, b"PR 5\r") == b""
    assert send(c, b"ER\r") == b"2\r\n"


def test_ms_and_mc_go_through_their_points():
    be = RecordingBackend()
    c = VirtualController(backend=be)
    send(c, b"NT\rPD 1,+250.0,+300.0,+300.0,-90.0,+0.0\rPD 2,+200.0,+350.0,+320.0,-90.0,+0.0\r"
            b"PD 3,+150.0,+380.0,+300.0,-90.0,+0.0\r")
    be.calls.clear()
    send(c, b"MS 1,4\r")
    moves = [call for call in be.calls if call[0] == "move"]
    assert len(moves) % 5 == 0  # waypoints a few mm apart; the four intermediate points among them
    for _, start, target, duration in moves:  # the tool point stays on the straight line
        assert duration > 0
        x, y, z, p, r = RV_M2.forward(target)
        assert p == pytest.approx(-90.0, abs=0.2)
    assert wh(c) == pytest.approx((250.0, 300.0, 300.0, -90.0, 0.0), abs=0.15)
    be.calls.clear()
    send(c, b"MC 2,3\r")
    targets = [call[2] for call in be.calls if call[0] == "move"]
    assert [RV_M2.forward(t)[:3] for t in targets] == [
        pytest.approx((200.0, 350.0, 320.0), abs=0.3), pytest.approx((150.0, 380.0, 300.0), abs=0.3)]
    assert send(c, b"ER\r") == b"0\r\n"


# -- kinematics commands ---------------------------------------------------------------------
def test_mp_uses_the_elbow_up_inverse_and_wh_reports_it(homed):
    send(homed, b"MP +100.0,+350.0,+250.0,-90.0,+10.0\r")
    expected = RV_M2.inverse(100.0, 350.0, 250.0, -90.0, 10.0)
    assert homed.joints == pytest.approx(expected, abs=1e-5) and homed.joints[2] <= 0.0
    assert wh(homed) == pytest.approx((100.0, 350.0, 250.0, -90.0, 10.0), abs=0.051)


def test_dw_is_relative_to_the_current_tool_point(homed):
    x, y, z, p, r = wh(homed)
    send(homed, b"DW +10.0,-20.0,-30.0\r")
    assert wh(homed) == pytest.approx((x + 10, y - 20, z - 30, p, r), abs=0.15)


def test_tl_changes_what_wh_reports_and_what_mp_reaches(homed):
    send(homed, b"TL +150.0\r")  # 50 mm longer, gripper pointing down
    assert wh(homed) == pytest.approx((0.0, 320.0, 435.0, -90.0, 0.0), abs=0.05)
    assert homed.joints == quantize(RV_M2.nest_joints_deg)  # TL moves nothing
    send(homed, b"MP +250.0,+300.0,+250.0,-90.0,+0.0\r")
    assert homed.joints == pytest.approx(RV_M2.with_tool_length(150.0).inverse(250.0, 300.0, 250.0, -90.0, 0.0), abs=1e-5)
    assert wh(homed) == pytest.approx((250.0, 300.0, 250.0, -90.0, 0.0), abs=0.051)


def test_nt_drives_to_the_nest_posture_and_og_to_the_origin(homed):
    send(homed, b"MJ +30.0,-10.0,+10.0,+0,+20\r")
    send(homed, b"NT\r")
    assert homed.joints == quantize(RV_M2.nest_joints_deg)
    send(homed, b"MJ +30.0,+0,+0,+0,+0\rOG\r")
    assert homed.joints == quantize(RV_M2.nest_joints_deg)


def test_the_rv_m1_model_gives_its_own_kinematics():
    c = VirtualController("RV-M1")
    assert wh(c) == pytest.approx(RV_M1.forward(RV_M1.nest_joints_deg), abs=0.05)


# -- timing on the simulated clock -------------------------------------------------------------
def test_sp_level_sets_the_duration_on_the_simulated_clock():
    durations = {}
    for level in (0, 4, 9):
        c = VirtualController(clock=SimulatedClock())
        send(c, f"NT\rSP {level}\r".encode())
        t0 = c.clock.now()
        send(c, b"MJ +60.0,+0,+0,+0,+0\r")
        durations[level] = c.clock.now() - t0
        assert durations[level] == pytest.approx(RV_M2.move_duration((60, 0, 0, 0, 0), level))
    assert durations[0] > durations[4] > durations[9] > 0


def test_low_acceleration_is_slower(homed):
    t0 = homed.clock.now()
    send(homed, b"SP 4,L\rMJ +20.0,+0,+0,+0,+0\r")
    low = homed.clock.now() - t0
    assert low == pytest.approx(RV_M2.move_duration((20, 0, 0, 0, 0), 4, high_accel=False))
    assert low > RV_M2.move_duration((20, 0, 0, 0, 0), 4, high_accel=True)


def test_gripper_takes_the_models_gripper_time_and_reaches_the_backend():
    be = RecordingBackend()
    c = VirtualController(backend=be)
    t0 = c.clock.now()
    send(c, b"GC\rGP 10,4,30\r")
    assert c.clock.now() - t0 == pytest.approx(RV_M2.gripper_seconds)
    assert ("gripper", False, RV_M2.gripper_seconds) in be.calls
    assert ("grip_force", 10, 4, 30) in be.calls
    assert c.grip_force == (10, 4, 30) and not c.gripper_open


def test_motions_reach_the_backend_with_their_durations():
    be = RecordingBackend()
    c = VirtualController(backend=be, clock=SimulatedClock(100.0))
    send(c, b"NT\rSP 2\rMJ +0,+0,-20.0,+20.0,+0\r")
    nest = quantize(RV_M2.nest_joints_deg)
    target = (0.0, 90.0, -110.0, -70.0, 0.0)
    assert be.calls == [("home", nest), ("move", nest, target, pytest.approx(RV_M2.move_duration((0, 0, 20, 20, 0), 2)))]
    nt = nest_search_seconds(RV_M2, RV_M2.nest_joints_deg)  # NT searches even from the nest
    assert c.clock.now() == pytest.approx(100.0 + nt + RV_M2.move_duration((0, 0, 20, 20, 0), 2))


def test_wh_reports_the_controllers_encoders_not_the_backends_arm():
    class Offset(KinematicBackend):  # a "mechanical change": the arm lands 5 deg off
        def move(self, start, target, duration):
            self.joints = tuple(t + 5.0 for t in target)

    c = VirtualController(backend=Offset(RV_M2))
    send(c, b"NT\rMJ +10.0,+0,+0,+0,+0\r")
    assert c.backend.joints[0] == 15.0
    assert wh(c) == pytest.approx(RV_M2.forward((10.0, 90.0, -90.0, -90.0, 0.0)), abs=0.05)


def test_wire_time_is_added_to_simulated_time():
    c = VirtualController(wire=True)
    t0 = c.clock.now()
    assert send(c, b"WH\r") == NEST_WH
    assert c.clock.now() - t0 == pytest.approx(RV_M2.serial.wire_seconds(3 + len(NEST_WH)))
    assert RV_M2.serial.wire_seconds(60) == pytest.approx(0.06875)  # 11 bits a character at 9600


# -- timing on a real (scaled) clock -----------------------------------------------------------
SCALE = 20.0


def test_readouts_wait_for_earlier_motions_on_a_real_clock():
    c = VirtualController(clock=RealClock(SCALE))
    try:
        c.feed(b"NT\rSP 0\r")
        assert c.wait_idle(2.0)
        duration = RV_M2.move_duration((40, 0, 0, 0, 0), 0)  # ~3 s of clock time, 0.15 s wall
        t0 = time.monotonic()
        c.feed(b"MJ +40.0,+0,+0,+0,+0\rWH\r")
        assert c.busy and not c.ready  # CTS low while it moves
        assert c.read_output(None, 0.0) == b""
        reply = c.read_output(None, 5.0, until=b"\r\n")
        waited = time.monotonic() - t0
        assert parse_pose(reply) == pytest.approx(RV_M2.forward((40.0, 90.0, -90.0, -90.0, 0.0)), abs=0.05)
        assert waited >= 0.95 * duration / SCALE
        assert waited < duration / SCALE + 0.5
        assert c.wait_idle(1.0) and c.ready
        assert c.clock.now() >= c.busy_until
    finally:
        c.close()


def test_er_is_a_barrier_after_several_motions_and_the_gripper():
    c = VirtualController(clock=RealClock(SCALE))
    try:
        c.feed(b"NT\r")
        c.wait_idle(2.0)
        total = 2 * RV_M2.move_duration((20, 0, 0, 0, 0), 4) + RV_M2.gripper_seconds
        t0 = time.monotonic()
        c.feed(b"MJ +20.0,+0,+0,+0,+0\rGC\rMJ -20.0,+0,+0,+0,+0\rER\r")
        assert c.read_output(None, 5.0, until=b"\r\n") == b"0\r\n"
        assert time.monotonic() - t0 >= 0.95 * total / SCALE
    finally:
        c.close()


def test_wire_rate_on_a_real_clock_releases_bytes_one_by_one():
    scale = 4.0
    c = VirtualController(clock=RealClock(scale), wire=True)
    try:
        t0 = time.monotonic()
        c.feed(b"WH\r")
        first = c.read_output(1, 1.0)
        t_first = time.monotonic() - t0
        rest = c.read_output(None, 1.0, until=b"\r\n")
        t_all = time.monotonic() - t0
        assert first + rest == NEST_WH
        char = RV_M2.serial.wire_seconds(1) / scale
        assert t_first >= 0.9 * 4 * char  # 3 characters in, then the first one out
        expected = RV_M2.serial.wire_seconds(3 + len(NEST_WH)) / scale
        assert 0.95 * expected <= t_all <= expected + 0.05
    finally:
        c.close()


def test_close_interrupts_a_long_motion():
    c = VirtualController(clock=RealClock(1.0))
    c.feed(b"NT\rSP 0\rMJ +120.0,+0,+0,+0,+0\r")
    time.sleep(0.05)
    t0 = time.monotonic()
    c.close()
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(PortVanishedError):
        c.feed(b"ER\r")


# -- faults ----------------------------------------------------------------------------------
def test_drop_all_reply_bytes():
    c = VirtualController(faults=FaultPlan(drop=1.0))
    assert send(c, b"WH\rER\r") == b""
    assert c.error_status == 0


def test_garble_flips_one_bit_per_byte_reproducibly():
    a = send(VirtualController(faults=FaultPlan(garble=1.0, seed=7)), b"WH\r")
    b = send(VirtualController(faults=FaultPlan(garble=1.0, seed=7)), b"WH\r")
    assert a == b and len(a) == len(NEST_WH)
    for x, y in zip(a, NEST_WH):
        assert bin(x ^ y).count("1") == 1 and x < 128


def test_partial_drop_is_seeded():
    out = [send(VirtualController(faults=FaultPlan(drop=0.3, seed=3)), b"WH\r" * 20) for _ in range(2)]
    assert out[0] == out[1]
    assert 0.5 * 20 * len(NEST_WH) < len(out[0]) < 0.9 * 20 * len(NEST_WH)


def test_delay_advances_simulated_time_and_delays_real_replies():
    c = VirtualController(faults=FaultPlan(delay=0.25))
    assert send(c, b"ER\r") == b"0\r\n"
    assert c.clock.now() == pytest.approx(0.25)
    r = VirtualController(clock=RealClock(), faults=FaultPlan(delay=0.1))
    try:
        t0 = time.monotonic()
        r.feed(b"ER\r")
        assert r.read_output(None, 0.05) == b""
        assert r.read_output(None, 1.0, until=b"\r\n") == b"0\r\n"
        assert time.monotonic() - t0 >= 0.095
    finally:
        r.close()


def test_vanish_after_n_lines():
    c = VirtualController(faults=FaultPlan(vanish_after=2))
    assert send(c, b"ER\r") == b"0\r\n"
    c.feed(b"WH\r")
    assert c.read_output(None, 0.0, until=b"\r\n") == NEST_WH  # the N-th reply was on its way
    with pytest.raises(PortVanishedError):
        c.read_output(None, 0.1)
    with pytest.raises(PortVanishedError):
        c.feed(b"ER\r")
    assert c.vanished and not c.ready


def test_vanish_on_demand_loses_queued_output():
    c = VirtualController()
    c.feed(b"WH\r")
    c.vanish()
    with pytest.raises(PortVanishedError):
        c.read_output(None, 0.0)
    with pytest.raises(OSError):  # PortVanishedError is an OSError
        c.feed(b"WH\r")


def test_fault_plan_validates():
    with pytest.raises(ValueError):
        FaultPlan(drop=1.5)
    with pytest.raises(ValueError):
        FaultPlan(drop=0.6, garble=0.6)
    with pytest.raises(ValueError):
        FaultPlan(delay=-1)


# -- output queue semantics ------------------------------------------------------------------
def test_read_output_size_timeout_and_discard(ctl):
    ctl.feed(b"WH\rER\r")
    assert ctl.in_waiting == len(NEST_WH) + 3
    assert ctl.read_output(5) == NEST_WH[:5]
    assert ctl.discard_output() == len(NEST_WH) - 5 + 3
    t0 = time.monotonic()
    assert ctl.read_output(1, 0.05) == b""
    assert 0.04 <= time.monotonic() - t0 < 0.5


def test_a_blocked_reader_gets_a_reply_fed_from_another_thread(ctl):
    threading.Timer(0.05, ctl.feed, args=(b"ER\r",)).start()
    assert ctl.read_output(None, 2.0, until=b"\r\n") == b"0\r\n"


def test_program_lines_are_stored_and_read_by_lr(ctl):
    assert send(ctl, b"10 DJ 1,+5.0\rLR 10\r") == b"DJ 1,+5.0\r\n"
    assert ctl.joints == quantize(RV_M2.nest_joints_deg)  # stored, not executed
    assert send(ctl, b"LR 11\r") == b"\r\n"
    assert send(ctl, b"ER\r") == b"0\r\n"
    assert send(ctl, b"12 XX\rER\r") == b"2\r\n"


def test_a_direct_only_program_line_is_refused_over_the_line(ctl):
    # The case: `10 MJ 10,0,0,0,0` was stored and listed; MJ is direct only [single].
    assert send(ctl, b"10 MJ 10,0,0,0,0\rER\r") == b"2\r\n"
    assert "direct-execution only" in ctl.last_error
    assert send(ctl, b"RS\rLR 10\r") == b"\r\n"  # nothing was stored


def test_concurrent_writers_get_whole_replies(ctl):
    def hammer():
        for _ in range(200):
            ctl.feed(b"WH\r")

    threads = [threading.Thread(target=hammer) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    out = ctl.read_output(None, 0.0)
    assert out == NEST_WH * 600


# -- NT's limit-switch search (issue 24) ---------------------------------------------------------
@pytest.mark.parametrize("start", [RV_M2.nest_joints_deg, (100.0, 90.0, -90.0, -90.0, 0.0),
                                   (-100.0, 30.0, -30.0, 0.0, 90.0)])
def test_nt_takes_the_search_models_time_from_where_it_starts(start):
    c = VirtualController(settings=ControllerSettings(power_on_joints=start))
    t0 = c.clock.now()
    send(c, b"NT\r")
    took = c.clock.now() - t0
    assert took == pytest.approx(nest_search_seconds(RV_M2, start))
    assert took > 5.0  # seconds, not the few tenths of a plain move to the nest
    assert c.busy_until == pytest.approx(c.clock.now()) and c.homed


def test_nest_search_runs_shoulder_elbow_pitch_before_waist_and_roll():
    phases = nest_search_phases(RV_M2, (100.0, 30.0, -30.0, 0.0, 90.0))
    assert [p.joints for p in phases] == [(1, 2, 3)] * 3 + [(0, 4)] * 3
    assert [p.what for p in phases[:3]] == ["to the limit switch", "back off to the Z phase", "to the nest"]
    # a joint farther from its switch searches longer: the waist at +100 is 50 deg from +150
    near = nest_search_phases(RV_M2, (100.0, *RV_M2.nest_joints_deg[1:]))[3].seconds
    far = nest_search_phases(RV_M2, (-100.0, *RV_M2.nest_joints_deg[1:]))[3].seconds
    assert far > near


def test_nt_keeps_a_real_clock_unit_busy_for_the_search():
    model = dataclasses.replace(RV_M2, nest_search_fraction=1.0, nest_z_backoff_deg=0.0)
    expected = nest_search_seconds(model, model.nest_joints_deg)
    scale = 20.0
    with VirtualController(model, clock=RealClock(scale)) as c:
        t0 = time.monotonic()
        c.feed(b"NT\r")
        time.sleep(0.5 * expected / scale)
        assert c.busy and not c.ready  # CTS low half-way through the search
        assert c.wait_idle(10.0)
        took = time.monotonic() - t0
    assert expected / scale * 0.9 <= took <= expected / scale + 0.5
