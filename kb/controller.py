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

The steps and who owns what: the controller makes the grasp's :class:`GraspContext` at
the first sighting (the object's track among it) and hands it to each step, the approach
(``kb.approach``) and the descent (``kb.grasp_descent``, which runs the servo onto the
grasp point); each returns its own result, and only the controller turns the results
into the :class:`GraspOutcome` and teaches the memory. No step knows the controller.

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

from .approach import Approach, ApproachResult, FirstView
from .grasp_descent import Descent, DescentResult
from .grasp_types import GraspCheck, GraspConfig, GraspContext
from .memory import DescentRecall, Lesson, Memory, Recalled
from .object_memory import ObjectMemory
from .goals import vertical_image_velocity
from .servo import ServoResult
from .servo_maths import max_camera_error, split_uv
from .turret import TurretObserver

log = logging.getLogger(__name__)


#: Ready pose of every grasp: gripper vertical 150 mm above the table, straight ahead
#: (used on the twin and on a real arm, so a base learned on one has the other's geometry).
READY_XYZ_MM = (0.0, 400.0, 150.0)


def ready_joints(model: RobotModel, xyz_mm: tuple[float, float, float] = READY_XYZ_MM) -> tuple[float, ...]:
    """Joint angles of the ready pose (0.1 deg, as they go on the wire)."""
    return tuple(round(x, 1) for x in model.inverse_vertical(*xyz_mm))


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
    #: Stereo looks the grasp took (each a frame time on a real arm), and whether its
    #: descent went straight down to the depth the memory recalled.
    looks: int = 0
    straight_descent: bool = False
    #: The recall motion was undone (it left the gripper further from the goal).
    recall_undone: bool = False
    #: The approach's last step was made on the straight descent's way down (counted
    #: in ``approach_motions`` and, as the descent's motion, in ``grasp_motions``).
    last_step_down: bool = False


#: The ready pose's key among the start poses (the others: indices of ``start_looks_mm``).
READY = -1


class GraspController:
    """Grasps with a memory (a strategy of ``kb.strategies``: whoever holds a bare
    ``KnowledgeBase`` wraps it in ``PaperMemory``) or, without one, by trial and error only."""

    def __init__(
        self,
        arm: Arm,
        observer: Observer,
        memory: Memory | None = None,
        config: GraspConfig | None = None,
        *,
        clock: Clock | None = None,
        on_learned: Callable[[Memory], None] | None = None,
        on_phase: Callable[[str, GraspOutcome], None] | None = None,
    ) -> None:
        self.arm = arm
        self.observer: TurretObserver = TurretObserver(observer, arm)
        self.config = config or GraspConfig()
        self.memory: Memory | None = memory
        self.clock = clock or RealClock()
        self.on_learned = on_learned
        #: Called with "approached", "at_grasp" and "lifted": where evaluation code (the
        #: campaign on the twin) may look at ground truth. The controller learns nothing back.
        self.on_phase = on_phase
        #: The steps, one each for every grasp (the approach keeps its servo's latest
        #: Jacobian from grasp to grasp; the descent makes a grasp servo per grasp).
        self.approach = Approach(arm, self.observer, self.config)
        self.descent = Descent(arm, self.observer, self.config)
        #: The ``start_looks_mm`` pose that last showed the marker clear of look-alikes
        #: (tried first next time), if any.
        self._clear_start: int | None = None
        #: Per start pose (``READY`` or an index of ``start_looks_mm``): where the marker
        #: was last seen from there, per camera (a hint for the trackers).
        self._start_seen: dict[int, list[tuple[float, float] | None]] = {}
        #: The lowest the hand was (z, mm) at the hover of any successful grasp: how low
        #: a recall motion may take it (``recall_floor_margin_mm``). None before one.
        self._hover_hand_z: float | None = None

    # -- the approach target -------------------------------------------------------------
    def key_point(self, obs: Observation) -> np.ndarray:
        """P0, the knowledge base's index point for this object."""
        return obs.object.point("object") + np.asarray(self.config.key_offset_px, dtype=float)

    # -- the cycle ----------------------------------------------------------------------
    def grasp(self, check: GraspCheck | None = None) -> GraspOutcome:
        """One whole grasp cycle. ``check`` (optional) decides success after the lift."""
        out = GraspOutcome()
        t0 = self.clock.now()
        looks0 = self.observer.looks
        try:
            self._grasp(out, check, t0)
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
            out.looks = self.observer.looks - looks0
        return out

    def _grasp(self, out: GraspOutcome, check: GraspCheck | None, t0: float) -> None:
        """The steps of one grasp, their results reported into ``out`` as they come."""
        ctx, obs, motions = self._first_sighting()
        out.object_px, out.target_px = ctx.object_px.tolist(), ctx.key_px.tolist()
        recall = None
        cfg = self.config
        # With a learned descent to follow, the approach leaves its last step to it.
        handoff = None
        if self.memory is not None:
            recall = self.memory.recall(ctx.key_px)
            if cfg.straight_after > 0 and cfg.straight_handoff_px > 0 and self.memory.recall_descent(
                    ctx.key_px, cfg.straight_after) is not None:
                handoff = cfg.straight_handoff_px
        approach, reapproaches = self._approach(out, ctx, obs, motions, recall, handoff)
        if not approach.success:
            out.reason = f"approach failed: {approach.servo.reason}"
            return
        # The recall alone: one motion, within the approach servo's own tolerance.
        out.recall_close = (out.used_kb and approach.servo.motions == 1
                            and approach.servo.error_px <= cfg.servo.tolerance_px)
        out.approach_seconds = self.clock.now() - t0
        self._phase("approached", out)
        straight = None
        goal_vertical = approach.goal.vertical if approach.goal.measured or approach.goal.recalled else None
        if self.memory is not None and self.config.straight_after > 0:
            straight = self.memory.recall_descent(ctx.key_px, self.config.straight_after, goal_vertical)
        result, control, descent = self._descend_over_the_object(out, ctx, approach, reapproaches, check, straight)
        if control is None:  # the approach, finishing what the descent could not make on its way, failed
            return
        # Learned once the descent has measured the vertical at the target (or, if it did
        # not get that far, with the approach's own measurement).
        goal = approach.goal
        vertical = descent.secant if descent.secant is not None else (goal.vertical if goal.measured or goal.recalled else None)
        self._learn(out, ctx.key_px, control, recall, result.jacobian, vertical)
        if out.success:
            q = self.arm.joints
            low = self.arm.model.hand_low_z(self.arm.model.vertical_joints(ctx.start_waist + control[0], control[1], control[2], q[4]))
            self._hover_hand_z = low if self._hover_hand_z is None else min(self._hover_hand_z, low)
        # What a straight drop did in the images is a measurement of its own: learned
        # whenever its bottom look agreed with the recall, the grasp's end aside (and
        # only when drops aim the descent: otherwise nothing reads them).
        if self.memory is not None and cfg.straight_aim_by_drops and descent.drop_px is not None:
            self.memory.learn_drop(ctx.key_px, descent.drop_px, goal_vertical)
        # Learned from measured descents only: a straight one closes on the recall's own
        # aim, and learning it would spread that aim over the neighbourhood.
        if (self.memory is not None and out.success and not descent.straight and descent.closed_depth_mm is not None
                and descent.closed_offset_px is not None):
            self.memory.learn_descent(ctx.key_px, descent.closed_depth_mm, descent.closed_offset_px, goal_vertical)

    def _approach(self, out: GraspOutcome, ctx: GraspContext, obs: Observation, motions: int,
                  recall: Recalled | None, done_px: float | None = None) -> tuple[ApproachResult, int]:
        """The recall motion (if the memory recalled usable control words), the approach
        (done ``done_px`` from its goal, if given: the descent makes its last step), and
        once more from the ready pose if it ran into the joint limits; reported into
        ``out``. The approach and the re-approaches left for the descent."""
        result = ServoResult(success=False, motions=motions)
        jacobian = vertical = None
        first: FirstView | None = None
        waist, start = self.arm.joints[0], tuple(self.arm.joints)
        if recall is not None and self._recall_motion(recall, ctx.start_waist):
            out.used_kb = True
            result.motions += 1
            self._expect_after_recall(ctx, recall, self.arm.joints[0] - waist)
            after = self.observer.observe()
            worse = self._recall_made_it_worse(ctx, obs, after, recall)
            if worse:
                # Never worse than no memory: undo the recall motion, and trial and error
                # from where the grasp started.
                log.info("the recall motion made it worse (%s): back to where the grasp started, trial and error from there", worse)
                self.arm.move_to_joints(start)
                result.motions += 1
                out.recall_undone = True
                self.observer.predict("gripper", list(obs.gripper.uv))
                self.observer.predict("object", list(obs.object.uv))
                obs = self.observer.observe()
            else:
                obs = after
                first = FirstView(obs, self.arm.joints[0])
                jacobian, vertical = recall.jacobian, recall.vertical
        approach = self.approach.run(ctx, obs, result, jacobian=jacobian, vertical=vertical, first=first, done_px=done_px)
        reapproaches = self.config.reapproaches
        if reapproaches > 0 and (approach.worth_restarting or (not approach.success and "convergence" in (approach.servo.reason or ""))):
            # (A servo that did not converge on a recalled Jacobian, or on the one kept from
            # the last grasp: with one measured anew from the start pose it may.)
            log.info("approach failed (%s): again from where the grasp started", approach.servo.reason)
            reapproaches -= 1
            approach = self.approach.again_from_ready(ctx, approach.servo, first)
        self._report_approach(out, approach)
        return approach, reapproaches

    def _descend_over_the_object(self, out: GraspOutcome, ctx: GraspContext, approach: ApproachResult, reapproaches: int,
                                 check: GraspCheck | None, straight: DescentRecall | None = None
                                 ) -> tuple[ServoResult, tuple[float, float, float] | None, DescentResult]:
        """The descent from the hover ``result`` reached (straight down to the recalled
        depth if ``straight``, the first time, making the approach's last step on the way
        if it left one); approached again from above (at most ``reapproaches`` times)
        while the descent finds the gripper beside the object. The last approach, its
        control words (the hover, relative to the start waist; None if the approach
        failed finishing a step the descent could not make) and the last descent."""
        result, last_step = approach.servo, None
        if straight is not None:
            result, last_step = self._last_step(out, ctx, approach)
            if not result.success:
                return result, None, DescentResult(reason=out.reason)
        while True:
            q = self.arm.joints
            if result.observation is None or result.jacobian is None:  # a successful servo always has both
                raise RuntimeError("the servo reported success without an observation and a Jacobian")
            descent = self._descend(out, ctx, result.observation, result.jacobian, check, straight, last_step)
            if descent.hover_joints is not None:  # the hover its last step, made on the way down, reached
                q = descent.hover_joints
            control = (q[0] - ctx.start_waist, q[1], q[2])
            if straight is not None and descent.straight and not out.success and descent.closed_depth_mm is not None:
                # The straight descent closed where the recall said and the object did not
                # come up: back to the hover and measure the descent, as without the recall.
                log.info("straight descent missed (%s): back to the hover to measure the descent", out.reason)
                self.arm.move_to_joints(q)
                out.grasp_motions += 1
                out.reason = ""
                descent = self._descend(out, ctx, self.observer.observe(), result.jacobian, check)
            straight = None
            if not descent.misaligned:
                break
            if reapproaches <= 0:
                out.reason = descent.reason
                break
            reapproaches -= 1
            log.info("%s: approaching again with the vertical just measured", descent.reason)
            result = self._reapproach_from_above(out, ctx, descent, result)
            if not result.success:
                out.reason = f"approach failed after {descent.reason}: {result.reason}"
                break
        return result, control, descent

    def _last_step(self, out: GraspOutcome, ctx: GraspContext, approach: ApproachResult
                   ) -> tuple[ServoResult, tuple[np.ndarray, tuple[float, ...]] | None]:
        """What the approach (done short of its goal, ``straight_handoff_px``) leaves for
        the straight descent to make on its way down: its last step, or nothing if it
        is within the servo's tolerance already. A step the descent may not make (too
        far sideways, off the limits) the approach makes, to its own tolerance."""
        result = approach.servo
        remaining = result.remaining_px
        if remaining is None or result.observation is None or result.jacobian is None or \
                max_camera_error(remaining) <= self.config.servo.tolerance_px:
            return result, None
        step = self.descent.last_step(result.observation, result.jacobian, remaining)
        if step is not None:
            return result, step
        finished = self.approach.finish(ctx, approach)
        self._report_approach(out, finished)
        if not finished.success:
            out.reason = f"approach failed: {finished.servo.reason}"
        return finished.servo, None

    def _first_sighting(self) -> tuple[GraspContext, Observation, int]:
        """From the ready pose, the gripper open, the first look at the object: the
        grasp's context, the observation, and the motions made to see both targets
        (looks from other poses if the first one missed a target)."""
        cfg = self.config
        if cfg.ready_joints is not None and tuple(self.arm.joints) != tuple(cfg.ready_joints):
            self.arm.move_to_joints(cfg.ready_joints)
        self.arm.ensure_gripper_open()
        self.observer.reset()  # a new grasp, a new object: trackers start with a full search
        obs = self._look(READY)
        self._remember_start(READY, obs)
        motions = 0
        if not (obs.object.valid and obs.gripper.valid) and cfg.start_looks_mm:
            obs, motions = self._look_from_elsewhere(obs)
        elif any(obs.gripper.crowded) and cfg.start_looks_mm:
            obs, motions = self._look_from_elsewhere(obs, clear=True)
        o = obs.object.point("object")
        obs.gripper.point("gripper")
        track = ObjectMemory()
        track.object_point(obs, self.arm.joints[0], None)  # the first sighting
        return (GraspContext(track, o, self.key_point(obs), self.arm.joints[0], tuple(self.arm.joints), tuple(obs.gripper.uv)),
                obs, motions)

    def _look(self, pose: int | None = None) -> Observation:
        """An observation, looked at again (``relooks``) until both targets are seen: a
        dropped or glitched frame is not the end. At start pose ``pose`` each look is
        told where the marker stood there before (:meth:`_predict_start`): a tracker
        drops its window on an ambiguous view."""
        if pose is not None:
            self._predict_start(pose)
        obs = self.observer.observe()
        for _ in range(self.config.servo.relooks):
            if obs.gripper.valid and obs.object.valid:
                break
            if pose is not None and pose in self._start_seen:
                self._predict_start(pose)
            obs = self.observer.observe()
        return obs

    def _look_from_elsewhere(self, obs: Observation, clear: bool = False) -> tuple[Observation, int]:
        """The first look from the ready pose missed a target (``obs``), or (``clear``) saw
        the marker crowded by a look-alike: look from the ``start_looks_mm`` poses in turn
        until one sees both (and, if ``clear``, the marker clear of look-alikes); the grasp
        starts there. The pose that was clear last time is tried first (the look-alikes
        stand still; only the object moves between grasps). With ``clear`` and no clear
        pose, the grasp starts at the clearest other pose that saw both (the ready pose
        if none did). The last look and the motions made."""
        # (With ``clear`` and no clear pose: the other pose that saw both with the marker
        # farthest from a look-alike, over their radii, before the ready pose.)
        x, y = self.arm.model.forward(self.arm.joints)[:2]
        reach = float(np.hypot(x, y))
        out_dir = np.array([x, y]) / reach if reach > 0 else np.zeros(2)
        at = np.zeros(3)
        motions = 0
        fallback, fallback_pose, clearance = None, READY, 0.0  # the clearest start pose that saw both, crowded
        order = sorted(range(len(self.config.start_looks_mm)), key=lambda i: i != self._clear_start)
        for i in order:
            out_mm, up_mm = self.config.start_looks_mm[i]
            goal = np.array([out_mm * out_dir[0], out_mm * out_dir[1], up_mm])
            try:
                self.arm.move_straight(*(goal - at))
            except LimitError:
                continue
            if clear:
                why = "crowded by a look-alike in camera(s) " + ", ".join(str(c + 1) for c in (0, 1) if obs.gripper.crowded[c])
                log.info("gripper %s at the start: looking from %+.0f mm out, %+.0f mm up", why if any(obs.gripper.crowded) else "crowded",
                         out_mm, up_mm)
            else:
                lost = obs.object if not obs.object.valid else obs.gripper
                log.info("%s not seen at the start (%s): looking from %+.0f mm out, %+.0f mm up", "object" if lost is obs.object else "gripper",
                         "; ".join(r for r in lost.reasons if r), out_mm, up_mm)
            at = goal
            motions += 1
            obs = self._look(i)
            self._remember_start(i, obs)
            if obs.object.valid and obs.gripper.valid:
                if not any(obs.gripper.crowded):
                    self._clear_start = i
                    break
                if fallback is None or min(obs.gripper.clearance) > clearance:
                    fallback, fallback_pose, clearance = goal, i, min(obs.gripper.clearance)
                if not clear:
                    break
        else:
            if fallback is None and clear:
                fallback = np.zeros(3)  # the ready pose, crowded there too
            if fallback is not None and not np.array_equal(fallback, at):
                log.info("the marker stands crowded by look-alikes from every start pose: starting from the clearest")
                self.arm.move_straight(*(fallback - at))
                motions += 1
                obs = self._look(fallback_pose)
        return obs, motions

    def _predict_start(self, pose: int) -> None:
        """Before a look from start pose ``pose`` (an index of ``start_looks_mm``, or
        ``READY``): where the marker was seen from there last (the same joints,
        the same place in the images while the cameras stay put), else the trackers are
        told it moved unseen (after an arm motion) or left as they are."""
        seen = self._start_seen.get(pose)
        if seen is not None:
            self.observer.back_at("gripper", seen)
        elif pose != READY:
            self.observer.moved_unseen("gripper")  # nobody knows where the marker went in the images

    def _remember_start(self, pose: int, obs: Observation) -> None:
        """After a look from start pose ``pose``: where the marker stood, if it was seen
        in both cameras (crowded or not: a look-alike beside it does not move it)."""
        if obs.gripper.valid:
            self._start_seen[pose] = list(obs.gripper.uv)

    def _descend(self, out: GraspOutcome, ctx: GraspContext, obs: Observation, jacobian: np.ndarray,
                 check: GraspCheck | None, straight: DescentRecall | None = None,
                 last_step: tuple[np.ndarray, tuple[float, ...]] | None = None) -> DescentResult:
        """The descent from the hover the approach reached (its last view and Jacobian).
        Its figures go into ``out`` before each phase callback and at its end, an error's
        included."""
        result = DescentResult()
        motions_before = out.grasp_motions

        def report() -> None:
            out.grasp_motions = motions_before + result.motions
            if result.hover_lateral_px is not None:
                out.hover_lateral_px = result.hover_lateral_px
            if result.grasp_error_px is not None:
                out.grasp_error_px = result.grasp_error_px
            out.held_in_images, out.success = result.held_in_images, result.success
            if not result.misaligned:  # a misaligned descent's reason is the controller's to give
                out.reason = result.reason

        def phase(name: str) -> None:
            report()
            self._phase(name, out)

        try:
            self.descent.run(result, ctx, obs, jacobian, check, phase, recalled=straight, last_step=last_step)
        finally:
            out.straight_descent = result.straight
            if result.last_step_down and not out.last_step_down:  # the approach's motion, made on the way down
                out.last_step_down = True
                out.approach_motions += 1
            report()
        return result

    def _reapproach_from_above(self, out: GraspOutcome, ctx: GraspContext, off: DescentResult,
                               previous: ServoResult) -> ServoResult:
        """Up to where the misaligned descent began, and the approach again from there
        (its motions counted on from the ``previous`` approach's)."""
        self.arm.move_straight(0.0, 0.0, off.depth_mm)
        out.grasp_motions += 1
        again = self.approach.again_from_above(ctx, off.secant, previous, hover_uv=off.hover_uv)
        out.approach_motions = again.servo.motions + int(out.last_step_down)
        out.test_motions += again.servo.test_motions
        out.final_error_px = again.servo.error_px if again.servo.errors else out.final_error_px
        out.unreachable_px = again.servo.unreachable_px if again.servo.errors else out.unreachable_px
        return again.servo

    def _report_approach(self, out: GraspOutcome, approach: ApproachResult) -> None:
        """The approach's figures into the outcome (reporting only: nothing is learned here)."""
        result = approach.servo
        out.approach_motions, out.test_motions = result.motions, result.test_motions
        out.errors_px = result.errors
        out.approach_goal_px, out.first_error_px = approach.goal_px, approach.first_error_px
        out.final_error_px = result.error_px if result.errors else None
        out.unreachable_px = result.unreachable_px if result.errors else None

    def _learn(self, out: GraspOutcome, p0: np.ndarray, control: tuple[float, float, float], recall: Recalled | None,
               jacobian: np.ndarray | None, vertical: np.ndarray | None) -> None:
        """Teach the memory (if any) this grasp: the control words at the hover for P0."""
        if self.memory is None:
            return
        out.learned_points = self.memory.learn(Lesson(p0, control, hover_mm=self.config.hover_mm,
                                                      recalled=recall if out.used_kb else None,
                                                      recalled_was_close=out.recall_close, jacobian=jacobian,
                                                      vertical=vertical))
        if self.on_learned is not None:
            self.on_learned(self.memory)

    def _phase(self, name: str, out: GraspOutcome) -> None:
        if self.on_phase is not None:
            self.on_phase(name, out)

    def _recall_made_it_worse(self, ctx: GraspContext, before: Observation, after: Observation, recall: Recalled) -> str:
        """Why the view ``after`` the recall motion is further from the hover goal than the
        view ``before`` it (the larger camera's error against ``hover_mm * v``, v the
        recalled vertical or the recalled Jacobian's), or "" if it is not or cannot be
        told. Both targets out of sight after it counts as worse."""
        if not (after.gripper.valid or after.object.valid):
            return "both targets out of sight"
        if recall.jacobian is None or not (before.gripper.valid and before.object.valid and after.gripper.valid):
            return ""
        j = np.asarray(recall.jacobian, dtype=float)
        v = recall.vertical if recall.vertical is not None else vertical_image_velocity(j, self.arm)
        goal = self.config.hover_mm * np.asarray(v, dtype=float)
        o1 = (after.object.point("object") if after.object.valid
              else np.asarray(ctx.object_px, dtype=float) - j[:, 0] * (self.arm.joints[0] - ctx.start_waist))
        e0 = max_camera_error(before.gripper.point("gripper") - before.object.point("object") - goal)
        e1 = max_camera_error(after.gripper.point("gripper") - o1 - goal)
        return f"{e1:.0f} px from the hover goal after it, {e0:.0f} px before" if np.isfinite(e1) and e1 > e0 else ""

    def _expect_after_recall(self, ctx: GraspContext, recall: Recalled, turn: float) -> None:
        """Tell the observer where the recall motion (a waist ``turn``, deg) should have
        put the targets: the object moved by the waist column of the recalled Jacobian
        (the cameras turn with the waist), the gripper at the hover goal above it. A
        hint for the trackers among look-alikes (the motion is a long one); nothing is
        said without a recalled Jacobian."""
        if recall.jacobian is None:
            return
        j = np.asarray(recall.jacobian, dtype=float)
        o = np.asarray(ctx.object_px, dtype=float) - j[:, 0] * turn
        v = recall.vertical if recall.vertical is not None else vertical_image_velocity(j, self.arm)
        g = o + self.config.hover_mm * np.asarray(v, dtype=float)
        if np.all(np.isfinite(g)) and np.all(np.isfinite(o)):
            self.observer.predict("gripper", split_uv(g))
            self.observer.predict("object", split_uv(o))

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
        try:
            self.arm.model.check_joint_path(q, target, "the recalled motion")
        except LimitError as exc:
            log.info("%s: trial and error instead", exc)
            return False
        if self._hover_hand_z is not None:
            low, _ = self.arm.model.lowest_hand_on_path(q, target)
            if low < self._hover_hand_z - self.config.recall_floor_margin_mm:
                log.info("recalled motion takes the hand to z = %.0f mm, %.0f mm below the lowest hover's: trial and error "
                         "instead", low, self._hover_hand_z - low)
                return False
        self.arm.move_joints(delta)
        return True
