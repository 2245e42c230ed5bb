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
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from movemaster.arm import Arm
from movemaster.errors import LimitError
from movemaster.model import RESOLUTION
from vision.errors import NotVisibleError
from vision.observation import Observation, Observer

from .object_memory import ObjectMemory
from .servo_config import ServoConfig
from .servo_maths import (
    broyden_update,
    camera_weights,
    cap_step,
    dls_step,
    hidden_not_ambiguous,
    max_camera_error,
    reachable_part,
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
    locked_steps: int = 0  # steps made with a joint held, the full step leaving the limits
    #: The part of the last error no motion could change (px, :func:`reachable_part`):
    #: ``error_px`` is the rest.
    unreachable_px: float = 0.0


class ServoGoal(Protocol):
    """What the servo drives d = G - O to: ``goal(observation, jacobian, arm)``."""

    def __call__(self, obs: Observation, jacobian: np.ndarray | None, arm: Arm, /) -> np.ndarray: ...


@runtime_checkable
class ProbingGoal(ServoGoal, Protocol):
    """A goal that measures part of itself: when ``wants_probe(error_px)`` says so, the
    servo makes one vertical motion of the tool (the first of ``probe_lengths()``, mm up,
    the joint limits allow; counted as a test motion), looks as after any motion (looks
    again, returns, the hint of where the gripper should appear from ``velocity``) and
    hands it the gripper's image displacement (``record_probe``; None if its end was not
    seen). The goal never moves the arm itself."""

    def wants_probe(self, error_px: float) -> bool: ...

    def velocity(self, jacobian: np.ndarray | None, arm: Arm, /) -> np.ndarray | None: ...

    def probe_lengths(self) -> tuple[float, ...]: ...

    def record_probe(self, moved_px: np.ndarray | None, dz: float, /) -> None: ...


class FixedGoal:
    """A goal that is one fixed value of d = G - O."""

    def __init__(self, value: np.ndarray) -> None:
        self.value = np.asarray(value, dtype=float)

    def __call__(self, obs: Observation, jacobian: np.ndarray | None, arm: Arm, /) -> np.ndarray:
        return self.value


class TrialAndError:
    """The servo. ``goal(obs, jacobian, arm)`` gives the wanted value of d = G - O."""

    def __init__(self, arm: Arm, observer: Observer, config: ServoConfig | None = None, memory: ObjectMemory | None = None) -> None:
        self.arm = arm
        self.observer = observer
        self.config = config or ServoConfig()
        self.memory = memory or ObjectMemory()
        self._jac: np.ndarray | None = None
        self._last_seen: tuple[float, ...] | None = None  # joints of the last view of both targets
        #: Joints from which the object is seen clear of the arm (the grasp's ready pose):
        #: :meth:`look_from_above` looks from their height when a lift is not enough.
        self.lookout: tuple[float, ...] | None = None
        #: Per target, where it should appear at the pose the arm is at (None: no guess),
        #: and where both were at the last pose where both were seen.
        self._hint: list[list[tuple[float, float] | None] | None] | None = None
        self._seen_at: list[list[tuple[float, float] | None] | None] | None = None
        #: The pose the next step starts from when the arm is elsewhere: it looked at the
        #: object from above and stayed there (:meth:`look_from_above` ``before=``).
        self._base: tuple[float, ...] | None = None

    @property
    def pose(self) -> tuple[float, ...]:
        """The joints the servo's next step starts from: where the arm is, or the pose it
        looked from above from and has not come back to."""
        return self._base if self._base is not None else tuple(self.arm.joints)

    def settle(self, result: ServoResult) -> None:
        """Back to the pose the next step starts from, if the arm stayed above it: before
        any motion or look that is not that step."""
        if self._base is not None:
            base, self._base = self._base, None
            self.arm.move_to_joints(base)
            result.motions += 1

    def judged(self, error: np.ndarray, jacobian: np.ndarray) -> tuple[np.ndarray, float]:
        """The error the servo steps and stops on, and the part of it set aside (px).

        Where the object's point was seen, or carried at the waist it was seen at, only
        its part motions can change (:func:`reachable_part`). A point carried over a waist
        turn is the sighting moved by the Jacobian's waist column, and that column's
        error is off the reachable set too: there the whole error counts, so the servo
        stalls on it and looks again from above, as it must."""
        if not self.config.set_aside_unreachable or self.memory.carry_deg >= ObjectMemory.REJOIN_WAIST_DEG:
            return np.asarray(error, dtype=float), 0.0
        return reachable_part(error, jacobian)

    def difference(self, obs: Observation, jacobian: np.ndarray | None = None) -> np.ndarray:
        """d = G - O for ``obs``, bridging gaps in the object's detection (:class:`ObjectMemory`)."""
        return self.memory.difference(obs, self.arm.joints[0], self._jac if jacobian is None else jacobian)

    # -- motions --------------------------------------------------------------------
    def _feasible(self, dq: np.ndarray) -> bool:
        target = np.array(self.pose, dtype=float) + np.array(self.arm.vertical_delta(*dq))
        return self.arm.model.within_limits(target, margin=self.arm.model.limit_margin_deg + self.config.limit_margin_deg)

    def _move(self, dq: np.ndarray) -> np.ndarray:
        """Execute a control-word step from :attr:`pose` (in one motion from above, if the
        arm stayed there); the step actually sent (0.1 deg resolution)."""
        if self._base is not None:
            base, self._base = self._base, None
            reached = self.arm.move_to_joints([b + x for b, x in zip(base, self.arm.vertical_delta(*(float(x) for x in dq)))])
            return np.array(reached[:3]) - np.array(base[:3])
        sent = self.arm.move_vertical(*(float(x) for x in dq))
        return np.array(sent[:3])

    def _expect(self, obs: Observation, dq: np.ndarray, jacobian: np.ndarray | None) -> None:
        """Tell the observer where the gripper and the object should appear after the step
        ``dq`` (a hint for its trackers among look-alikes): the waist turns the cameras
        with the gripper, so only shoulder and elbow move the gripper in the images, and
        only the waist moves the object (J is the Jacobian of d = G - O)."""
        if jacobian is None or not obs.gripper.valid:
            return
        j, dq = np.asarray(jacobian, dtype=float), np.asarray(dq, dtype=float)
        g = obs.gripper.point("gripper") + j[:, 1:] @ dq[1:]
        o = None if self.memory.point is None else self.memory.point - j[:, 0] * dq[0]
        self._hint = [self._uv(g), self._uv(o)]
        self._hint_again()

    def _probe_motion(self, lengths: tuple[float, ...]) -> float:
        """A goal's vertical probe motion: the first of ``lengths`` (mm, up positive) the
        joint limits allow; its length."""
        for dz in lengths:
            try:
                self.arm.move_straight(0.0, 0.0, dz)
            except LimitError:
                continue
            return dz
        raise LimitError("no room for a vertical probe motion within the joint limits")

    def _shrink_to_limits(self, dq: np.ndarray) -> np.ndarray | None:
        for _ in range(8):
            if self._feasible(dq):
                return dq
            dq = dq * 0.5
        return None

    #: A full step shrunk below this fraction by the joint limits is compared with the
    #: steps that hold one or two joints instead (a sliver of the full step barely helps).
    SHRUNK_FRACTION = 0.25

    def _see(self, result: ServoResult, obs: Observation | None = None) -> tuple[Observation, np.ndarray]:
        """An observation in which both targets are seen, and its d = G - O.

        ``obs`` (if given) is tried first. A target out of sight is looked for again
        without moving (a dropped frame, a passing glitch), then from the last pose at
        which both were seen, and last (a gripper hidden, not ambiguous) with the wrist
        roll turned (``roll_turns_deg``); only then is sight lost (:class:`NotVisibleError`)."""
        cfg = self.config
        looks = 0
        turns = 0
        roll0 = float(self.arm.joints[4])
        while True:
            if obs is None:
                self.settle(result)
                self._hint_again()  # a look again, here or back where both were seen: where they should be
                obs = self.observer.observe()
            try:
                d = self.difference(obs)
                self._last_seen = self.pose
                self._seen_at = [self._uv(obs.gripper.as_list()), self._uv(self.memory.point)]
                self._hint = None
                return obs, d
            except NotVisibleError as exc:
                hidden_gripper = hidden_not_ambiguous(obs)
                obs = None
                self.settle(result)
                if looks < cfg.relooks:
                    looks += 1
                    result.relooks += 1
                    log.debug("not seen (%s): looking again", exc)
                    continue
                if self._last_seen is None or result.returns >= cfg.max_returns or tuple(self.arm.joints) == self._last_seen:
                    # The last resort before sight is lost: a hidden marker with the wrist
                    # roll turned (a finger, not a look-alike, in front of it).
                    tried = self.turn_roll(result, roll0, turns) if hidden_gripper else None
                    if tried is None:
                        raise
                    turns = tried
                    looks = cfg.relooks  # one look at each roll
                    continue
                log.info("not seen after a motion (%s): back to the last pose where both were seen", exc)
                self.arm.move_to_joints(self._last_seen)
                self._hint = self._seen_at
                result.motions += 1
                result.returns += 1
                looks = 0

    def turn_roll(self, result: ServoResult, roll0: float, done: int) -> int | None:
        """Turn the wrist roll to the next of ``roll_turns_deg`` (from ``roll0``) after the
        ``done`` already tried, skipping those outside the joint limits; the number tried
        then, or None when none is left."""
        cfg = self.config
        model = self.arm.model
        while done < len(cfg.roll_turns_deg):
            q = list(self.arm.joints)
            q[4] = roll0 + cfg.roll_turns_deg[done]
            done += 1
            if not model.within_limits(q, margin=model.limit_margin_deg + cfg.limit_margin_deg):
                continue
            try:
                self.arm.move_to_joints(q)
            except LimitError:
                continue
            log.info("gripper not seen: wrist roll turned to %.0f deg to look past the fingers", q[4])
            result.motions += 1
            result.roll_turns += 1
            return done
        return None

    @staticmethod
    def _uv(p: Sequence[float] | np.ndarray | None) -> list[tuple[float, float] | None] | None:
        """(u1, v1, u2, v2) as one (u, v) per camera, None where unknown (NaN)."""
        if p is None:
            return None
        q = [float(x) for x in p]
        return [None if math.isnan(q[2 * c]) else (q[2 * c], q[2 * c + 1]) for c in (0, 1)]

    def _hint_again(self) -> None:
        """The observer's hint (:meth:`_expect`) for the pose the arm is at, given again
        before each look there: a tracker drops its window on an ambiguous view."""
        if self._hint is None:
            return
        for name, uv in zip(("gripper", "object"), self._hint):
            if uv is not None:
                self.observer.predict(name, uv)

    def measure_jacobian(self, result: ServoResult, obs: Observation, scale: float = 1.0) -> tuple[np.ndarray, Observation]:
        """One test motion per control word; the Jacobian of d and the last observation."""
        jac = np.zeros((4, 3))
        self.settle(result)
        obs, d = self._see(result, obs)
        for i in range(3):
            step = np.zeros(3)
            step[i] = self.config.test_step_deg[i] * scale
            ways = [s for s in (step, -step) if self._feasible(s)]
            if not ways:
                raise LimitError(f"no room for a test motion of joint {i} within the joint limits")
            for way in ways:  # one way first; if its end is not seen (a look-alike behind the marker), the other
                q0 = np.array(self.arm.joints[:3])
                self._expect(obs, way, self._jac)
                self._move(way)
                result.motions += 1
                result.test_motions += 1
                obs, d_new = self._see(result)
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
        self._jac = jac
        return jac, obs

    def _step(self, jac: np.ndarray, e: np.ndarray, weights: np.ndarray, result: ServoResult) -> np.ndarray | None:
        """The next step toward the goal within the joint limits: the full damped
        least-squares step (shrunk if it must be), or else the best step with one or two
        joints held where the full one would leave the limits. None if there is none."""
        cfg = self.config
        dq = cap_step(dls_step(jac, e, cfg.damping, weights), cfg.max_step_deg)
        if np.all(np.abs(dq) < RESOLUTION / 2):  # rounds to no motion: one step of the largest
            k = int(np.argmax(np.abs(dq)))
            dq = np.where(np.arange(3) == k, np.copysign(RESOLUTION, dq[k]), 0.0)
        full = self._shrink_to_limits(dq)
        if full is not None and np.max(np.abs(full)) >= self.SHRUNK_FRACTION * np.max(np.abs(dq)):
            return full
        best: tuple[float, np.ndarray] | None = None
        if full is not None and not np.all(np.abs(full) < RESOLUTION / 2):
            best = (max_camera_error(e + jac @ full), full)
        for held in ((0,), (1,), (2,), (0, 1), (0, 2), (1, 2)):
            free = [i for i in range(3) if i not in held]
            sub = np.zeros(3)
            sub[free] = dls_step(jac[:, free], e, cfg.damping, weights)
            sub = self._shrink_to_limits(cap_step(sub, cfg.max_step_deg))
            if sub is None or np.all(np.abs(sub) < RESOLUTION / 2):
                continue
            predicted = max_camera_error(e + jac @ sub)
            if predicted < max_camera_error(e) and (best is None or predicted < best[0] - 1e-9):
                best = (predicted, sub)
        if best is None:
            return None
        if full is None or best[1] is not full:
            result.locked_steps += 1
            log.debug("full step leaves the joint limits: step %s with joints held", best[1])
        return best[1]

    def look_from_above(self, result: ServoResult, up_mm: float, before: Observation | None = None) -> Observation:
        """Look at the object from out of the cameras' line of sight to it, and come back.

        First ``up_mm`` (or half that where there is no room) straight up; if a camera
        still does not see the object from there (the hand or the forearm still in
        front of it) and the servo has a :attr:`lookout`, from the lookout's height at
        this waist, which is where every grasp first saw the object. The object's
        sighting is kept: at rest, at this waist, it stays put in the images. Two
        motions (three when the lookout is needed); the observation after them.

        ``before``, the observation at this pose before the look (its gripper seen): once
        the object is seen, the arm stays where it saw it and ``before`` is returned; the
        servo's next step then goes from there to this pose plus the step in one motion
        (:attr:`pose`), one motion fewer. Only when the goal needs no arm pose (a
        recalled or measured vertical): the arm is not at the pose it names."""
        self.settle(result)
        here = tuple(self.arm.joints)
        keep = before if before is not None and before.gripper.valid else None  # the view to stay with
        for up in (up_mm, up_mm / 2) if up_mm > 0 else ():
            try:
                self.arm.move_straight(0.0, 0.0, up)
            except LimitError:
                continue
            result.motions += 1
            seen = self.observer.observe()
            if seen.object.valid:
                self.memory.object_point(seen, self.arm.joints[0], None)
                if keep is not None:
                    self._base = here
                    return keep
                self.arm.move_straight(0.0, 0.0, -up)
                result.motions += 1
                return self.observer.observe()
            log.info("object not seen from %.0f mm above either (%s)", up, "; ".join(r for r in seen.object.reasons if r))
            break
        if self.lookout is not None:
            high = (here[0], *self.lookout[1:4], here[4])
            self.arm.move_to_joints(high)
            result.motions += 1
            seen = self.observer.observe()
            if seen.object.valid:
                self.memory.object_point(seen, self.arm.joints[0], None)
                if keep is not None:
                    self._base = here
                    return keep
            else:
                log.info("object not seen from the lookout either (%s)", "; ".join(r for r in seen.object.reasons if r))
        if tuple(self.arm.joints) != here:
            self.arm.move_to_joints(here)
            result.motions += 1
        return self.observer.observe()

    # -- the approach ---------------------------------------------------------------
    def run(
        self,
        goal: ServoGoal,
        obs: Observation | None = None,
        jacobian: np.ndarray | None = None,
        result: ServoResult | None = None,
    ) -> ServoResult:
        """Bring d = G - O to ``goal`` within the tolerance in both images, on points the
        vision trusts; the cameras count by how certain their points are.

        The goal is evaluated when a Jacobian is first known and again after each fresh
        measurement, and held fixed in between: a goal that followed every Broyden
        correction would move under the servo's feet. A successful run ends at the pose
        it reports; one that fails ends wherever the arm is (:attr:`pose` forgotten).
        """
        result = result or ServoResult(success=False)
        try:
            return self._run(goal, obs, jacobian, result)
        finally:
            if not result.success:
                self._base = None

    def _run(self, goal: ServoGoal, obs: Observation | None, jacobian: np.ndarray | None, result: ServoResult) -> ServoResult:
        cfg = self.config
        self._last_seen = None
        if jacobian is not None:
            self._jac = np.array(jacobian, dtype=float)  # bridging the object's gaps needs it from the first look
        try:
            obs, d = self._see(result, obs)
            if jacobian is None:
                jacobian, obs = self.measure_jacobian(result, obs)
                obs, d = self._see(result, obs)
            jac = np.array(jacobian, dtype=float)
            self._jac = jac
            target = goal(obs, jac, self.arm)
            refined = cfg.refine_goal_below_px is None
            stalls = 0
            trust_looks = 0
            resights = 0
            shorter = 1.0  # the next step's length, halved after each that lost sight
            while True:
                e, off = self.judged(d - target, jac)
                err = max_camera_error(e)
                if not refined and err < cfg.refine_goal_below_px:
                    target = goal(obs, jac, self.arm)
                    refined = True
                    e, off = self.judged(d - target, jac)
                    err = max_camera_error(e)
                if isinstance(goal, ProbingGoal) and goal.wants_probe(err) and result.motions < cfg.max_motions:
                    self.settle(result)
                    q0 = np.array(self.arm.joints[:3])
                    g0 = obs.gripper.point("gripper")
                    v = goal.velocity(jac, self.arm)
                    dz = self._probe_motion(goal.probe_lengths())
                    result.motions += 1
                    result.test_motions += 1
                    if v is not None:
                        self._hint = [self._uv(g0 + v * dz), self._uv(self.memory.point)]
                        self._hint_again()
                    returns = result.returns
                    obs, d_new = self._see(result)
                    if result.returns == returns:  # its end seen (not only back where it started)
                        goal.record_probe(obs.gripper.point("gripper") - g0, dz)
                        jac = broyden_update(jac, np.array(self.arm.joints[:3]) - q0, d_new - d)
                        self._jac = jac
                    else:
                        goal.record_probe(None, dz)
                    d = d_new
                    target = goal(obs, jac, self.arm)
                    stalls = 0
                    continue
                result.error_px, result.observation, result.jacobian, result.goal = err, obs, jac, target
                result.unreachable_px = off
                result.errors.append(err)
                out_of_motions = result.motions >= cfg.max_motions
                # Within the accepted error, running out of motions or of progress is done:
                # a re-measurement's test motions would only leave the point reached.
                settled = out_of_motions or stalls >= cfg.stalls_before_remeasure
                close = err <= cfg.tolerance_px or (settled and cfg.accept_px is not None and err <= cfg.accept_px)
                if close:
                    doubt = untrusted(obs, cfg.trust_sigma_px)
                    if not doubt:
                        if err > cfg.tolerance_px:
                            log.debug("servo: settled at %.2f px, within the accepted %.2f px", err, cfg.accept_px)
                        self.settle(result)
                        result.success = True
                        return result
                    if trust_looks < cfg.relooks:  # a better view may come without moving
                        trust_looks += 1
                        result.relooks += 1
                        obs, d = self._see(result)
                        continue
                    if out_of_motions:
                        result.reason = f"close ({err:.1f} px) but on points not trusted: {doubt}"
                        return result
                if out_of_motions:
                    result.reason = f"no convergence within {cfg.max_motions} motions (error {err:.1f} px)"
                    return result
                if (stalls >= cfg.stalls_before_remeasure and self.memory.carried and cfg.resight_mm > 0
                        and resights < cfg.max_resights and result.motions + 2 < cfg.max_motions):
                    log.info("no progress for %d motions at %.1f px on an object hidden in a camera: looking from above", stalls, err)
                    resights += 1
                    result.resights += 1
                    obs, d = self._see(result, self.look_from_above(result, cfg.resight_mm))
                    target = goal(obs, jac, self.arm)
                    stalls = 0
                    continue
                if stalls >= cfg.stalls_before_remeasure:
                    log.debug("no progress for %d motions at %.1f px: measuring the Jacobian afresh", stalls, err)
                    jac, obs = self.measure_jacobian(result, obs, cfg.remeasure_step_fraction)
                    obs, d = self._see(result, obs)
                    target = goal(obs, jac, self.arm)
                    result.remeasurements += 1
                    stalls = 0
                    continue
                dq = self._step(jac, e, camera_weights(obs, cfg.nominal_sigma_px), result)
                if dq is None:
                    result.reason = "every step toward the goal would leave the joint limits"
                    return result
                dq = dq * shorter
                q0 = np.array(self.pose[:3])
                self._expect(obs, dq, jac)
                returns = result.returns
                self._move(dq)
                result.motions += 1
                obs, d_new = self._see(result)
                moved = np.array(self.arm.joints[:3]) - q0  # the step, or less after a return
                if result.returns > returns:
                    # Where the step went, a target was out of sight (behind a finger, merged
                    # with a look-alike): back where both were seen, the same step would go
                    # there again. The next one is half as long, until one is seen.
                    shorter *= 0.5
                    d = d_new
                    continue
                shorter = 1.0
                if np.max(np.abs(jac @ moved)) >= cfg.min_update_px:
                    jac = broyden_update(jac, moved, d_new - d)
                self._jac = jac
                new_err = max_camera_error(self.judged(d_new - target, jac)[0])
                stalls = stalls + 1 if new_err > cfg.progress_ratio * err else 0
                d = d_new
                trust_looks = 0
        except NotVisibleError as exc:
            result.reason = f"lost sight: {exc}"
            return result
        except LimitError as exc:
            result.reason = f"joint limit: {exc}"
            return result
