"""Distractors: extra static bodies on the twin's table, coloured like the object and the
marker, that a colour detector must reject (``[distractors]`` in the scene file).

Placed seeded (the twin's seed) by rejection sampling: centre radius up to ``r_far_mm``
from the waist axis, within ``half_angle_deg`` of +Y, the whole footprint beyond
:func:`~.scene.distractor_inner_radius_mm` (the placement region's outer edge, the
object's rim at ``r_max_mm``, plus ``gap_mm``) and ``gap_mm`` apart from each other. So no
object placement at any waist angle, and no grasp (the hand works above the object,
inside ``r_max_mm``), comes near one. They are static (mass 0) with collision shapes:
geometric-mode ray tests see them, and placements they would hide are refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from .bullet import pb

from .scene import distractor_inner_radius_mm, footprint_mm

if TYPE_CHECKING:
    from .scene import Scene


@dataclass(frozen=True)
class Distractor:
    """One distractor: where it stands on the table and what it is."""

    shape: str
    x_mm: float
    y_mm: float
    radius_mm: float
    height_mm: float
    colour: tuple[float, float, float]
    yaw_deg: float

    @property
    def footprint_mm(self) -> float:
        return footprint_mm(self.shape, self.radius_mm)

    @property
    def top_mm(self) -> float:
        return 2.0 * self.radius_mm if self.shape == "sphere" else self.height_mm


def place(scene: Scene, rng: np.random.Generator) -> list[Distractor]:
    """``scene.distractors.count`` seeded placements (see the module doc)."""
    spec = scene.distractors
    inner = distractor_inner_radius_mm(scene)
    out: list[Distractor] = []
    for k in range(spec.count):
        for _ in range(spec.max_tries):
            shape = str(spec.shapes[int(rng.integers(len(spec.shapes)))])
            radius, height = float(rng.uniform(*spec.radius_mm)), float(rng.uniform(*spec.height_mm))
            yaw = float(rng.uniform(0.0, 360.0))
            r_lo = inner + footprint_mm(shape, radius)  # < r_far_mm: the scene checks
            r = math.sqrt(rng.uniform(r_lo**2, spec.r_far_mm**2))
            a = math.radians(rng.uniform(-spec.half_angle_deg, spec.half_angle_deg))
            d = Distractor(shape, r * math.sin(a), r * math.cos(a), radius, height, spec.colours[k % len(spec.colours)], yaw)
            if all(math.hypot(d.x_mm - o.x_mm, d.y_mm - o.y_mm) >= d.footprint_mm + o.footprint_mm + spec.gap_mm for o in out):
                out.append(d)
                break
        else:
            raise RuntimeError(f"{scene.origin}: [distractors]: no room for distractor {k + 1} of {spec.count} in "
                               f"{spec.max_tries} tries (r {inner:.0f}..{spec.r_far_mm:g} mm, +-{spec.half_angle_deg:g} deg)")
    return out


def load(client: Any, distractors: list[Distractor]) -> list[int]:
    """Create the bodies in ``client`` (a BulletClient); returns their body ids."""
    ids = []
    for d in distractors:
        r, h = d.radius_mm * 1e-3, d.height_mm * 1e-3
        rgba = [*d.colour, 1.0]
        if d.shape == "sphere":
            col = client.createCollisionShape(pb.GEOM_SPHERE, radius=r)
            vis = client.createVisualShape(pb.GEOM_SPHERE, radius=r, rgbaColor=rgba, specularColor=[0, 0, 0])
            z = r
        elif d.shape == "box":
            half = [r, r, h / 2.0]
            col = client.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
            vis = client.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba, specularColor=[0, 0, 0])
            z = h / 2.0
        else:
            col = client.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h)
            vis = client.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=h, rgbaColor=rgba, specularColor=[0, 0, 0])
            z = h / 2.0
        orn = client.getQuaternionFromEuler([0.0, 0.0, math.radians(d.yaw_deg)])
        ids.append(client.createMultiBody(0.0, col, vis, [d.x_mm * 1e-3, d.y_mm * 1e-3, z], orn))
    return ids


def add(client: Any, scene: Scene, rng: np.random.Generator) -> tuple[list[Distractor], list[int]]:
    """Place the scene's distractors (from ``rng``) and create them: (distractors, body ids)."""
    placed = place(scene, rng)
    return placed, load(client, placed)
