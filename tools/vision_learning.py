"""The arm's learning motions: what the gripper's marker and the object look like, learned
from the ready pose before the first grasp (:func:`learn_at_ready`).

``vision.appearance`` learns from labelled stereo looks but cannot move the arm; the
grasp cycle (``kb``) may not take raw frames. This module, above both, makes the few
small motions through the :class:`movemaster.arm.Arm` interface, takes a look after each
and labels it with what moved:

* at each of two *stations* (the ready pose, then one lower, nearer and to the left, so
  the lamp lights the marker from another side: lit and shaded views), a reference look;
* two gripper looks after a wrist pitch of +-``PITCH_DEG`` (the marker moves, nothing
  else), two after the tool point rose and fell by ``LIFT_MM``;
* a turret look after a waist turn of ``TURN_DEG`` from the station (the cameras ride on
  the turret: the marker stays put in both images, the object shifts);

then the arm goes back to the ready pose. Five motions per station, one to the second
station and one back: ``MOTION_BUDGET`` in all. The cost (motions, seconds on the arm's
clock: simulated on the twin) is returned with the learned appearance
(:class:`LearningCost`). ``tests/test_vision_appearance.py`` learned from these motions
on the twin's renders first.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from kb.controller import READY_XYZ_MM, ready_joints
from movemaster.arm import Arm
from movemaster.clock import Clock
from vision.appearance import Hint, LearnedAppearance, Look, Rule, learn_appearance
from vision.config import VisionConfig
from vision.pipeline import VisionObserver

if TYPE_CHECKING:
    from sim_twin.twin import Twin

log = logging.getLogger(__name__)

#: The learning stations: the tool point's offsets (mm) from the ready pose, each the
#: first of its alternatives whose poses (with the lifts and the turn) the arm can take
#: with its gripper vertical. The second stands 60 mm to the right and 20 mm higher: the
#: marker lit from another side, and clear of the object below the ready pose in both
#: images (on the held-out lab, 50 mm to the left, 30 mm nearer and 40 mm lower, it
#: stood before the object in camera 1 and the marker was found at no station in 4 of 12
#: seeds). The RV-M1's vertical wrist cannot stand there (pitch beyond -89 deg): the
#: alternative is that first place.
STATIONS_MM: tuple[tuple[tuple[float, float, float], ...], ...] = (((0.0, 0.0, 0.0),),
                                                                  ((60.0, 0.0, 20.0), (-50.0, -30.0, -40.0)))
#: The gripper looks' wrist pitch (deg) and tool-point rise and fall (mm): the marker
#: moves some pixels in both images, well within what a look follows a blob over.
PITCH_DEG = 4.0
LIFT_MM = 8.0
#: The turret look's waist turn (deg): the object shifts some 10 px, and stays in view.
TURN_DEG = 2.0
#: Where the object stands while the appearance is learned: below the ready pose, within
#: this (mm) of it (the campaign draws the spot; a user puts it there). Look-alikes stand
#: beyond the arm's reach, 90 mm and more from any spot this close.
LEARNING_SPOT_MM = 25.0
#: The issue's budget: learning costs at most this many motions and simulated seconds.
MOTION_BUDGET = 12
SECONDS_BUDGET = 20.0

Grab = Callable[[], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class LearningCost:
    """What learning cost: the arm's motions, the looks taken and the seconds on the
    arm's clock (simulated on the twin) from the ready pose back to it."""

    motions: int
    looks: int
    seconds: float

    @property
    def within_budget(self) -> bool:
        """At most ``MOTION_BUDGET`` motions and ``SECONDS_BUDGET`` seconds."""
        return self.motions <= MOTION_BUDGET and self.seconds <= SECONDS_BUDGET

    def to_dict(self) -> dict:
        return {**asdict(self), "within_budget": self.within_budget}

    def summary(self) -> str:
        return f"learning cost {self.motions} motions, {self.looks} looks, {self.seconds:.1f} s"


class _Mover:
    """Moves the arm to absolute joints, counting the motions made."""

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        self.motions = 0

    def to(self, joints: Sequence[float]) -> None:
        if any(self.arm.move_to_joints(joints)):
            self.motions += 1


def _station(arm: Arm, ready_xyz: Sequence[float], alternatives: Sequence[tuple[float, float, float]]
             ) -> tuple[float, float, float]:
    """The first of a station's ``alternatives`` (offsets from ``ready_xyz``) whose pose,
    lifts and waist turn lie within the arm's limits; the last one if none does (its
    motion is then refused with the reason)."""
    for dx, dy, dz in alternatives:
        x, y, z = ready_xyz[0] + dx, ready_xyz[1] + dy, ready_xyz[2] + dz
        try:
            poses = [ready_joints(arm.model, (x, y, z + lift)) for lift in (0.0, LIFT_MM, -LIFT_MM)]
        except ValueError:  # out of reach
            continue
        base = poses[0]
        if all(arm.model.within_limits(q) for q in poses + [(base[0] + TURN_DEG, *base[1:])]):
            return x, y, z
    dx, dy, dz = alternatives[-1]
    return ready_xyz[0] + dx, ready_xyz[1] + dy, ready_xyz[2] + dz


def _pitches(arm: Arm, base: Sequence[float]) -> list[float]:
    """The gripper looks' wrist pitches from ``base``: +-``PITCH_DEG``; one that would
    leave the pitch's limits (the RV-M1's vertical wrist stands near -90 deg at the second
    station) is made to the other side instead, twice as far."""
    out = []
    for pitch in (PITCH_DEG, -PITCH_DEG):
        for p in (pitch, -2.0 * pitch):
            if arm.model.within_limits((*base[:3], base[3] + p, base[4])):
                out.append(p)
                break
    return out


def learning_looks(arm: Arm, grab: Grab, *, ready: Sequence[float] | None = None) -> tuple[list[Look], int]:
    """The labelled looks of the learning motions (see the module's description) from the
    ready pose, and the motions made; the arm ends at the ready pose (also when a motion
    or a grab fails)."""
    ready_xyz = READY_XYZ_MM
    home = tuple(ready) if ready is not None else ready_joints(arm.model)
    mover = _Mover(arm)
    looks: list[Look] = []
    try:
        for x, y, z in (_station(arm, ready_xyz, alternatives) for alternatives in STATIONS_MM):
            base = ready_joints(arm.model, (x, y, z))
            mover.to(base)
            looks.append(Look(grab(), "none", height_mm=z))
            for pitch in _pitches(arm, base):
                mover.to((*base[:3], base[3] + pitch, base[4]))
                looks.append(Look(grab(), "gripper"))
            for lift in (LIFT_MM, -LIFT_MM):
                mover.to(ready_joints(arm.model, (x, y, z + lift)))
                looks.append(Look(grab(), "gripper", lift_mm=lift))
            mover.to((base[0] + TURN_DEG, *base[1:]))
            looks.append(Look(grab(), "turret"))
    finally:
        mover.to(home)
    return looks, mover.motions


def learn_at_ready(arm: Arm, grab: Grab, *, clock: Clock, hint: Hint | Sequence[Hint] | None = None,
                   rule: Rule = "nearest", base: VisionConfig | None = None,
                   ready: Sequence[float] | None = None) -> tuple[LearnedAppearance, LearningCost]:
    """Learn the marker's and the object's appearance with the learning motions from the
    ready pose (``ready``: its joints, default the grasp cycle's), the arm homed and there;
    ``grab`` returns both cameras' images (BGR) of a fresh pair. ``hint``, ``rule`` and
    ``base`` as :func:`vision.appearance.learn_appearance` takes them. Returns what was
    learned and its cost; raises the learner's :class:`vision.appearance.LearningError`
    (the arm back at the ready pose)."""
    t0 = clock.now()
    looks, motions = learning_looks(arm, grab, ready=ready)
    cost = LearningCost(motions, len(looks), clock.now() - t0)
    log.info("%s", cost.summary())
    if not cost.within_budget:
        log.warning("%s: over the budget of %d motions and %g s", cost.summary(), MOTION_BUDGET, SECONDS_BUDGET)
    return learn_appearance(looks, hint=hint, rule=rule, base=base), cost


def learn_with(arm: Arm, observer: VisionObserver, *, clock: Clock, hint: Hint | Sequence[Hint] | None = None,
               rule: Rule = "nearest", ready: Sequence[float] | None = None) -> tuple[LearnedAppearance, LearningCost]:
    """:func:`learn_at_ready` through ``observer``'s cameras, which then detect with what
    was learned (over the observer's configuration)."""
    learned, cost = learn_at_ready(arm, observer.look, clock=clock, hint=hint, rule=rule, base=observer.config, ready=ready)
    observer.use_config(learned.config, learned.ready, {"gripper": learned.gripper, "object": learned.object}, learned.base)
    return learned, cost


def learning_spot(twin: Twin, seed: int | Sequence[int]) -> tuple[float, float]:
    """Where the twin's object stands for learning: within ``LEARNING_SPOT_MM`` of the point
    below the ready pose, drawn from ``seed``."""
    from sim_twin.twin.placement import object_position_near

    return object_position_near(twin, READY_XYZ_MM[:2], LEARNING_SPOT_MM, np.random.default_rng(seed))


def learn_on_twin(scene: str | None, seed: int, *, model: str | None = None, hint: Hint | Sequence[Hint] | None = None,
                  rule: Rule = "nearest", speed: int) -> tuple[LearnedAppearance, LearningCost]:
    """Learn on the twin's rendered cameras (``scene`` a scene file, None the built-in one),
    the object at a placement drawn from ``seed``, the in-process arm homed and at the ready
    pose at SP ``speed``."""
    from movemaster.clock import SimulatedClock
    from sim_twin.twin import Twin
    from sim_twin.twin.observer import TwinCameraSource
    from tools.arms import open_arm

    clock = SimulatedClock()
    with Twin(model, scene, clock=clock, seed=seed) as twin:
        twin.place_object(*learning_spot(twin, seed))
        with open_arm("inprocess", twin.model, twin=twin) as arm, \
                VisionObserver.from_sources(TwinCameraSource(twin, 0), TwinCameraSource(twin, 1)) as observer:
            arm.home()
            arm.set_speed(speed)
            arm.move_to_joints(ready_joints(arm.model))
            return learn_with(arm, observer, clock=clock, hint=hint, rule=rule)


__all__ = ["LIFT_MM", "LearningCost", "MOTION_BUDGET", "PITCH_DEG", "SECONDS_BUDGET", "STATIONS_MM", "TURN_DEG",
           "LEARNING_SPOT_MM", "learn_at_ready", "learn_on_twin", "learning_spot", "learn_with", "learning_looks"]
