"""The twin's scene file (TOML): cameras, table, object, marker, gripper, physics, lighting.

Every number of the scene lives in the scene file; ``sim_twin/scenes/default.toml``
documents each field in comments. :func:`load_scene` reads a file (or the default) and
returns a frozen :class:`Scene`; :class:`Event` is a scene change for experiments
("camera1.yaw+5@100": turn camera 1 by 5 degrees before trial 100).

Units: millimetres, degrees, seconds, kilograms, RGB in 0..1. Camera mounts are given in
the turret frame: the robot's Cartesian frame (``movemaster.model``) turned with the
waist, so +Y is the turret's forward direction, +Z up, origin on the waist axis at the
base mounting face.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The scene shipped with the package.
DEFAULT_SCENE_PATH = Path(__file__).resolve().parent.parent / "scenes" / "default.toml"

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class CameraSpec:
    """One camera: mount on the turret, intrinsics, distortion and noise."""

    name: str
    position_mm: tuple[float, float, float]
    #: Azimuth of the optical axis in the turret frame: 0 = +Y (forward), + toward +X.
    yaw_deg: float
    #: Elevation of the optical axis: negative looks down.
    pitch_deg: float
    #: Rotation about the optical axis; 0 keeps image v along world vertical.
    roll_deg: float = 0.0
    width: int = 512
    height: int = 512
    fx_px: float = 500.0
    fy_px: float = 500.0
    #: Principal point; None = image centre ((W-1)/2, (H-1)/2) in the integer-centre convention.
    cx_px: float | None = None
    cy_px: float | None = None
    #: OpenCV distortion (k1, k2, p1, p2, k3).
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    #: Geometric mode: Gaussian noise (px, per coordinate) added to each image point.
    noise_px: float = 0.0
    #: Rendered mode: Gaussian noise (grey levels, std) added to each pixel.
    pixel_noise: float = 0.0

    @property
    def principal_point(self) -> tuple[float, float]:
        cx = (self.width - 1) / 2.0 if self.cx_px is None else self.cx_px
        cy = (self.height - 1) / 2.0 if self.cy_px is None else self.cy_px
        return cx, cy


@dataclass(frozen=True)
class TableSpec:
    """A flat table whose top is the plane z = 0 (the base mounting face)."""

    colour: RGB = (0.62, 0.60, 0.56)
    size_mm: tuple[float, float] = (4000.0, 4000.0)
    centre_mm: tuple[float, float] = (0.0, 0.0)
    thickness_mm: float = 30.0
    friction: float = 0.8


@dataclass(frozen=True)
class RegionSpec:
    """Where random object placements go, relative to the turret's forward direction."""

    r_min_mm: float = 250.0
    r_max_mm: float = 450.0
    half_angle_deg: float = 35.0
    #: The object's image point must lie this far inside each image.
    margin_px: float = 25.0
    #: Grasp and hover poses must keep this far from every joint limit (degrees), so a
    #: controller approaching by trial and error has room to move around them.
    joint_margin_deg: float = 6.0
    max_tries: int = 500


@dataclass(frozen=True)
class ObjectSpec:
    """The graspable object: an upright cylinder."""

    radius_mm: float = 15.0
    height_mm: float = 40.0
    colour: RGB = (0.90, 0.30, 0.05)
    mass_kg: float = 0.05
    friction: float = 1.2
    #: Initial placement (x, y) in mm in the robot frame; None = random in the region.
    position_mm: tuple[float, float] | None = None
    region: RegionSpec = field(default_factory=RegionSpec)


@dataclass(frozen=True)
class MarkerSpec:
    """The gripper marker: a sphere centred on the tool point (visual only)."""

    radius_mm: float = 8.0
    colour: RGB = (0.10, 0.80, 0.20)


@dataclass(frozen=True)
class GripperSpec:
    """Two parallel fingers that slide toward the gripper axis."""

    finger_reach_mm: float = 35.0
    finger_thickness_mm: float = 8.0
    finger_width_mm: float = 20.0
    palm_length_mm: float = 30.0
    friction: float = 1.2
    newton_per_level: float = 2.0
    #: GP levels used until the host sends GP (start, retained, start time).
    default_force: tuple[int, int, int] = (10, 8, 3)
    #: Seconds per unit of GP's start-force time [guess: 0.1 s].
    start_time_unit_s: float = 0.1


@dataclass(frozen=True)
class GraspSpec:
    """Heights used by placement checks and grasp tests (tool point above the object top)."""

    clearance_mm: float = 10.0
    hover_mm: float = 60.0


@dataclass(frozen=True)
class PhysicsSpec:
    rate_hz: float = 240.0
    gravity_m_s2: float = 9.81
    max_joint_torque_nm: float = 1000.0
    position_gain: float = 0.3
    velocity_gain: float = 1.0
    settle_s: float = 0.05
    solver_iterations: int = 100


@dataclass(frozen=True)
class RenderSpec:
    light_direction: tuple[float, float, float] = (0.4, -0.6, 1.0)
    light_colour: RGB = (1.0, 1.0, 1.0)
    light_distance_m: float = 3.0
    ambient: float = 0.65
    diffuse: float = 0.35
    specular: float = 0.0
    near_mm: float = 20.0
    far_mm: float = 5000.0
    #: Paint the table into background pixels instead of rendering it (see pitfalls).
    paint_table: bool = True


@dataclass(frozen=True)
class TimingSpec:
    #: Camera frame time per stereo pair (both cameras expose together).
    frame_time_s: float = 0.040
    #: Image-processing time per observation added by the geometric observer.
    processing_time_s: float = 0.0


@dataclass(frozen=True)
class Scene:
    """Everything the twin needs besides the robot model."""

    cameras: tuple[CameraSpec, ...]
    table: TableSpec = field(default_factory=TableSpec)
    object: ObjectSpec = field(default_factory=ObjectSpec)
    marker: MarkerSpec = field(default_factory=MarkerSpec)
    gripper: GripperSpec = field(default_factory=GripperSpec)
    grasp: GraspSpec = field(default_factory=GraspSpec)
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
    render: RenderSpec = field(default_factory=RenderSpec)
    timing: TimingSpec = field(default_factory=TimingSpec)
    events: tuple[Event, ...] = ()
    origin: str = "<built-in>"

    def camera_index(self, name: str) -> int:
        """Index of the camera called ``name`` (or ``camera1``/``camera2`` by position)."""
        for i, cam in enumerate(self.cameras):
            if cam.name == name:
                return i
        m = re.fullmatch(r"cam(?:era)?(\d+)", name)
        if m and 1 <= int(m.group(1)) <= len(self.cameras):
            return int(m.group(1)) - 1
        raise ValueError(f"no camera {name!r} in scene {self.origin}; cameras: {', '.join(c.name for c in self.cameras)}")

    def with_camera(self, index: int, camera: CameraSpec) -> Scene:
        cams = list(self.cameras)
        cams[index] = camera
        return dataclasses.replace(self, cameras=tuple(cams))


# -- events --------------------------------------------------------------------------------
_EVENT_RE = re.compile(
    r"^\s*(?P<target>[A-Za-z_][\w]*)\.(?P<field>[A-Za-z_][\w]*)"
    r"(?:\s*(?P<op>[-+=*])\s*(?P<value>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?))?"
    r"\s*(?:@\s*(?P<trial>\d+))?\s*$"
)
CAMERA_FIELDS = ("x", "y", "z", "yaw", "pitch", "roll", "focal", "fx", "fy", "cx", "cy",
                 "k1", "k2", "p1", "p2", "k3", "noise", "pixel_noise")
JOINT_FIELDS = ("waist", "shoulder", "elbow", "pitch", "roll")


@dataclass(frozen=True)
class Event:
    """A scene change: ``target.field op value [@trial]``.

    Targets and fields:

    * ``cameraN`` (or a camera's name): ``x y z`` (mount, mm, turret frame), ``yaw pitch
      roll`` (deg), ``focal`` (fx and fy together, px), ``fx fy cx cy``, ``k1 k2 p1 p2 k3``,
      ``noise`` (px), ``pixel_noise``.
    * ``joint``: ``waist shoulder elbow pitch roll``: a mechanical offset (deg) between
      the commanded and the physical joint; WH still reports the commanded kinematics.
    * ``object.random``: place the object at a new random position (no value).

    Operators: ``+`` and ``-`` add, ``=`` sets, ``*`` scales. ``trial`` says before which
    trial the caller should apply it; :meth:`Twin.apply_event` applies it now.
    """

    target: str
    field: str
    op: str = "="
    value: float | None = None
    trial: int | None = None

    @classmethod
    def parse(cls, text: str) -> Event:
        """Parse ``"camera1.yaw+5@100"``; :class:`ValueError` with the grammar otherwise."""
        m = _EVENT_RE.match(text)
        if not m:
            raise ValueError(
                f"cannot parse scene event {text!r}: expected TARGET.FIELD[OP VALUE][@TRIAL], "
                "e.g. 'camera1.yaw+5@100', 'joint.shoulder+2', 'object.random@50'"
            )
        op, value = m.group("op"), m.group("value")
        trial = int(m.group("trial")) if m.group("trial") else None
        ev = cls(m.group("target"), m.group("field"), op or "=", float(value) if value is not None else None, trial)
        ev.validate()
        return ev

    def validate(self) -> None:
        """Raise :class:`ValueError` for an unknown field or a missing value."""
        if self.target == "object":
            if self.field != "random":
                raise ValueError(f"event {self}: the object only knows 'object.random'")
            return
        if self.op not in "+-=*":
            raise ValueError(f"event {self}: unknown operator {self.op!r}")
        if self.value is None:
            raise ValueError(f"event {self}: needs an operator and a value")
        if self.target == "joint":
            if self.field not in JOINT_FIELDS:
                raise ValueError(f"event {self}: joint field must be one of {', '.join(JOINT_FIELDS)}")
        elif self.field not in CAMERA_FIELDS:
            raise ValueError(f"event {self}: camera field must be one of {', '.join(CAMERA_FIELDS)}")

    def apply_to(self, old: float) -> float:
        """The new value of a field that was ``old``."""
        v = float(self.value if self.value is not None else 0.0)
        return {"+": old + v, "-": old - v, "=": v, "*": old * v}[self.op]

    def __str__(self) -> str:
        s = f"{self.target}.{self.field}"
        if self.value is not None:
            s += f"{self.op}{self.value:g}"
        if self.trial is not None:
            s += f"@{self.trial}"
        return s


def events_due(events: Iterable[Event], trial: int) -> list[Event]:
    """The events scheduled for ``trial`` (in their given order)."""
    return [e for e in events if e.trial == trial]


def apply_camera_event(cam: CameraSpec, ev: Event) -> CameraSpec:
    """A copy of ``cam`` with the event's field changed."""
    f = ev.field
    if f in ("x", "y", "z"):
        pos = list(cam.position_mm)
        i = "xyz".index(f)
        pos[i] = ev.apply_to(pos[i])
        return dataclasses.replace(cam, position_mm=tuple(pos))  # type: ignore[arg-type]
    if f in ("yaw", "pitch", "roll"):
        name = f"{f}_deg"
        return dataclasses.replace(cam, **{name: ev.apply_to(getattr(cam, name))})
    if f == "focal":
        return dataclasses.replace(cam, fx_px=ev.apply_to(cam.fx_px), fy_px=ev.apply_to(cam.fy_px))
    if f in ("fx", "fy"):
        return dataclasses.replace(cam, **{f"{f}_px": ev.apply_to(getattr(cam, f"{f}_px"))})
    if f in ("cx", "cy"):
        cx, cy = cam.principal_point
        old = cx if f == "cx" else cy
        return dataclasses.replace(cam, **{f"{f}_px": ev.apply_to(old)})
    if f in ("k1", "k2", "p1", "p2", "k3"):
        d = list(cam.distortion)
        i = ("k1", "k2", "p1", "p2", "k3").index(f)
        d[i] = ev.apply_to(d[i])
        return dataclasses.replace(cam, distortion=tuple(d))  # type: ignore[arg-type]
    if f == "noise":
        return dataclasses.replace(cam, noise_px=max(0.0, ev.apply_to(cam.noise_px)))
    if f == "pixel_noise":
        return dataclasses.replace(cam, pixel_noise=max(0.0, ev.apply_to(cam.pixel_noise)))
    raise ValueError(f"event {ev}: unknown camera field {f!r}")


# -- loading -----------------------------------------------------------------------------
def look_at_angles(position: Sequence[float], target: Sequence[float]) -> tuple[float, float]:
    """(yaw, pitch) in degrees of an optical axis from ``position`` to ``target``."""
    dx, dy, dz = (float(t) - float(p) for t, p in zip(target, position))
    yaw = math.degrees(math.atan2(dx, dy))
    pitch = math.degrees(math.atan2(dz, math.hypot(dx, dy)))
    return yaw, pitch


def _tuple(value: Any, n: int, what: str, origin: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ValueError(f"{origin}: {what} needs {n} numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _build(cls: type, data: Mapping[str, Any], origin: str, section: str, **fixed: Any) -> Any:
    """A dataclass from a TOML table, refusing unknown keys and checking list lengths."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ValueError(f"{origin}: unknown keys in [{section}]: {', '.join(sorted(unknown))}")
    out: dict[str, Any] = dict(fixed)
    for key, value in data.items():
        if isinstance(value, list):
            ref = fields[key].default
            if isinstance(ref, tuple):
                seq = _tuple(value, len(ref), f"[{section}] {key}", origin)
                if ref and all(isinstance(v, int) for v in ref):
                    seq = tuple(int(v) for v in seq)
            else:
                seq = tuple(float(v) for v in value)
            out[key] = seq
        else:
            out[key] = value
    try:
        return cls(**out)
    except TypeError as exc:
        raise ValueError(f"{origin}: [{section}]: {exc}") from exc


def _camera(data: Mapping[str, Any], index: int, origin: str) -> CameraSpec:
    data = dict(data)
    section = f"cameras #{index + 1}"
    name = str(data.pop("name", f"camera{index + 1}"))
    if "position_mm" not in data:
        raise ValueError(f"{origin}: [{section}] needs position_mm")
    pos = _tuple(data.pop("position_mm"), 3, f"[{section}] position_mm", origin)
    look = data.pop("look_at_mm", None)
    if look is not None:
        if "yaw_deg" in data or "pitch_deg" in data:
            raise ValueError(f"{origin}: [{section}] gives both look_at_mm and yaw/pitch")
        data["yaw_deg"], data["pitch_deg"] = look_at_angles(pos, _tuple(look, 3, "look_at_mm", origin))
    focal = data.pop("focal_px", None)
    if focal is not None:
        data.setdefault("fx_px", float(focal))
        data.setdefault("fy_px", float(focal))
    principal = data.pop("principal_px", None)
    if principal is not None:
        data["cx_px"], data["cy_px"] = _tuple(principal, 2, "principal_px", origin)
    if "distortion" in data:
        data["distortion"] = list(_tuple(data["distortion"], 5, f"[{section}] distortion (k1,k2,p1,p2,k3)", origin))
    if "yaw_deg" not in data or "pitch_deg" not in data:
        raise ValueError(f"{origin}: [{section}] needs yaw_deg and pitch_deg (or look_at_mm)")
    yaw, pitch = float(data.pop("yaw_deg")), float(data.pop("pitch_deg"))
    return _build(CameraSpec, data, origin, section, name=name, position_mm=pos, yaw_deg=yaw, pitch_deg=pitch)


def scene_from_mapping(data: Mapping[str, Any], *, origin: str = "<mapping>") -> Scene:
    """Build a :class:`Scene` from the parsed TOML content."""
    data = dict(data)
    known = {"cameras", "table", "object", "marker", "gripper", "grasp", "physics", "render", "timing", "events"}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"{origin}: unknown scene sections: {', '.join(sorted(unknown))}")
    cams = data.get("cameras")
    if not cams or not isinstance(cams, list):
        raise ValueError(f"{origin}: the scene needs [[cameras]] entries (two)")
    if len(cams) != 2:
        raise ValueError(f"{origin}: the twin has two cameras, the file gives {len(cams)}")
    cameras = tuple(_camera(c, i, origin) for i, c in enumerate(cams))
    obj = dict(data.get("object", {}))
    region = _build(RegionSpec, obj.pop("region", {}), origin, "object.region")
    position = obj.pop("position_mm", None)
    obj_spec = _build(ObjectSpec, obj, origin, "object", region=region,
                      position_mm=None if position is None else _tuple(position, 2, "[object] position_mm", origin))
    events = tuple(Event.parse(str(e)) for e in data.get("events", []))
    return Scene(
        cameras=cameras,
        table=_build(TableSpec, data.get("table", {}), origin, "table"),
        object=obj_spec,
        marker=_build(MarkerSpec, data.get("marker", {}), origin, "marker"),
        gripper=_build(GripperSpec, data.get("gripper", {}), origin, "gripper"),
        grasp=_build(GraspSpec, data.get("grasp", {}), origin, "grasp"),
        physics=_build(PhysicsSpec, data.get("physics", {}), origin, "physics"),
        render=_build(RenderSpec, data.get("render", {}), origin, "render"),
        timing=_build(TimingSpec, data.get("timing", {}), origin, "timing"),
        events=events,
        origin=origin,
    )


def load_scene(path: str | Path | None = None) -> Scene:
    """Read a scene TOML file; ``None`` gives the default scene."""
    path = DEFAULT_SCENE_PATH if path is None else Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"cannot read scene file {path}: {exc}") from exc
    return scene_from_mapping(data, origin=str(path))


def get_scene(scene: Scene | str | Path | None = None) -> Scene:
    """A :class:`Scene` as given, or loaded from a path, or the default."""
    if isinstance(scene, Scene):
        return scene
    return load_scene(scene)
