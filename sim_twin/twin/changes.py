"""Scene events applied: the scene or the camera spec an :class:`~.events.Event` makes.

:mod:`.events` holds the events' grammar (it knows no scene, so that :mod:`.scene` can
read events from the scene file); here each event becomes a changed copy of what it
changes: :func:`apply_camera_event` of a camera's spec, :func:`apply_scene_event` of the
scene's ``[render]`` (light and image effects) or ``[timing]`` section. Each changed
section checks its bounds as it is made.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

from .events import RENDER_FIELDS, TIMING_FIELDS, Event
from .scene import CameraSpec, Scene

_DISTORTION_FIELDS = ("k1", "k2", "p1", "p2", "k3")
#: Event fields of the white-balance gains, in the order of ``CameraSpec.white_balance``.
_WHITE_BALANCE_FIELDS = ("white_balance_r", "white_balance_g", "white_balance_b")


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
    if f in _DISTORTION_FIELDS:
        d = list(cam.distortion)
        i = _DISTORTION_FIELDS.index(f)
        d[i] = ev.apply_to(d[i])
        return dataclasses.replace(cam, distortion=tuple(d))  # type: ignore[arg-type]
    if f == "noise":
        return dataclasses.replace(cam, noise_px=max(0.0, ev.apply_to(cam.noise_px)))
    if f == "pixel_noise":
        return dataclasses.replace(cam, pixel_noise=max(0.0, ev.apply_to(cam.pixel_noise)))
    if f in _WHITE_BALANCE_FIELDS:
        wb = list(cam.white_balance)
        i = _WHITE_BALANCE_FIELDS.index(f)
        wb[i] = ev.apply_to(wb[i])
        return dataclasses.replace(cam, white_balance=tuple(wb))  # type: ignore[arg-type]
    raise ValueError(f"event {ev}: unknown camera field {f!r}")


def light_angles(direction: Iterable[float]) -> tuple[float, float]:
    """(azimuth, elevation) in degrees of a direction toward the light; azimuth like the
    waist (0 = +Y, + toward +X), elevation above the table."""
    x, y, z = (float(v) for v in direction)
    return math.degrees(math.atan2(x, y)), math.degrees(math.atan2(z, math.hypot(x, y)))


def light_direction(azimuth_deg: float, elevation_deg: float, length: float = 1.0) -> tuple[float, float, float]:
    """The direction toward a light at ``azimuth_deg``, ``elevation_deg`` (of ``length``)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    return (length * math.cos(e) * math.sin(a), length * math.cos(e) * math.cos(a), length * math.sin(e))


def apply_scene_event(scene: Scene, ev: Event) -> Scene:
    """A copy of ``scene`` with a ``light``, ``render`` or ``timing`` event applied; the
    changed section checks its bounds (a :class:`~movemaster.tomlconf.ConfigError`)."""
    if ev.target == "timing":
        key = TIMING_FIELDS[ev.field]
        timing = dataclasses.replace(scene.timing, **{key: ev.apply_to(getattr(scene.timing, key))})
        return dataclasses.replace(scene, timing=timing)
    r = scene.render
    if ev.target == "render":
        key = RENDER_FIELDS[ev.field]
        value = ev.apply_to(getattr(r, key))
        changes: dict[str, object] = {key: int(round(value)) if key == "jpeg_quality" else value}
    elif ev.field == "level":
        changes = {"light_level": ev.apply_to(r.light_level)}
    elif ev.field == "shadows":
        changes = {"shadows": ev.apply_to(float(r.shadows)) != 0.0}
    else:
        az, el = light_angles(r.light_direction)
        if ev.field == "azimuth":
            az = ev.apply_to(az)
        else:
            el = ev.apply_to(el)
            if not -90.0 <= el <= 90.0:
                raise ValueError(f"event {ev}: the elevation must lie in -90..90 deg, got {el:g}")
        length = math.sqrt(sum(v * v for v in r.light_direction))
        changes = {"light_direction": light_direction(az, el, length)}
    return dataclasses.replace(scene, render=dataclasses.replace(r, **changes))
