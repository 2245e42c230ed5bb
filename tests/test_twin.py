"""The PyBullet twin: kinematics agree with the model, physical moves, grasp and lift,
random placements, scene events and the scene file."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from movemaster.model import RV_M1, RV_M2, RobotModel

pytest.importorskip("pybullet")

from sim_twin.twin import Event, Twin, TwinArm, events_due, events_through, load_scene  # noqa: E402
from sim_twin.twin.observer import geometric_observation  # noqa: E402
from sim_twin.twin.placement import grasp_height_mm, hover_height_mm, place_object_random, placement_problem, vertical_ik  # noqa: E402
from sim_twin.twin.scene import scene_from_mapping  # noqa: E402
from sim_twin.twin.truth import ground_truth  # noqa: E402

FK_TOLERANCE_MM = 0.1


def _random_joints(model: RobotModel, rng: np.random.Generator) -> list[float]:
    return [rng.uniform(lo + 1.0, hi - 1.0) for lo, hi in model.joint_limits_deg]


def _model_frames(model: RobotModel, joints: list[float]) -> dict[str, np.ndarray]:
    """Joint-axis points of the model's kinematic chain, computed from its conventions."""
    w, s, e, p, _ = (math.radians(j) for j in joints)
    a1, a2, a3 = s, s + e, s + e + p
    radial = np.array([math.sin(w), math.cos(w), 0.0])
    up = np.array([0.0, 0.0, 1.0])

    def along(angle: float, length: float) -> np.ndarray:
        return length * (math.cos(angle) * radial + math.sin(angle) * up)

    shoulder = model.shoulder_offset_mm * radial + model.base_to_shoulder_mm * up
    elbow = shoulder + along(a1, model.upper_arm_mm)
    wrist = elbow + along(a2, model.forearm_mm)
    flange = wrist + along(a3, model.wrist_to_flange_mm)
    return {"shoulder": shoulder, "elbow": elbow, "pitch": wrist, "roll": flange,
            "tool": np.array(model.forward(joints)[:3]), "axis": along(a3, 1.0)}


@pytest.mark.parametrize("model", [RV_M2, RV_M1], ids=lambda m: m.name)
def test_forward_kinematics_match_the_twin_links(model: RobotModel) -> None:
    rng = np.random.default_rng(11)
    with Twin(model, seed=1) as twin:
        for _ in range(60):
            joints = _random_joints(model, rng)
            twin.set_joints(joints)
            want = _model_frames(model, joints)
            # A link's frame sits on the joint that moves it (joint name = child link).
            for joint, key in (("shoulder", "shoulder"), ("elbow", "elbow"), ("pitch", "pitch"), ("roll", "roll"), ("tool", "tool")):
                pos, rot = twin.link_pose(joint)
                assert np.linalg.norm(pos - want[key]) < FK_TOLERANCE_MM, (joint, joints)
            assert np.linalg.norm(twin.gripper_position_mm() - want["tool"]) < FK_TOLERANCE_MM
            _, rot = twin.link_pose("tool")
            assert np.allclose(rot[:, 1], want["axis"], atol=1e-6)  # gripper axis: the hand's +Y
            # Roll turns the fingers about the gripper axis: at roll r the finger direction
            # (hand +Z) is the roll-0 direction turned by r (right-handed about the axis).
            base = twin.link_pose("pitch")[1][:, 2]
            c, s = math.cos(math.radians(joints[4])), math.sin(math.radians(joints[4]))
            axis = want["axis"]
            turned = c * base + s * np.cross(axis, base) + (1 - c) * axis * (axis @ base)
            assert np.allclose(rot[:, 2], turned, atol=1e-6)


def test_physical_move_follows_the_trapezoid_and_ends_on_target() -> None:
    with Twin(seed=2) as twin:
        start = vertical_ik(twin.model, 0.0, 380.0, 150.0)
        target = vertical_ik(twin.model, 120.0, 360.0, 60.0)
        assert start is not None and target is not None
        twin.set_joints(start)
        duration = twin.model.move_duration([b - a for a, b in zip(start, target)], 4)
        samples: list[tuple[float, tuple[float, ...]]] = []
        twin.move(start, target, duration, pace=lambda t: samples.append((t, twin.physical_joints())))
        assert samples[-1][0] == pytest.approx(duration)
        # Halfway in time the symmetric profile is halfway in angle: a real, timed motion.
        t_mid, q_mid = min(samples, key=lambda s: abs(s[0] - duration / 2))
        frac = (q_mid[0] - start[0]) / (target[0] - start[0])
        assert 0.4 < frac < 0.6, frac
        assert twin.sim_time == pytest.approx(duration + twin.scene.physics.settle_s, abs=2 * twin.dt)
        got = twin.gripper_position_mm()
        assert np.linalg.norm(got - twin.model.tool_point(target)) < FK_TOLERANCE_MM
        assert twin.commanded_joints == tuple(target)


def test_grasp_and_lift_over_random_placements() -> None:
    with Twin(seed=3) as twin:
        lifted = 0
        for _ in range(6):
            x, y = place_object_random(twin)
            hover = vertical_ik(twin.model, x, y, hover_height_mm(twin.scene))
            grasp = vertical_ik(twin.model, x, y, grasp_height_mm(twin.scene))
            assert hover is not None and grasp is not None
            twin.set_joints(hover)
            twin.gripper(True)
            d = twin.model.move_duration([b - a for a, b in zip(hover, grasp)], 5)
            twin.move(hover, grasp, d)
            assert not twin.object_held()
            twin.gripper(False)
            fingers = twin.finger_positions_mm()
            assert all(abs(f - twin.scene.object.radius_mm) < 3.0 for f in fingers), fingers  # closed on the object
            twin.move(grasp, hover, d)
            z = twin.object_position_mm()[2]
            rise = z - twin.scene.object.height_mm / 2
            if twin.object_held() and rise > 0.9 * twin.scene.grasp.hover_mm:
                lifted += 1
            twin.gripper(True)  # let go: it falls back to the table
            twin.settle(0.5)
            assert twin.object_position_mm()[2] < twin.scene.object.height_mm / 2 + 2.0
        assert lifted == 6


def test_random_placements_are_reachable_and_visible() -> None:
    with Twin(seed=4) as twin:
        reg = twin.scene.object.region
        for _ in range(25):
            waist = twin.physical_joints()[0]
            x, y = place_object_random(twin)
            r, az = math.hypot(x, y), math.degrees(math.atan2(x, y))
            assert reg.r_min_mm - 1e-6 <= r <= reg.r_max_mm + 1e-6
            assert abs(az - waist) <= reg.half_angle_deg + 1e-6
            for z in (grasp_height_mm(twin.scene), hover_height_mm(twin.scene)):
                joints = vertical_ik(twin.model, x, y, z)
                assert joints is not None and twin.model.within_limits(joints)
                assert np.allclose(twin.model.tool_point(joints), (x, y, z), atol=1e-6)
            truth = ground_truth(twin)
            assert truth.object.valid, truth.object.reasons
            for ci in range(2):
                u, v = truth.object.uv[ci]
                assert reg.margin_px <= u <= 511 - reg.margin_px and reg.margin_px <= v <= 511 - reg.margin_px
            # Seen, unoccluded, with the gripper hovering above it (the waist turned to it).
            twin.set_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))
            truth = ground_truth(twin)
            assert truth.object.valid and truth.gripper.valid, (truth.object.reasons, truth.gripper.reasons)


def test_placement_refuses_unreachable_or_unseen_spots() -> None:
    with Twin(seed=5) as twin:
        assert placement_problem(twin, 0.0, 150.0) == "out of reach"  # inside the elbow limit
        assert placement_problem(twin, 0.0, 900.0) == "out of reach"
        assert placement_problem(twin, -420.0, 150.0).startswith("not seen")  # reachable, behind camera 1's view
        assert placement_problem(twin, 0.0, 380.0) == ""


def test_placement_refuses_an_object_the_image_border_cuts() -> None:
    """On a wide-angle held-out rig a tall object's centre can lie well inside an image
    while its lower end is cut by the border: refused, with the reason."""
    from pathlib import Path

    scene = Path(__file__).resolve().parents[1] / "sim_twin" / "scenes" / "heldout-wide.toml"
    with Twin(scene=scene, seed=3) as twin:
        reg = twin.scene.object.region
        rng = np.random.default_rng(1)
        cut = None
        for _ in range(400):
            r, a = rng.uniform(reg.r_min_mm, reg.r_max_mm), math.radians(rng.uniform(-reg.half_angle_deg, reg.half_angle_deg))
            why = placement_problem(twin, r * math.sin(a), r * math.cos(a))
            if why.startswith("not wholly seen"):
                cut = (r * math.sin(a), r * math.cos(a), why)
                break
        assert cut is not None, "no cut placement found"
        x, y, why = cut
        assert "camera" in why and "outside the image" in why
        twin.place_object(x, y)
        truth = ground_truth(twin)  # its centre is inside both images, margin and all
        assert truth.object.valid, truth.object.reasons


def test_placements_are_seeded() -> None:
    with Twin(seed=7) as a, Twin(seed=7) as b, Twin(seed=8) as c:
        pa = [place_object_random(a) for _ in range(3)]
        pb = [place_object_random(b) for _ in range(3)]
        pc = [place_object_random(c) for _ in range(3)]
        assert pa == pb and pa != pc


def test_twins_share_no_state() -> None:
    with Twin(seed=1) as a, Twin(seed=1) as b:
        assert a.client._client != b.client._client
        before = b.gripper_position_mm()
        a.set_joints(vertical_ik(a.model, 100.0, 350.0, 80.0))
        a.apply_event("camera1.yaw+5")
        assert np.allclose(b.gripper_position_mm(), before)
        assert b.scene.cameras[0].yaw_deg == pytest.approx(a.scene.cameras[0].yaw_deg - 5.0)


def test_mechanical_offset_changes_what_cameras_see_not_wh() -> None:
    with Twin(seed=6) as twin:
        arm = TwinArm(twin)
        arm.connect()
        arm.home()
        x, y, _ = twin.object_position_mm()
        arm.move_to_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))
        wh, seen, truth = arm.where(), geometric_observation(twin), ground_truth(twin)
        twin.apply_event(Event.parse("joint.shoulder+2"))
        assert arm.where() == wh  # the controller's count and kinematics are unchanged
        after = ground_truth(twin)
        assert after.physical_joints[1] == pytest.approx(truth.physical_joints[1] + 2.0, abs=1e-3)
        assert after.commanded_joints == truth.commanded_joints
        assert np.linalg.norm(np.subtract(after.gripper_mm, truth.gripper_mm)) > 5.0
        moved = np.subtract(geometric_observation(twin).gripper.point(), seen.gripper.point())
        assert np.abs(moved).max() > 3.0  # the cameras see the gripper elsewhere
        # Further moves keep the offset: physical = commanded + offset.
        arm.move_joints((2.0, 0.0, 0.0, 0.0, 0.0))
        phys = twin.physical_joints()
        assert phys[1] - arm.joints[1] == pytest.approx(2.0, abs=0.01)


def test_camera_events_change_the_image_not_wh() -> None:
    with Twin(seed=6) as twin:
        arm = TwinArm(twin)
        arm.connect()
        arm.home()
        x, y, _ = twin.object_position_mm()
        arm.move_to_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))
        wh = arm.where()
        before = ground_truth(twin)
        twin.apply_event("camera1.yaw+5")
        mid = ground_truth(twin)
        assert arm.where() == wh
        # Turning camera 1 toward +X moves the scene to the left in its image; camera 2 is unchanged.
        du = mid.object.uv[0][0] - before.object.uv[0][0]
        assert du < -30.0
        assert mid.object.uv[1] == pytest.approx(before.object.uv[1])
        twin.apply_event("camera2.focal*1.1")
        after = ground_truth(twin)
        c = np.array(twin.scene.cameras[1].principal_point)
        r_before = np.linalg.norm(np.subtract(mid.object.uv[1], c))
        r_after = np.linalg.norm(np.subtract(after.object.uv[1], c))
        assert r_after == pytest.approx(1.1 * r_before, rel=0.02)  # zoom about the principal point
        twin.apply_event("camera2.x+30")
        assert ground_truth(twin).object.uv[1] != after.object.uv[1]
        assert arm.where() == wh


def test_event_parsing_and_scheduling() -> None:
    ev = Event.parse("camera1.yaw+5@100")
    assert (ev.target, ev.field, ev.op, ev.value, ev.trial) == ("camera1", "yaw", "+", 5.0, 100)
    assert str(ev) == "camera1.yaw+5@100"
    assert Event.parse("joint.elbow=-1.5").apply_to(3.0) == -1.5
    assert Event.parse("camera2.focal*1.1").apply_to(500.0) == pytest.approx(550.0)
    assert Event.parse("camera2.x-20").apply_to(0.0) == -20.0
    assert Event.parse("object.random@7").trial == 7
    for bad in ("camera1.yaw", "camera1.colour+1", "joint.knee+1", "nonsense", "object.move+1"):
        with pytest.raises(ValueError):
            Event.parse(bad)
    events = [Event.parse(s) for s in ("camera1.yaw+5@3", "joint.waist+1@3", "camera2.z-5@4")]
    assert [str(e) for e in events_due(events, 3)] == ["camera1.yaw+5@3", "joint.waist+1@3"]
    with Twin(seed=1) as twin:
        yaw = twin.scene.cameras[0].yaw_deg
        applied = twin.apply_events_for_trial(3, events)
        assert len(applied) == 2
        assert twin.scene.cameras[0].yaw_deg == pytest.approx(yaw + 5.0)
        assert twin.joint_offsets[0] == pytest.approx(1.0)
        with pytest.raises(ValueError):
            twin.apply_event("camera3.yaw+1")


def test_a_drift_changes_a_little_before_every_trial_from_its_start():
    drift = Event.parse("camera1.yaw+0.05/trial@3")
    assert (drift.per_trial, drift.trial, str(drift)) == (True, 3, "camera1.yaw+0.05/trial@3")
    assert Event.parse("camera1.focal*1.001/trial").trial == 1  # no @: from the first trial
    for bad in ("camera1.yaw=1/trial@3", "object.random/trial@3"):
        with pytest.raises(ValueError, match="drift"):
            Event.parse(bad)
    events = [drift, Event.parse("camera2.x+20@4")]
    assert [events_due(events, i) for i in (1, 2)] == [[], []]
    assert [str(e) for e in events_due(events, 4)] == [str(drift), "camera2.x+20@4"]
    assert events_due(events, 9) == [drift]
    # A resumed campaign replays every application: the drift once per trial started.
    assert events_through(events, 5) == [drift, drift, events[1], drift]
    with Twin(seed=1) as twin:
        yaw = twin.scene.cameras[0].yaw_deg
        for i in range(1, 11):
            twin.apply_events_for_trial(i, events)
        assert twin.scene.cameras[0].yaw_deg == pytest.approx(yaw + 0.05 * 8)  # trials 3..10


def test_object_random_event_moves_the_object() -> None:
    with Twin(seed=9) as twin:
        before = twin.object_position_mm()
        twin.apply_event("object.random")
        assert np.linalg.norm(twin.object_position_mm() - before) > 1.0


def test_default_scene_file_and_validation(tmp_path) -> None:  # type: ignore[no-untyped-def]
    scene = load_scene()
    assert [c.name for c in scene.cameras] == ["camera1", "camera2"]
    c1, c2 = scene.cameras
    assert (c1.width, c1.height) == (512, 512) and c1.roll_deg == 0.0
    assert c1.position_mm[0] < 0 < c2.position_mm[0]  # front-left, front-right
    assert scene.object.radius_mm == 15.0 and scene.object.height_mm == 40.0
    assert scene.marker.radius_mm == 8.0
    data = {"cameras": [{"position_mm": [0, 0, 500], "yaw_deg": 0, "pitch_deg": -60}] * 2,
            "events": ["camera1.yaw+5@10"], "physics": {"rate_hz": 480.0}}
    s = scene_from_mapping(data)
    assert s.physics.rate_hz == 480.0 and s.events[0].trial == 10
    for bad in (
        {**data, "tabel": {}},
        {**data, "object": {"radius": 3}},
        {"cameras": data["cameras"][:1]},
        {"cameras": [{"position_mm": [0, 0], "yaw_deg": 0, "pitch_deg": 0}] * 2},
        {"cameras": [{"position_mm": [0, 0, 1], "yaw_deg": 0, "pitch_deg": 0, "distortion": [0.1]}] * 2},
    ):
        with pytest.raises(ValueError):
            scene_from_mapping(bad)
    path = tmp_path / "broken.toml"
    path.write_text("[[cameras]\n", encoding="utf-8")
    with pytest.raises(ValueError, match="broken.toml"):
        load_scene(path)


def test_user_model_gives_its_own_arm() -> None:
    longer = dataclasses.replace(RV_M2, name="long forearm", forearm_mm=260.0)
    joints = [10.0, 20.0, -60.0, -50.0, 30.0]
    with Twin(longer, seed=1) as twin:
        twin.set_joints(joints)
        assert np.linalg.norm(twin.gripper_position_mm() - longer.tool_point(joints)) < FK_TOLERANCE_MM
        assert np.linalg.norm(twin.gripper_position_mm() - RV_M2.tool_point(joints)) > 50.0


def test_a_settled_object_stays_where_the_first_look_sees_it() -> None:
    """``settle_object``: the contact's lift (~1 mm) happens at once, off the clock, so a
    look before any motion sees the object where the grasp will find it."""
    with Twin(seed=3) as twin:
        twin.place_object(20.0, 380.0)
        placed = np.array(twin.object_position_mm())
        t_clock = twin.clock.now()
        twin.settle_object()
        settled = np.array(twin.object_position_mm())
        assert twin.clock.now() == t_clock  # physics only
        assert np.allclose(settled[:2], placed[:2], atol=0.05) and 0.2 < settled[2] - placed[2] < 2.0
        twin.step(120)
        assert np.allclose(twin.object_position_mm(), settled, atol=0.02)  # at rest
        steps = twin.steps_stepped
        twin.settle_object()  # settled already: nothing more to step
        assert twin.steps_stepped == steps
