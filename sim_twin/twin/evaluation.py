"""Evaluation on the twin: what only a simulation with ground truth can measure.

* :func:`triangulate`: the 3-D point of a stereo image point with the cameras' *true*
  parameters (OpenCV: ``cv2.undistortPoints`` then ``cv2.triangulatePoints`` on the
  normalised projection matrices ``[R|t]``).
* :class:`Evaluator`: an ``on_phase`` callback of a grasp controller that records, from
  the twin's ground truth, how far the gripper ended from where it should be.
* :class:`OracleController`: the calibrated limit: triangulates the object with the
  true cameras and moves above it with inverse kinematics in one motion.

The controller under test never sees any of this. Grasp settings and outcomes come from
the caller (``kb.grasp_types.GraspConfig`` and ``GraspOutcome`` in the campaign); this
module needs only the attributes named in :class:`GraspHeights` and :class:`Outcome`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import cv2
import numpy as np

from movemaster.arm import Arm
from movemaster.errors import MovemasterError
from vision.errors import VisionError
from vision.observation import Observer

from .cameras import TwinCamera
from .truth import ground_truth
from .world import World

#: Stop rule of the iterative undistortion (``cv2.undistortPoints`` runs 5 iterations
#: without one): converged to 1e-12 in normalised coordinates or 50 iterations.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


class GraspHeights(Protocol):
    """The grasp settings the evaluation reads (tool-point heights above the object, mm)."""

    hover_mm: float
    grasp_mm: float
    lift_mm: float
    put_down: bool
    ready_joints: tuple[float, float, float, float, float] | None
    #: The surface under the object (arm frame, mm), the fingers' reach below the tool
    #: point and their tips' clearance above the surface (mm).
    table_z_mm: float
    finger_reach_mm: float
    table_clearance_mm: float


class Outcome(Protocol):
    """The parts of a grasp outcome the oracle fills in and the evaluator reads."""

    success: bool
    reason: str
    approach_motions: int
    grasp_motions: int
    sim_seconds: float
    approach_seconds: float | None
    first_error_px: float | None
    final_error_px: float | None
    object_px: list[float] | None
    approach_goal_px: list[float] | None


PhaseCallback = Callable[[str, Outcome], None]


def triangulate(cameras: Sequence[TwinCamera], point4: Sequence[float]) -> np.ndarray:
    """The 3-D point (m, world frame) seen at (u1, v1, u2, v2) by two cameras at their
    present poses: both image points undistorted to normalised coordinates, then the
    linear triangulation with the projection matrices ``[R|t]``."""
    uv = np.asarray(point4, dtype=np.float64).reshape(2, 1, 2)
    normalised = [cv2.undistortPoints(uv[i:i + 1], cam.k, cam.dist, None, None, None, UNDISTORT_CRITERIA).reshape(2, 1)
                  for i, cam in enumerate(cameras[:2])]
    proj = [np.hstack([cam.r_cw, cam.t.reshape(3, 1)]) for cam in cameras[:2]]
    x = cv2.triangulatePoints(proj[0], proj[1], normalised[0], normalised[1])
    return (x[:3, 0] / x[3, 0]).astype(float)


def intended_grasp_point(obj_mm: np.ndarray, config: GraspHeights) -> np.ndarray:
    """Where the tool point should be when the gripper closes: ``grasp_mm`` above the
    object's point, or as low as the fingertips' clearance above the table allows."""
    floor = config.table_z_mm + config.finger_reach_mm + config.table_clearance_mm
    return np.asarray(obj_mm, dtype=float) + [0.0, 0.0, max(config.grasp_mm, floor - float(obj_mm[2]))]


class Evaluator:
    """Records ground truth at the controller's phases (twin only)."""

    def __init__(self, twin: World, config: GraspHeights) -> None:
        self.twin = twin
        self.config = config
        self.reset()

    def reset(self) -> None:
        #: mm: the tool point at the end of the approach against the point ``hover_mm``
        #: above the object's point, and its horizontal part.
        self.approach_error_mm: float | None = None
        self.hover_lateral_mm: float | None = None
        #: mm: the tool point when the gripper closes against the grasp point.
        self.grasp_error_mm: float | None = None

    def __call__(self, phase: str, out: Outcome) -> None:
        gt = ground_truth(self.twin)
        grip, obj = np.array(gt.gripper_mm), np.array(gt.object_mm)
        if phase == "approached":
            self.hover_lateral_mm = float(np.hypot(*(grip - obj)[:2]))
            self.approach_error_mm = float(np.linalg.norm(grip - (obj + [0.0, 0.0, self.config.hover_mm])))
        elif phase == "at_grasp":
            self.grasp_error_mm = float(np.linalg.norm(grip - intended_grasp_point(obj, self.config)))


class OracleController:
    """Twin only: the calibrated limit. One IK motion above the triangulated object.

    ``new_outcome`` makes the (empty) outcome each grasp fills in, e.g.
    ``kb.controller.GraspOutcome``."""

    def __init__(self, arm: Arm, observer: Observer, twin: World, config: GraspHeights, *,
                 new_outcome: Callable[[], Outcome], on_phase: PhaseCallback | None = None) -> None:
        self.arm, self.observer, self.twin, self.config = arm, observer, twin, config
        self.new_outcome = new_outcome
        self.on_phase = on_phase

    def grasp(self, check: Callable[[], bool] | None = None) -> Outcome:
        cfg, arm = self.config, self.arm
        out = self.new_outcome()
        t0 = self.twin.clock.now()
        try:
            if cfg.ready_joints is not None and tuple(arm.joints) != tuple(cfg.ready_joints):
                arm.move_to_joints(cfg.ready_joints)
            arm.ensure_gripper_open()
            obs = self.observer.observe()
            o = obs.object.point("object")
            out.object_px = o.tolist()
            obj_mm = triangulate(self.twin.cameras, o) * 1000.0
            q = arm.joints
            target = arm.model.inverse_vertical(obj_mm[0], obj_mm[1], obj_mm[2] + cfg.hover_mm, q[4])
            arm.move_to_joints(target)
            out.approach_motions = 1
            out.approach_seconds = self.twin.clock.now() - t0
            out.final_error_px = 0.0
            out.first_error_px = 0.0
            if self.on_phase:
                self.on_phase("approached", out)
            grasp = intended_grasp_point(obj_mm, cfg)
            arm.move_to_joints(arm.model.inverse_vertical(grasp[0], grasp[1], grasp[2], q[4]))
            if self.on_phase:
                self.on_phase("at_grasp", out)
            arm.close_gripper()
            arm.move_straight(0.0, 0.0, cfg.lift_mm)
            out.grasp_motions = 3
            out.success = check() if check else True
            if not out.success:
                out.reason = "the object did not come up with the gripper"
            if cfg.put_down:
                arm.move_straight(0.0, 0.0, -cfg.lift_mm)
                arm.open_gripper()
                arm.move_straight(0.0, 0.0, obj_mm[2] + cfg.hover_mm - grasp[2])
        except (MovemasterError, VisionError, ValueError) as exc:  # a failure is a result, not a crash
            out.reason = f"oracle: {exc}"
        out.sim_seconds = self.twin.clock.now() - t0
        return out
