"""The types the grasp cycle's steps share: its settings and the per-grasp context.

The controller (``kb.controller``) runs the steps of one grasp, the approach
(``kb.approach``) and the descent (``kb.grasp_descent``, which runs the servo onto the
grasp point), and hands each the grasp's :class:`GraspContext`; each step returns its
own result, and only the controller turns them into the grasp's outcome. Here, apart
from all of them, is what more than one of them names, so that every import points
from the controller down to the steps and from the steps down to the servo.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .object_memory import ObjectMemory
from .servo_config import ServoConfig

#: Decides after the lift whether the grasp succeeded (on the twin: ground truth).
GraspCheck = Callable[[], bool]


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
    #: A grasp servo that ran out of motions this close to the grasp point (px, the larger
    #: camera's) still closes there: the fingers open 40 mm wider than the object, the
    #: lift check says whether it was held, and stopping is a failed grasp for sure. On
    #: harsh labs (JPEG 60, defocus, a side lamp) the servo ended 2-9 px off in 1 to 10 %
    #: of grasps, the object's blob bitten into by the fingers as they close round it.
    #: A grasp servo that lost the marker there closes too, if it last saw it this close
    #: (or never saw it, the descent line over the object this close): a marker before
    #: the saturated object left a sliver of 40 px under JPEG 60 in 1 to 5 % of grasps.
    close_anyway_px: float = 10.0
    #: After the first descent step the gripper must be this close to the object's vertical (px).
    align_tolerance_px: float = 10.0
    #: The learned descent (``kb.grasp_descent``): taken, with a memory, once at least
    #: ``straight_after`` successful grasps near the index point taught it how deep they
    #: closed (0: never). At the bottom the gripper must be
    #: within ``straight_tolerance_px`` of the recalled offset G - O (the larger camera's),
    #: else the arm goes back up and the descent is measured: a grasp servo corrects a few
    #: pixels in a motion or two, and 8 px is about 6 mm on the twin, well inside the
    #: fingers' 40 mm of play and the 10 px the measured descent's first step allows.
    straight_after: int = 2
    straight_tolerance_px: float = 8.0
    #: A recall motion whose path takes the hand more than this below the lowest hand
    #: height at any hover this session reached (mm, the arm's own kinematics) is not
    #: made: the hover is ``hover_mm`` above the object, so a hand well below it, on
    #: the way or at the end, may strike the object. Extrapolated control words (broyden)
    #: put the fingers beside the object and the servo's first test motion knocked it
    #: away, 8 of 600 grasps; the hands at the hovers of one object lie within a few mm.
    recall_floor_margin_mm: float = 15.0
    #: With a learned descent to follow, the approach may stop this close to the hover
    #: goal (px, the larger camera's) and the straight descent make its last step on its
    #: way down: one tool motion sideways and down instead of a step, a look and the
    #: drop. Off (0) by default: the memory then learns the hover the step predicts, not
    #: one the servo saw, and its recalls get worse. Measured (geometric, seed 1, late):
    #: paper 5.10 s a grasp at 6 px and 4.98 s at 12 px (20 px: 6.9 s, a third of the
    #: landings outside ``straight_tolerance_px``), but adaptive's recall alone fell from
    #: 94 % to 82 % at 12 px for the same 4.78 s.
    straight_handoff_px: float = 0.0
    #: The straight drop aims by what drops near here did in the images (``kb.grasp_descent``,
    #: ``Memory.learn_drop``): a sideways part of the same motion makes up where the drop
    #: would land against the recalled offset. Off by default: on the geometric cameras it
    #: cut the landing error from 1.6 to 0.8 px median and paper's grasp from 5.27 to
    #: 5.16 s (seeds 1-3, late), but through rendered frames it closed paper's grasps
    #: further from the grasp point (seed 1, 60 trials: 1.70 against 1.45 mm median; the
    #: fingers round the object bias the bottom look the drop is learned from).
    straight_aim_by_drops: bool = False
    #: The most the straight descent moves sideways on its way (mm, from the arm's own
    #: kinematics): past it the approach's error is not what a last step corrects.
    straight_handoff_max_mm: float = 12.0
    #: The two cameras' estimates of the remaining height must agree this well (mm).
    height_agreement_mm: float = 15.0
    #: Past ``height_agreement_mm`` and up to this, the descent's grasp height is the two
    #: cameras' weighted one and the lift check decides (the fingers reach 35 mm below
    #: the tool point round a 40 mm object: a 10 mm error in the height still holds it);
    #: beyond it, the grasp ends. On the harsh held-out lab (JPEG 60, defocus) the
    #: cameras disagreed by 15-25 mm in 1-3 % of grasps, each a lost grasp.
    height_disagreement_max_mm: float = 30.0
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
    #: If the servo loses the object behind the hand, lift the tool by this much and look
    #: again (mm); 0: don't.
    look_again_mm: float = 80.0
    #: If the first look at the ready pose does not see both targets (a finger before the
    #: object, the marker before a look-alike), look from these poses in turn until one
    #: sees both: (out, up) in mm from the ready pose, out along the arm's horizontal
    #: reach (negative: toward the base). Each pose is another view of both: on the
    #: harsh held-out lab the 80 mm lift alone stood the marker before a look-alike behind
    #: the arm in camera 1 in 1 to 5 of 60 grasps; half that height, or drawn back, did
    #: not. Empty: don't.
    start_looks_mm: tuple[tuple[float, float], ...] = ((0.0, 80.0), (0.0, 40.0), (-50.0, 40.0))
    #: Approaches made again before a grasp gives up: from where the grasp first saw both
    #: targets after the servo ran into the joint limits or lost sight, or from the hover height when the first descent step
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
    #: its 14 besides). No bridging of the gripper across a look-alike either: a step on a
    #: point not seen is a step the fingers may take into the object.
    grasp_servo: ServoConfig = field(default_factory=lambda: ServoConfig(
        tolerance_px=1.0, accept_px=2.0, test_step_deg=(1.0, 1.0, 1.0), max_step_deg=(4.0, 4.0, 4.0), max_motions=14,
        roll_turns_deg=(), set_aside_unreachable=False, bridge_gripper_looks=0))


@dataclass(frozen=True)
class GraspContext:
    """What one grasp knows of its object: made by the controller at the first sighting
    and handed to every step, which is how the steps share it (and the only way).

    ``track`` is the object's image point with its gaps bridged where the gripper hides
    it (:class:`ObjectMemory`): every servo run of the grasp and the descent bring it up
    to date, the controller reads it for the report, and it is forgotten where the grasp
    looks afresh (from the ready pose, or back up above the object)."""

    track: ObjectMemory
    #: The object's image point at the first sighting (px, u1 v1 u2 v2), and P0, the
    #: memory's index point derived from it.
    object_px: np.ndarray
    key_px: np.ndarray
    #: The waist at the first sighting (deg): the control words are relative to it (the
    #: cameras turn with the waist).
    start_waist: float
    #: The joints of the first sighting (the ready pose, or the start pose that saw both
    #: targets: ``GraspConfig.start_looks_mm``): where an approach starts again from.
    start_joints: tuple[float, ...] | None = None
    #: Where the marker was seen there (per camera): where an approach that starts again
    #: from there looks for it first, among look-alikes.
    start_gripper_uv: tuple[tuple[float, float] | None, tuple[float, float] | None] | None = None
