"""The servo recovers: it looks again, goes back to where both targets were seen, never
stops on a point the vision does not trust, weighs the cameras by their certainty, and
holds a joint rather than give up at a joint limit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from kb_fakes import FakeArm, PinholeTurretCameras

from kb.goals import FixedGoal, HoverGoal
from kb.grasp_types import GraspConfig
from kb.object_memory import ObjectMemory
from kb.servo import ServoResult, TrialAndError, step_within_limits
from kb.servo_config import ServoConfig
from kb.servo_maths import (
    camera_weights,
    dls_step,
    limited_step,
    shrink_to_limits,
    untrusted,
)
from movemaster.model import RV_M2
from vision.observation import Observation, Observer, TargetPoint

READY = tuple(round(x, 1) for x in RV_M2.inverse_vertical(0.0, 400.0, 150.0))


class Tampering(Observer):
    """Wraps the fake cameras; ``plan(n, obs)`` may change observation ``n`` (1-based)."""

    def __init__(self, cams: PinholeTurretCameras, plan) -> None:
        self.cams, self.plan, self.n = cams, plan, 0

    @property
    def image_size(self):
        return self.cams.image_size

    def observe(self) -> Observation:
        self.n += 1
        return self.plan(self.n, self.cams.observe())


def hide_gripper(obs: Observation) -> Observation:
    return dataclasses.replace(obs, gripper=TargetPoint.invalid("partially occluded", "partially occluded"))


def doubt_gripper(obs: Observation, sigma: float = 1.2) -> Observation:
    g = obs.gripper
    return dataclasses.replace(obs, gripper=TargetPoint(g.uv, g.reasons, sigma=(sigma, 0.1)))


def _arm_and_cameras(obj=(60.0, 380.0, 20.0)):
    """The fake arm at the ready pose and its turret cameras, the object at ``obj``."""
    arm = FakeArm()
    arm.connect()
    arm.home()
    arm.move_to_joints(READY)
    cams = PinholeTurretCameras(arm)
    cams.object_xyz = np.array(obj)
    return arm, cams


def rig(plan, config: ServoConfig | None = None, obj=(60.0, 380.0, 20.0)):
    arm, cams = _arm_and_cameras(obj)
    observer = Tampering(cams, plan)
    goal = FixedGoal(np.array([0.0, -60.0, 0.0, -60.0]))
    return arm, observer, TrialAndError(arm, observer, config or ServoConfig()), goal


def test_a_lost_frame_is_looked_at_again_not_the_end() -> None:
    arm, obs, servo, goal = rig(lambda n, o: hide_gripper(o) if n in (3, 7) else o)
    res = servo.run(goal)
    assert res.success, res.reason
    assert res.relooks >= 2 and res.returns == 0


def test_a_target_lost_after_a_motion_is_looked_for_from_the_last_pose_where_both_were_seen() -> None:
    lost_from = {}

    def plan(n, o):
        if "pose" not in lost_from and n == 6:
            lost_from["pose"] = tuple(arm.joints)
        # hidden for as long as the arm is where it went after observation 5, at any wrist
        # roll (a look-alike behind the marker, not a finger in front of it)
        if "pose" in lost_from and tuple(arm.joints)[:3] == lost_from["pose"][:3] and n < 40:
            return hide_gripper(o)
        return o

    arm, obs, servo, goal = rig(plan)
    res = servo.run(goal)
    assert res.returns >= 1
    assert res.success, res.reason


def test_a_finger_hiding_the_marker_is_looked_past_by_turning_the_wrist_roll() -> None:
    """Hidden from observation 6 on at the roll the arm had (a finger in the line of
    sight wherever it goes, the last pose where both were seen included): back there
    first, hidden there too, so the servo turns the roll (the marker, on the roll axis,
    stays put) and goes on from there."""
    lost_from: dict = {}

    def plan(n, o):
        if "pose" not in lost_from and n == 6:
            lost_from["pose"] = tuple(arm.joints)
        if "pose" in lost_from and tuple(arm.joints)[4] == lost_from["pose"][4]:
            return hide_gripper(o)
        return o

    arm, obs, servo, goal = rig(plan)
    res = servo.run(goal)
    assert res.success, res.reason
    assert res.returns == 1 and res.roll_turns == 1  # back where it was seen, hidden there too: the roll
    assert arm.joints[4] == pytest.approx(lost_from["pose"][4] + ServoConfig().roll_turns_deg[0])


def test_a_marker_seen_again_after_a_return_is_not_rolled_for() -> None:
    lost_from: dict = {}

    def plan(n, o):  # hidden at the one place the arm went after observation 5
        if "pose" not in lost_from and n == 6:
            lost_from["pose"] = tuple(arm.joints)
        return hide_gripper(o) if tuple(arm.joints) == lost_from.get("pose") else o

    arm, obs, servo, goal = rig(plan)
    res = servo.run(goal)
    assert res.success and res.returns >= 1 and res.roll_turns == 0


def test_an_ambiguous_gripper_is_not_rolled_for() -> None:
    def ambiguous(o):
        return dataclasses.replace(o, gripper=TargetPoint.invalid("ambiguous: 2 candidates", "ambiguous: 2 candidates"))

    arm, obs, servo, goal = rig(lambda n, o: ambiguous(o) if n > 4 else o)
    res = servo.run(goal)
    assert not res.success and res.roll_turns == 0 and res.returns >= 1


def test_sight_lost_everywhere_ends_with_the_reason() -> None:
    arm, obs, servo, goal = rig(lambda n, o: hide_gripper(o) if n > 4 else o)
    res = servo.run(goal)
    assert not res.success and res.reason.startswith("lost sight") and "partially occluded" in res.reason


def test_the_servo_never_stops_on_a_point_it_does_not_trust() -> None:
    arm, obs, servo, goal = rig(lambda n, o: doubt_gripper(o))
    res = servo.run(goal)
    assert not res.success and "not trusted" in res.reason and "+-1.20 px" in res.reason
    # ... and stops as soon as a trusted view comes
    trusted_after = {"n": None}

    def plan(n, o):
        return doubt_gripper(o) if trusted_after["n"] is None or n < trusted_after["n"] else o

    arm, obs, servo, goal = rig(plan)
    first = servo.run(goal, result=None)
    assert not first.success
    trusted_after["n"] = obs.n + 1
    second = servo.run(goal, jacobian=first.jacobian)
    assert second.success and second.error_px <= 1.5


def test_an_uncertain_camera_counts_less() -> None:
    tp = lambda s1, s2: TargetPoint(((1.0, 2.0), (3.0, 4.0)), sigma=(s1, s2))  # noqa: E731
    obs = Observation(tp(0.1, 0.9), tp(0.1, 0.1))
    w = camera_weights(obs, nominal_px=0.15)
    assert w[0] == w[1] == 1.0 and 0.2 < w[2] == w[3] < 0.3
    assert untrusted(obs, 0.5) == "gripper in camera 2 +-0.90 px"
    assert untrusted(Observation(TargetPoint(((1.0, 2.0), (3.0, 4.0))), tp(0.1, 0.1)), 0.5) == ""  # no sigma: trusted
    j = np.eye(4)[:, :3]
    e = np.array([1.0, 0.0, 1.0, 0.0])
    assert np.allclose(dls_step(j, e, 0.0), -e[:3])
    assert np.allclose(dls_step(j, e, 0.0, np.ones(4)), -e[:3])


def test_a_step_past_a_joint_limit_is_made_with_that_joint_held() -> None:
    cfg = ServoConfig(limit_margin_deg=2.0, damping=0.01)
    arm, _, _, _ = rig(lambda n, o: o, cfg)
    lo, _ = arm.model.joint_limits_deg[0]
    edge = lo + arm.model.limit_margin_deg + cfg.limit_margin_deg  # the waist exactly at the servo's limit
    arm.move_to_joints((-90.0, *READY[1:]))
    arm.move_to_joints((edge, *READY[1:]))
    jac = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.5], [1.0, 0.0, 0.0], [0.0, 1.0, -0.5]])
    e = np.array([10.0, 10.0, 10.0, 10.0])  # the full step: waist -10 (past the limit), shoulder -10
    def feasible(dq):
        return step_within_limits(arm, tuple(arm.joints), dq, cfg.limit_margin_deg)

    assert shrink_to_limits(dls_step(jac, e, cfg.damping), feasible) is None
    step, held = limited_step(jac, e, np.ones(4), cfg.damping, cfg.max_step_deg, feasible)
    assert step is not None and held
    assert step[0] == 0.0 and step[1] < -5.0  # the waist held, the shoulder moves toward the goal
    assert max(abs(x) for x in (e + jac @ step)[[1, 3]]) < 5.0


@pytest.mark.parametrize("seed", [1, 2])
def test_recovery_does_not_change_a_clean_approach(seed) -> None:
    arm, obs, servo, goal = rig(lambda n, o: o, obj=(40.0 * seed, 360.0 + 10 * seed, 20.0))
    res = servo.run(goal)
    assert res.success and res.relooks == 0 and res.returns == 0 and res.locked_steps == 0


def misjudged(cams: PinholeTurretCameras, obs: Observation, offset_mm) -> Observation:
    """The object seen where a point ``offset_mm`` beside it would be (a wrong blob)."""
    w = float(cams.arm.actual_joints()[0])
    uv = cams.project(cams.object_xyz + np.asarray(offset_mm, dtype=float), w)
    return dataclasses.replace(obs, object=TargetPoint((uv[0], uv[1])))


def grasp_rig(plan, observer=None, **cfg):
    from kb.controller import GraspController

    arm = FakeArm()
    arm.connect()
    arm.home()
    cams = PinholeTurretCameras(arm)
    cams.object_xyz = np.array([30.0, 390.0, 20.0])
    obs = (observer or Tampering)(cams, plan)
    ctl = GraspController(arm, obs, None, GraspConfig(ready_joints=READY, **cfg), clock=arm.clock)
    over = lambda: bool(np.linalg.norm(cams.gripper_world()[:2] - cams.object_xyz[:2]) < 5.0)  # noqa: E731
    return arm, obs, ctl, over


def _misjudging_rig(observer=None, **cfg):
    phase = {"descending": False}
    holder: dict = {}

    def plan(n, o):  # the object is misjudged by 20 mm until the descent starts
        return o if phase["descending"] else misjudged(holder["cams"], o, (20.0, 0.0, 0.0))

    arm, obs, ctl, over = grasp_rig(plan, observer, **cfg)
    holder["cams"] = obs.cams
    holder["observer"] = obs
    ctl.on_phase = lambda name, out: phase.update(descending=True) if name == "approached" else None
    return ctl, over


def test_right_in_the_images_wrong_in_3d_is_approached_again() -> None:
    ctl, over = _misjudging_rig()
    out = ctl.grasp(check=over)
    assert out.success, out.reason
    ctl, over = _misjudging_rig(reapproaches=0)
    out = ctl.grasp(check=over)
    assert not out.success and "descent not over the object" in out.reason  # what re-approaching saves


def _first_approach_fails(monkeypatch, ctl, reason: str, motions: int = 0) -> list:
    """The controller's first approach servo run ends at once with ``reason`` (after
    ``motions``); the later ones run. The Jacobians each run was given."""
    real = ctl.approach.servo.run
    calls: list = []

    def first_fails(goal, obs_, jac, result=None, **kw):
        calls.append(jac)
        if len(calls) == 1:
            r = result or ServoResult(success=False)
            r.motions += motions
            r.reason = reason
            return r
        return real(goal, obs_, jac, result, **kw)

    monkeypatch.setattr(ctl.approach.servo, "run", first_fails)
    return calls


def test_an_approach_into_the_joint_limits_is_made_again_from_the_ready_pose(monkeypatch) -> None:
    arm, obs, ctl, over = grasp_rig(lambda n, o: o)
    calls = _first_approach_fails(monkeypatch, ctl, "every step toward the goal would leave the joint limits", motions=5)
    out = ctl.grasp(check=over)
    assert out.success, out.reason
    assert len(calls) == 2 and calls[1] is None  # a fresh start: the Jacobian is measured anew
    assert out.approach_motions >= 6  # the failed attempt and the way back count


def test_the_first_look_of_a_grasp_is_looked_at_again() -> None:
    arm, obs, ctl, over = grasp_rig(lambda n, o: hide_gripper(o) if n == 1 else o)  # a glitched first frame
    out = ctl.grasp(check=over)
    assert out.success, out.reason


def test_a_marker_hidden_below_the_hover_is_looked_for_with_the_wrist_roll_turned() -> None:
    """The descent: once the gripper is on its way down, a finger hides the marker at
    the roll it had; the first descent step's look turns the roll and the grasp goes on."""
    phase = {"descending": False, "roll": None}

    def plan(n, o):
        if phase["descending"] and phase["roll"] is None:
            phase["roll"] = arm.joints[4]
        return hide_gripper(o) if phase["descending"] and arm.joints[4] == phase["roll"] else o

    arm, obs, ctl, over = grasp_rig(plan)
    ctl.on_phase = lambda name, out: phase.update(descending=True) if name == "approached" else None
    out = ctl.grasp(check=over)
    assert out.success, out.reason
    assert arm.joints[4] != phase["roll"]


def _finger_hides_the_object_near_it(holder: dict):
    """Camera 1 loses the object while the gripper is within 80 mm of it sideways and
    less than 110 mm above it (a finger in front of it), as on the twin's frames."""

    def plan(n, o):
        cams = holder["servo"].observer.cams
        g = cams.gripper_world()
        if np.linalg.norm(g[:2] - cams.object_xyz[:2]) < 80 and g[2] < cams.object_xyz[2] + 110:
            return dataclasses.replace(o, object=TargetPoint((None, o.object.uv[1]), ("partially occluded", "")))
        return o

    return plan


@pytest.mark.parametrize("factor", [1.5, 2.0])
def test_a_stall_on_an_object_hidden_in_a_camera_is_resolved_by_looking_from_above(factor) -> None:
    # The waist column of camera 1 wrong by ``factor``: the hidden object is carried to
    # the wrong place, and test motions cannot correct it while it stays hidden.
    def servo_with_wrong_waist_column(resight_mm: float):
        holder: dict = {}
        arm, obs, servo, goal = rig(_finger_hides_the_object_near_it(holder), ServoConfig(resight_mm=resight_mm))
        holder["servo"] = servo
        track = ObjectMemory()
        jac, _ = servo.measure_jacobian(ServoResult(success=False), obs.observe(), track=track)
        jac[0:2, 0] *= factor
        return servo.run(goal, None, jac, track=track)

    blind = servo_with_wrong_waist_column(0.0)
    assert not blind.success and "no convergence" in blind.reason and blind.resights == 0
    res = servo_with_wrong_waist_column(80.0)
    assert res.success, res.reason
    assert 1 <= res.resights <= 2 and res.motions < 20


def test_a_hidden_object_is_carried_from_its_last_sighting_in_that_camera() -> None:
    mem = ObjectMemory()
    jac = np.zeros((4, 3))
    jac[:, 0] = (2.0, 0.5, -1.0, 0.25)  # d = G - O: the object moves by -J[:, 0] per degree
    seen = Observation(TargetPoint(((100.0, 100.0), (300.0, 100.0))), TargetPoint(((120.0, 200.0), (320.0, 210.0))), (0.0, 0.0), (512, 512))
    mem.object_point(seen, 10.0, jac)
    hidden = dataclasses.replace(seen, object=TargetPoint((None, (321.0, 211.0)), ("partially occluded", "")))
    mem.object_point(hidden, 12.0, jac)
    jac2 = jac.copy()
    jac2[0:2, 0] = (4.0, 1.0)  # a better Jacobian now: the whole turn since the sighting is carried with it
    o = mem.object_point(hidden, 13.0, jac2)
    assert o == pytest.approx([120.0 - 4.0 * 3, 200.0 - 1.0 * 3, 321.0, 211.0])
    assert mem.carried and mem.bridged == 2
    mem.object_point(seen, 13.0, jac2)
    assert not mem.carried


def test_an_object_seen_again_off_its_carried_point_at_the_same_waist_stays_carried() -> None:
    """Half under the fingers the object passes the occlusion checks now and then, its
    centroid pulled toward its visible part: at (nearly) the same waist, where the carry
    is exact, such a sighting off the carried point is not taken; one on it is, and so is
    any after a waist turn of REJOIN_WAIST_DEG or more (the carry is less sure there)."""
    mem = ObjectMemory()
    jac = np.zeros((4, 3))
    jac[:, 0] = (2.0, 0.5, -1.0, 0.25)

    def sight(u1, v1, u2=320.0, v2=210.0):
        return Observation(TargetPoint(((100.0, 100.0), (300.0, 100.0))), TargetPoint(((u1, v1), (u2, v2))), (0.0, 0.0), (512, 512))

    mem.object_point(sight(120.0, 200.0), 10.0, jac)
    hidden = dataclasses.replace(sight(0.0, 0.0), object=TargetPoint((None, (320.0, 210.0)), ("partially occluded", "")))
    mem.object_point(hidden, 10.5, jac)
    o = mem.object_point(sight(119.0, 202.3), 10.5, jac)  # 2.5 px off the carried (119.0, 199.75)
    assert mem.carried and o[:2] == pytest.approx([119.0, 199.75])
    o = mem.object_point(sight(119.3, 200.2), 10.5, jac)  # within REJOIN_PX: seen again
    assert not mem.carried and o[:2] == pytest.approx([119.3, 200.2])
    mem.object_point(hidden, 10.5, jac)
    o = mem.object_point(sight(112.0, 200.0), 10.5 + ObjectMemory.REJOIN_WAIST_DEG, jac)  # far, after a turn: taken
    assert not mem.carried and o[:2] == pytest.approx([112.0, 200.0])


def test_where_a_lift_does_not_clear_the_view_the_object_is_looked_at_from_the_lookout() -> None:
    holder: dict = {}
    lookouts = []

    def plan(n, o):  # near the object, hidden low (a finger) and high (the forearm); seen at the lookout's height
        servo = holder["servo"]
        if tuple(servo.arm.joints[1:4]) == READY[1:4]:
            lookouts.append(n)
        g, obj = servo.observer.cams.gripper_world(), servo.observer.cams.object_xyz
        if np.linalg.norm(g[:2] - obj[:2]) < 80 and (g[2] < obj[2] + 110 or obj[2] + 165 < g[2] < obj[2] + 300):
            return dataclasses.replace(o, object=TargetPoint((None, o.object.uv[1]), ("partially occluded", "")))
        return o

    arm, obs, servo, goal = rig(plan, ServoConfig(resight_mm=80.0))
    holder["servo"] = servo
    servo.lookout = READY
    track = ObjectMemory()
    jac, _ = servo.measure_jacobian(ServoResult(success=False), obs.observe(), track=track)
    jac[0:2, 0] *= 2.0
    res = servo.run(goal, None, jac, track=track)
    assert res.success, res.reason
    assert res.resights >= 1 and len(lookouts) > 1  # beyond the start: the lift showed nothing, the lookout did


def test_a_test_motion_whose_end_is_not_seen_is_made_the_other_way() -> None:
    holder: dict = {}

    def plan(n, o):  # the marker merges with a look-alike wherever the waist is turned positive
        return hide_gripper(o) if holder["servo"].arm.joints[0] > READY[0] + 1.0 else o

    arm, obs, servo, goal = rig(plan)
    holder["servo"] = servo
    res = ServoResult(success=False)
    jac, _ = servo.measure_jacobian(res, obs.observe())
    assert res.returns >= 1 and res.test_motions == 4  # waist +3 (not seen, back), waist -3, shoulder, elbow
    clear = rig(lambda n, o: o)  # the same start with nothing in the way
    truth, _ = clear[2].measure_jacobian(ServoResult(success=False), clear[1].observe())
    assert np.allclose(jac, truth, rtol=0.15, atol=0.5)  # the waist's column measured on the other side of the start


def test_a_test_motion_seen_neither_way_is_lost_sight_with_the_reason() -> None:
    holder: dict = {}

    def plan(n, o):
        return hide_gripper(o) if abs(holder["servo"].arm.joints[0] - READY[0]) > 1.0 else o

    arm, obs, servo, goal = rig(plan)
    holder["servo"] = servo
    res = servo.run(goal)
    assert not res.success and "could not be observed either way" in res.reason


def test_the_servo_tells_the_observer_where_the_gripper_will_be() -> None:
    hints: list = []

    class Hinted(Tampering):
        def predict(self, target, uv):
            if target == "gripper":
                hints.append((self.n + 1, np.array([*uv[0], *uv[1]])))

    arm, cams = _arm_and_cameras()
    seen: dict = {}

    def plan(n, o):
        seen[n] = np.array(o.gripper.as_list())
        return o

    observer = Hinted(cams, plan)
    res = TrialAndError(arm, observer, ServoConfig()).run(FixedGoal(np.array([0.0, -60.0, 0.0, -60.0])))
    assert res.success, res.reason
    late = [np.max(np.abs(seen[n] - g)) for n, g in hints if n in seen]  # the steps, made with a measured Jacobian
    assert len(late) >= 2 and np.median(late) < 5.0, late  # the hint is where the marker appears


def test_the_hint_is_given_again_before_each_look_at_the_same_pose() -> None:
    calls: list = []

    class Hinted(Tampering):
        def predict(self, target, uv):
            calls.append((self.n + 1, target, tuple(uv)))

    arm, cams = _arm_and_cameras()
    servo = TrialAndError(arm, Hinted(cams, lambda n, o: hide_gripper(o) if n == 6 else o), ServoConfig())
    res = servo.run(FixedGoal(np.array([0.0, -60.0, 0.0, -60.0])))
    assert res.success and res.relooks >= 1
    before_6 = [c for c in calls if c[0] == 6 and c[1] == "gripper"]
    before_7 = [c for c in calls if c[0] == 7 and c[1] == "gripper"]
    assert before_6 and before_7 and before_6[-1][2] == before_7[-1][2]  # the look again gets the same hint


class _CountingProbes(HoverGoal):
    """The hover goal, noting the observation count when the servo asks for a probe motion."""

    def __init__(self, observer: Tampering) -> None:
        cfg = GraspConfig()
        super().__init__(cfg.hover_mm, cfg.probe_mm, cfg.probe_below_px, None)
        self.observer, self.at = observer, []

    def probe_lengths(self):
        self.at.append(self.observer.n)
        return super().probe_lengths()


def _probe_rig(hidden_after_probe: int):
    """An approach to the hover goal whose first probe's end is hidden for the first
    ``hidden_after_probe`` looks (a look-alike beside the marker, say)."""
    holder: dict = {}

    def plan(n, o):
        at = holder["goal"].at
        return hide_gripper(o) if at and at[0] < n <= at[0] + hidden_after_probe else o

    arm, cams = _arm_and_cameras((40.0, 390.0, 20.0))
    observer = Tampering(cams, plan)
    goal = holder["goal"] = _CountingProbes(observer)
    return observer, goal, TrialAndError(arm, observer, ServoConfig())


def test_the_look_after_a_probe_is_looked_at_again_not_the_end() -> None:
    observer, goal, servo = _probe_rig(hidden_after_probe=1)
    res = servo.run(goal)
    assert res.success, res.reason
    assert goal.at and res.relooks >= 1 and res.returns == 0 and goal.probes == len(goal.at)


def test_a_probe_whose_end_is_not_seen_measures_nothing_and_is_made_again() -> None:
    observer, goal, servo = _probe_rig(hidden_after_probe=3)  # two looks again, then back where it started
    res = servo.run(goal)
    assert res.success, res.reason
    assert res.returns >= 1 and len(goal.at) >= 2 and goal.probes == len(goal.at) - 1
    clear = _probe_rig(hidden_after_probe=0)
    clear[2].run(clear[1])
    assert np.allclose(goal.vertical, clear[1].vertical, rtol=0.1, atol=0.05)  # v from the probe seen, not the one back


class _ProbeUpTooFar(HoverGoal):
    """The hover goal, its first probe length far beyond the workspace."""

    def __init__(self) -> None:
        cfg = GraspConfig()
        super().__init__(cfg.hover_mm, cfg.probe_mm, cfg.probe_below_px, None)
        self.made: list[float] = []

    def probe_lengths(self):
        return (5000.0, -0.5 * self.probe_mm)

    def record_probe(self, moved_px, dz):
        self.made.append(dz)
        super().record_probe(moved_px, dz)


def test_the_servo_makes_the_goals_probe_motion_the_first_way_the_limits_allow() -> None:
    arm, cams = _arm_and_cameras((40.0, 390.0, 20.0))
    goal = _ProbeUpTooFar()
    res = TrialAndError(arm, Tampering(cams, lambda n, o: o), ServoConfig()).run(goal)
    assert res.success, res.reason
    assert goal.made and all(dz == -0.5 * goal.probe_mm for dz in goal.made)  # down: up leaves the workspace
    assert goal.probes == len(goal.made)  # each seen, each measured


def test_a_descent_stopped_by_a_lost_gripper_still_reports_its_motions() -> None:
    """The marker hidden in every look after the approach, at every roll: the descent
    lifts and comes back (the hover's point is the approach's last view), steps down,
    turns the roll for the marker there, and loses sight; the outcome counts all those
    motions."""
    phase = {"descending": False}
    arm, obs, ctl, over = grasp_rig(lambda n, o: hide_gripper(o) if phase["descending"] else o)
    ctl.on_phase = lambda name, out: phase.update(descending=True) if name == "approached" else None
    out = ctl.grasp(check=over)
    assert not out.success and out.reason.startswith("not visible: gripper not seen 20 mm below the hover")
    assert out.grasp_motions == 3 + len(ctl.config.servo.roll_turns_deg)  # up, back, down; the roll turns


def hide_in_camera2(obs: Observation, kind: str = "ambiguous") -> Observation:
    """The gripper seen in camera 1 only: in camera 2 one of two look-alikes (``kind``)."""
    g = obs.gripper
    return dataclasses.replace(obs, gripper=TargetPoint((g.uv[0], None), ("", f"{kind}: a look-alike"), kinds=("", kind)))


def _stepping(servo: TrialAndError) -> bool:
    """Whether the servo has measured its Jacobian (its steps have begun)."""
    return servo.jacobian is not None


def test_a_gripper_lost_in_one_camera_after_a_step_is_bridged_there_not_returned_for() -> None:
    """After an approach step the marker merges with a look-alike in camera 2 for three
    looks (the look after the step and both looks again): it is taken there where the
    step's Jacobian said it would be, and the servo steps on without going back; it
    ends on a point seen in both cameras. With bridging off it goes back instead."""
    for looks in (2, 0):
        holder: dict = {}

        def plan(n, o):
            s = holder["servo"]
            if _stepping(s) and "from" not in holder and s.hint is not None:
                holder["from"] = n  # the first look after the first step
            return hide_in_camera2(o) if "from" in holder and n < holder["from"] + 3 else o

        arm, obs, servo, goal = rig(plan, ServoConfig(bridge_gripper_looks=looks))
        holder["servo"] = servo
        res = servo.run(goal)
        assert res.success, res.reason
        if looks:
            assert res.bridged_looks == 1 and res.returns == 0
        else:
            assert res.bridged_looks == 0 and res.returns >= 1
        assert res.observation is not None and res.observation.gripper.valid
        assert not untrusted(res.observation, ServoConfig().trust_sigma_px)


def test_a_bridged_point_is_never_stopped_on() -> None:
    """Camera 2 never sees the marker again once the steps begin: at most
    ``bridge_gripper_looks`` bridged looks in a row, then the returns, then sight is
    lost; the servo never reports success on a bridged point."""
    holder: dict = {}

    def plan(n, o):
        s = holder["servo"]
        if _stepping(s) and s.hint is not None:
            holder["from"] = n
        return hide_in_camera2(o, "occluded") if "from" in holder else o

    arm, obs, servo, goal = rig(plan)
    holder["servo"] = servo
    res = servo.run(goal)
    assert not res.success
    assert 1 <= res.bridged_looks
    assert "lost sight" in res.reason


def test_a_gripper_at_the_image_border_is_not_bridged() -> None:
    """Leaving the view is not a look-alike: no bridging there."""
    holder: dict = {}

    def plan(n, o):
        s = holder["servo"]
        if _stepping(s) and "from" not in holder and s.hint is not None:
            holder["from"] = n
        return hide_in_camera2(o, "border") if "from" in holder and n < holder["from"] + 3 else o

    arm, obs, servo, goal = rig(plan)
    holder["servo"] = servo
    res = servo.run(goal)
    assert res.bridged_looks == 0 and res.returns >= 1


def test_a_test_motion_from_a_pose_inside_the_servos_margin_keeps_to_the_arms_own() -> None:
    """The arm stands 2 deg from its wrist-roll limit, inside the servo's extra margin
    (which no waist, shoulder or elbow test motion changes): the test motions are made
    within the arm's own margin instead of ending the grasp "no room for a test motion"."""
    arm, obs, servo, goal = rig(lambda n, o: o)
    roll_hi = RV_M2.joint_limits_deg[4][1]
    q = list(arm.joints)
    for roll in (90.0, roll_hi - RV_M2.limit_margin_deg - 1.0):  # within one move's cap each
        q[4] = roll
        arm.move_to_joints(q)
    step = np.array([ServoConfig().test_step_deg[0], 0.0, 0.0])
    assert not step_within_limits(arm, tuple(arm.joints), step, ServoConfig().limit_margin_deg)
    res = ServoResult(success=False)
    jac, _ = servo.measure_jacobian(res, obs.observe())
    assert res.test_motions == 3
    clear = rig(lambda n, o: o)
    truth, _ = clear[2].measure_jacobian(ServoResult(success=False), clear[1].observe())
    assert np.allclose(jac, truth, rtol=0.15, atol=0.5)


class _BackAt(Tampering):
    """Records what the controller tells the observer with ``back_at`` (after a reset)."""

    def __init__(self, cams, plan) -> None:
        super().__init__(cams, plan)
        self.back: list[tuple[int, str, list]] = []
        self.resets = 0
        self.looks: list[Observation] = []

    def observe(self) -> Observation:
        out = super().observe()
        self.looks.append(out)
        return out

    def reset(self) -> None:
        self.resets += 1

    def back_at(self, target, uv) -> None:
        self.back.append((self.resets, target, list(uv)))


def test_an_approach_made_again_from_the_start_is_told_where_the_marker_stood_there(monkeypatch) -> None:
    """After an approach lost sight, the fresh look from the start pose (trackers reset)
    is told where the marker and the object were seen there at the first sighting: among
    look-alikes each is found where it stood, not guessed between."""
    arm, obs, ctl, over = grasp_rig(lambda n, o: o, _BackAt)
    _first_approach_fails(monkeypatch, ctl, "lost sight: gripper is not visible in both images (camera 2: ambiguous)")
    out = ctl.grasp(check=over)
    assert out.success, out.reason
    first = obs.looks[0]  # the first sighting, at the ready pose
    for name in ("gripper", "object"):
        after_restart = [uv for resets, target, uv in obs.back if resets >= 2 and target == name]  # after the restart's reset
        assert after_restart, obs.back
        assert np.allclose(np.ravel(after_restart[0]), getattr(first, name).as_list(), atol=1e-6)


def test_an_approach_again_from_above_is_told_where_the_marker_was_at_the_hover() -> None:
    seen: list = []

    class Recorded(_BackAt):
        def __init__(self, cams, plan) -> None:
            super().__init__(cams, plan)
            seen.append(self)

    ctl, over = _misjudging_rig(Recorded)
    out = ctl.grasp(check=over)
    assert out.success, out.reason
    obs = seen[0]
    assert any(resets >= 2 and target == "gripper" for resets, target, _ in obs.back), obs.back  # after the approach again's reset
