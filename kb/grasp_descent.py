"""The end of a grasp: the descent onto the object, the grasp, the lift and the check.

The approach (``kb.approach``) leaves the gripper ``hover_mm`` above the object, seen
in both images. From there, without calibration:

* a short lift and a first step down measure the vertical in the images; the gripper
  must be over the object (else the result says it is misaligned: the controller
  approaches again);
* steps down, each to the grasp height estimated from every point seen so far with the
  descent line's own perspective (``kb.descent``), heights in mm from the arm's DW
  lengths, never below the fingertips' clearance above the table;
* a short servo onto the grasp point's image, the gripper closed, a lift, and the
  check that the object came up (from the images on a real arm), then the object put
  back down.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from movemaster.arm import Arm
from movemaster.errors import LimitError
from movemaster.model import RESOLUTION
from vision.errors import NotVisibleError
from vision.observation import Observation, Observer

from .descent import GraspPoint, grasp_point
from .goals import FixedGoal, height_above
from .grasp_types import GraspCheck, GraspConfig, GraspContext
from .memory import N_IMAGE, DescentRecall
from .object_memory import ObjectMemory
from .servo import TrialAndError, step_within_limits, turn_roll
from .servo_maths import camera_weights, hidden_not_ambiguous, limited_step, max_camera_error, split_uv, untrusted

log = logging.getLogger(__name__)


@dataclass
class DescentResult:
    """What one descent did. Filled as it goes: what it did before an error stopped it
    (the gripper lost, the arm refusing a motion) still counts."""

    #: Motions made: the descent's, the grasp servo's, the lift's and the put-down's.
    motions: int = 0
    #: After the first step down: the gripper's distance from the object's vertical (px).
    hover_lateral_px: float | None = None
    #: The grasp servo's last error (px).
    grasp_error_px: float | None = None
    held_in_images: bool | None = None
    success: bool = False
    reason: str = ""
    #: The vertical image velocity the descent measured (px per mm up, both cameras):
    #: what the memory learns; None if the descent did not get that far.
    secant: np.ndarray | None = None
    #: The first step showed the gripper is not over the object (``reason`` says how);
    #: it is ``depth_mm`` below the hover now, where an approach again would start.
    misaligned: bool = False
    depth_mm: float = 0.0
    #: Where the marker was seen at the hover the descent began from (per camera): where
    #: it is again when the arm goes back up there (an approach again looks for it there).
    hover_uv: list[tuple[float, float] | None] | None = None
    #: The descent went straight down to the recalled grasp height (``Descent.run``'s
    #: ``recalled``), measuring nothing on the way.
    straight: bool = False
    #: Where the gripper closed: the tool's depth below the hover (mm, the arm's own
    #: kinematics) and the image offset G - O aimed at there (px): what the memory learns
    #: of the descent (:meth:`kb.memory.Memory.learn_descent`). None until it closed.
    closed_depth_mm: float | None = None
    closed_offset_px: np.ndarray | None = None
    #: The straight descent made the approach's last step on its way down, and the joints
    #: that step would have reached at the hover (what the memory learns as the hover).
    last_step_down: bool = False
    hover_joints: tuple[float, ...] | None = None
    #: What the straight drop alone changed in G - O (px, the step made on the way taken
    #: out by the Jacobian), when its bottom look agreed with the recall: what the memory
    #: learns of it (:meth:`kb.memory.Memory.learn_drop`).
    drop_px: np.ndarray | None = None


@dataclass
class _Line:
    """The descent line so far: tool heights (mm, the hover at 0), the gripper's and the
    object's image points there, the height the tool is at and the last observation."""

    heights_mm: list[float]
    gripper: list[np.ndarray]
    objects: list[np.ndarray]
    t: float
    obs_last: Observation


class Descent:
    """The descent, grasp, lift and check of one grasp (see the module docstring)."""

    def __init__(self, arm: Arm, observer: Observer, config: GraspConfig) -> None:
        self.arm, self.observer, self.config = arm, observer, config

    def run(self, result: DescentResult, ctx: GraspContext, obs: Observation, jac: np.ndarray,
            check: GraspCheck | None = None, phase: Callable[[str], None] = lambda name: None,
            recalled: DescentRecall | None = None,
            last_step: tuple[np.ndarray, tuple[float, ...]] | None = None) -> DescentResult:
        """Descend with the arm's straight tool motion, measuring the vertical in the
        images, servo onto the grasp point, close, lift and check; ``result`` is filled
        (and returned). ``phase`` is called with "at_grasp" and "lifted".

        ``recalled``: how grasps near this one ended (the memory's). Then the descent is
        one straight motion to that depth, a look, at most a small correction onto the
        recalled offset, close; back at the hover and measured as above when the look
        disagrees (the gripper not over the object, or not at the height). ``last_step``:
        the approach's last step (:meth:`last_step`), made on the way down."""
        z_hover = self.arm.model.forward(self.arm.joints)[2]
        if recalled is not None:
            at = self._straight_down(result, ctx.track, obs, jac, recalled, last_step)
            if at is not None:
                obs_at, goal = at
                self._closed(result, z_hover, goal)
                phase("at_grasp")
                self._close_lift_and_check(result, ctx.track, obs_at, check, phase)
                return result
            if result.reason:  # the correction at the bottom failed (as the measured one would have there)
                return result
            obs = self.observer.observe()  # back at the hover: the measured descent from here
        line = self._measure_vertical(result, ctx.track, obs, jac)
        if line is None:
            return result
        gp = self._down_to_grasp_point(result, ctx.track, line, jac)
        if gp is None:
            return result
        obs_at = self._onto_grasp_point(result, ctx.track, gp, line.obs_last, jac)
        if obs_at is None:
            return result
        self._closed(result, z_hover, gp.goal)
        phase("at_grasp")
        self._close_lift_and_check(result, ctx.track, obs_at, check, phase)
        return result

    def _closed(self, result: DescentResult, z_hover: float, goal: np.ndarray) -> None:
        """Where the gripper is about to close: its depth below the hover and the offset
        aimed at (what the memory learns of a successful descent)."""
        result.closed_depth_mm = float(z_hover - self.arm.model.forward(self.arm.joints)[2])
        result.closed_offset_px = np.asarray(goal, dtype=float).copy()

    def _straight_down(self, result: DescentResult, track: ObjectMemory, obs: Observation, jac: np.ndarray,
                       recalled: DescentRecall, last_step: tuple[np.ndarray, tuple[float, ...]] | None = None
                       ) -> tuple[Observation, np.ndarray] | None:
        """The learned descent: straight down to the recalled depth (never below the
        fingertips' clearance above the table), making on the way the approach's last
        step (``last_step``: its tool displacement and the joints it reaches), a look, and the grasp servo only if the
        gripper is off the recalled offset G - O by more than its tolerance. The view to
        close on and the offset aimed at; None, the arm back at the hover, if the look
        disagrees with the recall (not over the object, not at the height, not seen), or
        None with ``result.reason`` set if the correction failed."""
        cfg = self.config
        g0 = self._one_gripper(obs)
        if g0 is None:
            return None
        side, hover = last_step if last_step is not None else (np.zeros(3), None)
        o0 = track.object_point(obs, self.arm.joints[0], jac)
        d0 = g0 - o0
        moved_px = np.zeros(N_IMAGE)  # what the step made on the way changes in d, by the Jacobian
        if hover is not None:
            moved_px = jac @ np.subtract(hover[:3], self.arm.joints[:3])
        elif cfg.straight_aim_by_drops and recalled.drop_px is not None:
            # Where this drop should land (the hover's d plus what drops near here did):
            # a step on the way makes up the difference from the recalled offset.
            aim = d0 + recalled.drop_px - recalled.offset_px
            if max_camera_error(aim) > cfg.grasp_servo.tolerance_px:
                aimed = self.last_step(obs, jac, aim)
                if aimed is not None:
                    side = aimed[0]
                    moved_px = jac @ np.subtract(aimed[1][:3], self.arm.joints[:3])
        z0 = self.arm.model.forward(self.arm.joints)[2] + side[2]  # the hover the last step would have reached
        floor = self._floor_z()
        step = round(-min(recalled.depth_mm, z0 - floor) / RESOLUTION) * RESOLUTION  # what DW sends
        if step >= 0:
            return None
        step = float(np.round((side[2] + step) / RESOLUTION) * RESOLUTION)
        self.arm.move_straight(float(side[0]), float(side[1]), step)
        result.motions += 1
        result.straight = True
        if hover is not None:
            result.last_step_down, result.hover_joints = True, hover
        self._expect(o0 + recalled.offset_px)  # where the recall says the gripper is now
        obs1 = self.observer.observe()
        g1 = self._one_gripper(obs1)
        if g1 is None:  # one more look, as the servo's (a dropped frame is not the end)
            obs1 = self.observer.observe()
            g1 = self._one_gripper(obs1)
        why = ""
        if g1 is None:
            why = "gripper not seen there"
        else:
            d1 = g1 - track.object_point(obs1, self.arm.joints[0], jac)
            e = d1 - recalled.offset_px
            err = max_camera_error(e)
            result.hover_lateral_px = err
            log.debug("straight descent: %.2f px off the recalled grasp offset (%s)", err, np.round(e, 2))
            if err > cfg.straight_tolerance_px:
                why = f"{err:.1f} px off the recalled grasp offset"
            else:
                result.drop_px = d1 - d0 - moved_px  # the drop alone, for the memory
        if why:
            log.info("straight descent to the recalled depth (%.1f mm): %s; back to the hover to measure it", -step, why)
            self.arm.move_straight(0.0, 0.0, -step)  # above where it went down (the last step's correction kept)
            result.motions += 1
            result.straight = False
            self._expect(g0)
            return None
        if err <= cfg.grasp_servo.tolerance_px:  # what the grasp servo aims at (its 2 px accepted only when out of motions)
            result.grasp_error_px = err
            return obs1, recalled.offset_px
        gp = GraspPoint((math.nan, math.nan), math.nan, (math.nan, math.nan), recalled.offset_px, 0.0)
        at = self._onto_grasp_point(result, track, gp, obs1, jac)
        return None if at is None else (at, recalled.offset_px)  # None: result.reason says why

    def last_step(self, obs: Observation, jac: np.ndarray, remaining: np.ndarray
                  ) -> tuple[np.ndarray, tuple[float, ...]] | None:
        """The approach's last step, to be made on the straight descent's way down: the
        tool displacement (mm, x y z, from the arm's own kinematics) of the step the
        approach servo would make next on ``remaining`` (its error, d - goal, px) and the
        joints it reaches; None if it would leave the joint limits or move more than
        ``straight_handoff_max_mm`` sideways (then the approach makes it itself)."""
        cfg, scfg = self.config, self.config.servo
        q = tuple(self.arm.joints)
        model = self.arm.model
        dq, _ = limited_step(jac, np.asarray(remaining, dtype=float), camera_weights(obs, scfg.nominal_sigma_px),
                             scfg.damping, scfg.max_step_deg,
                             lambda d: step_within_limits(self.arm, q, d, scfg.limit_margin_deg))
        if dq is None:
            return None
        after = [a + b for a, b in zip(q, self.arm.vertical_delta(*(float(x) for x in dq)))]
        side = np.subtract(model.forward(after)[:3], model.forward(q)[:3])
        if float(np.hypot(side[0], side[1])) > cfg.straight_handoff_max_mm:
            log.info("the approach's last %.1f px would move %.1f mm sideways: the approach makes it",
                     max_camera_error(remaining), float(np.hypot(side[0], side[1])))
            return None
        return np.round(side / RESOLUTION) * RESOLUTION, tuple(float(x) for x in after)

    # -- the steps ------------------------------------------------------------------------
    def _measure_vertical(self, result: DescentResult, track: ObjectMemory, obs: Observation,
                          jac: np.ndarray) -> _Line | None:
        """A lift and back (a longer stretch of the line), then the first step down: the
        vertical's image velocity, and the check that the gripper is over the object.
        The line so far, or None if it is not (``result.misaligned``)."""
        cfg = self.config
        g0 = self._seen_gripper(obs, "at the hover", result)
        o0 = track.object_point(obs, self.arm.joints[0], jac)
        pre: list[tuple[float, np.ndarray, np.ndarray]] = []
        for up in (cfg.descent_lift_mm, cfg.descent_lift_mm / 2):  # half, or none, near a joint limit
            if up <= 0:
                break
            try:
                self.arm.move_straight(0.0, 0.0, up)
            except LimitError:
                continue
            result.motions += 1
            obs_up = self.observer.observe()
            g_up = self._mean_gripper(obs_up)
            if g_up is not None:  # not seen up there: the descent does without this point
                pre.append((up, g_up, track.object_point(obs_up, self.arm.joints[0], jac)))
            # Back to the hover and look again: no step changes the marker's depth by more
            # than the lift (its image radius by a few per cent, which the vision's check
            # of a partly hidden marker's radius against the last whole view allows).
            self.arm.move_straight(0.0, 0.0, -up)
            result.motions += 1
            self._expect(g0)  # back where it was
            g_back = self._mean_gripper(self.observer.observe())
            if g_back is not None:
                g0 = (g0 + g_back) / 2.0
            break
        result.hover_uv = split_uv(g0)
        drop = cfg.first_descent_mm
        try:
            self.arm.move_straight(0.0, 0.0, -drop)
        except LimitError as exc:
            # A hover this low is above no object (an approach that converged on an
            # object point carried over a long gap): approached again from here, afresh.
            result.misaligned = True
            result.reason = f"the first step down is refused ({exc}): the hover is not above the object"
            return None
        result.motions += 1
        if pre:  # the lift measured the line's image direction: where the marker is now
            up, g_up, _ = pre[0]
            self._expect(g0 - (g_up - g0) / up * drop, along_line=True)
        obs1 = self.observer.observe()
        g1 = self._seen_gripper(obs1, f"{drop:g} mm below the hover", result)
        secant = result.secant = (g0 - g1) / drop  # measured px per mm up, both cameras
        d1 = g1 - track.object_point(obs1, self.arm.joints[0], jac)
        heights, laterals = zip(*(height_above(d1[2 * c : 2 * c + 2], secant[2 * c : 2 * c + 2]) for c in (0, 1)))
        result.hover_lateral_px = float(max(laterals))
        misaligned = ""
        if max(laterals) > cfg.align_tolerance_px:
            misaligned = f"descent not over the object: {max(laterals):.1f} px beside its vertical"
        elif not np.all(np.isfinite(heights)) or abs(heights[0] - heights[1]) > cfg.height_disagreement_max_mm:
            misaligned = f"cameras disagree on the height above the object: {heights[0]:.1f} / {heights[1]:.1f} mm"
        if misaligned:
            result.reason, result.misaligned, result.depth_mm = misaligned, True, drop
            return None
        t = -drop
        return _Line([h for h, _, _ in pre] + [0.0, t], [g for _, g, _ in pre] + [g0, g1],
                     [o for _, _, o in pre] + [o0, track.object_point(obs1, self.arm.joints[0], jac)], t, obs1)

    def _down_to_grasp_point(self, result: DescentResult, track: ObjectMemory, line: _Line,
                             jac: np.ndarray) -> GraspPoint | None:
        """Down the line in steps, each to the grasp height estimated from every point seen
        so far (``kb.descent``: the line's own perspective, heights in mm from the arm's DW
        lengths), so the last estimate rests on points near the grasp. The grasp point, or
        None (``result.reason``) if the line cannot be measured or the cameras disagree."""
        cfg = self.config
        # The lowest the tool may go, in the descent's heights: the fingertips above the table.
        floor_t = line.t + (self._floor_z() - self.arm.model.forward(self.arm.joints)[2])
        try:
            for _ in range(cfg.descent_steps):
                step = max(self._grasp_point(line.heights_mm, line.gripper, line.objects).object_height_mm + cfg.grasp_mm, floor_t) - line.t
                if step > -cfg.descent_done_mm:
                    break
                step = round(max(step, -cfg.descent_max_step_mm) / RESOLUTION) * RESOLUTION  # what DW sends
                self.arm.move_straight(0.0, 0.0, step)
                result.motions += 1
                (t0, t1), (g0, g1) = line.heights_mm[-2:], line.gripper[-2:]
                self._expect(g1 + (g1 - g0) / (t1 - t0) * (line.t + step - t1), along_line=True)  # on down the line's last secant
                line.t += step
                line.obs_last = self.observer.observe()
                g = self._mean_gripper(line.obs_last)
                if g is not None:  # a point not seen is left out of the line's fit
                    line.heights_mm.append(line.t)
                    line.gripper.append(g)
                    line.objects.append(track.object_point(line.obs_last, self.arm.joints[0], jac))
            gp = self._grasp_point(line.heights_mm, line.gripper, line.objects)
            if gp.object_height_mm + cfg.grasp_mm < floor_t:  # a flat object: grip it as low as the table allows
                gp = self._grasp_point(line.heights_mm, line.gripper, line.objects, floor_t - gp.object_height_mm)
        except ValueError as exc:
            result.reason = f"descent line not measurable: {exc}"
            return None
        h1, h2 = gp.object_heights_mm
        if abs(h1 - h2) > cfg.height_disagreement_max_mm:
            result.reason = f"cameras disagree on the object's depth below the hover: {-h1:.1f} / {-h2:.1f} mm"
            return None
        if abs(h1 - h2) > cfg.height_agreement_mm:
            # The fingers reach well below the tool point: at the cameras' weighted depth
            # the grasp may still hold, and the lift check says whether it did.
            log.info("cameras disagree on the object's depth below the hover (%.1f / %.1f mm): the grasp at their weighted "
                     "%.1f mm, the lift check decides", -h1, -h2, -gp.object_height_mm)
        return gp

    def _onto_grasp_point(self, result: DescentResult, track: ObjectMemory, gp: GraspPoint, obs: Observation,
                          jac: np.ndarray) -> Observation | None:
        """The grasp servo (its own settings, a servo of its own, the grasp's object track)
        onto the grasp point's image; its last observation, or None (``result.reason``)."""
        servo = TrialAndError(self.arm, self.observer, self.config.grasp_servo)
        res = servo.run(FixedGoal(gp.goal), obs, jac, track=track)
        result.motions += res.motions
        result.grasp_error_px = res.error_px
        cfg = self.config
        near = (res.observation is not None and res.error_px is not None and res.error_px <= cfg.close_anyway_px
                and "convergence" in (res.reason or ""))
        if not res.success and near:
            log.info("grasp servo stopped %.1f px from the grasp point (%s): closing there, the lift check decides",
                     res.error_px, res.reason)
            return res.observation
        # The marker lost at the grasp point (before the saturated object, JPEG's chroma
        # shared over 16 px blocks leaves a sliver of it): close where the servo last saw it
        # close, or, not seen there at all, where the descent line put it (the line was over
        # the object within ``close_anyway_px``): the lift check decides.
        last_near = res.error_px <= cfg.close_anyway_px if math.isfinite(res.error_px) else (
            result.hover_lateral_px is not None and result.hover_lateral_px <= cfg.close_anyway_px)
        if not res.success and (res.reason or "").startswith("lost sight") and last_near:
            log.info("grasp servo lost the marker near the grasp point (%s): closing there, the lift check decides", res.reason)
            return res.observation if res.observation is not None else obs
        if not res.success:
            result.reason = f"gripper not brought onto the grasp point: {res.reason or f'{res.error_px:.1f} px off'}"
            return None
        if res.observation is None:  # a successful servo always has its last observation
            raise RuntimeError("the grasp servo reported success without an observation")
        return res.observation

    def _close_lift_and_check(self, result: DescentResult, track: ObjectMemory, obs_at: Observation,
                              check: GraspCheck | None, phase: Callable[[str], None]) -> None:
        """Close the gripper, lift, check that the object came up, and put it down again."""
        cfg = self.config
        self.arm.close_gripper()
        self.arm.move_straight(0.0, 0.0, cfg.lift_mm)
        result.motions += 1
        obs3 = self.observer.observe()
        phase("lifted")
        result.held_in_images = self._held_in_images(obs_at, obs3, track.point)
        result.success = check() if check is not None else bool(result.held_in_images)
        if not result.success:
            result.reason = "the object did not come up with the gripper"
        if cfg.put_down:
            self.arm.move_straight(0.0, 0.0, -cfg.lift_mm)
            self.arm.open_gripper()
            self.arm.move_straight(0.0, 0.0, cfg.hover_mm - cfg.grasp_mm)
            result.motions += 2
        else:
            self.arm.open_gripper()

    # -- looking at the line ---------------------------------------------------------------
    def _grasp_point(self, heights_mm: list[float], gripper: list[np.ndarray], objects: list[np.ndarray],
                     grasp_mm: float | None = None) -> GraspPoint:
        """The grasp point (``grasp_mm`` above the object's point; default the config's)
        from the descent so far: from the line's perspective once three points are known
        (kb.descent), from the secant of the last two before that."""
        cfg = self.config
        grasp_mm = cfg.grasp_mm if grasp_mm is None else grasp_mm
        o = np.mean(objects, axis=0)  # at rest, seen at every point: average the noise
        if len(heights_mm) >= 3:
            return grasp_point(np.array(heights_mm), np.array(gripper), o, grasp_mm)
        (t0, t1), (g0, g1) = heights_mm[-2:], gripper[-2:]
        secant = (g1 - g0) / (t1 - t0)  # px per mm up, both cameras
        above = [height_above((g1 - o)[2 * c : 2 * c + 2], secant[2 * c : 2 * c + 2]) for c in (0, 1)]
        hs = (t1 - above[0][0], t1 - above[1][0])
        return GraspPoint(hs, float(np.mean(hs)), (above[0][1], above[1][1]), grasp_mm * secant, 0.0)

    def _expect(self, g: np.ndarray, *, along_line: bool = False) -> None:
        """Tell the observer where the marker should be after the motion just made (a
        hint for its trackers, among look-alikes the marker may pass in front of);
        ``along_line``: a straight motion down the vertical's measured image line, made in
        full, so where the marker was before it says nothing (:meth:`Observer.moved_to`)."""
        uv = split_uv(g)
        if uv is not None:
            (self.observer.moved_to if along_line else self.observer.predict)("gripper", uv)

    def _floor_z(self) -> float:
        """The lowest tool-point z a descent goes to (mm): the fingertips that far above the table."""
        cfg = self.config
        return cfg.table_z_mm + cfg.finger_reach_mm + cfg.table_clearance_mm

    def _one_gripper(self, obs: Observation) -> np.ndarray | None:
        """The gripper's image point in ``obs`` if seen and trusted, else None: the
        learned descent decides on single frames, as the grasp servo does (the measured
        one averages, its line's perspective being a small effect)."""
        if obs.gripper.valid and not untrusted(obs, self.config.servo.trust_sigma_px, ("gripper",)):
            return obs.gripper.point("gripper")
        return None

    def _mean_gripper(self, obs: Observation) -> np.ndarray | None:
        """The gripper's image point, the mean over ``descent_frames`` frames (``obs`` the
        first) in which it is seen and trusted; up to ``relooks`` more frames make up for
        ones that are not. None if it is not seen at all here (a finger in front of it)."""
        cfg = self.config
        pts: list[np.ndarray] = []
        frames = 0
        while len(pts) < cfg.descent_frames and frames < cfg.descent_frames + cfg.servo.relooks:
            if frames:
                obs = self.observer.observe()
            frames += 1
            if obs.gripper.valid and not untrusted(obs, cfg.servo.trust_sigma_px, ("gripper",)):
                pts.append(obs.gripper.point("gripper"))
        return np.mean(pts, axis=0) if pts else None

    def _seen_gripper(self, obs: Observation, where: str, result: DescentResult) -> np.ndarray:
        """:meth:`_mean_gripper` where the descent cannot do without the point; a marker
        hidden there, or seen but not trusted (a finger over part of it), is looked for
        with the wrist roll turned (the servo's ``roll_turns_deg``: the marker, on the
        roll axis, stays where it is)."""
        g = self._mean_gripper(obs)
        roll0, done = float(self.arm.joints[4]), 0
        trust = self.config.servo.trust_sigma_px
        while g is None and (hidden_not_ambiguous(obs) or (obs.gripper.valid and untrusted(obs, trust, ("gripper",)))):
            tried = turn_roll(self.arm, self.config.servo, roll0, done)
            if tried is None:
                break
            done = tried
            result.motions += 1
            obs = self.observer.observe()
            g = self._mean_gripper(obs)
        if g is None:
            doubt = untrusted(obs, trust, ("gripper",))
            why = "; ".join(r for r in obs.gripper.reasons if r) or (f"not trusted ({doubt})" if doubt else "not seen in enough frames")
            raise NotVisibleError(f"gripper not seen {where}: {why}")
        return g

    def _held_in_images(self, before: Observation, after: Observation, o_before: np.ndarray | None) -> bool | None:
        """True if the object moved up with the gripper in every camera that can tell.

        The object's position before the lift is its last sighting (bridged if a finger
        hid it); after the lift a partly hidden blob, the object's or the marker's, still
        counts as evidence of where it is (the closed fingers usually take a bite out of
        the object, the lifted object out of the marker). None: no camera can tell.
        ``o_before``: the object's last point in the track (where a finger hid it).
        """
        verdicts = []
        for cam in (0, 1):
            g0, g1 = before.gripper.uv[cam], after.gripper.seen_at(cam)
            o0 = before.object.uv[cam] if before.object.valid_in(cam) else (None if o_before is None else tuple(o_before[2 * cam : 2 * cam + 2]))
            o1 = after.object.seen_at(cam)
            if g0 is None or g1 is None or o0 is None or o1 is None:
                continue
            dg = np.subtract(g1, g0)
            do = np.subtract(o1, o0)
            moved = float(np.hypot(*dg))
            allowed = max(self.config.lift_follow_px, self.config.lift_follow_fraction * moved)
            verdicts.append(float(np.hypot(*(dg - do))) <= allowed and moved > self.config.lift_follow_px)
        return all(verdicts) if verdicts else None
