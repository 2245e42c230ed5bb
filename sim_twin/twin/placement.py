"""Where the twin's object may go: placement checks and seeded random placements.

A spot (x, y) is accepted if a vertical gripper reaches it at grasp and at hover height
within the joint limits (less the larger of the model's margin and the region's
``joint_margin_deg``), and both cameras see the object now and, not occluded, with the
gripper hovering above it (object and marker), each image point ``margin_px`` inside the
image, and the whole object inside both images now (:data:`SILHOUETTE_MARGIN_PX`).
Random placements are drawn by rejection sampling in the scene's region (radius
``r_min_mm``..``r_max_mm`` from the waist axis, ``half_angle_deg`` about the turret's
present direction) from the twin's placement generator, so the same seed gives the same
placements.

The functions take a :class:`~.world.World` (a :class:`~.twin.Twin` is one) and use its
public API: the object and the arm are tried at a spot with :meth:`~.world.World.object_at`
and :meth:`~.world.World.arm_at`, which put them back, and looked at with
:meth:`~.world.World.targets`. Each holds the world's lock while it works.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from movemaster.errors import LimitError
from movemaster.model import PITCH_DOWN_DEG, RobotModel
from movemaster.tomlconf import ConfigError
from vision.observation import TargetPoint

from .scene import Scene
from .world import World

log = logging.getLogger(__name__)


def grasp_height_mm(scene: Scene) -> float:
    """Tool-point height of a grasp: the object's top plus the clearance."""
    return scene.object.height_mm + scene.grasp.clearance_mm


def hover_height_mm(scene: Scene) -> float:
    """Tool-point height of the hover pose above the object."""
    return grasp_height_mm(scene) + scene.grasp.hover_mm


def vertical_ik(model: RobotModel, x_mm: float, y_mm: float, z_mm: float, margin_deg: float | None = None) -> tuple[float, ...] | None:
    """Commanded joints of a vertical gripper at (x, y, z), None if out of reach or closer
    than ``margin_deg`` (default: the model's margin) to a joint limit."""
    try:
        j = model.inverse(x_mm, y_mm, z_mm, PITCH_DOWN_DEG, 0.0, check=False)
    except LimitError:
        return None
    return j if model.within_limits(j, margin=margin_deg) else None


def _reasons(target: TargetPoint) -> str:
    return "; ".join(r for r in target.reasons if r)


def placement_problem(world: World, x_mm: float, y_mm: float) -> str:
    """Why the object may not go to (x, y) in ``world``: "" if it may (see the module
    doc). The world's object and arm are put back as they were."""
    scene, model = world.scene, world.model
    margin = max(model.limit_margin_deg, scene.object.region.joint_margin_deg)
    grasp = vertical_ik(model, x_mm, y_mm, grasp_height_mm(scene), margin)
    hover = vertical_ik(model, x_mm, y_mm, hover_height_mm(scene), margin)
    if grasp is None or hover is None:
        return "out of reach"
    margin_px = scene.object.region.margin_px
    with world.object_at(x_mm, y_mm):
        _, obj = world.targets(margin_px=margin_px)
        if not obj.valid:
            return "not seen by both cameras now: " + _reasons(obj)
        cut = _silhouette_cut(world, x_mm, y_mm)
        if cut:
            return cut
        # The hover pose as a grasp has it: the fingers open, whatever the last grasp left
        # them at (a line fault once ended one with a finger jammed shut, and every
        # placement after it failed on that finger in front of the marker).
        with world.arm_at(hover):
            grip, obj = world.targets(margin_px=margin_px)
        if not obj.valid:
            return "object not seen at the hover pose: " + _reasons(obj)
        if not grip.valid:
            return "gripper not seen at the hover pose: " + _reasons(grip)
        return ""


#: The whole object must lie this far inside both images (px): the vision refuses a blob
#: within a pixel of the border as maybe cut off (vision.config border_margin), and a
#: centre ``margin_px`` inside left a tall object of a wide-angle held-out rig cut by the
#: image's lower edge.
SILHOUETTE_MARGIN_PX = 3.0


def _silhouette_cut(world: World, x_mm: float, y_mm: float) -> str:
    """Why the object standing at (x, y) is not wholly inside both images now, or "":
    the corners of the box round it (its footprint's circle, its height) projected."""
    spec = world.scene.object
    r, h = spec.footprint_mm, spec.height_mm
    corners = np.array([(x_mm + dx, y_mm + dy, z) for dx in (-r, r) for dy in (-r, r) for z in (0.0, h)]) * 1e-3
    for i, cam in enumerate(world.cameras):
        why = [w for w in cam.visibility(corners, margin_px=SILHOUETTE_MARGIN_PX) if w]
        if why:
            return f"not wholly seen by camera {i + 1} now: part of it {why[0]}"
    return ""


def random_object_position(world: World, rng: np.random.Generator | None = None) -> tuple[float, float]:
    """A random (x, y) in the scene's placement region around the turret's present
    direction that passes :func:`placement_problem`; drawn from ``rng`` (default: the
    world's placement generator)."""
    g = rng if rng is not None else world.rng
    with world.lock:
        reg = world.scene.object.region
        waist = world.physical_joints()[0]
        last = ""
        for _ in range(reg.max_tries):
            r = math.sqrt(g.uniform(reg.r_min_mm**2, reg.r_max_mm**2))
            a = math.radians(waist + g.uniform(-reg.half_angle_deg, reg.half_angle_deg))
            x, y = r * math.sin(a), r * math.cos(a)
            last = placement_problem(world, x, y)
            if not last:
                return x, y
        check_cameras_see_region(world)  # a camera that sees none of it is the scene file's fault: say where
    raise RuntimeError(f"no valid object placement found in {reg.max_tries} tries (last: {last})")


#: Radii and angles of the placement region sampled by :func:`check_cameras_see_region`.
REGION_SAMPLES = (7, 9)


def check_cameras_see_region(world: World) -> None:
    """:class:`ConfigError` naming the scene file and the camera's ``[[cameras]]`` table if a
    camera sees none of the placement region (sampled at the object's mid-height around
    the turret's present direction): no placement can ever pass, whatever the seed."""
    scene = world.scene
    reg = scene.object.region
    waist = world.physical_joints()[0]
    radii = np.linspace(reg.r_min_mm, reg.r_max_mm, REGION_SAMPLES[0])
    angles = np.radians(waist + np.linspace(-reg.half_angle_deg, reg.half_angle_deg, REGION_SAMPLES[1]))
    z = scene.object.height_mm / 2.0
    points = np.array([(r * math.sin(a), r * math.cos(a), z) for r in radii for a in angles]) * 1e-3
    for i, cam in enumerate(world.cameras):
        seen = cam.visibility(points)
        if not any(reason == "" for reason in seen):
            why = max(set(seen), key=seen.count)
            spec = scene.cameras[i]
            raise ConfigError(
                f"{scene.origin}: [cameras #{i + 1}] ({spec.name}): sees none of the placement region "
                f"([object.region] r {reg.r_min_mm:g}..{reg.r_max_mm:g} mm, +-{reg.half_angle_deg:g} deg; mostly {why}): "
                "turn it towards the table with look_at_mm, or yaw_deg and pitch_deg, or move position_mm")


def object_position_near(world: World, centre_mm: tuple[float, float], within_mm: float,
                         rng: np.random.Generator | None = None) -> tuple[float, float]:
    """A random (x, y) within ``within_mm`` of ``centre_mm`` that passes
    :func:`placement_problem` (where a user puts the object for the appearance learning:
    below the arm's ready pose); :func:`random_object_position` if none of the region's
    ``max_tries`` draws does."""
    g = rng if rng is not None else world.rng
    with world.lock:
        for _ in range(world.scene.object.region.max_tries):
            r, a = within_mm * math.sqrt(g.uniform()), g.uniform(0.0, 2.0 * math.pi)
            x, y = centre_mm[0] + r * math.cos(a), centre_mm[1] + r * math.sin(a)
            if not placement_problem(world, x, y):
                return x, y
    log.warning("no placement within %g mm of (%g, %g) passes: a random one instead", within_mm, *centre_mm)
    return random_object_position(world, g)


def place_object_random(world: World, rng: np.random.Generator | None = None) -> tuple[float, float]:
    """Place the object at :func:`random_object_position`, turned at random about its
    axis; returns (x, y) in mm."""
    g = rng if rng is not None else world.rng
    with world.lock:
        x, y = random_object_position(world, g)
        world.place_object(x, y, float(g.uniform(0.0, 360.0)))
    log.debug("object placed at (%.1f, %.1f) mm", x, y)
    return x, y
