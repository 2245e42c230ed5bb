"""The approach: from the first sighting to ``hover_mm`` above the object, in the images.

The approach servo (``kb.servo``) drives d = G - O to the hover goal (``kb.goals``) from
where the grasp left the arm: the ready pose, or where the recalled control words moved
it. After that recall motion the hand may hide the object in a camera: it is looked at
from above first (and the arm stays up there when the goal needs no arm pose). It starts
again in two ways: from the ready pose when the servo ran into the joint limits, and from
the hover height with the vertical the descent just measured when the descent found the
gripper beside the object (``kb.grasp_descent``).

The approach servo is one for all grasps and keeps its latest Jacobian and hint from one
to the next (``kb.servo``); the object's track is the grasp's (:class:`GraspContext`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from movemaster.arm import Arm
from vision.errors import NotVisibleError
from vision.observation import Observation, Observer

from .goals import HoverGoal
from .grasp_types import GraspConfig, GraspContext
from .servo import ServoResult, TrialAndError
from .servo_maths import max_camera_error, split_uv


@dataclass(frozen=True)
class FirstView:
    """The view right after the recall motion and the waist it was seen at: how close
    the recalled control words brought the gripper (:attr:`ApproachResult.first_error_px`)."""

    observation: Observation
    waist: float


@dataclass
class ApproachResult:
    """What an approach did: the servo's result (its motions count the whole approach,
    the first look's included), the hover goal, and two figures for the report."""

    servo: ServoResult
    goal: HoverGoal
    #: Where the gripper was to go (px): the object where the servo last had it (bridged
    #: if a finger hid it) plus the goal.
    goal_px: list[float] | None = None
    #: The error after the recall motion, or (no recall) after the servo's first step (px).
    first_error_px: float | None = None

    @property
    def success(self) -> bool:
        return self.servo.success

    @property
    def hit_joint_limits(self) -> bool:
        """Failed on the joint limits: worth starting again from the ready pose."""
        return not self.servo.success and bool(self.servo.reason) and "joint limit" in self.servo.reason

    @property
    def worth_restarting(self) -> bool:
        """Failed where a fresh start from the pose that first saw both targets may not:
        on the joint limits, with sight lost (the marker behind the arm, or among
        look-alikes, at a pose the servo or a recall went to), or diverged (on a wrong Jacobian)."""
        reason = self.servo.reason or ""
        return not self.servo.success and (self.hit_joint_limits or reason.startswith(("lost sight", "diverged")))


class Approach:
    """The approach of every grasp (see the module docstring)."""

    def __init__(self, arm: Arm, observer: Observer, config: GraspConfig) -> None:
        self.arm, self.observer, self.config = arm, observer, config
        self.servo = TrialAndError(arm, observer, config.servo, lookout=config.ready_joints)

    def run(self, ctx: GraspContext, obs: Observation, result: ServoResult, *, jacobian: np.ndarray | None = None,
            vertical: np.ndarray | None = None, first: FirstView | None = None,
            done_px: float | None = None) -> ApproachResult:
        """To the hover goal from the view ``obs``; ``result`` holds the motions made so far.
        ``jacobian`` and ``vertical``: recalled (else measured); ``first``: the view after
        the recall motion (``obs`` itself), if one was made; ``done_px``: done this close,
        the descent correcting the rest (:attr:`ServoResult.remaining_px`) on its way."""
        cfg = self.config
        base = None
        if first is not None and not obs.object.valid and cfg.look_again_mm > 0:
            # The hand, now over the object, hides it in a camera: its last sighting was
            # before the recall motion's waist turn, too far to bridge. Look from above:
            # at this waist it does not move in the images, so the bridge is exact. With
            # a recalled vertical the goal needs no arm pose, so the arm stays up there
            # and the first step goes from it (one motion fewer).
            obs, base = self.servo.look_from_above(result, cfg.look_again_mm, ctx.track,
                                                   before=obs if vertical is not None else None)
        goal = HoverGoal(cfg.hover_mm, cfg.probe_mm, cfg.probe_below_px, vertical)
        result = self.servo.run(goal, obs, jacobian, result, track=ctx.track, base=base, done_px=done_px)
        return self._result(ctx, result, goal, first)

    def finish(self, ctx: GraspContext, previous: ApproachResult) -> ApproachResult:
        """The approach that stopped short of its goal (``done_px``) on to the servo's own
        tolerance, from its last view and Jacobian, its motions counted on."""
        servo = previous.servo
        servo.success, servo.reason = False, ""
        result = self.servo.run(previous.goal, servo.observation, servo.jacobian, servo, track=ctx.track)
        return self._result(ctx, result, previous.goal, None)

    def again_from_ready(self, ctx: GraspContext, result: ServoResult, first: FirstView | None) -> ApproachResult:
        """After the servo ran into the joint limits or lost sight: back to where the grasp
        first saw both targets (the ready pose, or the start pose that saw them), look afresh and
        approach with a Jacobian measured anew, the motions counted on in ``result``."""
        cfg = self.config
        start = ctx.start_joints if ctx.start_joints is not None else cfg.ready_joints
        if start is not None:
            self.arm.move_to_joints(start)
            result.motions += 1
        seen = ctx.start_gripper_uv if ctx.start_joints is not None else None
        # The object at rest, the waist where it first saw it: the object is where the
        # first sighting saw it (a look-alike of its colour elsewhere is not it).
        obj = split_uv(ctx.object_px) if ctx.start_joints is not None else None
        obs = self._look_afresh(ctx, gripper_at=list(seen) if seen is not None else None, object_at=obj)
        goal = HoverGoal(cfg.hover_mm, cfg.probe_mm, cfg.probe_below_px, None)
        result.success, result.reason = False, ""
        result = self.servo.run(goal, obs, None, result, track=ctx.track)
        return self._result(ctx, result, goal, first)

    def again_from_above(self, ctx: GraspContext, vertical: np.ndarray | None, previous: ServoResult, *,
                         hover_uv: list[tuple[float, float] | None] | None = None) -> ApproachResult:
        """After the descent found the gripper beside the object, the arm back up at the
        hover height: look afresh (the object may have been misjudged) and servo to the
        hover goal of the ``vertical`` the descent measured, from the previous approach's
        Jacobian, its motions counted on from the previous approach's. ``hover_uv``: where
        the descent saw the marker up there (per camera), so among look-alikes the fresh
        look finds it where it was (:meth:`~vision.observation.Observer.back_at`)."""
        cfg = self.config
        obs = self._look_afresh(ctx, gripper_at=hover_uv)
        goal = HoverGoal(cfg.hover_mm, cfg.probe_mm, cfg.probe_below_px, vertical)
        again = self.servo.run(goal, obs, previous.jacobian, ServoResult(success=False, motions=previous.motions),
                               track=ctx.track)
        return self._result(ctx, again, goal, None)

    def _look_afresh(self, ctx: GraspContext, gripper_at: list[tuple[float, float] | None] | None = None,
                     object_at: list[tuple[float, float] | None] | None = None) -> Observation:
        """Forget what was tracked (the observer's trackers and the grasp's object track) and
        look; ``gripper_at``, ``object_at``: where the marker and the object were seen at this
        pose (per camera), told to the observer after the reset."""
        self.observer.reset()
        ctx.track.forget()
        for name, uv in (("gripper", gripper_at), ("object", object_at)):
            if uv is not None:
                self.observer.back_at(name, uv)
        return self.observer.observe()

    def _result(self, ctx: GraspContext, result: ServoResult, goal: HoverGoal, first: FirstView | None) -> ApproachResult:
        """The approach's result with its figures, read from the object's track as the servo left it."""
        out = ApproachResult(result, goal)
        point = ctx.track.point
        if result.goal is None or point is None:
            return out
        out.goal_px = (point + result.goal).tolist()
        if first is None and result.errors:  # after the first servo step
            out.first_error_px = result.errors[min(1, len(result.errors) - 1)]
        elif first is not None and result.jacobian is not None and first.observation.gripper.valid:
            # The track keeps the servo's latest sighting: do not update it here.
            try:
                d_first = first.observation.gripper.point("gripper") - ctx.track.object_point(
                    first.observation, first.waist, result.jacobian, update=False)
                out.first_error_px = max_camera_error(d_first - result.goal)
            except NotVisibleError:
                out.first_error_px = None  # the recall motion's view lacked the object
        return out
