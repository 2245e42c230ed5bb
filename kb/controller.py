"""The grasp controller: the paper's grasp cycle on any arm and any pair of cameras.

One :meth:`GraspController.grasp` is: see the object in both images; derive the
approach target; recall control words from the knowledge base and move there in one
motion; if not close enough, finish with trial and error; update the base; descend onto
the object with the arm's own straight tool motion, measured and confirmed in both
images; close the gripper; lift; check the grasp; put the object down; return.

The approach target rule (documented, configurable):

* The knowledge base is indexed by the paper's *target point* ``P0 = O + key_offset``:
  the object's 4-D image point O plus a fixed image offset (upwards in both images).
  It depends only on where the object appears, which is all the paper's index needs.
* The servo's goal is the point ``hover_mm`` above the object, expressed in the images
  without calibration as ``G - O = hover_mm * v``, where ``v`` (px per mm, both cameras)
  is the image velocity of the gripper for a vertical tool motion: the current image
  Jacobian times the joint-space direction of the arm's own vertical tool motion (the
  drive unit's kinematics, the same ones it uses for DW). A fixed pixel offset in each
  image would name a 4-D point that is generally the image of *no* 3-D point (in the
  default scene 2.5 px median off the reachable set, so 1.5 px could not be reached,
  and up to 17 mm beside the object's vertical); this rule is off the reachable set by
  0.15 px median and keeps the gripper within 0.5 mm of the object's vertical.

The controller imports the ``Arm`` and ``Observer`` interfaces only; it runs unchanged on
the twin in-process, on the twin through the virtual serial port, and on a real arm.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from movemaster.arm import Arm
from movemaster.clock import Clock, RealClock
from movemaster.errors import (
    ControllerError,
    LimitError,
    MovemasterError,
    NotConnectedError,
)
from movemaster.model import RobotModel
from vision.errors import NotVisibleError
from vision.observation import Observation, Observer

from .goals import HoverGoal
from .grasp_descent import Descent, Misaligned
from .knowledge_base import KnowledgeBase
from .memory import Memory, Recalled
from .object_memory import ObjectMemory
from .servo import ServoResult, TrialAndError
from .servo_config import ServoConfig
from .servo_maths import max_camera_error
from .strategies.paper import PaperMemory
from .turret import TurretObserver

log = logging.getLogger(__name__)


#: Ready pose of every grasp: gripper vertical 150 mm above the table, straight ahead
#: (used on the twin and on a real arm, so a base learned on one has the other's geometry).
READY_XYZ_MM = (0.0, 400.0, 150.0)


def ready_joints(model: RobotModel, xyz_mm: tuple[float, float, float] = READY_XYZ_MM) -> tuple[float, ...]:
    """Joint angles of the ready pose (0.1 deg, as they go on the wire)."""
    return tuple(round(x, 1) for x in model.inverse_vertical(*xyz_mm))


@dataclass(frozen=True)
class GraspConfig:
    """The grasp cycle's settings. Heights are of the tool point above the object's point
    (the centre of the object the cameras report)."""

    #: Height of the approach target above the object (mm).
    hover_mm: float = 75.0
    #: Height of the tool point above the object's point when the gripper closes (mm):
    #: the default object is 40 mm tall (centre 20 mm up); the tool point stops 10 mm
    #: above its top, the fingers reaching 35 mm below it.
    grasp_mm: float = 30.0
    #: The surface the object stands on, in the arm's frame (mm; the base mounting face
    #: on the twin), how far the fingers reach below the tool point (mm; the twin's
    #: gripper), and how far above the surface their tips stay: the grasp of a flat
    #: object (a 10 mm disc) stops the tool that high instead of at ``grasp_mm``.
    table_z_mm: float = 0.0
    finger_reach_mm: float = 35.0
    table_clearance_mm: float = 3.0
    #: P0 = O + key_offset_px: the knowledge base's index point (px, u1 v1 u2 v2). The
    #: paper indexes the base by "a target point near the object" derived from the
    #: object's image coordinates; any fixed function of O serves. 50 px up in both
    #: images is roughly where the gripper hovers above the object in the default scene,
    #: so P0 lies near the gripper's own goal and rarely leaves the 512 px grid.
    key_offset_px: tuple[float, float, float, float] = (0.0, -50.0, 0.0, -50.0)
    #: The first descent step (mm); it measures the vertical's image direction and scale.
    first_descent_mm: float = 20.0
    #: Before descending, lift the tool by this much (mm) and look: a longer stretch of
    #: the descent line measures its perspective far better (kb.descent; on the twin the
    #: grasp-point error fell from 1.1 to 0.7 mm median with it).
    descent_lift_mm: float = 25.0
    #: Descent steps after the first, each to the grasp height estimated from every point
    #: seen so far, at most this long (mm); done when the next would be shorter than
    #: ``descent_done_mm``.
    descent_steps: int = 4
    descent_max_step_mm: float = 20.0
    descent_done_mm: float = 1.0
    #: Frames averaged per point of the descent line (no motion, 40 ms each on the
    #: twin): the line's perspective is a small effect and image noise blurs it.
    descent_frames: int = 3
    #: After the first descent step the gripper must be this close to the object's vertical (px).
    align_tolerance_px: float = 10.0
    #: The two cameras' estimates of the remaining height must agree this well (mm).
    height_agreement_mm: float = 15.0
    #: Lift after closing the gripper (mm).
    lift_mm: float = 50.0
    #: The object must follow the gripper up, in the images: the gripper must move more
    #: than ``lift_follow_px`` and the object with it to within that, or within
    #: ``lift_follow_fraction`` of the gripper's motion if larger (the fingers bite into
    #: the object's blob differently before and after the lift, moving its centroid).
    lift_follow_px: float = 6.0
    lift_follow_fraction: float = 0.35
    #: Joint pose each grasp starts from; None: where the arm is.
    ready_joints: tuple[float, float, float, float, float] | None = None
    #: The vertical probe motion that measures the approach goal's direction (mm), made
    #: when the gripper is within ``probe_below_px`` of the provisional goal.
    probe_mm: float = 30.0
    probe_below_px: float = 15.0
    #: If the first look does not see the object (the gripper in the line of sight), lift
    #: the tool by this much and look again (mm); 0: don't.
    look_again_mm: float = 80.0
    #: Approaches made again before a grasp gives up: from the ready pose after the servo
    #: ran into the joint limits, or from the hover height when the first descent step
    #: shows the gripper is not over the object after all (right in the images, wrong in
    #: 3-D: a stale vertical, or the object misjudged).
    reapproaches: int = 1
    #: Put the object back down after a successful grasp.
    put_down: bool = True
    #: The approach servo: it aims at the paper's 1.5 px and, once its progress or motions
    #: run out, accepts 2.5 px: the hover goal ``O + h * v`` (a probed secant, the blob
    #: centroids) can lie a pixel or two off the points the arm can reach, and on a
    #: held-out scene (cameras moved) trial-and-error stalled there in 3 % of grasps until
    #: its 40 motions ran out (0 of 700 with the acceptance). The descent aligns the rest.
    servo: ServoConfig = field(default_factory=lambda: ServoConfig(accept_px=2.5))
    #: The servo onto the grasp point: small test motions, few motions; it aims at 1 px
    #: (about 1 mm on the twin) and accepts 2 px when its motions run out (the two
    #: cameras' views of the grasp point can disagree by a pixel). No wrist-roll turns:
    #: the fingers straddle the object there, and a turn would push it (three motions of
    #: its 14 besides).
    grasp_servo: ServoConfig = field(default_factory=lambda: ServoConfig(
        tolerance_px=1.0, accept_px=2.0, test_step_deg=(1.0, 1.0, 1.0), max_step_deg=(4.0, 4.0, 4.0), max_motions=14,
        roll_turns_deg=(), set_aside_unreachable=False))


@dataclass
class GraspOutcome:
    """What one grasp did; the campaign turns it into a record."""

    success: bool = False
    reason: str = ""
    approach_motions: int = 0
    test_motions: int = 0
    used_kb: bool = False
    recall_close: bool = False
    first_error_px: float | None = None
    final_error_px: float | None = None
    grasp_motions: int = 0
    sim_seconds: float = 0.0
    approach_seconds: float | None = None  # from the start of the grasp to the approach target
    target_px: list[float] | None = None
    object_px: list[float] | None = None
    approach_goal_px: list[float] | None = None
    learned_points: int = 0
    held_in_images: bool | None = None
    hover_lateral_px: float | None = None
    grasp_error_px: float | None = None
    errors_px: list[float] = field(default_factory=list)
    unreachable_px: float | None = None  # the approach's last error's part set aside (ServoResult.unreachable_px)


GraspCheck = Callable[[], bool]


class GraspController:
    """Grasps with a memory (a strategy of ``kb.strategies``; a bare ``KnowledgeBase`` is
    the ``paper`` strategy) or, without one, by trial and error only."""

    def __init__(
        self,
        arm: Arm,
        observer: Observer,
        memory: Memory | KnowledgeBase | None = None,
        config: GraspConfig | None = None,
        *,
        clock: Clock | None = None,
        on_learned: Callable[[Memory], None] | None = None,
        on_phase: Callable[[str, GraspOutcome], None] | None = None,
    ) -> None:
        self.arm = arm
        self.observer: Observer = TurretObserver(observer, arm)
        self.config = config or GraspConfig()
        if isinstance(memory, KnowledgeBase):  # a bare base is the paper's strategy
            memory = PaperMemory(memory)
        self.memory: Memory | None = memory
        self.clock = clock or RealClock()
        self.on_learned = on_learned
        #: Called with "approached", "at_grasp" and "lifted": where evaluation code (the
        #: campaign on the twin) may look at ground truth. The controller learns nothing back.
        self.on_phase = on_phase
        self.servo = TrialAndError(arm, self.observer, self.config.servo, lookout=self.config.ready_joints)
        self.track = ObjectMemory()  # the object's track in the grasp in progress
        self._first_waist = 0.0  # waist angle of the observation after the recall motion
        self._t0 = 0.0  # clock time at the start of the grasp in progress

    # -- the approach target -------------------------------------------------------------
    def key_point(self, obs: Observation) -> np.ndarray:
        """P0, the knowledge base's index point for this object."""
        return obs.object.point("object") + np.asarray(self.config.key_offset_px, dtype=float)

    # -- the cycle ----------------------------------------------------------------------
    def grasp(self, check: GraspCheck | None = None) -> GraspOutcome:
        """One whole grasp cycle. ``check`` (optional) decides success after the lift."""
        out = GraspOutcome()
        t0 = self._t0 = self.clock.now()
        try:
            self._grasp(out, check)
        except NotVisibleError as exc:
            out.reason = out.reason or f"not visible: {exc}"
        except NotConnectedError:
            raise  # the port is gone: that ends the session, not just this grasp
        except ControllerError as exc:
            if exc.fatal:
                raise  # error mode I (hardware): nothing more may move until the unit is power-cycled
            out.reason = out.reason or f"arm: {exc}"
        except (LimitError, MovemasterError) as exc:
            out.reason = out.reason or f"arm: {exc}"
        finally:
            out.sim_seconds = self.clock.now() - t0
        return out

    def _grasp(self, out: GraspOutcome, check: GraspCheck | None) -> None:
        cfg = self.config
        if cfg.ready_joints is not None and tuple(self.arm.joints) != tuple(cfg.ready_joints):
            self.arm.move_to_joints(cfg.ready_joints)
        self.arm.open_gripper()
        self.observer.reset()  # a new grasp, a new object: trackers start with a full search
        self.track.forget()
        obs = self.observer.observe()
        for _ in range(self.servo.config.relooks):  # a dropped or glitched frame is not the end
            if obs.gripper.valid and obs.object.valid:
                break
            obs = self.observer.observe()
        extra_motions = 0
        if not obs.object.valid and cfg.look_again_mm > 0:
            log.info("object not seen at the start (%s): lifting the gripper out of the way", "; ".join(r for r in obs.object.reasons if r))
            self.arm.move_straight(0.0, 0.0, cfg.look_again_mm)
            extra_motions = 1
            obs = self.observer.observe()
        o = obs.object.point("object")
        obs.gripper.point("gripper")
        self.track.object_point(obs, self.arm.joints[0], None)  # the first sighting
        p0 = self.key_point(obs)
        out.object_px, out.target_px = o.tolist(), p0.tolist()
        w0 = self.arm.joints[0]

        result = ServoResult(success=False, motions=extra_motions)
        jac0 = None
        vertical0 = None
        first_obs: Observation | None = None
        base = None
        recall = None
        if self.memory is not None:
            recall = self.memory.recall(p0)
        if recall is not None and self._recall_motion(recall, w0):
            out.used_kb = True
            result.motions += 1
            obs = first_obs = self.observer.observe()
            self._first_waist = self.arm.joints[0]
            jac0, vertical0 = recall.jacobian, recall.vertical
            if not obs.object.valid and cfg.look_again_mm > 0:
                # The hand, now over the object, hides it in a camera: its last sighting
                # was before the recall motion's waist turn, too far to bridge. Look from
                # above: at this waist it does not move in the images, so the bridge is exact.
                # With a recalled vertical the goal needs no arm pose, so the arm stays up
                # there and the first step goes from it (one motion fewer).
                obs, base = self.servo.look_from_above(result, cfg.look_again_mm, self.track,
                                                       before=obs if vertical0 is not None else None)
        goal = HoverGoal(cfg.hover_mm, cfg.probe_mm, cfg.probe_below_px, vertical0)
        result = self.servo.run(goal, obs, jac0, result, track=self.track, base=base)
        reapproaches = cfg.reapproaches
        if not result.success and reapproaches > 0 and result.reason and "joint limit" in result.reason:
            log.info("approach ran into the joint limits (%s): again from the ready pose", result.reason)
            reapproaches -= 1
            obs = self._look_again_from_ready(result)
            goal = HoverGoal(cfg.hover_mm, cfg.probe_mm, cfg.probe_below_px, None)
            result.success, result.reason = False, ""
            result = self.servo.run(goal, obs, None, result, track=self.track)
        self._report_approach(out, result, first_obs)
        if not result.success:
            out.reason = f"approach failed: {result.reason}"
            return
        out.recall_close = out.used_kb and result.motions == 1
        out.approach_seconds = self.clock.now() - self._t0
        self._phase("approached", out)
        while True:
            q = self.arm.joints
            control = (q[0] - w0, q[1], q[2])
            if result.observation is None or result.jacobian is None:  # a successful servo always has both
                raise RuntimeError("the servo reported success without an observation and a Jacobian")
            try:
                secant = Descent(self.arm, self.observer, cfg, self.track, self._phase).run(out, result.observation, result.jacobian, check)
                break
            except Misaligned as off:
                if reapproaches <= 0:
                    out.reason, secant = off.reason, off.secant
                    break
                reapproaches -= 1
                log.info("%s: approaching again with the vertical just measured", off.reason)
                result = self._reapproach_from_above(out, off, result)
                if not result.success:
                    out.reason = f"approach failed after {off.reason}: {result.reason}"
                    secant = off.secant
                    break
        if self.memory is not None:
            # Learned once the descent has measured the vertical at the target (or, if it
            # did not get that far, with the approach's own measurement).
            vertical = secant if secant is not None else (goal.vertical if goal.measured or goal.recalled else None)
            out.learned_points = self.memory.learn(p0, control, recalled=recall if out.used_kb else None,
                                                   recalled_was_close=out.recall_close, jacobian=result.jacobian,
                                                   vertical=vertical)
            if self.on_learned is not None:
                self.on_learned(self.memory)

    def _report_approach(self, out: GraspOutcome, result: ServoResult, first_obs: Observation | None) -> None:
        """The approach's figures into the outcome (reporting only: nothing is learned here)."""
        out.approach_motions, out.test_motions = result.motions, result.test_motions
        out.errors_px = result.errors
        if result.goal is not None and self.track.point is not None:
            # The object where the servo last had it (bridged if a finger hid it).
            out.approach_goal_px = (self.track.point + result.goal).tolist()
            if first_obs is None and result.errors:  # after the first servo step
                out.first_error_px = result.errors[min(1, len(result.errors) - 1)]
            elif first_obs is not None and result.jacobian is not None and first_obs.gripper.valid:
                # The memory keeps the servo's latest sighting: do not update it here.
                try:
                    d_first = first_obs.gripper.point("gripper") - self.track.object_point(
                        first_obs, self._first_waist, result.jacobian, update=False)
                    out.first_error_px = max_camera_error(d_first - result.goal)
                except NotVisibleError:
                    out.first_error_px = None  # the recall motion's view lacked the object
        out.final_error_px = result.error_px if result.errors else None
        out.unreachable_px = result.unreachable_px if result.errors else None

    def _look_again_from_ready(self, result: ServoResult) -> Observation:
        """Back to the ready pose, forget what was tracked, and look afresh."""
        if self.config.ready_joints is not None:
            self.arm.move_to_joints(self.config.ready_joints)
            result.motions += 1
        self.observer.reset()
        self.track.forget()
        return self.observer.observe()

    def _reapproach_from_above(self, out: GraspOutcome, off: Misaligned, result: ServoResult) -> ServoResult:
        """Up to where the descent began, look afresh (the object may have been misjudged),
        and servo to the hover goal of the vertical the descent just measured."""
        self.arm.move_straight(0.0, 0.0, off.depth_mm)
        out.grasp_motions += 1
        self.observer.reset()
        self.track.forget()
        obs = self.observer.observe()
        goal = HoverGoal(self.config.hover_mm, self.config.probe_mm, self.config.probe_below_px, off.secant)
        motions = result.motions
        again = self.servo.run(goal, obs, result.jacobian, ServoResult(success=False, motions=motions), track=self.track)
        out.approach_motions = again.motions
        out.test_motions += again.test_motions
        out.final_error_px = again.error_px if again.errors else out.final_error_px
        out.unreachable_px = again.unreachable_px if again.errors else out.unreachable_px
        return again

    def _phase(self, name: str, out: GraspOutcome) -> None:
        if self.on_phase is not None:
            self.on_phase(name, out)

    def _recall_motion(self, recall: Recalled, w0: float) -> bool:
        """Move to the recalled control words in one motion; False if they are unusable."""
        c0, c1, c2 = (float(x) for x in recall.control)
        q = self.arm.joints
        target = self.arm.model.vertical_joints(w0 + c0, c1, c2, q[4])
        if not self.arm.model.within_limits(target, margin=self.arm.model.limit_margin_deg + self.config.servo.limit_margin_deg):
            log.info("recalled control words %s leave the joint limits: trial and error instead", recall.control)
            return False
        delta = [t - s for t, s in zip(target, q)]
        if max(abs(x) for x in delta) > self.arm.model.max_move_deg:
            log.info("recalled motion exceeds the arm's move cap: trial and error instead")
            return False
        self.arm.move_joints(delta)
        return True
