"""URDF text generated from a :class:`~movemaster.model.RobotModel` and the scene, and
loaded into a PyBullet client (:func:`load_bodies`).

The joints follow ``movemaster.model``'s conventions exactly, so that the twin's link
frames and ``RobotModel.forward`` agree:

* ``waist``: about -Z at the origin (waist angle = atan2(x, y), +Y ahead at 0).
* ``shoulder``: about +X of the turret at (0, shoulder_offset, base_to_shoulder); at 0
  the upper arm points along the turret's +Y, positive lifts it.
* ``elbow`` and ``pitch``: about +X, relative to the previous link, each link along +Y.
* ``roll``: about the gripper axis (+Y of the wrist link) at the flange,
  ``wrist_to_flange_mm`` from the pitch axis; right-handed about the axis pointing out of
  the flange.
* ``tool``: a fixed link at ``tool_length_mm`` from the flange carrying the marker sphere.
* ``finger_a`` / ``finger_b``: prismatic along +Z / -Z of the hand (at roll 0 with the
  gripper vertical: along the turret's forward, radial direction, so side cameras look
  between the fingers); the joint value is the distance in metres from the gripper axis
  to the finger's inner face.

Lengths in the URDF are metres. Link shapes and masses are rough stand-ins for the real
castings ([guess]); only the joint frames are measured figures.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .bullet import pb

from movemaster.model import RobotModel

from .scene import ObjectSpec, Scene

MM = 1e-3

#: Arm colours: light and dark grey, HSV saturation well below 0.25 (design.md).
ARM_LIGHT = (0.80, 0.80, 0.77, 1.0)
ARM_DARK = (0.38, 0.38, 0.40, 1.0)

#: Cross-sections of the link boxes (x, z) in mm, and the base block [guess].
BASE_RADIUS_MM = 105.0
BASE_HEIGHT_MM = 60.0
TURRET_RADIUS_MM = 75.0
SHOULDER_HOUSING_MM = (150.0, 130.0)  # x width, z height
UPPER_ARM_SECTION_MM = (80.0, 70.0)
FOREARM_SECTION_MM = (60.0, 55.0)
WRIST_SECTION_MM = (55.0, 50.0)
#: Width of the palm across the finger motion, and its overhang beyond the open
#: fingers along it (mm).
PALM_WIDTH_MM = 40.0
PALM_OVERHANG_MM = 10.0

#: Link masses in kg [guess]: about the weight class of the RV-M2 (arm ~ 19 kg).
MASS_KG = {"turret": 6.0, "upper_arm": 3.0, "forearm": 2.0, "wrist": 0.8, "hand": 0.4, "finger": 0.05, "tool": 0.001}

#: Revolute joint names in the model's order.
ARM_JOINTS = ("waist", "shoulder", "elbow", "pitch", "roll")
FINGER_JOINTS = ("finger_a", "finger_b")
#: Icosphere subdivisions of the marker mesh (level 3: 1280 faces).
MARKER_SUBDIVISIONS = 3
#: File name of the marker mesh, written next to the URDF.
MARKER_MESH = "marker.obj"
#: How close a finger's inner face comes to the gripper axis when nothing is between the
#: fingers (mm): small objects (a 15 mm cube) must be gripped. The marker sphere is
#: visual only; fingers closed on less than its width pass in front of it in the images.
FINGER_CLOSED_HALF_GAP_MM = 2.0


@dataclass(frozen=True)
class GripperGeometry:
    """Derived finger figures (mm) shared by the URDF and the twin's gripper control."""

    open_half_gap_mm: float
    closed_half_gap_mm: float
    finger_length_mm: float
    finger_top_mm: float  # distance from the flange to the finger's upper end


def gripper_geometry(model: RobotModel, scene: Scene) -> GripperGeometry:
    """Finger travel and length from the model's open width and the scene's gripper."""
    g = scene.gripper
    open_half = model.gripper_open_mm / 2.0
    closed_half = FINGER_CLOSED_HALF_GAP_MM
    top = g.palm_length_mm
    length = model.tool_length_mm + g.finger_reach_mm - top
    if length <= 0:
        raise ValueError(f"tool length {model.tool_length_mm} mm is shorter than the palm; no room for fingers")
    return GripperGeometry(open_half, min(closed_half, open_half), length, top)


def _f(v: float) -> str:
    return f"{v:.10g}"


def _xyz(x: float, y: float, z: float) -> str:
    return f"{_f(x)} {_f(y)} {_f(z)}"


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> str:
    ixx = m * (sy * sy + sz * sz) / 12.0
    iyy = m * (sx * sx + sz * sz) / 12.0
    izz = m * (sx * sx + sy * sy) / 12.0
    return f'<inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/>'


def _material(name: str, rgba: tuple[float, float, float, float]) -> str:
    return f'<material name="{name}"><color rgba="{" ".join(_f(c) for c in rgba)}"/></material>'


def _box_link(name: str, mass: float, size_mm: tuple[float, float, float], centre_mm: tuple[float, float, float],
              rgba: tuple[float, float, float, float], *, collision: bool = True) -> str:
    sx, sy, sz = (s * MM for s in size_mm)
    cx, cy, cz = (c * MM for c in centre_mm)
    geom = f'<geometry><box size="{_xyz(sx, sy, sz)}"/></geometry>'
    origin = f'<origin xyz="{_xyz(cx, cy, cz)}" rpy="0 0 0"/>'
    coll = f"<collision>{origin}{geom}</collision>" if collision else ""
    return (
        f'<link name="{name}">'
        f'<inertial><origin xyz="{_xyz(cx, cy, cz)}"/><mass value="{_f(mass)}"/>{_box_inertia(mass, sx, sy, sz)}</inertial>'
        f"<visual>{origin}{geom}{_material(name + '_mat', rgba)}</visual>{coll}</link>"
    )


def _revolute(name: str, parent: str, child: str, xyz_mm: tuple[float, float, float], axis: str,
              limits_deg: tuple[float, float], effort: float, velocity_deg_s: float) -> str:
    x, y, z = (v * MM for v in xyz_mm)
    lo, hi = (math.radians(v) for v in limits_deg)
    return (
        f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_xyz(x, y, z)}" rpy="0 0 0"/><axis xyz="{axis}"/>'
        f'<limit lower="{_f(lo)}" upper="{_f(hi)}" effort="{_f(effort)}" velocity="{_f(math.radians(velocity_deg_s))}"/>'
        f'<dynamics damping="0" friction="0"/></joint>'
    )


def arm_urdf(model: RobotModel, scene: Scene) -> str:
    """URDF of the arm with its gripper and marker, from the model's geometry."""
    torque = scene.physics.max_joint_torque_nm
    gg = gripper_geometry(model, scene)
    bs, so = model.base_to_shoulder_mm, model.shoulder_offset_mm
    ua, fa, wf, tl = model.upper_arm_mm, model.forearm_mm, model.wrist_to_flange_mm, model.tool_length_mm
    parts: list[str] = [f'<?xml version="1.0"?><robot name="{model.name}">']

    # Base: fixed block on the table.
    bz = BASE_HEIGHT_MM
    base_geom = f'<geometry><cylinder radius="{_f(BASE_RADIUS_MM * MM)}" length="{_f(bz * MM)}"/></geometry>'
    base_origin = f'<origin xyz="0 0 {_f(bz / 2.0 * MM)}" rpy="0 0 0"/>'
    parts.append(
        f'<link name="base"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>'
        f"<visual>{base_origin}{base_geom}{_material('base_mat', ARM_DARK)}</visual>"
        f"<collision>{base_origin}{base_geom}</collision></link>"
    )

    # Turret: a column up to the shoulder with a housing reaching forward to the axis.
    col_h = max(bs - bz - SHOULDER_HOUSING_MM[1] / 2.0, 10.0)
    hx, hz = SHOULDER_HOUSING_MM
    hy = so + hx
    r = TURRET_RADIUS_MM * MM
    m = MASS_KG["turret"]
    col_geom = f'<geometry><cylinder radius="{_f(r)}" length="{_f(col_h * MM)}"/></geometry>'
    col_origin = f'<origin xyz="0 0 {_f((bz + col_h / 2.0) * MM)}" rpy="0 0 0"/>'
    house_geom = f'<geometry><box size="{_xyz(hx * MM, hy * MM, hz * MM)}"/></geometry>'
    house_origin = f'<origin xyz="0 {_f(so / 2.0 * MM)} {_f(bs * MM)}" rpy="0 0 0"/>'
    parts.append(
        f'<link name="turret"><inertial><origin xyz="0 0 {_f(bs / 2 * MM)}"/><mass value="{_f(m)}"/>'
        f"{_box_inertia(m, 2 * r, 2 * r, bs * MM)}</inertial>"
        f"<visual>{col_origin}{col_geom}{_material('turret_mat', ARM_LIGHT)}</visual>"
        f"<visual>{house_origin}{house_geom}{_material('turret_mat', ARM_LIGHT)}</visual>"
        f"<collision>{col_origin}{col_geom}</collision><collision>{house_origin}{house_geom}</collision></link>"
    )
    lim = model.joint_limits_deg
    spd = model.joint_speed_deg_s
    parts.append(_revolute("waist", "base", "turret", (0.0, 0.0, 0.0), "0 0 -1", lim[0], torque, spd[0]))

    # Upper arm, forearm and wrist: boxes along +Y of their joint frames.
    ux, uz = UPPER_ARM_SECTION_MM
    parts.append(_box_link("upper_arm", MASS_KG["upper_arm"], (ux, ua + uz, uz), (0.0, ua / 2.0, 0.0), ARM_LIGHT))
    parts.append(_revolute("shoulder", "turret", "upper_arm", (0.0, so, bs), "1 0 0", lim[1], torque, spd[1]))
    fx_, fz = FOREARM_SECTION_MM
    parts.append(_box_link("forearm", MASS_KG["forearm"], (fx_, fa + fz / 2.0, fz), (0.0, fa / 2.0 - fz / 4.0, 0.0), ARM_LIGHT))
    parts.append(_revolute("elbow", "upper_arm", "forearm", (0.0, ua, 0.0), "1 0 0", lim[2], torque, spd[2]))
    wx, wz = WRIST_SECTION_MM
    parts.append(_box_link("wrist", MASS_KG["wrist"], (wx, wf, wz), (0.0, wf / 2.0, 0.0), ARM_DARK))
    parts.append(_revolute("pitch", "forearm", "wrist", (0.0, fa, 0.0), "1 0 0", lim[3], torque, spd[3]))

    # Hand (roll link): the palm below the flange; finger travel along the hand's Z.
    g = scene.gripper
    palm_z = 2.0 * (gg.open_half_gap_mm + g.finger_thickness_mm) + PALM_OVERHANG_MM
    parts.append(_box_link("hand", MASS_KG["hand"], (PALM_WIDTH_MM, g.palm_length_mm, palm_z),
                           (0.0, g.palm_length_mm / 2.0, 0.0), ARM_DARK))
    parts.append(_revolute("roll", "wrist", "hand", (0.0, wf, 0.0), "0 1 0", lim[4], torque, spd[4]))

    travel = (gg.closed_half_gap_mm * MM, gg.open_half_gap_mm * MM)
    max_force = 15 * g.newton_per_level
    for name, sign in (("finger_a", 1.0), ("finger_b", -1.0)):
        centre = (0.0, gg.finger_top_mm + gg.finger_length_mm / 2.0, sign * g.finger_thickness_mm / 2.0)
        parts.append(_box_link(name, MASS_KG["finger"], (g.finger_width_mm, gg.finger_length_mm, g.finger_thickness_mm),
                               centre, ARM_DARK))
        parts.append(
            f'<joint name="{name}" type="prismatic"><parent link="hand"/><child link="{name}"/>'
            f'<origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 {_f(sign)}"/>'
            f'<limit lower="{_f(travel[0])}" upper="{_f(travel[1])}" effort="{_f(max_force)}" velocity="0.2"/></joint>'
        )

    # Tool point with the marker sphere (visual only: it neither collides nor blocks
    # rays); its mesh (sphere_obj) must be written next to the URDF file.
    mc = (*scene.marker.colour, 1.0)
    mt = MASS_KG["tool"]
    parts.append(
        f'<link name="tool"><inertial><mass value="{_f(mt)}"/>'
        f'<inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial>'
        f'<visual><origin xyz="0 0 0"/><geometry><mesh filename="{MARKER_MESH}"/></geometry>{_material("marker_mat", mc)}</visual></link>'
    )
    parts.append(
        f'<joint name="tool" type="fixed"><parent link="hand"/><child link="tool"/>'
        f'<origin xyz="0 {_f(tl * MM)} 0" rpy="0 0 0"/></joint>'
    )
    parts.append("</robot>")
    return "\n".join(parts)


def sphere_obj(radius_m: float, subdivisions: int = MARKER_SUBDIVISIONS) -> str:
    """Wavefront OBJ text of an icosphere: smoother than PyBullet's built-in sphere,
    whose coarse tessellation moves a rendered blob's centroid by up to ~0.5 px."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
             (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    vs: list[tuple[float, float, float]] = []
    for v in verts:
        n = math.sqrt(sum(c * c for c in v))
        vs.append((v[0] / n, v[1] / n, v[2] / n))
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
             (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
             (8, 6, 7), (9, 8, 1)]
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = [(vs[a][i] + vs[b][i]) / 2.0 for i in range(3)]
                n = math.sqrt(sum(c * c for c in m))
                vs.append((m[0] / n, m[1] / n, m[2] / n))
                cache[key] = len(vs) - 1
            return cache[key]

        new_faces = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new_faces
    lines = [f"v {_f(x * radius_m)} {_f(y * radius_m)} {_f(z * radius_m)}" for x, y, z in vs]
    lines += [f"vn {_f(x)} {_f(y)} {_f(z)}" for x, y, z in vs]
    lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def table_urdf(scene: Scene) -> str:
    """A static table whose top is z = 0."""
    t = scene.table
    sx, sy = (s * MM for s in t.size_mm)
    th = t.thickness_mm * MM
    cx, cy = (c * MM for c in t.centre_mm)
    geom = f'<geometry><box size="{_xyz(sx, sy, th)}"/></geometry>'
    origin = f'<origin xyz="{_xyz(cx, cy, -th / 2.0)}" rpy="0 0 0"/>'
    vis = f"<visual>{origin}{geom}{_material('table_mat', (*t.colour, 1.0))}</visual>"
    return (
        f'<?xml version="1.0"?><robot name="table"><link name="table">'
        f'<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>'
        f"{vis}<collision>{origin}{geom}</collision></link></robot>"
    )


def object_urdf(spec: ObjectSpec) -> str:
    """The graspable object, upright; its frame is at its centre."""
    r, h, m = spec.radius_mm * MM, spec.height_mm * MM, spec.mass_kg
    if spec.shape == "box":
        a = 2 * r
        ixx = m * (a * a + h * h) / 12.0
        izz = m * (a * a + a * a) / 12.0
        geom = f'<geometry><box size="{_f(a)} {_f(a)} {_f(h)}"/></geometry>'
    else:
        ixx = m * (3 * r * r + h * h) / 12.0
        izz = m * r * r / 2.0
        geom = f'<geometry><cylinder radius="{_f(r)}" length="{_f(h)}"/></geometry>'
    return (
        f'<?xml version="1.0"?><robot name="{spec.name}"><link name="object">'
        f'<inertial><mass value="{_f(m)}"/><inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(ixx)}" iyz="0" izz="{_f(izz)}"/></inertial>'
        f"<visual>{geom}{_material('object_mat', (*spec.colour, 1.0))}</visual><collision>{geom}</collision></link></robot>"
    )


def load_object(client: Any, spec: ObjectSpec, position_m: tuple[float, float, float] = (0.0, 0.3, 0.0)) -> int:
    """Load the object ``spec`` describes at ``position_m`` (its base's z: its centre,
    standing on the table at z = 0 if given as 0); its body id."""
    with tempfile.TemporaryDirectory(prefix="rvm2twin-") as tmp:
        path = Path(tmp) / "object.urdf"
        path.write_text(object_urdf(spec), encoding="utf-8")
        x, y, z = position_m
        return client.loadURDF(str(path), basePosition=[x, y, z or spec.height_mm * MM / 2.0])


def load_bodies(client: Any, model: RobotModel, scene: Scene) -> tuple[int, int, int]:
    """Write the arm, table and object URDFs (and the marker mesh) to a temporary folder
    and load them into ``client`` (a BulletClient); returns their body ids (arm, table,
    object). The object starts upright at (0, 300) mm."""
    with tempfile.TemporaryDirectory(prefix="rvm2twin-") as tmp:
        folder = Path(tmp)
        (folder / MARKER_MESH).write_text(sphere_obj(scene.marker.radius_mm * MM), encoding="utf-8")
        paths = {}
        for name, text in (("arm", arm_urdf(model, scene)), ("table", table_urdf(scene))):
            paths[name] = folder / f"{name}.urdf"
            paths[name].write_text(text, encoding="utf-8")
        arm = client.loadURDF(str(paths["arm"]), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE)
        table = client.loadURDF(str(paths["table"]), useFixedBase=True)
    return arm, table, load_object(client, scene.object)
