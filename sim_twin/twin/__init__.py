"""The PyBullet twin of the Movemaster: arm, gripper, table, object and two turret cameras.

Build a twin, an in-process arm and a geometric observer on one simulated clock::

    from movemaster.clock import SimulatedClock
    from sim_twin.twin import GeometricObserver, Twin, TwinArm, ground_truth, place_object_random

    clock = SimulatedClock()
    twin = Twin("RV-M2", scene=None, clock=clock, seed=1)   # default scene file
    arm = TwinArm(twin)                 # the Arm interface; motions advance the clock
    observer = GeometricObserver(twin, seed=2)   # the Observer protocol
    twin.apply_event("camera1.yaw+5")   # scene changes
    place_object_random(twin)           # a new seeded placement
    truth = ground_truth(twin)          # for evaluation only

A :class:`Twin` is a :class:`World` (:mod:`.world`: the PyBullet client, its bodies and
cameras, and the small public API to pose, read and render them) that also executes
motions and scene events; placement, ground truth and the observers take a world.

Importing this package registers the ``"twin"`` backend factory with
:mod:`sim_twin.sessions`, so ``rvm2sim://?twin=1`` and ``rvm2 virtual-port --twin`` drive
a twin through the serial protocol.
"""

from __future__ import annotations

import logging

from .arm import TwinArm, TwinBackend, clock_pacer, twin_backend_factory
from .cameras import TwinCamera
from .events import Event, events_due, events_through
from .observer import GeometricObserver, TwinCameraSource, geometric_observation
from .placement import place_object_random, placement_problem, random_object_position
from .scene import DEFAULT_SCENE_PATH, CameraSpec, Scene, get_scene, load_scene
from .truth import GroundTruth, ground_truth
from .twin import Twin
from .world import World

log = logging.getLogger(__name__)

#: The session-registry kind this package provides.
BACKEND_KIND = "twin"


def _register() -> None:
    try:
        from .. import sessions
    except ImportError:  # the virtual controller is not installed
        log.debug("sim_twin.sessions not available; the twin backend is not registered")
        return
    sessions.register_backend_factory(BACKEND_KIND, twin_backend_factory)


_register()

__all__ = [
    "BACKEND_KIND", "DEFAULT_SCENE_PATH", "CameraSpec", "Event", "GeometricObserver", "GroundTruth", "Scene", "Twin",
    "TwinArm", "TwinBackend", "TwinCamera", "TwinCameraSource", "World", "clock_pacer", "events_due", "events_through",
    "geometric_observation", "get_scene", "ground_truth", "load_scene", "place_object_random", "placement_problem",
    "random_object_position", "twin_backend_factory",
]
