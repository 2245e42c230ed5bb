"""Trial and error and the grasp controller on a kinematic arm with pinhole turret cameras."""

from __future__ import annotations

import math

import numpy as np
from kb_fakes import FakeArm, PinholeTurretCameras, look_at

from kb.controller import GraspController
from kb.goals import vertical_joint_direction
from kb.grasp_types import GraspConfig
from kb.knowledge_base import KnowledgeBase
from kb.strategies.paper import PaperMemory
from kb.object_memory import ObjectMemory
from kb.servo import ServoResult, TrialAndError
from kb.servo_config import ServoConfig
from kb.servo_maths import (
    broyden_update,
    cap_step,
    difference,
    dls_step,
    max_camera_error,
    reachable_part,
)
from movemaster.model import RV_M2

READY = tuple(round(x, 1) for x in RV_M2.inverse_vertical(0, 400, 150))


def placements(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        r, a = rng.uniform(320, 500), math.radians(rng.uniform(-35, 35))
        yield np.array([r * math.sin(a), r * math.cos(a), 20.0])


def rig(kb=None, cameras=PinholeTurretCameras, **cfg):
    """A fake arm, its cameras (of class ``cameras``) and a controller with the memory ``kb``
    (a bare base: the paper's strategy)."""
    arm = FakeArm()
    arm.connect()
    arm.home()
    cams = cameras(arm)
    memory = PaperMemory(kb) if isinstance(kb, KnowledgeBase) else kb
    ctl = GraspController(arm, cams, memory, GraspConfig(ready_joints=READY, **cfg), clock=arm.clock)
    return arm, cams, ctl


def over_object(cams):
    return lambda: bool(np.linalg.norm(cams.gripper_world()[:2] - cams.object_xyz[:2]) < 5.0)


def test_dls_step_solves_a_linear_problem():
    rng = np.random.default_rng(3)
    j = rng.normal(size=(4, 3)) * 5
    dq_true = np.array([1.0, -2.0, 0.5])
    e = -j @ dq_true
    assert np.allclose(dls_step(j, e, 0.0), dq_true)
    assert np.linalg.norm(dls_step(j, e, 1.0)) < np.linalg.norm(dq_true)  # damping shortens


def test_broyden_update_meets_the_secant_condition():
    rng = np.random.default_rng(4)
    j, dq, dd = rng.normal(size=(4, 3)), rng.normal(size=3), rng.normal(size=4)
    assert np.allclose(broyden_update(j, dq, dd) @ dq, dd)
    assert np.array_equal(broyden_update(j, np.zeros(3), dd), j)


def test_cap_step_keeps_direction():
    dq = cap_step(np.array([24.0, 5.0, -3.0]), (12.0, 10.0, 12.0))
    assert np.allclose(dq, [12.0, 2.5, -1.5])


def test_waist_motion_moves_the_object_not_the_gripper():
    arm, cams, _ = rig()
    arm.move_to_joints(READY)
    before = cams.observe()
    arm.move_vertical(5.0, 0.0, 0.0)
    after = cams.observe()
    assert np.allclose(before.gripper.point(), after.gripper.point(), atol=1e-6)
    assert np.linalg.norm(before.object.point() - after.object.point()) > 10.0


def test_trial_and_error_reaches_a_fixed_goal_within_tolerance_and_limits():
    arm, cams, _ = rig()
    arm.move_to_joints(READY)
    cams.object_xyz = np.array([120.0, 400.0, 20.0])
    goal = np.array([0.0, -60.0, 0.0, -60.0])
    servo = TrialAndError(arm, cams, ServoConfig())
    res = servo.run(lambda *_: goal)
    assert res.success, res.reason
    assert res.test_motions == 3 and res.motions <= 15
    assert max_camera_error(difference(res.observation) - goal) <= 1.5
    assert arm.model.within_limits(arm.joints)


def test_the_reachable_part_of_an_error_is_what_the_jacobian_can_make():
    rng = np.random.default_rng(5)
    jac = rng.normal(size=(4, 3)) * 5.0
    normal = np.linalg.svd(jac)[0][:, -1]
    made = jac @ np.array([0.3, -0.2, 0.5])
    part, rest = reachable_part(made + 1.7 * normal, jac)
    assert np.allclose(part, made)
    assert math.isclose(rest, max_camera_error(1.7 * normal))
    assert np.allclose(reachable_part(made, jac)[0], made) and reachable_part(made, jac)[1] < 1e-9


class OffObject(PinholeTurretCameras):
    """The object's point 4 px off in camera 1's v: not the image of one point with camera
    2's (a blob's centroid, not the object's centre); 1.55 px of it off the reachable set.
    Judged on the whole error, the servo ran out of its 40 motions."""

    def observe(self):
        obs = super().observe()
        p = obs.object.point()
        p[1] += 4.0
        return type(obs)(obs.gripper, type(obs.object).from_point(p), obs.timestamps, obs.image_size)


def test_an_object_point_off_the_reachable_set_does_not_stall_the_servo():
    arm = FakeArm()
    arm.connect()
    arm.home()
    cams = OffObject(arm)
    arm.move_to_joints(READY)
    cams.object_xyz = np.array([120.0, 400.0, 20.0])
    goal = np.array([0.0, -60.0, 0.0, -60.0])
    res = TrialAndError(arm, cams, ServoConfig()).run(lambda *_: goal)
    assert res.success, res.reason
    assert res.motions <= 15 and res.remeasurements == 0
    part, rest = reachable_part(difference(res.observation) - goal, res.jacobian)
    assert max_camera_error(part) <= 1.5 and rest > 1.0
    assert math.isclose(res.unreachable_px, rest, rel_tol=1e-6)


class HandOverObject(PinholeTurretCameras):
    """Camera 1 does not see the object while the tool is low over it (the hand in front)."""

    def observe(self):
        obs = super().observe()
        tool = self.gripper_world()
        if tool[2] < 150.0 and np.linalg.norm(tool[:2] - self.object_xyz[:2]) < 60.0:
            o = obs.object
            hidden = type(o)((None, o.uv[1]), ("partially occluded: the hand", o.reasons[1]))
            return type(obs)(obs.gripper, hidden, obs.timestamps, obs.image_size)
        return obs


def _hidden_under_the_hand(before: bool):
    arm = FakeArm()
    arm.connect()
    arm.home()
    cams = HandOverObject(arm)
    cams.object_xyz = np.array([60.0, 420.0, 20.0])
    servo = TrialAndError(arm, cams, ServoConfig())
    arm.move_to_joints(arm.model.inverse_vertical(60.0, 420.0, 95.0))
    goal = difference(PinholeTurretCameras.observe(cams))  # hover here, as if nothing hid it: a consistent goal
    arm.move_to_joints(arm.model.inverse_vertical(140.0, 420.0, 95.0))
    assert servo.run(lambda *_: goal).success  # the Jacobian, from a start where both are seen
    arm.move_to_joints(arm.model.inverse_vertical(72.0, 405.0, 95.0))  # 19 mm off, over the object
    result = ServoResult(success=False)
    obs = cams.observe()
    assert not obs.object.valid_in(0)
    track = ObjectMemory()  # a fresh look: nothing known of the object yet
    look = servo.look_from_above(result, 80.0, track, before=obs if before else None)
    assert (look.base is not None) == before  # with ``before`` the arm stayed up there
    return arm, cams, servo, servo.run(lambda *_: goal, look.observation, servo.jacobian, result, track=track, base=look.base), goal


def test_after_a_look_from_above_the_first_step_goes_from_up_there():
    arm, cams, servo, res, goal = _hidden_under_the_hand(before=True)
    assert res.success, res.reason
    assert res.error_px <= 1.5
    _, cams_back, _, back, _ = _hidden_under_the_hand(before=False)
    assert back.success, back.reason
    looks = [r.motions - (len(r.errors) - 1) for r in (res, back)]  # motions that were not steps
    assert looks == [1, 2]
    # Both end over the object (the carried point's error, not the path, sets how well).
    assert np.linalg.norm(cams.gripper_world() - cams_back.gripper_world()) < 4.0


def test_vertical_joint_direction_moves_the_tool_straight_up():
    arm, _, _ = rig()
    arm.move_to_joints(READY)
    dq = vertical_joint_direction(arm) * 2.0  # first order: a short step
    start = arm.model.tool_point(arm.joints)
    moved = arm.model.tool_point(np.array(arm.joints) + np.array(arm.vertical_delta(*dq)))
    assert np.allclose(moved - start, [0, 0, 2.0], atol=0.02)


def test_trial_and_error_grasps_every_placement():
    arm, cams, ctl = rig(kb=None)
    for obj in placements(25, seed=1):
        cams.object_xyz = obj
        out = ctl.grasp(check=over_object(cams))
        assert out.success, out.reason
        assert not out.used_kb and out.test_motions >= 3
        assert out.final_error_px <= 1.5
        tool = cams.gripper_world()
        assert arm.model.within_limits(arm.joints)
    assert tool[2] > 60  # put down and retreated upward


def test_knowledge_base_learns_and_cuts_the_approach_motions():
    kb = KnowledgeBase()
    arm, cams, ctl = rig(kb=kb)
    outs = []
    for obj in placements(120, seed=2):
        cams.object_xyz = obj
        outs.append(ctl.grasp(check=over_object(cams)))
    assert all(o.success for o in outs), [o.reason for o in outs if not o.success]
    early = np.mean([o.approach_motions for o in outs[:10]])
    late = np.mean([o.approach_motions for o in outs[-30:]])
    # No base yet: three joint test motions and one vertical probe of the hover goal.
    assert outs[0].used_kb is False and outs[0].test_motions == 4
    assert np.mean([o.used_kb for o in outs[-30:]]) > 0.9
    assert late < 0.6 * early
    assert kb.n_filled > 100 and kb.stats()["updates_total"] > 0


def test_relearning_after_a_camera_is_knocked():
    kb = KnowledgeBase()
    arm, cams, ctl = rig(kb=kb)
    objs = list(placements(160, seed=5))
    for obj in objs[:100]:
        cams.object_xyz = obj
        assert ctl.grasp(check=over_object(cams)).success
    eye = cams.eyes[0]
    cams.rot[0] = look_at(eye, (40, 430, 40))  # the camera is knocked: it now looks elsewhere
    outs = []
    for obj in objs[100:]:
        cams.object_xyz = obj
        outs.append(ctl.grasp(check=over_object(cams)))
    assert all(o.success for o in outs), [o.reason for o in outs if not o.success]
    assert np.mean([o.first_error_px for o in outs[:5]]) > np.mean([o.first_error_px for o in outs[-20:]])


def test_object_out_of_sight_fails_cleanly_and_learns_nothing():
    kb = KnowledgeBase()
    arm, cams, ctl = rig(kb=kb)
    cams.object_xyz = np.array([0.0, 2000.0, 20.0])  # far outside both images
    out = ctl.grasp()
    assert not out.success and "object" in out.reason and "not visible" in out.reason
    assert kb.n_filled == 0
    # The only motions: the looks from the other start poses, the last one's where it ends.
    out_mm, up_mm = ctl.config.start_looks_mm[-1]
    x, y, z = arm.model.tool_point(READY)
    radial = np.array([x, y]) / np.hypot(x, y)
    moved = np.array(arm.model.tool_point(arm.joints)) - (x, y, z)
    assert np.allclose(moved, [out_mm * radial[0], out_mm * radial[1], up_mm], atol=0.2)


def test_directed_recall_is_closer_than_eq5_on_the_same_base():
    from kb.strategies.paper import PaperJacobianMemory

    kb = KnowledgeBase()
    arm, cams, ctl = rig(kb=kb)
    for obj in placements(100, seed=7):
        cams.object_xyz = obj
        ctl.grasp(check=over_object(cams))
    errs = {"paper": [], "paper-jacobian": []}
    for kind in (PaperMemory, PaperJacobianMemory):
        arm2, cams2, ctl2 = rig(kb=kind(KnowledgeBase.from_dict(kb.to_dict())))
        for obj in placements(20, seed=8):
            cams2.object_xyz = obj
            errs[kind.name].append(ctl2.grasp(check=over_object(cams2)).first_error_px)
    assert np.median(errs["paper-jacobian"]) < np.median(errs["paper"])


def test_error_mode_one_ends_the_session_instead_of_failing_one_grasp():
    import pytest

    from movemaster.errors import ControllerError, LimitError

    arm, cams, ctl = rig(kb=None)
    cams.object_xyz = next(placements(1, seed=3))
    calls = {"n": 0}
    real = arm._do_move_joints

    def failing(delta, target):
        calls["n"] += 1
        if calls["n"] == 4:
            raise ControllerError("error mode I (hardware) after 'MJ ...': power-cycle the drive unit", code=1)
        return real(delta, target)

    arm._do_move_joints = failing
    with pytest.raises(ControllerError) as info:
        ctl.grasp(check=over_object(cams))
    assert info.value.fatal
    # A refused command (error mode II, a limit) is still one failed grasp, not the end.
    arm._do_move_joints = lambda delta, target: (_ for _ in ()).throw(ControllerError("error mode II", code=2))
    out = ctl.grasp(check=over_object(cams))
    assert not out.success and "error mode II" in out.reason
    arm._do_move_joints = lambda delta, target: (_ for _ in ()).throw(LimitError("elbow out of range"))
    assert "elbow out of range" in ctl.grasp(check=over_object(cams)).reason


def test_no_step_of_the_grasp_imports_the_controller_not_even_for_annotations():
    """The steps return results; only the controller knows them all (tests/test_layers.py
    leaves ``if TYPE_CHECKING:`` imports out: here they count too)."""
    import ast
    from pathlib import Path

    kb_dir = Path(__file__).resolve().parent.parent / "kb"
    steps = ("approach", "grasp_descent", "grasp_types", "servo", "goals", "object_memory", "turret")
    for name in steps:
        tree = ast.parse((kb_dir / f"{name}.py").read_text(encoding="utf-8"))
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert not {"controller", "kb.controller"} & imported, f"kb/{name}.py imports the controller"


def test_a_grasp_servo_that_runs_out_of_motions_near_the_grasp_point_closes_there():
    # A grasp servo made to aim at 0.01 px with two motions never converges; within
    # close_anyway_px of the grasp point it closes there and the check decides (the
    # fingers straddle the object); with close_anyway_px 0 the grasp ends as before.
    servo = ServoConfig(tolerance_px=0.01, accept_px=0.01, test_step_deg=(1.0, 1.0, 1.0), max_step_deg=(4.0, 4.0, 4.0),
                        max_motions=2, roll_turns_deg=(), set_aside_unreachable=False)
    for close_anyway in (10.0, 0.0):
        arm, cams, ctl = rig(kb=None, grasp_servo=servo, close_anyway_px=close_anyway)
        outs = []
        for obj in placements(6, seed=3):
            cams.object_xyz = obj
            outs.append(ctl.grasp(check=over_object(cams)))
        if close_anyway:
            assert all(o.success for o in outs), [o.reason for o in outs]
            assert all(o.grasp_error_px is not None and 0.01 < o.grasp_error_px <= close_anyway for o in outs)
        else:
            assert not any(o.success for o in outs)
            assert all("not brought onto the grasp point: no convergence" in o.reason for o in outs)


def test_a_target_missed_at_the_ready_pose_is_looked_for_from_the_other_start_poses():
    """The marker before a look-alike at the ready pose and 80 mm above it (camera 1), in
    the clear 40 mm above it: the grasp starts from there, the trackers told of the
    unpredicted motion before each look."""
    from vision.observation import Observation, TargetPoint

    hints = []

    class Hiding(PinholeTurretCameras):
        def observe(self):
            obs = super().observe()
            z = self.gripper_world()[2] - self.ready_z
            if min(abs(z), abs(z - 80.0)) < 1.0:
                g = obs.gripper
                obs = Observation(TargetPoint((None, g.uv[1]), ("ambiguous: 2 candidates", ""), kinds=("ambiguous", "")),
                                  obs.object, obs.timestamps, obs.image_size)
            return obs

        def moved_unseen(self, target):
            assert target == "gripper"  # the object, at rest, stays put in the images
            hints.append(self.gripper_world()[2] - self.ready_z)

    arm, cams, ctl = rig(kb=KnowledgeBase(), cameras=Hiding)
    cams.ready_z = arm.model.tool_point(READY)[2]
    cams.object_xyz = next(placements(1, seed=3))
    out = ctl.grasp(check=over_object(cams))
    assert out.success, out.reason
    assert np.allclose(hints, [80.0, 40.0], atol=0.2)  # the 80 mm look missed too; 40 mm saw both


def test_the_descent_tells_the_vision_where_the_marker_will_be():
    """Each descent step is told to the observer (a prediction of the marker, from the
    line measured so far) before the look: the window follows the marker down past
    look-alikes. On the pinhole cameras the predictions land within a pixel or two."""
    errors = []

    class Watching(PinholeTurretCameras):
        pending = None

        def predict(self, target, uv):
            if target == "gripper":
                self.pending = uv

        def observe(self):
            obs = super().observe()
            below_hover = self.gripper_world()[2] < self.object_xyz[2] + GraspConfig().hover_mm - 5.0
            if self.pending is not None and obs.gripper.valid and below_hover:
                for c in (0, 1):
                    if self.pending[c] is not None:
                        errors.append(math.dist(self.pending[c], obs.gripper.uv[c]))
            self.pending = None
            return obs

    _, cams, ctl = rig(kb=KnowledgeBase(), cameras=Watching)
    cams.object_xyz = next(placements(1, seed=4))
    out = ctl.grasp(check=over_object(cams))
    assert out.success, out.reason
    assert len(errors) >= 4  # the first step down and the next ones, both cameras
    assert np.median(errors) < 2.0, errors


def test_an_approach_that_lost_sight_or_hit_the_limits_is_worth_restarting():
    from kb.approach import ApproachResult
    from kb.goals import HoverGoal

    goal = HoverGoal(75.0, 30.0, 15.0, None)
    for reason, again in (("lost sight: gripper is not visible in both images", True), ("joint limit: no room", True),
                          ("no convergence within 40 motions (error 9.0 px)", False), ("", False)):
        assert ApproachResult(ServoResult(success=False, reason=reason), goal).worth_restarting is again
    assert not ApproachResult(ServoResult(success=True, reason=""), goal).worth_restarting


def test_a_marker_crowded_by_a_look_alike_at_the_ready_pose_starts_from_a_clear_pose_remembered():
    """The marker seen at the ready pose and 80 mm above it but with a look-alike close
    beside it in camera 2, clear 40 mm above it: the grasp starts from there; the next
    grasp goes there first, and each look at a start pose is told where the marker stood
    there last time (the same joints, the same place in the images)."""
    from dataclasses import replace

    unseen, predicted = [], []

    class Crowded(PinholeTurretCameras):
        def observe(self):
            obs = super().observe()
            z = self.gripper_world()[2] - self.ready_z
            if min(abs(z), abs(z - 80.0)) < 1.0:
                obs = replace(obs, gripper=replace(obs.gripper, clearance=(math.inf, 0.8)))
            if self.pending is not None:
                predicted.append((round(z), max(math.dist(p, q) for p, q in zip(self.pending, obs.gripper.uv))))
                self.pending = None
            return obs

        pending = None

        def predict(self, target, uv):
            if target == "gripper":
                self.pending = uv

        def moved_unseen(self, target):
            unseen.append(round(self.gripper_world()[2] - self.ready_z))
            self.pending = None

    arm, cams, ctl = rig(kb=KnowledgeBase(), cameras=Crowded)
    cams.ready_z = arm.model.tool_point(READY)[2]
    outs = []
    for obj in placements(2, seed=5):
        cams.object_xyz = obj
        before = len(predicted)
        outs.append((ctl.grasp(check=over_object(cams)), predicted[before:]))
        if len(outs) == 1:
            assert unseen == [80, 40]  # nothing known of either pose yet
    assert all(o.success for o, _ in outs), [o.reason for o, _ in outs]
    assert unseen == [80, 40]  # the second grasp: no unpredicted look
    starts = [(z, err) for z, err in outs[1][1] if z in (0, 40)]
    assert [z for z, _ in starts[:2]] == [0, 40]  # the ready pose, then straight to the clear one
    assert all(err < 0.5 for _, err in starts[:2]), starts


def test_the_recall_motion_tells_the_vision_where_the_targets_will_be():
    """After the recall motion the observer is told where the gripper should be (over
    the object moved by the recalled waist column): about as far from where it is seen
    as the recall is from its goal."""
    errors = []

    class Watching(PinholeTurretCameras):
        pending = None
        looks = 0

        def predict(self, target, uv):
            if target == "gripper":
                self.pending = uv

        def observe(self):
            obs = super().observe()
            self.looks += 1
            if self.looks == 2:  # the grasp's second look: after the recall motion (a clear ready pose)
                errors.append(None if self.pending is None or not obs.gripper.valid
                              else max(math.dist(p, q) for p, q in zip(self.pending, obs.gripper.uv)))
            self.pending = None
            return obs

    _, cams, ctl = rig(kb=KnowledgeBase(), cameras=Watching)
    outs = []
    for obj in placements(30, seed=6):
        cams.object_xyz = obj
        cams.looks = 0
        n = len(errors)
        out = ctl.grasp(check=over_object(cams))
        outs.append((out, errors[n] if out.used_kb else None))
    assert all(o.success for o, _ in outs)
    late = [(e, o.first_error_px) for o, e in outs[10:] if o.used_kb and o.first_error_px is not None]
    assert len(late) >= 10 and all(e is not None for e, _ in late), late
    # As good as the recall itself (its own error: d after the motion against the goal),
    # give or take the object's shift extrapolated over the waist turn.
    assert np.median([e for e, _ in late]) <= 1.3 * np.median([f for _, f in late]) + 5.0, late


def _grasp_height_error(cams, cfg=GraspConfig()):
    """The tool point's distance from the grasp point (grasp_mm above the object's point), mm."""
    return float(np.linalg.norm(cams.gripper_world() - (cams.object_xyz + np.array([0.0, 0.0, cfg.grasp_mm]))))


def _closings(arm, cams) -> list[float]:
    """Where each closing of ``arm``'s gripper happened (:func:`_grasp_height_error`), from now on."""
    closed: list[float] = []
    real_close = arm.close_gripper

    def close():
        closed.append(_grasp_height_error(cams))
        real_close()

    arm.close_gripper = close
    return closed


def _grasps_closing(n: int, seed: int, **cfg):
    """``n`` grasps of a fresh rig (settings ``cfg``) on placements of ``seed``: each
    outcome with where its gripper last closed."""
    arm, cams, ctl = rig(kb=KnowledgeBase(), **cfg)
    closed = _closings(arm, cams)
    outs = []
    for obj in placements(n, seed=seed):
        cams.object_xyz = obj
        outs.append((ctl.grasp(check=over_object(cams)), closed[-1]))
    return outs


def test_once_learned_the_descent_goes_straight_down_and_closes_where_the_measured_one_did():
    """The memory recalls how deep grasps near this one closed and at what image offset:
    after a few grasps the descent is one motion down, a look and at most a small
    correction (fewer motions and looks than measuring the line), and it closes about as
    near the grasp point as the measured descent does; one that missed is measured."""
    arm, cams, ctl = rig(kb=KnowledgeBase())
    closed = _closings(arm, cams)
    outs, last = [], []
    for obj in placements(80, seed=8):
        cams.object_xyz = obj
        outs.append(ctl.grasp(check=over_object(cams)))
        last.append(closed[-1])  # where it closed last (a missed straight descent is measured again)
    assert all(o.success for o in outs), [o.reason for o in outs]
    measured = [(o, e) for o, e in zip(outs, last) if not o.straight_descent]
    straight = [(o, e) for o, e in zip(outs, last) if o.straight_descent]
    assert not outs[0].straight_descent and sum(o.straight_descent for o in outs[40:]) >= 20, len(straight)
    assert np.mean([o.grasp_motions for o, _ in straight]) < np.mean([o.grasp_motions for o, _ in measured]) - 2
    assert np.mean([o.looks for o, _ in straight]) < np.mean([o.looks for o, _ in measured])
    # On these pinhole cameras (about 1.3 px per mm): within half a millimetre of the
    # measured descent's median, and never off by the fingers' play.
    assert np.median([e for _, e in straight]) <= np.median([e for _, e in measured]) + 0.5, [round(e, 2) for _, e in straight]
    assert max(e for _, e in straight) < 5.0, [round(e, 2) for _, e in straight]


def test_a_recalled_depth_the_look_disagrees_with_is_measured_instead(caplog):
    """A memory taught depths 25 mm too shallow (as if a taller object had stood there):
    the look at the bottom finds the gripper off the recalled offset, and the arm goes
    back up and measures the descent; no grasp is lost and none closes at the wrong
    height."""
    arm, cams, ctl = rig(kb=KnowledgeBase())
    real = ctl.memory.learn_descent
    ctl.memory.learn_descent = lambda target, depth, offset, vertical=None: real(target, depth - 25.0, offset, vertical)
    closed = _closings(arm, cams)
    outs = []
    with caplog.at_level("INFO", logger="kb.grasp_descent"):
        for obj in placements(30, seed=9):
            cams.object_xyz = obj
            outs.append(ctl.grasp(check=over_object(cams)))
    assert all(o.success for o in outs), [o.reason for o in outs]
    assert max(closed) < 5.0, [round(e, 2) for e in closed]
    back = [r for r in caplog.records if "back to the hover to measure it" in r.getMessage()]
    assert len(back) >= 10, len(back)  # the recall was there and the look refused it


def test_a_recall_motion_that_makes_it_worse_is_undone_and_trial_and_error_takes_over():
    """A memory whose recalls send the waist 30 degrees off (as a sparse early memory's
    extrapolation may): after the recall motion the gripper is further from the hover
    goal than before it, so the motion is undone and the approach goes on by trial and
    error from where the grasp started; no grasp is lost."""
    from kb.memory import Recall

    arm, cams, ctl = rig(kb=KnowledgeBase())
    for obj in placements(15, seed=10):
        cams.object_xyz = obj
        assert ctl.grasp(check=over_object(cams)).success
    real = ctl.memory.recall

    def off(target):
        got = real(target)
        return None if got is None else Recall(got.control + np.array([30.0, 0.0, 0.0]), got.jacobian, got.vertical)

    ctl.memory.recall = off
    outs = []
    for obj in placements(8, seed=11):
        cams.object_xyz = obj
        outs.append(ctl.grasp(check=over_object(cams)))
    assert all(o.success for o in outs), [o.reason for o in outs]
    undone = [o for o in outs if o.recall_undone]
    assert len(undone) >= len(outs) // 2, [(o.used_kb, o.recall_undone) for o in outs]  # (a few landed nearer than they started)
    assert all(o.test_motions >= 3 for o in undone)  # trial and error measured its Jacobian anew


def test_cameras_that_disagree_on_the_depth_a_little_grasp_at_the_weighted_one_and_a_lot_end_the_grasp(caplog):
    """Camera 2 sees the object shifted along its descent line while the gripper is below
    the hover (a depth misjudged under harsh imaging): a disagreement past
    height_agreement_mm but within height_disagreement_max_mm grasps at the cameras'
    weighted depth and the lift check decides; one past it ends the grasp, saying so."""
    from dataclasses import replace

    class Biased(PinholeTurretCameras):
        shift_px = 0.0

        def observe(self):
            obs = super().observe()
            low = self.gripper_world()[2] < self.object_xyz[2] + GraspConfig().hover_mm - 3.0
            if low and obs.object.valid:
                (u1, v1), (u2, v2) = obs.object.uv
                obs = replace(obs, object=replace(obs.object, uv=((u1, v1), (u2, v2 + self.shift_px))))
            return obs

    outs = {}
    for shift in (12.0, 30.0):
        _, cams, ctl = rig(kb=None, cameras=Biased)
        cams.shift_px = shift
        cams.object_xyz = next(placements(1, seed=12))
        with caplog.at_level("INFO", logger="kb.grasp_descent"):
            caplog.clear()
            outs[shift] = (ctl.grasp(check=lambda: True), [r.getMessage() for r in caplog.records])
    small, big = outs[12.0], outs[30.0]
    assert small[0].success, small[0].reason
    assert any("the lift check decides" in m and "disagree" in m for m in small[1]), small[1]
    assert not big[0].success and "cameras disagree on the" in big[0].reason, big[0].reason


def test_with_a_handoff_the_straight_descent_makes_the_approachs_last_step_on_its_way_down():
    """``straight_handoff_px``: with a learned descent to follow, the approach stops that
    close to its goal and the straight descent corrects the rest in the same tool motion
    down; every grasp still succeeds and closes as near the grasp point, in fewer looks."""
    off, on = (_grasps_closing(60, 8, straight_handoff_px=handoff) for handoff in (0.0, 12.0))
    assert all(o.success for o, _ in off + on), [o.reason for o, _ in on if not o.success]
    assert not any(o.last_step_down for o, _ in off)
    handed = [(o, e) for o, e in on if o.last_step_down]
    assert len(handed) >= 10, len(handed)
    for o, _ in handed:
        assert o.straight_descent and 1.0 < o.final_error_px <= 12.0
        assert not o.recall_close  # the recall alone did not bring it within the servo's tolerance
    # A look fewer than the same placements without it (where those went straight too).
    pairs = [(o.looks, off[i][0].looks) for i, (o, _) in enumerate(on) if o.last_step_down and off[i][0].straight_descent]
    assert len(pairs) >= 5 and np.mean([a for a, _ in pairs]) < np.mean([b for _, b in pairs]), pairs
    assert max(e for _, e in handed) < 5.0, [round(e, 2) for _, e in handed]


def test_aimed_by_the_drops_seen_the_straight_descent_needs_fewer_corrections():
    """``straight_aim_by_drops``: the memory learns what each straight drop did in the
    images and the next drop near there aims by it; on these cameras the landings need the
    grasp servo less often, every grasp succeeds, and they close as near the grasp point."""
    off, on = ([(o, e) for o, e in _grasps_closing(60, 8, straight_aim_by_drops=aim)[20:] if o.straight_descent]
               for aim in (False, True))
    assert len(on) >= 20 and all(o.success for o, _ in on + off)
    assert np.mean([o.grasp_motions for o, _ in on]) < np.mean([o.grasp_motions for o, _ in off])
    assert np.median([e for _, e in on]) <= np.median([e for _, e in off]) + 0.3
