"""The twin's scene file (TOML): cameras, table, object, marker, gripper, physics, lighting.

Every number of the scene lives in the scene file; ``docs/scene.md`` lists each key with
its unit, type, range and default (generated from the dataclasses below by ``python -m
tools.scene_doc``) and ``sim_twin/scenes/default.toml`` explains the default values.
:func:`load_scene` reads a file (or the default) with :mod:`movemaster.tomlconf` and
returns a frozen :class:`Scene`; a wrong key, type or value is a
:class:`~movemaster.tomlconf.ConfigError` (a ``ValueError``) naming the file and the key.
Every spec also checks itself when it is made, so a scene changed in code
(``dataclasses.replace``, a camera event) obeys the same bounds. Scene changes for
experiments are :class:`~sim_twin.twin.events.Event` objects.

Units: millimetres, degrees, seconds, kilograms, RGB in 0..1. Camera mounts are given in
the turret frame: the robot's Cartesian frame (``movemaster.model``) turned with the
waist, so +Y is the turret's forward direction, +Z up, origin on the waist axis at the
base mounting face.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from movemaster.model import GRIP_FORCE_RANGE, GRIP_TIME_RANGE
from movemaster.tomlconf import ConfigError, build, check_instance, convert, load_toml, setting
from vision.observation import MAX_IMAGE_SIDE_PX, NOMINAL_IMAGE_SIZE

from .events import SCENE_TARGETS, Event

#: The scene shipped with the package.
DEFAULT_SCENE_PATH = Path(__file__).resolve().parent.parent / "scenes" / "default.toml"
#: The twin has exactly this many cameras (a stereo pair).
N_CAMERAS = 2
#: Event targets that are not cameras: no camera may be called so.
RESERVED_TARGETS = ("joint", "object", *SCENE_TARGETS)
#: Table textures (:mod:`.tabletop`).
TEXTURES = ("none", "wood", "concrete")
#: Distractor shapes (:mod:`.distractors`).
SHAPES = ("cylinder", "box", "sphere")
#: Shadows need a light this far below the zenith at least (deg): the renderer's shadow
#: view looks from the light at the origin with up = +Z, which a light overhead breaks.
SHADOW_ZENITH_MARGIN_DEG = 1.0

RGB = tuple[float, float, float]


#: Bounds of a camera's white-balance gains: a real camera's auto white balance errs by
#: tens of per cent per channel; beyond x0.5..x2 a frame is a different colour, not a cast.
WHITE_BALANCE_RANGE = (0.5, 2.0)


def _rgb(default: RGB, doc: str) -> Any:
    return setting(default, ge=0.0, le=1.0, unit="RGB 0..1", doc=doc)


@dataclass(frozen=True)
class CameraSpec:
    """One camera: mount on the turret, intrinsics, distortion and noise."""

    name: str = setting(doc="what events call it (cameraN by position works too); in a file: cameraN by default")
    position_mm: tuple[float, float, float] = setting(unit="mm", doc="optical centre in the turret frame")
    yaw_deg: float = setting(ge=-360.0, le=360.0, unit="deg",
                             doc="azimuth of the optical axis: 0 = +Y (forward), + toward +X; or give look_at_mm")
    pitch_deg: float = setting(ge=-90.0, le=90.0, unit="deg", doc="elevation of the optical axis, negative looks down; or give look_at_mm")
    roll_deg: float = setting(0.0, ge=-360.0, le=360.0, unit="deg", doc="rotation about the optical axis; 0 keeps image v along world vertical")
    width: int = setting(NOMINAL_IMAGE_SIZE[0], gt=0, le=MAX_IMAGE_SIDE_PX, unit="px", doc="image width")
    height: int = setting(NOMINAL_IMAGE_SIZE[1], gt=0, le=MAX_IMAGE_SIDE_PX, unit="px", doc="image height")
    fx_px: float = setting(500.0, gt=0.0, unit="px", doc="focal length along u (or give focal_px)")
    fy_px: float = setting(500.0, gt=0.0, unit="px", doc="focal length along v (or give focal_px)")
    cx_px: float | None = setting(None, unit="px", doc="principal point u; none = image centre (W-1)/2 (pixel centres are integers)")
    cy_px: float | None = setting(None, unit="px", doc="principal point v; none = image centre (H-1)/2")
    distortion: tuple[float, float, float, float, float] = setting((0.0, 0.0, 0.0, 0.0, 0.0),
                                                                   doc="OpenCV lens distortion (k1, k2, p1, p2, k3)")
    noise_px: float = setting(0.0, ge=0.0, unit="px", doc="geometric mode: Gaussian noise (std per coordinate) on each image point")
    pixel_noise: float = setting(0.0, ge=0.0, le=255.0, unit="grey levels",
                                 doc="rendered mode: Gaussian noise (std, 0..255 scale) on each pixel and channel")
    white_balance: tuple[float, float, float] = setting(
        (1.0, 1.0, 1.0), ge=WHITE_BALANCE_RANGE[0], le=WHITE_BALANCE_RANGE[1], unit="gain (R, G, B)",
        doc="rendered mode: the camera's white balance / colour cast, gains on the red, green and blue signal "
            "(before exposure, noise and JPEG); (1, 1, 1) = none, [1.1, 1, 0.95] = a warm cast")

    def __post_init__(self) -> None:
        check_instance(self, section=f"camera {self.name}")

    @property
    def principal_point(self) -> tuple[float, float]:
        cx = (self.width - 1) / 2.0 if self.cx_px is None else self.cx_px
        cy = (self.height - 1) / 2.0 if self.cy_px is None else self.cy_px
        return cx, cy


@dataclass(frozen=True)
class CameraShorthands:
    """Keys of a [[cameras]] table that set other camera keys for you."""

    look_at_mm: tuple[float, float, float] | None = setting(
        None, unit="mm", doc="a point (turret frame) on the optical axis: sets yaw_deg and pitch_deg from position_mm")
    focal_px: float | None = setting(None, gt=0.0, unit="px", doc="sets fx_px and fy_px")
    principal_px: tuple[float, float] | None = setting(None, unit="px", doc="(u, v): sets cx_px and cy_px")


#: Which camera fields each shorthand sets.
SHORTHAND_FIELDS = {"look_at_mm": ("yaw_deg", "pitch_deg"), "focal_px": ("fx_px", "fy_px"), "principal_px": ("cx_px", "cy_px")}


@dataclass(frozen=True)
class TableSpec:
    """A flat table whose top is the plane z = 0 (the base mounting face)."""

    colour: RGB = _rgb((0.62, 0.60, 0.56), "table top colour (keep it unsaturated)")
    size_mm: tuple[float, float] = setting((4000.0, 4000.0), gt=0.0, unit="mm", doc="extent (x, y) of the top")
    centre_mm: tuple[float, float] = setting((0.0, 0.0), unit="mm", doc="centre (x, y) of the top")
    thickness_mm: float = setting(30.0, gt=0.0, unit="mm", doc="thickness below z = 0")
    friction: float = setting(0.8, ge=0.0, doc="Coulomb friction coefficient of the top")
    texture: Literal[TEXTURES] = setting(
        "none", doc="a seeded procedural pattern on the top, painted into the background (needs render.paint_table)")
    texture_contrast: float = setting(0.08, ge=0.0, le=0.5, unit="relative",
                                      doc="rms brightness variation of the texture, relative to the colour (0.08 = 8 %)")
    texture_scale_mm: float = setting(25.0, gt=0.0, unit="mm", doc="feature size: wood ring spacing, concrete blotch size")
    texture_seed: int = setting(0, ge=0, doc="seed of the pattern: the same table in every run")

    def __post_init__(self) -> None:
        check_instance(self, section="table")


@dataclass(frozen=True)
class RegionSpec:
    """Where random object placements go, relative to the turret's forward direction."""

    r_min_mm: float = setting(250.0, ge=0.0, unit="mm", doc="least distance from the waist axis")
    r_max_mm: float = setting(450.0, gt=0.0, unit="mm", doc="greatest distance from the waist axis (> r_min_mm)")
    half_angle_deg: float = setting(35.0, gt=0.0, le=180.0, unit="deg", doc="half-angle about the turret's forward direction")
    margin_px: float = setting(25.0, ge=0.0, unit="px", doc="the object's image point must lie this far inside each image (and the whole object inside it)")
    joint_margin_deg: float = setting(6.0, ge=0.0, unit="deg",
                                      doc="grasp and hover poses keep this far from every joint limit (room for trial and error)")
    max_tries: int = setting(500, ge=1, doc="rejection-sampling attempts before giving up")

    def __post_init__(self) -> None:
        check_instance(self, section="object.region")
        if not self.r_max_mm > self.r_min_mm:
            raise ConfigError(f"[object.region] r_max_mm: must be > r_min_mm ({self.r_min_mm:g}), got {self.r_max_mm:g}")


@dataclass(frozen=True)
class ObjectSpec:
    """The graspable object: an upright cylinder, or a box with a square footprint."""

    name: str = setting("object", doc="what campaign records call it (success is reported per object)")
    shape: Literal["cylinder", "box"] = setting("cylinder", doc="cylinder, or box (a square footprint)")
    radius_mm: float = setting(15.0, gt=0.0, unit="mm", doc="cylinder radius; a box's half edge")
    height_mm: float = setting(40.0, gt=0.0, unit="mm", doc="height")
    colour: RGB = _rgb((0.90, 0.30, 0.05), "object colour")
    mass_kg: float = setting(0.05, gt=0.0, unit="kg", doc="mass")
    friction: float = setting(1.2, ge=0.0, doc="Coulomb friction coefficient")
    position_mm: tuple[float, float] | None = setting(None, unit="mm",
                                                      doc="initial (x, y) in the robot frame; none = random in the region")
    region: RegionSpec = field(default_factory=RegionSpec)

    def __post_init__(self) -> None:
        check_instance(self, section="object")

    @property
    def footprint_mm(self) -> float:
        """Radius of the circle its footprint fits in."""
        return footprint_mm(self.shape, self.radius_mm)


@dataclass(frozen=True)
class MarkerSpec:
    """The gripper marker: a sphere centred on the tool point (visual only)."""

    radius_mm: float = setting(8.0, gt=0.0, unit="mm", doc="sphere radius")
    colour: RGB = _rgb((0.10, 0.80, 0.20), "marker colour")

    def __post_init__(self) -> None:
        check_instance(self, section="marker")


@dataclass(frozen=True)
class GripperSpec:
    """Two parallel fingers that slide toward the gripper axis."""

    finger_reach_mm: float = setting(35.0, gt=0.0, unit="mm", doc="how far the fingers reach below the tool point")
    finger_thickness_mm: float = setting(8.0, gt=0.0, unit="mm", doc="finger size along the closing direction")
    finger_width_mm: float = setting(20.0, gt=0.0, unit="mm", doc="finger size across the closing direction")
    palm_length_mm: float = setting(30.0, gt=0.0, unit="mm", doc="palm below the flange; the fingers hang from its lower face")
    friction: float = setting(1.2, ge=0.0, doc="friction coefficient of the finger pads")
    newton_per_level: float = setting(2.0, gt=0.0, unit="N", doc="finger force per GP level [guess]")
    default_force: tuple[int, int, int] = setting((10, 8, 3), ge=0, le=max(GRIP_FORCE_RANGE[1], GRIP_TIME_RANGE[1]),
                                                  doc="GP (start force, retained force, start-force time) until the host sends GP")
    start_time_unit_s: float = setting(0.1, gt=0.0, unit="s", doc="seconds per unit of GP's start-force time [guess]")

    def __post_init__(self) -> None:
        check_instance(self, section="gripper")
        lo, hi = GRIP_FORCE_RANGE
        for what, level in zip(("start force", "retained force"), self.default_force[:2]):
            if not lo <= level <= hi:
                raise ConfigError(f"[gripper] default_force: the {what} must be in {lo}..{hi}, got {level}")


@dataclass(frozen=True)
class GraspSpec:
    """Heights used by placement checks and grasp tests (tool point above the object top)."""

    clearance_mm: float = setting(10.0, ge=0.0, unit="mm", doc="tool point above the object's top at the grasp")
    hover_mm: float = setting(60.0, gt=0.0, unit="mm", doc="hover pose above the grasp height (placement checks)")

    def __post_init__(self) -> None:
        check_instance(self, section="grasp")


@dataclass(frozen=True)
class PhysicsSpec:
    """The PyBullet simulation's step rate, gravity and joint motors, and whether it steps
    where nothing can touch (the fast path)."""

    rate_hz: float = setting(240.0, gt=0.0, unit="Hz", doc="fixed physics step rate")
    gravity_m_s2: float = setting(9.81, ge=0.0, unit="m/s^2", doc="gravity (down)")
    max_joint_torque_nm: float = setting(1000.0, gt=0.0, unit="N m", doc="joint motor torque cap (high: set-points are tracked closely)")
    position_gain: float = setting(0.3, gt=0.0, le=1.0, doc="PyBullet position-control gain (per step)")
    velocity_gain: float = setting(1.0, ge=0.0, le=1.0, doc="PyBullet velocity-control gain (per step)")
    settle_s: float = setting(0.05, ge=0.0, unit="s", doc="physics time after each move or gripper action (not on the clock)")
    solver_iterations: int = setting(100, ge=1, doc="constraint solver iterations per step")
    fast_path: bool = setting(True, doc="move kinematically where nothing can touch (same durations and end poses; false: step every motion)")

    def __post_init__(self) -> None:
        check_instance(self, section="physics")


@dataclass(frozen=True)
class RenderSpec:
    """Lighting and clipping of the TinyRenderer."""

    light_direction: tuple[float, float, float] = setting((0.4, -0.6, 1.0), doc="direction toward the light (not all zero)")
    light_colour: RGB = _rgb((1.0, 1.0, 1.0), "light colour")
    light_distance_m: float = setting(3.0, gt=0.0, unit="m", doc="distance of the light")
    ambient: float = setting(0.65, ge=0.0, le=1.0, doc="ambient coefficient")
    diffuse: float = setting(0.35, ge=0.0, le=1.0, doc="diffuse coefficient")
    specular: float = setting(0.0, ge=0.0, le=1.0, doc="specular coefficient")
    near_mm: float = setting(20.0, gt=0.0, unit="mm", doc="near clipping plane")
    far_mm: float = setting(5000.0, gt=0.0, unit="mm", doc="far clipping plane (> near_mm)")
    paint_table: bool = setting(True, doc="render without the table and paint its colour into the background (~3x faster, exact)")
    light_level: float = setting(1.0, ge=0.0, le=4.0, unit="factor",
                                 doc="the lamp's level: ambient, diffuse and specular scale with it (0.6 = 40 % less light)")
    shadows: bool = setting(False, doc="the renderer casts shadows; on the painted table they are painted from the light's view")
    exposure_drift: float = setting(0.0, ge=0.0, le=0.5, unit="relative",
                                    doc="each camera's gain random-walks about 1 from frame to frame with this std (0.03 = 3 %)")
    exposure_frames: float = setting(50.0, ge=1.0, unit="frames", doc="correlation time of that walk: how slowly the gain wanders")
    defocus_px: float = setting(0.0, ge=0.0, le=10.0, unit="px", doc="defocus blur, Gaussian sigma; 0: sharp")
    jpeg_quality: int = setting(0, ge=0, le=100, doc="every frame JPEG-encoded at this quality (4:2:0) and decoded; 0: not")

    def __post_init__(self) -> None:
        check_instance(self, section="render")
        if not any(self.light_direction):
            raise ConfigError("[render] light_direction: must not be all zero")
        if not self.far_mm > self.near_mm:
            raise ConfigError(f"[render] far_mm: must be > near_mm ({self.near_mm:g}), got {self.far_mm:g}")
        x, y, z = self.light_direction
        if self.shadows and math.degrees(math.atan2(math.hypot(x, y), z)) < SHADOW_ZENITH_MARGIN_DEG:
            raise ConfigError(f"[render] light_direction: with shadows the light must be at least {SHADOW_ZENITH_MARGIN_DEG:g} deg "
                              f"off the vertical, got {list(self.light_direction)}")


@dataclass(frozen=True)
class TimingSpec:
    """Time the cameras and the image processing take on the shared clock."""

    frame_time_s: float = setting(0.040, gt=0.0, unit="s", doc="frame time of one stereo pair (camera 2 exposes camera2_delay_s after camera 1)")
    processing_time_s: float = setting(0.0, ge=0.0, unit="s", doc="image-processing time per observation (geometric observer)")
    drop_probability: float = setting(0.0, ge=0.0, le=0.5, unit="per tick",
                                      doc="rendered frame sources skip a frame tick with this probability (a dropped frame)")
    camera2_delay_s: float = setting(0.0, ge=0.0, unit="s",
                                     doc="camera 2 exposes this long after camera 1 (< frame_time_s / 2; pairing tolerance 0.02 s)")

    def __post_init__(self) -> None:
        check_instance(self, section="timing")
        if not self.camera2_delay_s < self.frame_time_s / 2:
            raise ConfigError(f"[timing] camera2_delay_s: must be < frame_time_s / 2 ({self.frame_time_s / 2:g}), "
                              f"got {self.camera2_delay_s:g}")


@dataclass(frozen=True)
class DistractorSpec:
    """Extra static bodies on the table, coloured like the object and the marker, beyond the arm's reach."""

    count: int = setting(0, ge=0, le=30, doc="how many; 0: none")
    colours: tuple[RGB, ...] = setting(((0.85, 0.40, 0.10), (0.25, 0.70, 0.25)), ge=0.0, le=1.0, unit="RGB 0..1",
                                       doc="taken in turn: orange-ish like the object, green-ish like the marker")
    shapes: tuple[Literal[SHAPES], ...] = setting(SHAPES, doc="each distractor's shape, drawn at random")
    radius_mm: tuple[float, float] = setting((10.0, 25.0), gt=0.0, unit="mm", doc="least and greatest radius (a box: half its side)")
    height_mm: tuple[float, float] = setting((15.0, 50.0), gt=0.0, unit="mm", doc="least and greatest height (cylinders, boxes)")
    gap_mm: float = setting(40.0, ge=0.0, unit="mm",
                            doc="clearance beyond the placement region (the object's rim at r_max_mm) and between distractors")
    r_far_mm: float = setting(800.0, gt=0.0, unit="mm", doc="greatest distance of a distractor's centre from the waist axis")
    half_angle_deg: float = setting(45.0, gt=0.0, le=180.0, unit="deg", doc="half-angle about +Y (the turret's forward at waist 0)")
    max_tries: int = setting(1000, ge=1, doc="rejection-sampling attempts per distractor before giving up")

    def __post_init__(self) -> None:
        check_instance(self, section="distractors")
        for key in ("radius_mm", "height_mm"):
            lo, hi = getattr(self, key)
            if not lo <= hi:
                raise ConfigError(f"[distractors] {key}: the least must not exceed the greatest, got [{lo:g}, {hi:g}]")
        for key in ("colours", "shapes"):
            if not getattr(self, key):
                raise ConfigError(f"[distractors] {key}: give at least one")


@dataclass(frozen=True)
class Scene:
    """Everything the twin needs besides the robot model."""

    cameras: tuple[CameraSpec, ...]
    table: TableSpec = field(default_factory=TableSpec)
    object: ObjectSpec = field(default_factory=ObjectSpec)
    marker: MarkerSpec = field(default_factory=MarkerSpec)
    distractors: DistractorSpec = field(default_factory=DistractorSpec)
    gripper: GripperSpec = field(default_factory=GripperSpec)
    grasp: GraspSpec = field(default_factory=GraspSpec)
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
    render: RenderSpec = field(default_factory=RenderSpec)
    timing: TimingSpec = field(default_factory=TimingSpec)
    #: Further objects the campaign grasps in turn with ``object`` (``[[objects]]``).
    objects: tuple[ObjectSpec, ...] = ()
    events: tuple[Event, ...] = ()
    origin: str = "<built-in>"

    @property
    def graspable(self) -> tuple[ObjectSpec, ...]:
        """Every object a campaign grasps: trial i grasps ``graspable[(i - 1) % n]``."""
        return (self.object, *self.objects)

    def __post_init__(self) -> None:
        if len(self.cameras) != N_CAMERAS:
            raise ConfigError(f"{self.origin}: cameras: the twin has {N_CAMERAS} cameras, the scene gives {len(self.cameras)}")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ConfigError(f"{self.origin}: cameras: two cameras are called {names[0]!r}")
        for name in names:
            if name in RESERVED_TARGETS:
                raise ConfigError(f"{self.origin}: cameras: {name!r} names an event target; call the camera otherwise")
        if self.table.texture != "none" and not self.render.paint_table:
            raise ConfigError(f"{self.origin}: [table] texture: the texture is painted into the background, "
                              "which needs [render] paint_table = true")
        d = self.distractors
        need = distractor_inner_radius_mm(self) + footprint_mm("box", d.radius_mm[1])
        if d.count and not d.r_far_mm > need:
            raise ConfigError(f"{self.origin}: [distractors] r_far_mm: no room beyond the placement region "
                              f"(needs > {need:g}), got {d.r_far_mm:g}")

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


def footprint_mm(shape: str, radius_mm: float) -> float:
    """Radius of the circle a distractor's footprint fits in (a box's half-diagonal)."""
    return radius_mm * (math.sqrt(2.0) if shape == "box" else 1.0)


def distractor_inner_radius_mm(scene: Scene) -> float:
    """Distractors keep their whole footprint beyond this distance from the waist axis:
    the placement region's outer edge (the object's rim at ``r_max_mm``) plus the gap,
    so no placement, at any waist angle, and no grasp path comes near one."""
    return scene.object.region.r_max_mm + max(o.footprint_mm for o in scene.graspable) + scene.distractors.gap_mm


#: The scene file's tables besides ``[[cameras]]`` and ``events``: key -> dataclass.
SECTIONS: dict[str, type] = {k: v for k, v in typing.get_type_hints(Scene).items() if dataclasses.is_dataclass(v)}


# -- loading -----------------------------------------------------------------------------
def look_at_angles(position: Sequence[float], target: Sequence[float]) -> tuple[float, float]:
    """(yaw, pitch) in degrees of an optical axis from ``position`` to ``target``."""
    dx, dy, dz = (float(t) - float(p) for t, p in zip(target, position))
    yaw = math.degrees(math.atan2(dx, dy))
    pitch = math.degrees(math.atan2(dz, math.hypot(dx, dy)))
    return yaw, pitch


_CAMERA_KEYS = tuple(f.name for f in dataclasses.fields(CameraSpec)) + tuple(SHORTHAND_FIELDS)


def _camera(data: Any, index: int, origin: str) -> CameraSpec:
    """One ``[[cameras]]`` table: the shorthands resolved, the rest built as is."""
    section = f"cameras #{index + 1}"
    where = f"{origin}: [{section}]"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a table, got {data!r}")
    unknown = sorted(set(data) - set(_CAMERA_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(_CAMERA_KEYS)}")
    short = build(CameraShorthands, {k: v for k, v in data.items() if k in SHORTHAND_FIELDS}, origin=origin, section=section)
    given = {k: v for k, v in data.items() if k not in SHORTHAND_FIELDS}
    for key, targets in SHORTHAND_FIELDS.items():
        both = [t for t in targets if t in given]
        if getattr(short, key) is not None and both:
            raise ConfigError(f"{where} {key}: give it or {' and '.join(targets)}, not both ({', '.join(both)} given)")
    if "position_mm" not in given:
        raise ConfigError(f"{where} position_mm: missing; every camera needs its mount")
    if short.look_at_mm is None and not ("yaw_deg" in given and "pitch_deg" in given):
        raise ConfigError(f"{where} yaw_deg: missing; give yaw_deg and pitch_deg, or look_at_mm")
    derived: dict[str, Any] = {"name": f"camera{index + 1}"}
    if short.focal_px is not None:
        derived["fx_px"] = derived["fy_px"] = short.focal_px
    if short.principal_px is not None:
        derived["cx_px"], derived["cy_px"] = short.principal_px
    if short.look_at_mm is not None:
        position = convert(tuple[float, float, float], given["position_mm"], f"{where} position_mm")
        if tuple(short.look_at_mm) == position:
            raise ConfigError(f"{where} look_at_mm: must differ from position_mm")
        derived["yaw_deg"], derived["pitch_deg"] = look_at_angles(position, short.look_at_mm)
    return build(CameraSpec, {**derived, **given}, origin=origin, section=section)


def _event(item: Any, index: int, origin: str) -> Event:
    """One entry of ``events``: a string, or a table with ``event`` or the fields."""
    section = f"events #{index + 1}"
    where = f"{origin}: [{section}]"
    try:
        if isinstance(item, str):
            return Event.parse(item)
        if not isinstance(item, Mapping):
            raise ConfigError(f"{where}: expected a string like \"camera1.yaw+5@100\" or a table, got {item!r}")
        if "event" in item:
            if len(item) > 1:
                raise ConfigError(f"{where}: give event = \"...\" alone, or the keys target, field, op, value, trial")
            return Event.parse(convert(str, item["event"], f"{where} event"))
        ev = build(Event, item, origin=origin, section=section)
        ev.validate()
        return ev
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def _scheduled(ev: Event, index: int, origin: str) -> Event:
    """A scene file's event must name the trial it comes before (1 or later): the
    campaign applies a scene's events by trial, so one without (or at 0) would never be
    applied; refused, not warned about."""
    if ev.trial is None or ev.trial < 1:
        said = "names no trial" if ev.trial is None else f"comes before trial {ev.trial}"
        raise ConfigError(f"{origin}: [events #{index + 1}] trial: {ev} {said}; a scene's events are applied "
                          "before their trial (1 or later): end its string with @TRIAL, or give trial = TRIAL")
    return ev


def scene_from_mapping(data: Mapping[str, Any], *, origin: str = "<mapping>") -> Scene:
    """Build a :class:`Scene` from the parsed TOML content; :class:`ConfigError` (a
    ``ValueError``) naming ``origin`` and the key for anything that does not fit."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{origin}: expected a table, got {data!r}")
    data = dict(data)
    cams = data.pop("cameras", None)
    if not isinstance(cams, list) or len(cams) != N_CAMERAS:
        got = f"{len(cams)}" if isinstance(cams, list) else repr(cams)
        raise ConfigError(f"{origin}: cameras: the twin has {N_CAMERAS} cameras: give two [[cameras]] tables (got {got})")
    cameras = tuple(_camera(c, i, origin) for i, c in enumerate(cams))
    entries = data.pop("events", [])
    if not isinstance(entries, list):
        raise ConfigError(f"{origin}: events: expected a list of strings or [[events]] tables, got {entries!r}")
    events = tuple(_scheduled(_event(e, i, origin), i, origin) for i, e in enumerate(entries))
    extra = data.pop("objects", [])
    if not isinstance(extra, list) or not all(isinstance(o, Mapping) for o in extra):
        raise ConfigError(f"{origin}: objects: expected [[objects]] tables, got {extra!r}")
    base = Scene(cameras=cameras, events=events, origin=origin)
    scene = build(Scene, data, origin=origin, base=base, skip=("cameras", "events", "origin", "objects"))
    # Each further object starts from the [object] table and changes what it names.
    objects = tuple(build(ObjectSpec, o, origin=origin, section=f"objects #{i + 1}", base=scene.object)
                    for i, o in enumerate(extra))
    names = [o.name for o in (scene.object, *objects)]
    if len(set(names)) != len(names):
        raise ConfigError(f"{origin}: objects: every object needs its own name (got {', '.join(names)})")
    return dataclasses.replace(scene, objects=objects)


def load_scene(path: str | Path | None = None) -> Scene:
    """Read a scene TOML file; ``None`` gives the default scene."""
    path = DEFAULT_SCENE_PATH if path is None else Path(path)
    return scene_from_mapping(load_toml(path), origin=str(path))


def get_scene(scene: Scene | str | Path | None = None) -> Scene:
    """A :class:`Scene` as given, or loaded from a path, or the default."""
    if isinstance(scene, Scene):
        return scene
    return load_scene(scene)


__all__ = [
    "DEFAULT_SCENE_PATH", "CameraShorthands", "CameraSpec", "DistractorSpec", "Event", "GraspSpec", "GripperSpec", "MarkerSpec", "ObjectSpec",
    "PhysicsSpec", "RegionSpec", "RenderSpec", "Scene", "TableSpec", "TimingSpec", "get_scene", "load_scene", "look_at_angles",
    "scene_from_mapping",
]
