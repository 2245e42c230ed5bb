"""The trial-and-error approach (after Graefe 1995): image-based servoing with test motions.

The controlled variables are the three control words (waist, shoulder, elbow; the wrist
pitch follows the vertical-gripper rule). The servo watches ``d = G - O``, the 4-D
image-space difference between the gripper marker G and the object O in both cameras,
and drives it to a goal offset supplied by the caller. Working on the *difference*
matters: the cameras turn with the waist, so a waist motion moves the object in the
images and leaves the gripper where it is.

* A 4x3 Jacobian of ``d`` with respect to the control words is measured by one test
  motion per degree of freedom, or supplied (recalled from the knowledge base).
* Steps are damped least squares toward the goal, capped per joint, shrunk to stay
  inside the joint limits.
* Every motion corrects the Jacobian (Broyden's rank-one update); when progress stalls
  it is measured afresh by new test motions.
* Done when the gripper is within the tolerance of its goal in both images.

Nothing here knows the cameras' parameters: only the arm's joint interface and images.

What belongs to whom: the servo (:class:`TrialAndError`) is one arm, one observer and one
set of settings, and keeps from run to run only its latest Jacobian estimate and the
hint it last gave the observer. The object's track (:class:`~kb.object_memory.ObjectMemory`)
is the caller's, handed to every run. Everything else lives for one run (:class:`_Run`):
the result it fills, the last pose where both targets were seen, the pose the next step
starts from while the arm looks from above, and the loop's progress (:class:`_Progress`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from movemaster.arm import Arm
from movemaster.errors import LimitError
from movemaster.model import RESOLUTION
from vision.errors import NotVisibleError
from vision.observation import Observation, Observer

from .goals import ProbingGoal, ServoGoal
from .object_memory import ObjectMemory
from .servo_config import ServoConfig
from .servo_maths import (
    broyden_update,
    camera_weights,
    hidden_not_ambiguous,
    limited_step,
    max_camera_error,
    reachable_part,
    split_uv,
    untrusted,
)

log = logging.getLogger(__name__)


@dataclass
class ServoResult:
    """What one approach did."""

    success: bool
    motions: int = 0
    test_motions: int = 0
    remeasurements: int = 0
    error_px: float = float("inf")
    first_error_px: float | None = None
    jacobian: np.ndarray | None = None
    observation: Observation | None = None
    reason: str = ""
    errors: list[float] = field(default_factory=list)
    goal: np.ndarray | None = None
    relooks: int = 0  # looks again without motion (a target not seen, or not trusted)
    resights: int = 0  # looks from above at an object a finger hid
    returns: int = 0  # motions back to the last pose where both targets were seen
    roll_turns: int = 0  # wrist-roll turns to look past a finger
    bridged_looks: int = 0  # looks whose gripper was taken where the step should have put it in a camera
    locked_steps: int = 0  # steps made with a joint held, the full step leaving the limits
    #: The part of the last error no motion could change (px, :func:`reachable_part`):
    #: ``error_px`` is the rest.
    unreachable_px: float = 0.0
    #: The last error itself (d - goal, px, u1 v1 u2 v2, that part set aside): what a
    #: run that stopped short (``done_px``) leaves for the caller's next motion to correct.
    remaining_px: np.ndarray | None = None


UV = list[tuple[float, float] | None]  # per camera: (u, v), or None where there is no guess


class Hint(NamedTuple):
    """Where the gripper and the object should appear at the pose the arm is at, per
    camera, and how sure that is: ``exact`` when it is where both were seen at the pose
    the arm is back at (:meth:`~vision.observation.Observer.back_at`), else a
    prediction from the motion made (:meth:`~vision.observation.Observer.predict`)."""

    gripper: UV | None
    object: UV | None
    exact: bool = False


class Look(NamedTuple):
    """What a look from above leaves: the observation to go on from and, if the arm
    stayed up there, the pose the servo's next step starts from (``base`` of :meth:`TrialAndError.run`)."""

    observation: Observation
    base: tuple[float, ...] | None = None


def step_within_limits(arm: Arm, pose: tuple[float, ...], dq: np.ndarray, margin_deg: float) -> bool:
    """The control-word step ``dq`` from ``pose`` ends inside the joint limits, ``margin_deg``
    beyond the arm's own margin (the wrist pitch following the vertical-gripper rule), and
    the hand stays above the table all along its joint-interpolated path (the arm refuses
    the motion otherwise: :meth:`movemaster.model.RobotModel.check_joint_path`)."""
    target = np.array(pose, dtype=float) + np.array(arm.vertical_delta(*dq))
    if not arm.model.within_limits(target, margin=arm.model.limit_margin_deg + margin_deg):
        return False
    try:
        arm.model.check_joint_path(pose, target)
    except LimitError:
        return False
    return True


def turn_roll(arm: Arm, config: ServoConfig, roll0: float, done: int) -> int | None:
    """Turn the wrist roll to the next of ``config.roll_turns_deg`` (from ``roll0``) after
    the ``done`` already tried, skipping those outside the joint limits: the gripper's
    marker, on the roll axis, stays where it is while the fingers move out of a camera's
    line of sight. The number tried then (one motion made), or None when none is left."""
    model = arm.model
    while done < len(config.roll_turns_deg):
        q = list(arm.joints)
        q[4] = roll0 + config.roll_turns_deg[done]
        done += 1
        if not model.within_limits(q, margin=model.limit_margin_deg + config.limit_margin_deg):
            continue
        try:
            arm.move_to_joints(q)
        except LimitError:
            continue
        log.info("gripper not seen: wrist roll turned to %.0f deg to look past the fingers", q[4])
        return done
    return None


class TrialAndError:
    """The servo. ``goal(obs, jacobian, arm)`` gives the wanted value of d = G - O.

    ``lookout``: joints from which the object is seen clear of the arm (the grasp's ready
    pose): :meth:`look_from_above` looks from their height when a lift is not enough.
    """

    def __init__(self, arm: Arm, observer: Observer, config: ServoConfig | None = None, *,
                 lookout: tuple[float, ...] | None = None) -> None:
        self.arm = arm
        self.observer = observer
        self.config = config or ServoConfig()
        self.lookout = lookout
        #: The latest Jacobian estimate of d = G - O, kept from run to run: until a run has
        #: its own (given or measured) it bridges the object's gaps and places the hints.
        self.jacobian: np.ndarray | None = None
        #: Where the targets should appear at the pose the arm is at (None: no guess):
        #: given to the observer again before each look until both are seen, in this run
        #: or, if it ended first, the next.
        self.hint: Hint | None = None

    def run(
        self,
        goal: ServoGoal,
        obs: Observation | None = None,
        jacobian: np.ndarray | None = None,
        result: ServoResult | None = None,
        *,
        track: ObjectMemory | None = None,
        base: tuple[float, ...] | None = None,
        done_px: float | None = None,
    ) -> ServoResult:
        """Bring d = G - O to ``goal`` within the tolerance in both images, on points the
        vision trusts; the cameras count by how certain their points are.

        ``track``: the object's track to bridge its gaps with and keep up to date (a new
        one if not given); ``result``: counts to go on from; ``base``: the pose the first
        step starts from when the arm looked from above and stayed there (:meth:`look_from_above`);
        ``done_px``: done already this close (px), when the caller's next motion corrects
        what is left (:attr:`ServoResult.remaining_px`) on its way.

        The goal is evaluated when a Jacobian is first known and again after each fresh
        measurement, and held fixed in between: a goal that followed every Broyden
        correction would move under the servo's feet. A successful run ends at the pose
        it reports; one that fails ends wherever the arm is.
        """
        config = self.config
        if done_px is not None and done_px > config.tolerance_px:
            config = replace(config, tolerance_px=done_px, accept_px=max(done_px, config.accept_px or 0.0))
        run = _Run(self, track if track is not None else ObjectMemory(), result or ServoResult(success=False), base,
                   config)
        return run.approach(goal, obs, jacobian)

    def measure_jacobian(self, result: ServoResult, obs: Observation, scale: float = 1.0, *,
                         track: ObjectMemory | None = None) -> tuple[np.ndarray, Observation]:
        """One test motion per control word; the Jacobian of d and the last observation."""
        return _Run(self, track if track is not None else ObjectMemory(), result).measure_jacobian(obs, scale)

    def look_from_above(self, result: ServoResult, up_mm: float, track: ObjectMemory,
                        before: Observation | None = None) -> Look:
        """Look at the object from out of the cameras' line of sight to it (:meth:`_Run.look_from_above`)."""
        return _Run(self, track, result).look_from_above(up_mm, before)


@dataclass
class _Progress:
    """The approach loop's state: the view and d = G - O it goes on from, the Jacobian,
    the goal's value, and the counts that decide its next move."""

    obs: Observation
    d: np.ndarray
    jac: np.ndarray
    target: np.ndarray
    refined: bool  # the goal evaluated once more near it (ServoConfig.refine_goal_below_px)
    stalls: int = 0  # motions in a row without progress
    trust_looks: int = 0  # looks again at a point close enough but not trusted
    resights: int = 0  # looks from above at an object hidden in a camera
    shorter: float = 1.0  # the next step's length, halved after each that lost sight
    best: float = float("inf")  # the smallest error toward the goal's present value (px)
    best_for: np.ndarray | None = None  # that value: a goal evaluated anew starts the count again


class _Run:
    """One run of a servo: an approach, a look from above, or a measurement.

    It works on the caller's object track and fills the caller's result; its own are the
    last pose where both targets were seen (and where they were there), and ``base``, the
    pose the next step starts from while the arm is up where it looked from above."""

    def __init__(self, servo: TrialAndError, track: ObjectMemory, result: ServoResult,
                 base: tuple[float, ...] | None = None, config: ServoConfig | None = None) -> None:
        self.servo, self.arm, self.observer = servo, servo.arm, servo.observer
        self.config = config or servo.config
        self.track, self.result, self.base = track, result, base
        self.last_seen: tuple[float, ...] | None = None  # joints of the last view of both targets
        self.bridged = 0  # looks in a row whose gripper was bridged in a camera (see :meth:`_bridged`)
        self.seen_at: list[list[tuple[float, float] | None] | None] | None = None  # both targets there

    # -- where the arm is ---------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, ...]:
        """The joints the next step starts from: where the arm is, or the pose it looked
        from above from and has not come back to."""
        return self.base if self.base is not None else tuple(self.arm.joints)

    def settle(self) -> None:
        """Back to the pose the next step starts from, if the arm stayed above it: before
        any motion or look that is not that step."""
        if self.base is not None:
            base, self.base = self.base, None
            self.arm.move_to_joints(base)
            self.result.motions += 1

    def feasible(self, dq: np.ndarray) -> bool:
        return step_within_limits(self.arm, self.pose, dq, self.config.limit_margin_deg)

    def move(self, dq: np.ndarray) -> None:
        """Execute a control-word step from :attr:`pose` (in one motion from above, if the
        arm stayed there)."""
        if self.base is not None:
            base, self.base = self.base, None
            self.arm.move_to_joints([b + x for b, x in zip(base, self.arm.vertical_delta(*(float(x) for x in dq)))])
            return
        self.arm.move_vertical(*(float(x) for x in dq))

    def probe_motion(self, lengths: tuple[float, ...]) -> float:
        """A goal's vertical probe motion: the first of ``lengths`` (mm, up positive) the
        joint limits allow; its length."""
        for dz in lengths:
            try:
                self.arm.move_straight(0.0, 0.0, dz)
            except LimitError:
                continue
            return dz
        raise LimitError("no room for a vertical probe motion within the joint limits")

    # -- what the cameras see -------------------------------------------------------------
    def judged(self, error: np.ndarray, jacobian: np.ndarray) -> tuple[np.ndarray, float]:
        """The error the servo steps and stops on, and the part of it set aside (px).

        Where the object's point was seen, or carried at the waist it was seen at, only
        its part motions can change (:func:`reachable_part`). A point carried over a waist
        turn is the sighting moved by the Jacobian's waist column, and that column's
        error is off the reachable set too: there the whole error counts, so the servo
        stalls on it and looks again from above, as it must."""
        if not self.config.set_aside_unreachable or self.track.carry_deg >= ObjectMemory.REJOIN_WAIST_DEG:
            return np.asarray(error, dtype=float), 0.0
        return reachable_part(error, jacobian)

    def expect(self, obs: Observation, dq: np.ndarray, jacobian: np.ndarray | None) -> None:
        """Tell the observer where the gripper and the object should appear after the step
        ``dq`` (a hint for its trackers among look-alikes): the waist turns the cameras
        with the gripper, so only shoulder and elbow move the gripper in the images, and
        only the waist moves the object (J is the Jacobian of d = G - O)."""
        if jacobian is None or not obs.gripper.valid:
            return
        j, dq = np.asarray(jacobian, dtype=float), np.asarray(dq, dtype=float)
        g = obs.gripper.point("gripper") + j[:, 1:] @ dq[1:]
        o = None if self.track.point is None else self.track.point - j[:, 0] * dq[0]
        self.servo.hint = Hint(split_uv(g), split_uv(o))
        self.hint_again()

    def hint_again(self) -> None:
        """The observer's hint (:meth:`expect`) for the pose the arm is at, given again
        before each look there: a tracker drops its window on an ambiguous view."""
        hint = self.servo.hint
        if hint is None:
            return
        tell = self.observer.back_at if hint.exact else self.observer.predict
        for name, uv in (("gripper", hint.gripper), ("object", hint.object)):
            if uv is not None:
                tell(name, uv)

    def see(self, obs: Observation | None = None, *, bridge: bool = False) -> tuple[Observation, np.ndarray]:
        """An observation in which both targets are seen, and its d = G - O.

        ``obs`` (if given) is tried first. A target out of sight is looked for again
        without moving (a dropped frame, a passing glitch); with ``bridge`` (after an
        approach step) a gripper seen in one camera is then bridged in the other
        (:meth:`_bridged`); else it is looked for from the last pose at which both were
        seen, and last (a gripper hidden, not ambiguous) with the wrist roll turned
        (``roll_turns_deg``); only then is sight lost (:class:`NotVisibleError`)."""
        cfg, result = self.config, self.result
        looks = 0
        turns = 0
        roll0 = float(self.arm.joints[4])
        while True:
            if obs is None:
                self.settle()
                self.hint_again()  # a look again, here or back where both were seen: where they should be
                obs = self.observer.observe()
            try:
                d = self.track.difference(obs, self.arm.joints[0], self.servo.jacobian)
                self.last_seen = self.pose
                self.seen_at = [split_uv(obs.gripper.as_list()), split_uv(self.track.point)]
                self.servo.hint = None
                self.bridged = 0
                return obs, d
            except NotVisibleError as exc:
                hidden_gripper = hidden_not_ambiguous(obs)
                seen, obs = obs, None
                self.settle()
                if looks < cfg.relooks:
                    looks += 1
                    result.relooks += 1
                    log.debug("not seen (%s): looking again", exc)
                    continue
                across = self._bridged(seen) if bridge else None
                if across is not None:
                    return across
                if self.last_seen is None or result.returns >= cfg.max_returns or tuple(self.arm.joints) == self.last_seen:
                    # The last resort before sight is lost: a hidden marker with the wrist
                    # roll turned (a finger, not a look-alike, in front of it).
                    tried = turn_roll(self.arm, cfg, roll0, turns) if hidden_gripper else None
                    if tried is None:
                        raise
                    result.motions += 1
                    result.roll_turns += 1
                    turns = tried
                    looks = cfg.relooks  # one look at each roll
                    continue
                log.info("not seen after a motion (%s): back to the last pose where both were seen", exc)
                self.arm.move_to_joints(self.last_seen)
                self.servo.hint = Hint(*self.seen_at, exact=True)
                result.motions += 1
                result.returns += 1
                looks = 0

    def _bridged(self, obs: Observation) -> tuple[Observation, np.ndarray] | None:
        """``obs`` with its gripper, seen in one camera only, taken in the other where the
        last step's hint put it (``ServoConfig.bridge_gripper_looks``), and its d; None
        when that does not apply: seen in neither camera, at the image border (leaving the
        view), no hint for that camera, the looks in a row spent, or the object not seen."""
        cfg = self.config
        g, hint = obs.gripper, self.servo.hint
        if self.bridged >= cfg.bridge_gripper_looks or hint is None or hint.gripper is None or hint.exact:
            return None
        missing = [c for c in (0, 1) if not g.valid_in(c)]
        if len(missing) != 1 or g.refused_as(missing[0], "border"):
            return None
        c = missing[0]
        uv = hint.gripper[c]
        if uv is None:
            return None
        pts = list(g.uv)
        pts[c] = (float(uv[0]), float(uv[1]))
        sig = list(g.sigma)
        sig[c] = cfg.bridge_sigma_px
        reasons = list(g.reasons)
        reasons[c] = f"bridged where the step should have put it ({reasons[c]})"
        bridged = replace(obs, gripper=replace(g, uv=tuple(pts), sigma=tuple(sig), reasons=tuple(reasons), kinds=("", "")))
        try:
            d = self.track.difference(bridged, self.arm.joints[0], self.servo.jacobian)
        except NotVisibleError:
            return None
        self.bridged += 1
        self.result.bridged_looks += 1
        log.info("gripper not seen in camera %d (%s): taken where the step should have put it, (%.1f, %.1f)", c + 1,
                 g.reasons[c], *pts[c])
        return bridged, d

    def _within_own_margin(self, step: np.ndarray) -> np.ndarray | None:
        """``step``, or half of it, whichever first stays within the arm's own joint-limit
        margin (not the servo's extra ``limit_margin_deg``); None if neither does."""
        return next((s for s in (step, step / 2) if step_within_limits(self.arm, self.pose, s, 0.0)), None)

    def measure_jacobian(self, obs: Observation, scale: float = 1.0) -> tuple[np.ndarray, Observation]:
        """One test motion per control word; the Jacobian of d and the last observation."""
        result = self.result
        jac = np.zeros((4, 3))
        self.settle()
        obs, d = self.see(obs)
        for i in range(3):
            step = np.zeros(3)
            step[i] = self.config.test_step_deg[i] * scale
            ways = [s for s in (step, -step) if self.feasible(s)]
            if not ways:
                # The pose itself may lie within the servo's margin of a limit (that of a
                # joint the test motion does not move, or of the hand's height): a test
                # motion that stays within the arm's own margin, at full or else half
                # length, still measures the column (each way).
                ways = [s for s in (self._within_own_margin(step), self._within_own_margin(-step)) if s is not None]
            if not ways:
                raise LimitError(f"no room for a test motion of joint {i} within the joint limits")
            for way in ways:  # one way first; if its end is not seen (a look-alike behind the marker), the other
                q0 = np.array(self.arm.joints[:3])
                self.expect(obs, way, self.servo.jacobian)
                self.move(way)
                result.motions += 1
                result.test_motions += 1
                obs, d_new = self.see()
                moved = np.array(self.arm.joints[:3]) - q0  # after a return: no motion at all
                if abs(moved[i]) >= RESOLUTION / 2:
                    break
                log.info("the test motion of joint %d could not be observed: trying it the other way", i)
                d = d_new  # seen again where it started
            else:
                raise NotVisibleError(f"the test motion of joint {i} could not be observed either way")
            jac[:, i] = (d_new - d) / moved[i]
            d = d_new
        log.debug("measured Jacobian\n%s", jac)
        self.servo.jacobian = jac
        return jac, obs

    def look_from_above(self, up_mm: float, before: Observation | None = None) -> Look:
        """Look at the object from out of the cameras' line of sight to it, and come back.

        First ``up_mm`` (or half that where there is no room) straight up; if a camera
        still does not see the object from there (the hand or the forearm still in
        front of it) and the servo has a lookout, from the lookout's height at this
        waist, which is where every grasp first saw the object. The object's sighting
        is kept: at rest, at this waist, it stays put in the images. Two motions (three
        when the lookout is needed); the observation after them.

        ``before``, the observation at this pose before the look (its gripper seen): once
        the object is seen, the arm stays where it saw it and ``before`` is returned with
        this pose as the ``base`` the next step goes from (to this pose plus the step in
        one motion, one motion fewer). Only when the goal needs no arm pose (a recalled
        or measured vertical): the arm is not at the pose it names."""
        result = self.result
        self.settle()
        here = tuple(self.arm.joints)
        keep = before if before is not None and before.gripper.valid else None  # the view to stay with
        # Where the marker was here: it is there again when the arm comes back (the
        # trackers are told; up there it is anywhere, and it may stand before a look-alike).
        back_at = split_uv(keep.gripper.as_list()) if keep is not None else (self.seen_at[0] if self.seen_at else None)
        for up in (up_mm, up_mm / 2) if up_mm > 0 else ():
            try:
                self.arm.move_straight(0.0, 0.0, up)
            except LimitError:
                continue
            seen = self._look_up_there()
            if seen.object.valid:
                if keep is not None:
                    return Look(keep, here)
                self.arm.move_straight(0.0, 0.0, -up)
                result.motions += 1
                return Look(self._look_back(back_at))
            log.info("object not seen from %.0f mm above either (%s)", up, "; ".join(r for r in seen.object.reasons if r))
            break
        lookout = self.servo.lookout
        if lookout is not None:
            self.arm.move_to_joints((here[0], *lookout[1:4], here[4]))
            seen = self._look_up_there()
            if seen.object.valid:
                if keep is not None:
                    return Look(keep, here)
            else:
                log.info("object not seen from the lookout either (%s)", "; ".join(r for r in seen.object.reasons if r))
        if tuple(self.arm.joints) != here:
            self.arm.move_to_joints(here)
            result.motions += 1
        return Look(self._look_back(back_at))

    def _look_back(self, back_at: list[tuple[float, float] | None] | None) -> Observation:
        """A look back where the arm looked from above from, the marker expected where it
        was seen there (``back_at``, per camera)."""
        if back_at is not None:
            self.observer.back_at("gripper", back_at)
        return self.observer.observe()

    def _look_up_there(self) -> Observation:
        """After a motion up out of the line of sight (counted here): a look, the object's
        sighting kept in the track if it is seen (at rest, at this waist, it stays put);
        the marker, moved nobody knows where in the images, searched for afresh."""
        self.result.motions += 1
        self.observer.moved_unseen("gripper")
        seen = self.observer.observe()
        if seen.object.valid:
            self.track.object_point(seen, self.arm.joints[0], None)
        return seen

    # -- the approach -------------------------------------------------------------------
    def approach(self, goal: ServoGoal, obs: Observation | None, jacobian: np.ndarray | None) -> ServoResult:
        """The servo's loop (:meth:`TrialAndError.run`): each turn judges the error, then
        probes the goal, stops, looks again, looks from above, measures the Jacobian
        afresh or steps toward the goal."""
        cfg, result = self.config, self.result
        if jacobian is not None:
            self.servo.jacobian = np.array(jacobian, dtype=float)  # bridging the object's gaps needs it from the first look
        try:
            p = self._start(goal, obs, jacobian)
            while True:
                e, off, err = self._error(goal, p)
                if isinstance(goal, ProbingGoal) and goal.wants_probe(err) and result.motions < cfg.max_motions:
                    self._probe(goal, p)
                    continue
                result.error_px, result.observation, result.jacobian, result.goal = err, p.obs, p.jac, p.target
                result.unreachable_px, result.remaining_px = off, e
                result.errors.append(err)
                if p.best_for is not p.target:  # the goal moved (a probe, a fresh Jacobian): errors start anew
                    p.best, p.best_for = float("inf"), p.target
                if err > cfg.diverge_ratio * p.best and err - p.best > cfg.diverge_px:
                    # The steps lead away (a Jacobian measured on a hidden target, or
                    # recalled from elsewhere): stop before the gripper wanders into the
                    # object; the caller starts again from where both were seen first.
                    result.reason = f"diverged: error {err:.0f} px, {p.best:.0f} px at best"
                    return result
                p.best = min(p.best, err)
                out_of_motions = result.motions >= cfg.max_motions
                # Within the accepted error, running out of motions or of progress is done:
                # a re-measurement's test motions would only leave the point reached.
                settled = out_of_motions or p.stalls >= cfg.stalls_before_remeasure
                if err <= cfg.tolerance_px or (settled and cfg.accept_px is not None and err <= cfg.accept_px):
                    doubt = untrusted(p.obs, cfg.trust_sigma_px)
                    if not doubt:
                        return self._succeed(err)
                    if p.trust_looks < cfg.relooks:  # a better view may come without moving
                        self._look_again(p)
                        continue
                    if out_of_motions:
                        result.reason = f"close ({err:.1f} px) but on points not trusted: {doubt}"
                        return result
                if out_of_motions:
                    result.reason = f"no convergence within {cfg.max_motions} motions (error {err:.1f} px)"
                    return result
                if self._stalled_on_hidden_object(p):
                    self._resight(goal, p, err)
                    continue
                if p.stalls >= cfg.stalls_before_remeasure:
                    self._remeasure(goal, p, err)
                    continue
                if not self._step(p, e, err):
                    result.reason = "every step toward the goal would leave the joint limits"
                    return result
        except NotVisibleError as exc:
            result.reason = f"lost sight: {exc}"
            return result
        except LimitError as exc:
            result.reason = f"joint limit: {exc}"
            return result

    def _start(self, goal: ServoGoal, obs: Observation | None, jacobian: np.ndarray | None) -> _Progress:
        """Both targets seen, the Jacobian (measured if not given) and the goal's first value."""
        obs, d = self.see(obs)
        if jacobian is None:
            jacobian, obs = self.measure_jacobian(obs)
            obs, d = self.see(obs)
        jac = np.array(jacobian, dtype=float)
        self.servo.jacobian = jac
        return _Progress(obs, d, jac, goal(obs, jac, self.arm), refined=self.config.refine_goal_below_px is None)

    def _error(self, goal: ServoGoal, p: _Progress) -> tuple[np.ndarray, float, float]:
        """The error to step and stop on, the part set aside, and its size (px); the goal
        evaluated once more, with the Jacobian of the neighbourhood, when first near it."""
        cfg = self.config
        e, off = self.judged(p.d - p.target, p.jac)
        err = max_camera_error(e)
        if not p.refined and err < cfg.refine_goal_below_px:
            p.target = goal(p.obs, p.jac, self.arm)
            p.refined = True
            e, off = self.judged(p.d - p.target, p.jac)
            err = max_camera_error(e)
        return e, off, err

    def _probe(self, goal: ProbingGoal, p: _Progress) -> None:
        """The goal's measuring motion (a test motion): its end seen, the gripper's image
        displacement goes to the goal and corrects the Jacobian."""
        result = self.result
        self.settle()
        q0 = np.array(self.arm.joints[:3])
        g0 = p.obs.gripper.point("gripper")
        v = goal.velocity(p.jac, self.arm)
        dz = self.probe_motion(goal.probe_lengths())
        result.motions += 1
        result.test_motions += 1
        if v is not None:
            self.servo.hint = Hint(split_uv(g0 + v * dz), split_uv(self.track.point))
            self.hint_again()
        returns = result.returns
        p.obs, d_new = self.see()
        if result.returns == returns:  # its end seen (not only back where it started)
            goal.record_probe(p.obs.gripper.point("gripper") - g0, dz)
            p.jac = broyden_update(p.jac, np.array(self.arm.joints[:3]) - q0, d_new - p.d)
            self.servo.jacobian = p.jac
        else:
            goal.record_probe(None, dz)
        p.d = d_new
        p.target = goal(p.obs, p.jac, self.arm)
        p.stalls = 0

    def _succeed(self, err: float) -> ServoResult:
        if err > self.config.tolerance_px:
            log.debug("servo: settled at %.2f px, within the accepted %.2f px", err, self.config.accept_px)
        self.settle()
        self.result.success = True
        return self.result

    def _look_again(self, p: _Progress) -> None:
        """Close enough but on points not trusted: look again without moving."""
        p.trust_looks += 1
        self.result.relooks += 1
        p.obs, p.d = self.see()

    def _stalled_on_hidden_object(self, p: _Progress) -> bool:
        """No progress while the object is carried in a camera, and looks from above and
        motions left for one (its two motions and a step)."""
        cfg = self.config
        return (p.stalls >= cfg.stalls_before_remeasure and self.track.carried and cfg.resight_mm > 0
                and p.resights < cfg.max_resights and self.result.motions + 2 < cfg.max_motions)

    def _resight(self, goal: ServoGoal, p: _Progress, err: float) -> None:
        """Look at the hidden object from above (``resight_mm``) and go on from the fresh sighting."""
        log.info("no progress for %d motions at %.1f px on an object hidden in a camera: looking from above", p.stalls, err)
        p.resights += 1
        self.result.resights += 1
        p.obs, p.d = self.see(self.look_from_above(self.config.resight_mm).observation)
        p.target = goal(p.obs, p.jac, self.arm)
        p.stalls = 0

    def _remeasure(self, goal: ServoGoal, p: _Progress, err: float) -> None:
        """No progress: measure the Jacobian afresh with smaller test motions."""
        cfg = self.config
        log.debug("no progress for %d motions at %.1f px: measuring the Jacobian afresh", p.stalls, err)
        p.jac, p.obs = self.measure_jacobian(p.obs, cfg.remeasure_step_fraction)
        p.obs, p.d = self.see(p.obs)
        p.target = goal(p.obs, p.jac, self.arm)
        self.result.remeasurements += 1
        p.stalls = 0

    def _step(self, p: _Progress, e: np.ndarray, err: float) -> bool:
        """One step toward the goal, the Jacobian corrected by what it did (Broyden) and
        progress counted; False if every step would leave the joint limits."""
        cfg, result = self.config, self.result
        dq, held = limited_step(p.jac, e, camera_weights(p.obs, cfg.nominal_sigma_px), cfg.damping, cfg.max_step_deg,
                                self.feasible)
        if dq is None:
            return False
        if held:
            result.locked_steps += 1
            log.debug("full step leaves the joint limits: step %s with joints held", dq)
        dq = dq * p.shorter
        q0 = np.array(self.pose[:3])
        self.expect(p.obs, dq, p.jac)
        returns = result.returns
        self.move(dq)
        result.motions += 1
        p.obs, d_new = self.see(bridge=err > cfg.bridge_above_px)
        moved = np.array(self.arm.joints[:3]) - q0  # the step, or less after a return
        if result.returns > returns:
            # Where the step went, a target was out of sight (behind a finger, merged
            # with a look-alike): back where both were seen, the same step would go
            # there again. The next one is half as long, until one is seen.
            p.shorter *= 0.5
            p.d = d_new
            return True
        p.shorter = 1.0
        if np.max(np.abs(p.jac @ moved)) >= cfg.min_update_px:
            p.jac = broyden_update(p.jac, moved, d_new - p.d)
        self.servo.jacobian = p.jac
        new_err = max_camera_error(self.judged(d_new - p.target, p.jac)[0])
        p.stalls = p.stalls + 1 if new_err > cfg.progress_ratio * err else 0
        p.d = d_new
        p.trust_looks = 0
        return True
