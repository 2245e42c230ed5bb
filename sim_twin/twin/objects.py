"""Changing the graspable object: a scene may list several (``[object]`` and
``[[objects]]``: a 40 mm cylinder, a 15 mm cube, a 10 mm tall disc ...), and a campaign
grasps them in turn.

PyBullet cannot reshape a body, so :func:`use_object` removes the object's body and loads
the new one's in its place; everything that refers to the object (the cameras' ray tests
and shadows, contact checks, placement, ground truth) asks the twin for its ``object_id``
and ``scene.object``, which it updates.
"""

from __future__ import annotations

import dataclasses
import logging

from collections.abc import Sequence

from . import urdf
from .scene import ObjectSpec
from .twin import SPINNING_FRICTION, Twin

log = logging.getLogger(__name__)

def use_object(twin: Twin, spec: ObjectSpec) -> None:
    """Make ``spec`` the twin's graspable object, standing where the present one stands."""
    if spec == twin.scene.object:
        return
    with twin.lock:
        c = twin.client
        x, y, _ = twin.object_position_mm()
        c.removeBody(twin.object_id)
        twin.object_id = urdf.load_object(c, spec)
        c.changeDynamics(twin.object_id, -1, lateralFriction=spec.friction, spinningFriction=SPINNING_FRICTION,
                         rollingFriction=0.0)
        twin.scene = dataclasses.replace(twin.scene, object=spec)
        twin.place_object(x, y)
    log.debug("object is now %s (%s, %.0f mm tall)", spec.name, spec.shape, spec.height_mm)


def object_for_trial(objects: Sequence[ObjectSpec], trial: int) -> ObjectSpec:
    """The object trial ``trial`` (1-based) grasps: ``objects`` (a scene's ``graspable``,
    taken before the first swap) in turn."""
    return objects[(trial - 1) % len(objects)]


__all__ = ["object_for_trial", "use_object"]
