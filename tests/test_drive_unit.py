"""The drive unit's logic without bytes or threads: one line in, the reply text out."""

from __future__ import annotations

import logging

import pytest

from movemaster.arm import quantize
from movemaster.clock import SimulatedClock
from movemaster.model import POWER_ON_SPEED_LEVEL, RV_M1, RV_M2, nest_search_seconds
from movemaster.protocol import COMMANDS, CommandSpec, format_pose, parse_pose
from sim_twin.backend import KinematicBackend, RecordingBackend
from sim_twin.unit import NOT_EMULATED, ControllerSettings, DriveUnit, NotEmulated, build_dispatch

NEST = quantize(RV_M2.nest_joints_deg)
NEST_WH = "+0.0,+320.0,+485.0,-90.0,+0.0"
ZEROS = "+0.0,+0.0,+0.0,+0.0,+0.0"
P1 = "PD 1,+250.0,+300.0,+300.0,-90.0,+0.0"
P2 = "PD 2,+200.0,+350.0,+320.0,-90.0,+0.0"
P3 = "PD 3,+150.0,+380.0,+300.0,-90.0,+0.0"

#: A valid line for every command of the table (a new command needs one here).
EXAMPLES = {
    "MJ": "MJ +10.0,+0.0,+0.0,+0.0,+0.0", "MP": "MP +250.0,+300.0,+300.0,-90.0,+0.0", "DW": "DW +0.0,+0.0,-10.0",
    "MO": "MO 1,C", "MS": "MS 2,3", "MC": "MC 1,2", "PD": P1, "HE": "HE 2", "PC": "PC 2,3", "NT": "NT", "OG": "OG",
    "SP": "SP 3,L", "TL": "TL +120.0", "GO": "GO", "GC": "GC", "GP": "GP 10,5,20", "RS": "RS", "WH": "WH",
    "ER": "ER", "PR": "PR 1", "LR": "LR 1",
    "DJ": "DJ 1,+10.0", "DS": "DS +0.0,+10.0,-10.0", "MA": "MA 1,4", "MT": "MT 1,+20.0,O", "IP": "IP", "DP": "DP",
    "HO": "HO", "TI": "TI 5", "PL": "PL 4,1", "PX": "PX 1,2", "SF": "SF 1,4", "PA": "PA 1,3,4", "PT": "PT 1",
    "RN": "RN", "SC": "SC 3,-7", "IC": "IC 3", "DC": "DC 3", "CP": "CP 3", "NW": "NW", "DL": "DL 1,10",
    "GF": "GF 1", "ID": "ID", "IN": "IN", "OB": "OB +3", "OD": "OD &00FF", "OT": "OT 5", "CR": "CR 3", "DR": "DR",
    "TR": "TR", "WR": "WR", "EA": "EA +2,1", "DA": "DA 2",
}
P4 = "PD 4,+0.0,+0.0,+10.0,+0.0,+0.0"
#: Commands that work only in a program run by RN, with a program that uses each once.
PROGRAM_ONLY = {
    "ED": {1: "ED", 2: "XX"}, "GT": {1: "GT 3", 2: "XX", 3: "NT"}, "GS": {1: "GS 3", 2: "ED", 3: "RT"},
    "RT": {1: "GS 3", 2: "ED", 3: "RT"}, "RC": {1: "RC 2", 2: "IC 1", 3: "NX"}, "NX": {1: "RC 2", 2: "NX"},
    "EQ": {1: "EQ 0,3", 2: "XX", 3: "NT"}, "NE": {1: "NE 1,3", 2: "XX", 3: "NT"},
    "LG": {1: "LG -1,3", 2: "XX", 3: "NT"}, "SM": {1: "SM 1,3", 2: "XX", 3: "NT"},
    "TB": {1: "TB -4,3", 2: "XX", 3: "NT"},
}


def run(unit: DriveUnit, *lines: str) -> list[str | None]:
    return [unit.execute(line) for line in lines]


@pytest.fixture
def unit() -> DriveUnit:
    return DriveUnit(backend=RecordingBackend())


@pytest.fixture
def homed(unit: DriveUnit) -> DriveUnit:
    assert unit.execute("NT") is None
    unit.backend.calls.clear()
    return unit


# -- the command table ------------------------------------------------------------------
def test_every_command_of_the_protocol_table_has_a_handler():
    assert set(DriveUnit.DISPATCH) == set(COMMANDS)
    assert set(EXAMPLES) | set(PROGRAM_ONLY) == set(COMMANDS)
    assert not set(NOT_EMULATED) - set(COMMANDS)


@pytest.mark.parametrize("mnemonic", sorted(EXAMPLES))
def test_every_command_executes_without_an_error(homed, mnemonic):
    run(homed, P1, P2, P3, P4, "MO 2", "1 NT")
    reply = homed.execute(EXAMPLES[mnemonic])
    assert (reply is not None) == COMMANDS[mnemonic].replies
    assert homed.error_status == 0, homed.last_error


@pytest.mark.parametrize("mnemonic", sorted(PROGRAM_ONLY))
def test_every_program_command_runs_in_a_program_and_is_refused_outside(homed, mnemonic):
    homed.load_program(PROGRAM_ONLY[mnemonic])
    assert homed.execute("RN") is None
    assert homed.error_status == 0, homed.last_error
    line = next(v for v in PROGRAM_ONLY[mnemonic].values() if v.startswith(mnemonic))
    homed.execute(line)
    assert homed.error_status == 2 and "program" in homed.last_error


def test_a_command_without_a_handler_fails_at_class_creation(monkeypatch):
    monkeypatch.setitem(COMMANDS, "ZZ", CommandSpec("ZZ", description="a command nobody wrote"))
    with pytest.raises(TypeError, match="ZZ"):
        type("Unit", (DriveUnit,), {})


def test_a_handler_without_a_command_fails_too():
    with pytest.raises(TypeError, match="QQ"):
        build_dispatch(type("Unit", (DriveUnit,), {"_cmd_qq": lambda self: None}))


def test_a_not_emulated_command_is_accepted_without_effect_and_logged(monkeypatch, caplog):
    monkeypatch.setitem(COMMANDS, "ZZ", CommandSpec("ZZ", description="I/O the emulator has not"))
    monkeypatch.setitem(NOT_EMULATED, "ZZ", NotEmulated("no I/O board"))
    unit = type("Unit", (DriveUnit,), {})()
    with caplog.at_level(logging.WARNING, logger="sim_twin.unit"):
        assert unit.execute("ZZ") is None
    assert unit.error_status == 0 and unit.last_error is None
    assert "ZZ" in caplog.text and "no I/O board" in caplog.text


def test_a_not_emulated_readout_must_say_what_it_answers():
    commands = dict(COMMANDS, ZR=CommandSpec("ZR", reply="text"))
    with pytest.raises(TypeError, match="ZR"):
        build_dispatch(DriveUnit, commands, {**NOT_EMULATED, "ZR": NotEmulated("unknown counter")})
    table = build_dispatch(DriveUnit, commands, {**NOT_EMULATED, "ZR": NotEmulated("unknown counter", reply="0")})
    assert table["ZR"](DriveUnit()) == "0"


# -- replies ----------------------------------------------------------------------------
def test_readouts_return_the_reply_text_without_line_end(unit):
    assert unit.execute("WH") == NEST_WH == format_pose(RV_M2.forward(RV_M2.nest_joints_deg))
    assert unit.execute(b"ER") == "0"
    assert unit.execute("PR 7") == ZEROS  # empty slot reads zero [guess]
    assert unit.execute("LR 5") == ""
    assert unit.lines_received == 4


def test_motion_and_setup_commands_return_none(homed):
    assert run(homed, P1, "MJ +5.0,+0,+0,+0,+0", "GC", "SP 7", "TL +100.0", "HE 2", "RS") == [None] * 7
    assert homed.error_status == 0


def test_power_on_state(unit):
    assert unit.speed_level == POWER_ON_SPEED_LEVEL == ControllerSettings().initial_speed_level
    assert unit.joints == NEST and not unit.homed and unit.gripper_open and unit.high_accel
    assert unit.positions == {} and unit.program == {} and unit.grip_force is None


# -- motions ----------------------------------------------------------------------------
def test_mj_is_relative_reaches_the_backend_and_takes_its_time(homed):
    t0 = homed.clock.now()
    homed.execute("MJ +20.0,+0.0,-10.0,+10.0,+0.0")
    target = (20.0, 90.0, -100.0, -80.0, 0.0)
    duration = RV_M2.move_duration((20, 0, 10, 10, 0), POWER_ON_SPEED_LEVEL)
    assert homed.joints == target
    assert homed.backend.calls == [("move", NEST, target, pytest.approx(duration))]
    assert homed.clock.now() == pytest.approx(t0 + duration) == pytest.approx(homed.busy_until)
    assert parse_pose(homed.execute("WH")) == pytest.approx(RV_M2.forward(target), abs=0.05)


def test_motions_let_time_pass_through_the_elapse_callable():
    passed: list[tuple[float, float]] = []
    clock = SimulatedClock(5.0)
    unit = DriveUnit(clock=clock, elapse=lambda t0, seconds: passed.append((t0, seconds)))
    run(unit, "NT", "SP 2", "MJ +30.0,+0,+0,+0,+0", "GO")
    assert clock.now() == 5.0  # the unit never moves the clock itself
    mj = RV_M2.move_duration((30, 0, 0, 0, 0), 2)
    nt = nest_search_seconds(RV_M2, RV_M2.nest_joints_deg)  # NT searches its switches even from the nest
    assert passed == [(5.0, pytest.approx(nt)), (5.0, pytest.approx(mj)), (5.0, RV_M2.gripper_seconds)]
    assert unit.busy_until == pytest.approx(5.0 + max(nt, mj, RV_M2.gripper_seconds))


def test_mp_dw_and_tl(homed):
    homed.execute("MP +100.0,+350.0,+250.0,-90.0,+10.0")
    assert homed.joints == pytest.approx(RV_M2.inverse(100.0, 350.0, 250.0, -90.0, 10.0), abs=1e-5)
    homed.execute("DW +10.0,-20.0,+30.0")
    assert parse_pose(homed.execute("WH")) == pytest.approx((110.0, 330.0, 280.0, -90.0, 10.0), abs=0.15)
    before = homed.joints
    homed.execute("TL +150.0")
    assert homed.joints == before and homed.tool_length_mm == 150.0
    assert parse_pose(homed.execute("WH"))[2] == pytest.approx(RV_M2.with_tool_length(150.0).forward(before)[2])


def test_ms_goes_through_its_intermediate_points_on_the_straight_line(homed):
    run(homed, P1)
    homed.execute("MS 1,4")
    moves = [c for c in homed.backend.calls if c[0] == "move"]
    assert len(moves) % 5 == 0 and len(moves) > 5  # waypoints a few mm apart, the 4 points among them
    start, end = RV_M2.forward(NEST), (250.0, 300.0, 300.0, -90.0, 0.0)
    per = len(moves) // 5
    for i, (_, _, target, duration) in enumerate(moves, start=1):
        expected = [a + (b - a) * i / len(moves) for a, b in zip(start, end)]
        assert RV_M2.forward(target) == pytest.approx(expected, abs=0.01) and duration > 0
        if i % per == 0:  # one of MS's own intermediate points
            assert RV_M2.forward(target) == pytest.approx([a + (b - a) * (i // per) / 5 for a, b in zip(start, end)],
                                                          abs=0.01)
    assert homed.error_status == 0


def test_mc_goes_through_the_stored_positions_in_order_either_way(homed):
    run(homed, P1, P2, P3)
    homed.execute("MC 3,1")
    targets = [RV_M2.forward(c[2])[:3] for c in homed.backend.calls if c[0] == "move"]
    assert targets == [pytest.approx(p, abs=0.01) for p in ((150, 380, 300), (200, 350, 320), (250, 300, 300))]


def test_mo_with_hand_sets_the_hand_before_the_move_by_default(homed):
    run(homed, P1, "MO 1,C")
    assert [c[0] for c in homed.backend.calls] == ["gripper", "move"] and not homed.gripper_open
    after = DriveUnit(backend=RecordingBackend(), settings=ControllerSettings(hand_before_move=False))
    run(after, "NT", P1, "MO 1,C")
    assert [c[0] for c in after.backend.calls] == ["home", "move", "gripper"]


def test_og_drives_to_the_origin_posture(homed):
    run(homed, "MJ +30.0,+0,+0,+0,+0", "OG")
    assert homed.joints == NEST
    origin = (10.0, 80.0, -80.0, -90.0, 5.0)
    unit = DriveUnit(settings=ControllerSettings(origin_joints=origin))
    run(unit, "NT", "OG")
    assert unit.joints == origin and unit.error_status == 0


HO_POSTURE = (NEST[0] + 30.0,) + tuple(NEST[1:])  # the nest turned 30 deg at the waist


@pytest.mark.parametrize("target, expected", [("ho", HO_POSTURE), ("zeros", (0.0,) * 5), ("nest", NEST)])
def test_og_goes_where_og_target_says(target, expected):
    unit = DriveUnit(settings=ControllerSettings(og_target=target))
    run(unit, "NT", "MJ +30.0,+0,+0,+0,+0", "HO", "MJ -10.0,+0,+0,-20.0,+0", "OG")
    assert unit.error_status == 0, unit.last_error
    assert unit.joints == quantize(expected)
    assert unit.execute("WH") == format_pose(unit.model.forward(quantize(expected)))


def test_og_target_defaults_to_the_ho_posture_and_refuses_unknown_values():
    assert ControllerSettings().og_target == "ho"  # the manual as cited [single; disputed]
    with pytest.raises(ValueError, match="og_target must be one of ho|zeros|nest"):
        ControllerSettings(og_target="home")


def test_gripper_and_grip_force(homed):
    run(homed, "GC", "GP 10,4,30")
    assert homed.backend.calls == [("gripper", False, RV_M2.gripper_seconds), ("grip_force", 10, 4, 30)]
    assert not homed.gripper_open and homed.grip_force == (10, 4, 30)


# -- error mode II ----------------------------------------------------------------------
@pytest.mark.parametrize(
    "line, reason",
    [("XX", "unknown"), ("MJ +0,+20.0,+0,+0,+0", "shoulder"), ("MJ +160.0,+0,+0,+0,+0", "waist"),
     ("MP +0.0,+1000.0,+0.0,-90.0,+0.0", ""), ("DW +0,+0,-600", ""), ("MO 5", "position 5"),
     ("MC 1,3", "position"), ("SP 10", "outside"), ("MJ 1,2,3", "fields"), ("PR 0", "outside")],
)
def test_a_bad_command_moves_nothing_and_latches_error_mode_ii(homed, line, reason):
    run(homed, P1)
    t0 = homed.clock.now()
    assert homed.execute(line) is None
    assert homed.joints == NEST and homed.backend.calls == [] and homed.clock.now() == t0
    assert homed.error_status == 2 and homed.execute("ER") == "2"
    assert reason.lower() in homed.last_error.lower()


def test_an_overflowing_line_is_rejected_whatever_it_says(unit):
    assert unit.execute("WH", overflow=True) is None
    assert unit.error_status == 2 and str(RV_M2.serial.max_line_length) in unit.last_error


def test_error_mode_ii_ignores_commands_until_rs(homed):
    homed.execute("XX")
    assert run(homed, "MJ +10.0,+0,+0,+0,+0", "GC", "SP 9") == [None] * 3
    assert homed.joints == NEST and homed.gripper_open and homed.speed_level == POWER_ON_SPEED_LEVEL
    assert run(homed, "WH", "PR 1") == [NEST_WH, ZEROS]  # read-outs still work
    assert homed.execute("RS") is None and homed.error_status == 0 and homed.last_error is None
    homed.execute("MJ +10.0,+0,+0,+0,+0")
    assert homed.joints[0] == 10.0


def test_latching_policy_is_a_setting():
    unit = DriveUnit(settings=ControllerSettings(ignore_while_latched=False))
    run(unit, "NT", "XX", "MJ +10.0,+0,+0,+0,+0")
    assert unit.joints[0] == 10.0 and unit.error_status == 2


def test_motion_before_nt_is_refused(unit):
    assert unit.execute("MJ +10.0,+0,+0,+0,+0") is None
    assert unit.error_status == 2 and "NT" in unit.last_error and unit.joints == NEST


# -- error mode I -----------------------------------------------------------------------
def test_error_mode_i_is_not_cleared_by_rs_and_stops_motions():
    unit = DriveUnit(error_mode_1=True)
    assert run(unit, "ER", "RS", "ER") == ["1", None, "1"]
    run(unit, "NT", "MJ +10.0,+0,+0,+0,+0")
    assert not unit.homed and unit.joints == NEST
    assert unit.execute("WH") == NEST_WH
    unit.clear_error_mode_1()
    assert unit.execute("ER") == "0"
    unit.inject_error_mode_1()
    assert unit.error_status == 1


def test_a_backend_failure_is_error_mode_i():
    class Broken(KinematicBackend):
        def move(self, start, target, duration):
            raise RuntimeError("motor driver fault")

    unit = DriveUnit(backend=Broken(RV_M2))
    run(unit, "NT", "MJ +10.0,+0,+0,+0,+0")
    assert unit.execute("ER") == "1"


# -- position and program memory --------------------------------------------------------
def test_pd_pr_he_pc(homed):
    run(homed, "PD 1,+250.0,+300.0,+300.0,-90.0,+5.0", "MJ +20.0,+0,+0,+0,+0", "HE 629", "PD 3,+1,+2,+3,+4,+5")
    assert homed.execute("PR 1") == "+250.0,+300.0,+300.0,-90.0,+5.0"
    assert homed.execute("PR 629") == homed.execute("WH")
    homed.execute("PC 1")
    assert homed.execute("PR 1") == ZEROS and set(homed.positions) == {3, 629}
    homed.execute("PC 629,3")
    assert homed.positions == {} and homed.error_status == 0


def test_pr_of_an_empty_slot_is_an_error_if_set_so():
    unit = DriveUnit(settings=ControllerSettings(empty_position_reads_zero=False))
    assert unit.execute("PR 5") is None and unit.error_status == 2


def test_numbered_lines_are_stored_and_read_by_lr(unit):
    assert unit.execute("10 DJ 1,+5.0  ") is None
    assert unit.execute("LR 10") == "DJ 1,+5.0"
    assert unit.joints == NEST and unit.error_status == 0  # stored, not executed
    assert unit.execute("12 XX") is None and unit.error_status == 2 and "program line 12" in unit.last_error
    unit.execute("RS")
    unit.execute("3000 NT")
    assert unit.error_status == 2 and "3000" in unit.last_error
    unit.load_program({20: "GO"})
    assert unit.program == {10: "DJ 1,+5.0", 20: "GO"}


@pytest.mark.parametrize("mnemonic", ["MJ", "MP", "PD", "DL"])
def test_a_direct_only_command_is_refused_as_a_program_line_and_nothing_is_stored(homed, mnemonic):
    assert homed.execute(f"10 {EXAMPLES[mnemonic]}") is None
    assert homed.error_status == 2  # error mode II, nothing on the line [guess]
    assert "program line 10" in homed.last_error and f"{mnemonic} is direct-execution only" in homed.last_error
    assert homed.program == {} and homed.execute("LR 10") == ""
    assert homed.joints == NEST and homed.positions == {}  # not executed either
    homed.execute("RS")
    homed.execute(EXAMPLES[mnemonic])  # sent directly it works
    assert homed.error_status == 0, homed.last_error


def test_a_direct_only_line_put_in_by_load_program_is_refused_under_rn(homed):
    homed.load_program({1: "MJ +5.0,+0.0,+0.0,+0.0,+0.0", 2: "GO"})
    homed.execute("GC")
    assert homed.execute("RN") is None
    assert homed.error_status == 2 and "MJ is direct-execution only" in homed.last_error
    assert homed.joints == NEST and not homed.gripper_open  # the run stopped at line 1


def test_which_commands_are_direct_only_is_a_setting():
    unit = DriveUnit(settings=ControllerSettings(direct_only=frozenset()))
    assert unit.execute("10 MJ +5.0,+0.0,+0.0,+0.0,+0.0") is None and unit.error_status == 0
    assert unit.program == {10: "MJ +5.0,+0.0,+0.0,+0.0,+0.0"}
    with pytest.raises(ValueError, match="direct_only names unknown commands: ZZ"):
        ControllerSettings(direct_only=frozenset({"ZZ"}))


def test_program_entry_is_a_setting():
    unit = DriveUnit(settings=ControllerSettings(program_entry=False))
    assert unit.execute("10 NT") is None and unit.error_status == 2 and unit.program == {}


def test_a_reply_the_line_cannot_carry_is_a_unit_fault(unit):
    unit.load_program({1: "GO \u00e9"})
    assert unit.execute("LR 1") is None and unit.error_status == 1


def test_the_rv_m1_unit_has_its_own_kinematics():
    unit = DriveUnit("RV-M1")
    assert parse_pose(unit.execute("WH")) == pytest.approx(RV_M1.forward(RV_M1.nest_joints_deg), abs=0.05)


# -- straight lines ------------------------------------------------------------------------------
def test_ds_is_a_straight_line_of_waypoints_and_takes_a_straight_line_time(homed):
    from movemaster.arm import straight_line_seconds

    t0 = homed.clock.now()
    homed.execute("DS +40.0,+30.0,-50.0")
    moves = [c for c in homed.backend.calls if c[0] == "move"]
    assert len(moves) >= 10
    a = RV_M2.forward(NEST)
    d = (40.0, 30.0, -50.0)
    length = sum(v * v for v in d) ** 0.5
    for _, start, target, _ in moves:
        x, y, z, p, r = RV_M2.forward(target)
        v = (x - a[0], y - a[1], z - a[2])
        along = sum(vi * di for vi, di in zip(v, d)) / length
        off = max(0.0, sum(vi * vi for vi in v) - along * along) ** 0.5
        assert off < 0.01 and p == pytest.approx(-90.0, abs=1e-4)
    path = [NEST] + [c[2] for c in moves]
    duration = straight_line_seconds(RV_M2, path, POWER_ON_SPEED_LEVEL)
    assert homed.clock.now() - t0 == pytest.approx(duration)
    assert sum(c[3] for c in moves) == pytest.approx(duration)
    assert parse_pose(homed.execute("WH"))[:3] == pytest.approx((a[0] + 40, a[1] + 30, a[2] - 50), abs=0.05)


def test_dw_is_one_joint_move_and_a_line_out_of_range_is_refused_whole(homed):
    homed.execute("DW +0.0,+0.0,-20.0")
    assert len([c for c in homed.backend.calls if c[0] == "move"]) == 1
    homed.backend.calls.clear()
    before = homed.joints
    homed.execute("DS +0.0,+900.0,+0.0")
    assert homed.error_status == 2 and homed.joints == before and homed.backend.calls == []


# -- what error mode II lets through is a setting -------------------------------------------------
def test_accepted_while_latched_is_a_setting_and_drops_are_logged(caplog):
    unit = DriveUnit(settings=ControllerSettings(accepted_while_latched=frozenset({"RS", "ER"})))
    run(unit, "NT", "XX")
    with caplog.at_level(logging.WARNING, logger="sim_twin.unit"):
        assert unit.execute("WH") is None and unit.execute("ER") == "2"
    assert unit.lines_dropped == 1 and "dropped" in caplog.text and "RS" in caplog.text
    with pytest.raises(ValueError, match="ZZ"):
        ControllerSettings(accepted_while_latched=frozenset({"ZZ"}))


def test_a_new_client_clears_the_latch_but_not_error_mode_i(unit):
    unit.execute("XX")
    unit.client_opened(reset_latch=False)
    assert unit.error_status == 2
    unit.client_opened()
    assert unit.error_status == 0
    unit.inject_error_mode_1()
    unit.client_opened()
    assert unit.error_status == 1


# -- stored programs ------------------------------------------------------------------------------
def test_rn_runs_subroutines_loops_and_counters_through_the_same_handlers(homed):
    homed.load_program({10: "SC 1", 20: "RC 3", 30: "GS 100", 40: "NX", 50: "CP 1", 60: "EQ 3,80",
                        70: "XX", 80: "WH", 90: "ED", 100: "IC 1", 110: "DJ 1,+5.0", 120: "RT"})
    reply = homed.execute("RN")
    assert homed.error_status == 0, homed.last_error
    assert homed.execute("CR 1") == "3" and homed.execute("DR") == "3"
    assert homed.joints[0] == pytest.approx(15.0)
    assert reply == homed.execute("WH")  # a read-out in a program replies to the host


def test_an_error_stops_the_program_and_an_endless_loop_is_bounded(homed, caplog):
    homed.load_program({1: "DJ 1,+1.0", 2: "DJ 9,+1.0", 3: "DJ 1,+1.0"})
    homed.execute("RN")
    assert homed.error_status == 2 and homed.joints[0] == pytest.approx(1.0)
    homed.execute("RS")
    homed.execute("NW")
    assert homed.program == {} and homed.positions == {}
    unit = DriveUnit(settings=ControllerSettings(program_step_limit=50))
    unit.load_program({1: "IC 2", 2: "GT 1"})
    with caplog.at_level(logging.WARNING, logger="sim_twin"):
        unit.execute("RN")
    assert "program_step_limit" in caplog.text and unit.execute("CR 2") == "25"


def test_positions_origin_timer_and_io(homed):
    run(homed, P1, P2, P4, "MA 1,4")
    assert parse_pose(homed.execute("WH"))[2] == pytest.approx(310.0, abs=0.05)
    homed.execute("MT 1,+20.0")  # gripper pointing down: 20 mm lower
    assert parse_pose(homed.execute("WH"))[2] == pytest.approx(280.0, abs=0.05)
    run(homed, "IP")
    assert homed.current_position == 2
    run(homed, "DP", "HO", "MJ +10.0,+0,+0,+0,+0", "OG")
    assert homed.current_position == 1 and homed.joints == pytest.approx(homed.origin_joints)
    t0 = homed.clock.now()
    homed.execute("TI 15")
    assert homed.clock.now() - t0 == pytest.approx(1.5)
    run(homed, "PL 5,1", "PX 5,2", "SF 5,4")
    assert homed.positions[2] == homed.positions[1] and homed.positions[5][2] == pytest.approx(330.0)
    homed.inputs = 0b1010
    run(homed, "ID", "OB +4", "OB +1", "OB -4")
    assert homed.execute("DR") == "10" and homed.outputs == 0b10
    assert homed.error_status == 0, homed.last_error


def test_commands_the_twin_cannot_emulate_answer_as_the_unit_would(homed, caplog):
    with caplog.at_level(logging.WARNING, logger="sim_twin.unit"):
        assert run(homed, "PA 1,3,4", "PT 1", "TR") == [None] * 3
    assert homed.error_status == 0 and "cannot be emulated" in caplog.text and "pallet" in caplog.text
