"""The twin's fast path (kinematic motions where nothing can touch, physics where contact
can happen) and its straight lines (DS blended into one motion along the line)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from movemaster.arm import straight_line_path, straight_line_seconds
from movemaster.clock import SimulatedClock

pytest.importorskip("pybullet")

from sim_twin.twin import Twin, TwinArm, TwinBackend  # noqa: E402
from sim_twin.twin.paths import JointPath  # noqa: E402
from sim_twin.twin.placement import grasp_height_mm, hover_height_mm, vertical_ik  # noqa: E402
from sim_twin.twin.scene import DEFAULT_SCENE_PATH  # noqa: E402
from sim_twin.unit import DriveUnit  # noqa: E402

#: How far the tool point may stray from a straight line (mm).
LINE_TOLERANCE_MM = 1.0


def _scene_file(folder: Path, fast: bool) -> Path:
    """The default scene file with its ``[physics] fast_path`` set to ``fast``."""
    text = DEFAULT_SCENE_PATH.read_text(encoding="utf-8")
    assert "\nfast_path = true\n" in text
    path = folder / f"scene-fast-{str(fast).lower()}.toml"
    path.write_text(text.replace("\nfast_path = true\n", f"\nfast_path = {str(fast).lower()}\n"), encoding="utf-8")
    return path


def _settled(twin: Twin) -> Twin:
    twin.settle(0.3)  # a placed object first settles onto the table (fast path or not)
    return twin


def _over_object(twin: Twin, dz: float = 0.0) -> tuple[float, ...]:
    x, y, _ = twin.object_position_mm()
    joints = vertical_ik(twin.model, x, y, hover_height_mm(twin.scene) + dz)
    assert joints is not None
    return joints


def test_a_free_motion_skips_the_physics_and_ends_as_the_stepped_one() -> None:
    ends = {}
    for fast in (True, False):
        with _settled(Twin(seed=2, fast_path=fast)) as twin:
            start = vertical_ik(twin.model, 0.0, 400.0, 150.0)
            twin.set_joints(start)
            target = _over_object(twin)
            duration = twin.model.move_duration([b - a for a, b in zip(start, target)], 5)
            t0, stepped0 = twin.sim_time, twin.steps_stepped
            twin.move(start, target, duration)
            ends[fast] = (twin.gripper_position_mm(), twin.sim_time - t0, twin.steps_stepped - stepped0, twin.commanded_joints)
    (grip_f, sim_f, steps_f, cmd_f), (grip_s, sim_s, steps_s, cmd_s) = ends[True], ends[False]
    assert steps_f == 0 and steps_s > 0.9 * duration / twin.dt
    assert sim_f == pytest.approx(sim_s)  # the same physics time passes, stepped or not
    assert cmd_f == cmd_s
    assert np.linalg.norm(grip_f - grip_s) < 0.05  # mm: the motors track their set-points


def test_contact_steps_the_physics_and_the_grasp_lifts_the_object() -> None:
    with _settled(Twin(seed=3)) as twin:
        hover, grasp = _over_object(twin), _over_object(twin, -twin.scene.grasp.hover_mm)
        twin.set_joints(hover)
        d = twin.model.move_duration([b - a for a, b in zip(hover, grasp)], 5)
        before = twin.steps_stepped
        twin.move(hover, grasp, d)  # the open fingers pass the object with room to spare
        assert twin.steps_stepped == before
        twin.gripper(False)  # closing on the object: physics from before the first touch until all is still
        closing = twin.steps_stepped - before
        assert closing >= 12
        assert all(abs(f - twin.scene.object.radius_mm) < 3.0 for f in twin.finger_positions_mm())
        twin.move(grasp, hover, d)  # lifting a held object: all of it stepped
        assert twin.steps_stepped - before - closing >= d / twin.dt
        assert twin.object_held() and twin.object_lifted()


def test_a_path_through_the_object_pushes_it_as_the_stepped_one_does() -> None:
    ends = {}
    for fast in (True, False):
        with _settled(Twin(seed=3, fast_path=fast)) as twin:
            x, y, _ = twin.object_position_mm()
            ux, uy = x / math.hypot(x, y), y / math.hypot(x, y)  # radial: where the fingers are
            a, b = (vertical_ik(twin.model, x + s * ux, y + s * uy, grasp_height_mm(twin.scene)) for s in (-90.0, 50.0))
            twin.set_joints(a)
            twin.settle(0.1)
            stepped, skipped = twin.steps_stepped, twin.steps_skipped
            twin.move(a, b, twin.model.move_duration([q - p for p, q in zip(a, b)], 3))
            ends[fast] = (twin.object_position_mm(), twin.steps_stepped - stepped, twin.steps_skipped - skipped)
    (obj_f, stepped_f, skipped_f), (obj_s, _, skipped_s) = ends[True], ends[False]
    assert skipped_f > 0 and stepped_f > 0 and skipped_s == 0  # free at first, then stepped
    with Twin(seed=3) as twin:
        placed = twin.object_position_mm()
    assert np.linalg.norm(obj_s[:2] - placed[:2]) > 50.0  # the fingers swept it along
    assert np.linalg.norm(obj_f - obj_s) < 3.0  # and the fast path pushed it alike (mm)


def test_the_free_check_is_conservative_along_random_paths() -> None:
    rng = np.random.default_rng(8)
    with _settled(Twin(seed=4)) as twin:
        space = twin.free_space
        margin = space.margin
        x, y, _ = twin.object_position_mm()
        checked = 0
        for _ in range(12):
            pts = [vertical_ik(twin.model, x + rng.uniform(-60, 60), y + rng.uniform(-60, 60), rng.uniform(40, 160))
                   for _ in range(3)]
            if any(p is None for p in pts):
                continue
            path = JointPath(np.array([twin.physical_radians(p) for p in pts]), 1.0, lever=space.lever)
            twin.set_joints(pts[0])
            before = twin.physical_joints()
            with twin.lock:
                free = space.free_until(path)
            assert twin.physical_joints() == pytest.approx(before)  # the check put the arm back
            if free == 0.0:
                continue  # starts within the margin of something
            for f in np.linspace(0.0, free, 200):
                q, _ = path.config(f)
                twin.client.resetJointStatesMultiDof(twin.arm_id, twin.arm_joints, [[float(v)] for v in q])
                assert space.clearance() >= margin - 1e-6, (f, free)
            checked += 1
        assert checked >= 8


def test_fast_path_off_steps_every_motion() -> None:
    with _settled(Twin(seed=2, fast_path=False)) as twin:
        start = twin.commanded_joints
        target = _over_object(twin)
        before = twin.steps_stepped
        twin.move(start, target, 0.5)
        twin.gripper(True)
        assert twin.steps_skipped == 0 and twin.steps_stepped - before >= 2 * 0.5 / twin.dt


def test_the_fast_path_is_the_scenes_setting_unless_the_twin_is_told(tmp_path: Path) -> None:
    with Twin(seed=2) as twin:
        assert twin.scene.physics.fast_path and twin.fast_path
    with Twin(scene=_scene_file(tmp_path, fast=False), seed=2) as twin:
        assert not twin.scene.physics.fast_path and not twin.fast_path
    with Twin(scene=_scene_file(tmp_path, fast=False), seed=2, fast_path=True) as twin:
        assert twin.fast_path


def test_a_paced_kinematic_motion_passes_the_set_points() -> None:
    with _settled(Twin(seed=2)) as twin:
        start = vertical_ik(twin.model, 0.0, 400.0, 150.0)
        twin.set_joints(start)
        target = _over_object(twin)
        duration = 0.6
        seen: list[tuple[float, tuple[float, ...]]] = []
        twin.move(start, target, duration, pace=lambda t: seen.append((t, twin.physical_joints())))
        assert twin.steps_stepped == 0 or twin.steps_skipped > 0
        _, q_mid = min(seen, key=lambda s: abs(s[0] - duration / 2))
        frac = (q_mid[0] - start[0]) / (target[0] - start[0])
        assert frac == pytest.approx(0.5, abs=0.05)  # a timed motion, not a jump at the end
        assert seen[-1][0] == pytest.approx(duration)


# -- straight lines ----------------------------------------------------------------------------
def _line_error_mm(points: list[np.ndarray], a: np.ndarray, b: np.ndarray) -> float:
    axis = (b - a) / np.linalg.norm(b - a)
    return max(float(np.linalg.norm((p - a) - ((p - a) @ axis) * axis)) for p in points)


class _SampledBackend(TwinBackend):
    """A twin backend whose motions report the tool point at every pacing tick."""

    def __init__(self, twin: Twin) -> None:
        super().__init__(twin)
        self.samples: list[tuple[float, np.ndarray]] = []

    def _pace(self):  # type: ignore[no-untyped-def]
        return lambda t: self.samples.append((t, self.twin.gripper_position_mm()))


@pytest.mark.parametrize("fast", [True, False], ids=["fast path", "stepped"])
def test_ds_through_the_drive_unit_keeps_the_tool_on_the_line(fast: bool) -> None:
    clock = SimulatedClock()
    with Twin(seed=5, clock=clock, fast_path=fast) as twin:
        backend = _SampledBackend(twin)
        unit = DriveUnit(backend=backend, clock=clock)
        unit.execute("NT")
        x, y, _ = twin.object_position_mm()
        unit.execute(f"MP {x + 80:.1f},{y - 40:.1f},160.0,-90.0,0.0")
        a = twin.gripper_position_mm()
        start_joints = unit.joints
        backend.samples.clear()
        t0 = clock.now()
        unit.execute("DS -60.0,40.0,-70.0")
        b = twin.gripper_position_mm()
        assert np.linalg.norm(b - a - (-60.0, 40.0, -70.0)) < 0.2
        path = straight_line_path(twin.model, start_joints, (*(np.add(twin.model.forward(start_joints)[:3], (-60.0, 40.0, -70.0))), -90.0, 0.0))
        duration = straight_line_seconds(twin.model, path, unit.speed_level, unit.high_accel)
        assert clock.now() - t0 == pytest.approx(duration)
        points = [p for _, p in backend.samples]
        assert len(points) > 10
        assert _line_error_mm(points, a, b) < LINE_TOLERANCE_MM
        # One motion, no stop at the waypoints: halfway in time is halfway along the line
        # (a symmetric trapezoid over the whole length).
        _, p_mid = min(backend.samples, key=lambda s: abs(s[0] - duration / 2))
        assert np.linalg.norm(p_mid - a) / np.linalg.norm(b - a) == pytest.approx(0.5, abs=0.05)


def test_twin_arm_move_straight_follows_the_line_in_the_drive_units_time() -> None:
    clock = SimulatedClock()
    with Twin(seed=5, clock=clock) as twin:
        arm = TwinArm(twin)
        arm.connect()
        arm.home()
        x, y, _ = twin.object_position_mm()
        arm.move_to_joints(vertical_ik(twin.model, x - 50.0, y + 30.0, 150.0))
        a = twin.gripper_position_mm()
        samples: list[np.ndarray] = []
        move_path = twin.move_path

        def sampled(waypoints, duration, *, weights=None, pace=None):  # type: ignore[no-untyped-def]
            def both(t: float) -> None:
                pace(t)
                samples.append(twin.gripper_position_mm())
            move_path(waypoints, duration, weights=weights, pace=both)

        twin.move_path = sampled  # type: ignore[method-assign]
        start = arm.joints
        t0 = clock.now()
        arm.move_straight(70.0, -30.0, -80.0)
        b = twin.gripper_position_mm()
        end_pose = (*np.add(twin.model.forward(start)[:3], (70.0, -30.0, -80.0)), *twin.model.forward(start)[3:])
        path = straight_line_path(twin.model, start, end_pose, margin=None)
        assert clock.now() - t0 == pytest.approx(straight_line_seconds(twin.model, path, arm.speed_level))
        assert np.linalg.norm(b - a - (70.0, -30.0, -80.0)) < 0.2
        assert len(samples) > 10 and _line_error_mm(samples, a, b) < LINE_TOLERANCE_MM
        # DW's joint-interpolated path between the same points bows off the line.
        mid = (np.array(start) + np.array(arm.joints)) / 2
        assert np.linalg.norm(np.cross(np.subtract(twin.model.tool_point(mid), a), (b - a) / np.linalg.norm(b - a))) > 2.0


def test_blended_path_shares_the_fraction_by_weight() -> None:
    pts = np.array([[0.0] * 5, [1.0] + [0.0] * 4, [1.0, 3.0, 0.0, 0.0, 0.0]])
    path = JointPath(pts, 2.0, weights=[1.0, 3.0])
    assert path.at(0.25) == pytest.approx(pts[1])
    assert path.at(0.625) == pytest.approx([1.0, 1.5, 0.0, 0.0, 0.0])
    q, qd = path.setpoint(1.0)  # mid-time: halfway along, at the profile's peak speed
    assert q == pytest.approx([1.0, 1.0, 0.0, 0.0, 0.0])
    assert qd[1] > 0 and qd[0] == 0.0
    assert math.isclose(path.fraction(1.0), 0.5)


# -- a whole campaign ---------------------------------------------------------------------------
def test_a_seeded_campaign_comes_out_the_same_with_and_without_the_fast_path(tmp_path: Path) -> None:
    """Same placements, same seed: the fast path changes only where nothing touches, so
    the grasps succeed alike, the approaches take the same motions and end within the
    geometric cameras' image noise (0.2 px) of each other. (The trials are not identical
    to the last digit: a motion stepped or not leaves the arm a few micrometres apart,
    the physics of closing on an object is chaotic, and the servo's stops and the
    knowledge base carry small differences on, so after the first trials the figures are
    compared as a whole.)"""
    from tools.campaign.run import CampaignConfig, run_campaign

    runs = {}
    for fast in (True, False):
        cfg = CampaignConfig(trials=16, strategies=("paper",), seed=1, workers=1, scene=str(_scene_file(tmp_path, fast)))
        runs[fast] = run_campaign(cfg, show_progress=False)["records"]
    fast, slow = runs[True], runs[False]
    ok_f, ok_s = sum(r.success for r in fast), sum(r.success for r in slow)
    assert ok_f >= 15 and ok_s >= 15 and abs(ok_f - ok_s) <= 1  # closing is chaotic: one grasp may go either way
    motions_f, motions_s = (np.array([r.approach_motions for r in rs]) for rs in (fast, slow))
    assert abs(motions_f.mean() - motions_s.mean()) <= 0.5
    for a, b in zip(fast[:3], slow[:3]):  # the first trials: the same approach, to well within the noise
        assert a.approach_motions == b.approach_motions
        assert abs(a.approach_error_px - b.approach_error_px) < 0.1, (a.index, a.approach_error_px, b.approach_error_px)
    err_f, err_s = (np.array([r.approach_error_px for r in rs if r.success]) for rs in (fast, slow))
    assert abs(err_f.mean() - err_s.mean()) < 0.2
    mm_f, mm_s = (np.median([r.approach_error_mm for r in rs if r.success]) for rs in (fast, slow))
    assert abs(mm_f - mm_s) < 1.0
    grasp_f, grasp_s = (np.median([r.grasp_error_mm for r in rs if r.success]) for rs in (fast, slow))
    assert abs(grasp_f - grasp_s) < 0.5
