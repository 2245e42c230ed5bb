"""Ground truth of the twin: what evaluation code may know and the controller may not.

:func:`ground_truth` gathers, at one instant, the true 3-D positions of the tool point
and the object, their exact (noise-free, distorted) image points, the marker's
image-of-sphere centroid, whether the object is held, and the commanded and physical
joints, read through a :class:`~.world.World`'s public API.
"""

from __future__ import annotations

from dataclasses import dataclass

from movemaster.arm import JointVector
from vision.observation import TargetPoint

from .world import World


@dataclass(frozen=True)
class GroundTruth:
    """What evaluation code may know and the controller may not."""

    time: float
    gripper_mm: tuple[float, float, float]
    object_mm: tuple[float, float, float]
    #: Exact (noise-free, distorted) image points per camera, None where not visible.
    gripper: TargetPoint
    object: TargetPoint
    #: Image-of-sphere centroid of the marker per camera (what a blob detector finds),
    #: None where the marker is not visible.
    gripper_blob_uv: tuple[tuple[float, float] | None, tuple[float, float] | None]
    held: bool
    commanded_joints: JointVector
    physical_joints: tuple[float, float, float, float, float]
    joint_offsets: tuple[float, float, float, float, float]


def ground_truth(world: World) -> GroundTruth:
    """Exact positions and projections of ``world`` now (for evaluation only)."""
    with world.lock:
        grip, obj = world.targets()
        g = world.gripper_position_mm()
        r = world.scene.marker.radius_mm * 1e-3
        blobs = tuple(tuple(float(v) for v in cam.sphere_image_centroid(g * 1e-3, r)) if grip.valid_in(ci) else None
                      for ci, cam in enumerate(world.cameras))
        return GroundTruth(
            time=world.clock.now(),
            gripper_mm=tuple(float(v) for v in g),  # type: ignore[arg-type]
            object_mm=tuple(float(v) for v in world.object_position_mm()),  # type: ignore[arg-type]
            gripper=grip,
            object=obj,
            gripper_blob_uv=blobs,  # type: ignore[arg-type]
            held=world.object_held(),
            commanded_joints=world.commanded_joints,
            physical_joints=world.physical_joints(),
            joint_offsets=world.joint_offsets,  # type: ignore[arg-type]
        )
