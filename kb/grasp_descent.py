"""The end of a grasp: the descent onto the object, the grasp, the lift and the check.

The approach (``kb.controller``) leaves the gripper ``hover_mm`` above the object, seen
in both images. From there, without calibration:

* a short lift and a first step down measure the vertical in the images; the gripper
  must be over the object (else :class:`Misaligned`: the controller approaches again);
* steps down, each to the grasp height estimated from every point seen so far with the
  descent line's own perspective (``kb.descent``), heights in mm from the arm's DW
  lengths, never below the fingertips' clearance above the table;
* a short servo onto the grasp point's image, the gripper closed, a lift, and the
  check that the object came up (from the images on a real arm), then the object put
  back down.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from movemaster.arm import Arm
from movemaster.errors import LimitError
from movemaster.model import RESOLUTION
from vision.errors import NotVisibleError
from vision.observation import Observation, Observer

from .descent import GraspPoint, grasp_point
from .goals import FixedGoal, height_above
from .object_memory import ObjectMemory
from .servo import TrialAndError, turn_roll
from .servo_maths import hidden_not_ambiguous, untrusted

if TYPE_CHECKING:
    from .controller import GraspCheck, GraspConfig, GraspOutcome

log = logging.getLogger(__name__)


class Misaligned(Exception):
    """The first descent step shows the gripper is not over the object: ``secant`` is the
    vertical it measured, ``depth_mm`` how far below the hover the gripper now is."""

    def __init__(self, reason: str, secant: np.ndarray, depth_mm: float) -> None:
        super().__init__(reason)
        self.reason, self.secant, self.depth_mm = reason, secant, depth_mm



class Descent:
    """The descent, grasp, lift and check of one grasp (see the module docstring)."""

    def __init__(self, arm: Arm, observer: Observer, config: GraspConfig, track: ObjectMemory,
                 phase: Callable[[str, GraspOutcome], None]) -> None:
        self.arm, self.observer, self.config, self.track, self.phase = arm, observer, config, track, phase

    def run(self, out: GraspOutcome, obs: Observation, jac: np.ndarray, check: GraspCheck | None) -> np.ndarray | None:
        """Descend with the arm's straight tool motion, measuring the vertical in the
        images, servo onto the grasp point, close, lift and check. Returns the measured
        vertical image velocity (None if the descent did not get that far)."""
        cfg = self.config
        g0 = self._seen_gripper(obs, "at the hover", out)
        o0 = self._object_now(obs, jac)
        pre: list[tuple[float, np.ndarray, np.ndarray]] = []
        for up in (cfg.descent_lift_mm, cfg.descent_lift_mm / 2):  # half, or none, near a joint limit
            if up <= 0:
                break
            try:
                self.arm.move_straight(0.0, 0.0, up)
            except LimitError:
                continue
            out.grasp_motions += 1
            obs_up = self.observer.observe()
            g_up = self._mean_gripper(obs_up)
            if g_up is not None:  # not seen up there: the descent does without this point
                pre.append((up, g_up, self._object_now(obs_up, jac)))
            # Back to the hover and look again: no step changes the marker's depth by more
            # than the lift (its image radius by a few per cent, which the vision's check
            # of a partly hidden marker's radius against the last whole view allows).
            self.arm.move_straight(0.0, 0.0, -up)
            out.grasp_motions += 1
            g_back = self._mean_gripper(self.observer.observe())
            if g_back is not None:
                g0 = (g0 + g_back) / 2.0
            break
        drop = cfg.first_descent_mm
        self.arm.move_straight(0.0, 0.0, -drop)
        out.grasp_motions += 1
        obs1 = self.observer.observe()
        g1 = self._seen_gripper(obs1, f"{drop:g} mm below the hover", out)
        secant = (g0 - g1) / drop  # measured px per mm up, both cameras
        d1 = g1 - self._object_now(obs1, jac)
        heights, laterals = zip(*(height_above(d1[2 * c : 2 * c + 2], secant[2 * c : 2 * c + 2]) for c in (0, 1)))
        out.hover_lateral_px = float(max(laterals))
        if max(laterals) > cfg.align_tolerance_px:
            raise Misaligned(f"descent not over the object: {max(laterals):.1f} px beside its vertical", secant, drop)
        if not np.all(np.isfinite(heights)) or abs(heights[0] - heights[1]) > cfg.height_agreement_mm:
            raise Misaligned(f"cameras disagree on the height above the object: {heights[0]:.1f} / {heights[1]:.1f} mm",
                              secant, drop)
        # Down the line in steps, each to the grasp height estimated from every point seen
        # so far (kb.descent: the line's own perspective, heights in mm from the arm's DW
        # lengths), so the last estimate rests on points near the grasp.
        t = -drop
        heights_mm = [h for h, _, _ in pre] + [0.0, t]
        gripper = [g for _, g, _ in pre] + [g0, g1]
        objects = [o for _, _, o in pre] + [o0, self._object_now(obs1, jac)]
        obs_last = obs1
        # The lowest the tool may go, in the descent's heights: the fingertips above the table.
        floor_t = t + (cfg.table_z_mm + cfg.finger_reach_mm + cfg.table_clearance_mm - self.arm.model.forward(self.arm.joints)[2])
        try:
            for _ in range(cfg.descent_steps):
                step = max(self._grasp_point(heights_mm, gripper, objects).object_height_mm + cfg.grasp_mm, floor_t) - t
                if step > -cfg.descent_done_mm:
                    break
                step = round(max(step, -cfg.descent_max_step_mm) / RESOLUTION) * RESOLUTION  # what DW sends
                self.arm.move_straight(0.0, 0.0, step)
                out.grasp_motions += 1
                t += step
                obs_last = self.observer.observe()
                g = self._mean_gripper(obs_last)
                if g is not None:  # a point not seen is left out of the line's fit
                    heights_mm.append(t)
                    gripper.append(g)
                    objects.append(self._object_now(obs_last, jac))
            gp = self._grasp_point(heights_mm, gripper, objects)
            if gp.object_height_mm + cfg.grasp_mm < floor_t:  # a flat object: grip it as low as the table allows
                gp = self._grasp_point(heights_mm, gripper, objects, floor_t - gp.object_height_mm)
        except ValueError as exc:
            out.reason = f"descent line not measurable: {exc}"
            return secant
        h1, h2 = gp.object_heights_mm
        if abs(h1 - h2) > cfg.height_agreement_mm:
            out.reason = f"cameras disagree on the object's depth below the hover: {-h1:.1f} / {-h2:.1f} mm"
            return secant
        servo = TrialAndError(self.arm, self.observer, cfg.grasp_servo)
        res = servo.run(FixedGoal(gp.goal), obs_last, jac, track=self.track)
        out.grasp_motions += res.motions
        out.grasp_error_px = res.error_px
        if not res.success:
            out.reason = f"gripper not brought onto the grasp point: {res.reason or f'{res.error_px:.1f} px off'}"
            return secant
        obs_at = res.observation
        if obs_at is None:  # a successful servo always has its last observation
            raise RuntimeError("the grasp servo reported success without an observation")
        self.phase("at_grasp", out)
        self.arm.close_gripper()
        self.arm.move_straight(0.0, 0.0, cfg.lift_mm)
        out.grasp_motions += 1
        obs3 = self.observer.observe()
        self.phase("lifted", out)
        out.held_in_images = self._held_in_images(obs_at, obs3)
        out.success = check() if check is not None else bool(out.held_in_images)
        if not out.success:
            out.reason = "the object did not come up with the gripper"
        if cfg.put_down:
            self.arm.move_straight(0.0, 0.0, -cfg.lift_mm)
            self.arm.open_gripper()
            self.arm.move_straight(0.0, 0.0, cfg.hover_mm - cfg.grasp_mm)
            out.grasp_motions += 2
        else:
            self.arm.open_gripper()
        return secant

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

    def _seen_gripper(self, obs: Observation, where: str, out: GraspOutcome) -> np.ndarray:
        """:meth:`_mean_gripper` where the descent cannot do without the point; a marker
        hidden there is looked for with the wrist roll turned (the servo's
        ``roll_turns_deg``: the marker, on the roll axis, stays where it is)."""
        g = self._mean_gripper(obs)
        roll0, done = float(self.arm.joints[4]), 0
        while g is None and hidden_not_ambiguous(obs):
            tried = turn_roll(self.arm, self.config.servo, roll0, done)
            if tried is None:
                break
            done = tried
            out.grasp_motions += 1
            obs = self.observer.observe()
            g = self._mean_gripper(obs)
        if g is None:
            doubt = untrusted(obs, self.config.servo.trust_sigma_px, ("gripper",))
            why = "; ".join(r for r in obs.gripper.reasons if r) or (f"not trusted ({doubt})" if doubt else "not seen in enough frames")
            raise NotVisibleError(f"gripper not seen {where}: {why}")
        return g

    def _object_now(self, obs: Observation, jac: np.ndarray) -> np.ndarray:
        """The object's image point, bridged where the gripper hides it (ObjectMemory)."""
        return self.track.object_point(obs, self.arm.joints[0], jac)

    def _held_in_images(self, before: Observation, after: Observation) -> bool | None:
        """True if the object moved up with the gripper in every camera that can tell.

        The object's position before the lift is its last sighting (bridged if a finger
        hid it); after the lift a partly hidden blob, the object's or the marker's, still
        counts as evidence of where it is (the closed fingers usually take a bite out of
        the object, the lifted object out of the marker). None: no camera can tell.
        """
        verdicts = []
        o_before = self.track.point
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
