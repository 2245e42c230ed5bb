"""The settings of the trial-and-error servo (:class:`ServoConfig`).

On their own so that whatever configures a servo (the grasp's settings) names them
without importing the servo itself.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ServoConfig:
    """Settings of the trial-and-error approach; defaults as used for the paper's setup."""

    #: Done when the gripper is this close to its goal in both images (px).
    tolerance_px: float = 1.5
    #: When the motions or the progress run out, still done if this close (px); None:
    #: ``tolerance_px``. Lets a servo aim tighter than it strictly needs without failing
    #: on image noise.
    accept_px: float | None = None
    #: Size of the test motion of waist, shoulder and elbow (degrees).
    test_step_deg: tuple[float, float, float] = (3.0, 3.0, 3.0)
    #: Largest step of one motion per joint (degrees).
    max_step_deg: tuple[float, float, float] = (12.0, 10.0, 12.0)
    #: Damping of the least-squares step (px/deg); small: the Jacobian is well posed.
    damping: float = 0.3
    #: Motions allowed for one approach, test motions included.
    max_motions: int = 40
    #: A motion that leaves the error above this fraction of the previous one is no progress.
    progress_ratio: float = 0.8
    #: Motions without progress before the Jacobian is measured afresh.
    stalls_before_remeasure: int = 2
    #: Joint-limit margin kept by the servo beyond the arm's own (degrees).
    limit_margin_deg: float = 2.0
    #: Test motions of a re-measurement near the goal are this fraction of ``test_step_deg``.
    remeasure_step_fraction: float = 0.5
    #: Broyden corrections only from motions whose predicted image change is at least
    #: this (px): smaller ones are dominated by image noise and would spoil the Jacobian.
    min_update_px: float = 4.0
    #: The goal is evaluated once more, with the Jacobian of the neighbourhood, when the
    #: error first falls below this (px); None: never.
    refine_goal_below_px: float | None = 12.0
    #: A point is trusted when its reported uncertainty (1 sigma, px) is at most this in
    #: both cameras; the servo never stops on a point it does not trust. A point without
    #: a reported uncertainty (the twin's geometric cameras) counts as trusted. 1.0 px:
    #: two thirds of the 1.5 px tolerance. A whole marker reports 0.08 px on the twin's
    #: clean frames and 0.40 px median (0.58 px at the 90th percentile) under the realistic
    #: scene's defocus, noise and JPEG; at 0.5 px, 43 % of those views were refused and the
    #: descent gave up on a gripper it saw in 20-25 % of realistic grasps.
    trust_sigma_px: float = 1.0
    #: The image noise of a well-seen point (1 sigma, px): a camera whose points are this
    #: certain gets full weight in the steps, a less certain one proportionally less.
    nominal_sigma_px: float = 0.15
    #: Looks again without moving when a target is not seen or not trusted, before
    #: doing anything else about it.
    relooks: int = 2
    #: The run has diverged, and stops, when its error grows past ``diverge_ratio``
    #: times the smallest it reached and by more than ``diverge_px``: steps on a wrong
    #: Jacobian (one measured while a finger hid the object, or recalled from far
    #: away) went 21 -> 84 -> 168 px and pushed the object out of both views before the
    #: 40 motions ran out (broyden, 8 of 600 grasps). A sound servo's error falls.
    diverge_ratio: float = 2.0
    diverge_px: float = 30.0
    #: When a target stays out of sight after a motion, go back to the last pose at
    #: which both were seen and look from there, at most this often per approach.
    max_returns: int = 3
    #: When progress stalls while the object is hidden in a camera (its position carried
    #: over the waist motions, and with it any error of the Jacobian's waist column, which
    #: the test motions cannot correct while it stays hidden), lift the gripper this far
    #: straight up out of the line of sight, look, and come back (mm; 0: never), at most
    #: ``max_resights`` times per approach. On the twin's rendered frames a finger hid the
    #: object in camera 1 for a whole approach, which stalled at 16-28 px.
    resight_mm: float = 80.0
    max_resights: int = 2
    #: After an approach step, a gripper seen in one camera and not the other (merged
    #: with a look-alike of its colour it passes in front of, or one of two such) is
    #: taken, in that camera, where the step's Jacobian said it would be, at most this
    #: many looks in a row (0: never): dead reckoning across the look-alike, one camera
    #: at a time, instead of going back to where both were seen (which puts the marker
    #: in front of it again). On the harsh held-out lab every path from the ready pose to
    #: the hover crossed a green cylinder in camera 2 and trial and error lost 17 of 200
    #: grasps there (seed 3). Such a point reports ``bridge_sigma_px``, above
    #: ``trust_sigma_px``: the servo steps on it but never stops on it. Only on the way,
    #: while the error before the step was above ``bridge_above_px``: near the goal the
    #: gripper is near the object, and steps taken on a bridged point there pushed the
    #: object over (the harsh lab, paper seed 1: four bridged looks in a row at 2-12 px).
    bridge_gripper_looks: int = 2
    bridge_sigma_px: float = 2.0
    bridge_above_px: float = 20.0
    #: When the gripper stays out of sight after a motion (not as one of two look-alikes)
    #: and every return is spent, turn the wrist roll by these angles (deg, from the roll
    #: it has) and look, before sight is lost: the marker sits on the roll axis at the
    #: tool point, so a roll moves the fingers out of the line of sight and not the
    #: marker; the servo's control words do not include the roll. A last resort, not a
    #: first one: the hand hides the marker behind a finger when the fingers' line runs
    #: along a camera's line of sight, and on the default and realistic rigs the ready
    #: pose's roll (0) is the best there is (at 40 hover poses, none with more than 25 %
    #: of the marker hidden; at roll +-60 all of them, a finger in line with a camera),
    #: so a roll turned early and kept made later views worse. 30 degrees either way keep
    #: clear of that on those rigs; a quarter turn shows a hand seen edge-on face-on.
    #: Empty: never.
    roll_turns_deg: tuple[float, ...] = (30.0, -30.0, 90.0)
    #: Step and stop on the part of the error motions can change, setting the rest
    #: aside (:func:`reachable_part`): the approach's, where the descent measures what is
    #: left. Not the grasp servo's (False there): the last motions before the gripper
    #: closes, where the normal of a Jacobian the test motions estimated would set aside
    #: some of the true error too (geometric cameras, held-out rig: grasp points beyond 3
    #: mm from the truth 5 -> 15 of 600); it accepts ``accept_px`` once settled instead.
    set_aside_unreachable: bool = True
