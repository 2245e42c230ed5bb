"""Changing the graspable object: a scene may list several (``[object]`` and
``[[objects]]``: a 40 mm cylinder, a 15 mm cube, a 10 mm tall disc ...), and a campaign
grasps them in turn.

:func:`use_object` swaps the world's object for another (:meth:`~.world.World.swap_object`:
PyBullet cannot reshape a body, so the new one's body replaces the old) standing where
the present one stands; everything that refers to the object (the cameras' ray tests and
shadows, contact checks, placement, ground truth) asks the world for it.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from .scene import ObjectSpec
from .world import World

log = logging.getLogger(__name__)


def use_object(world: World, spec: ObjectSpec) -> None:
    """Make ``spec`` the world's graspable object, standing where the present one stands."""
    if spec == world.scene.object:
        return
    with world.lock:
        x, y, _ = world.object_position_mm()
        world.swap_object(spec)
        world.place_object(x, y)
    log.debug("object is now %s (%s, %.0f mm tall)", spec.name, spec.shape, spec.height_mm)


def object_for_trial(objects: Sequence[ObjectSpec], trial: int) -> ObjectSpec:
    """The object trial ``trial`` (1-based) grasps: ``objects`` (a scene's ``graspable``,
    taken before the first swap) in turn."""
    return objects[(trial - 1) % len(objects)]


__all__ = ["object_for_trial", "use_object"]
