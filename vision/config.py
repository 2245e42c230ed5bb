"""Configuration of the vision pipeline: colour ranges, blob checks, tracking, stereo pairing.

Every number the detector, tracker and grabber use is named once here, with defaults
that match the twin's scene (``docs/design.md``): a green marker sphere RGB (0.10, 0.80,
0.20) on the gripper, an orange cylinder RGB (0.90, 0.30, 0.05) as the object, and
everything else unsaturated (HSV saturation below 0.25, i.e. below 64 of 255).

OpenCV's HSV scale is used throughout: hue 0..179 (degrees / 2), saturation and value
0..255. A hue range whose lower end is larger than its upper end wraps through 0 (for
reds). The configuration loads from TOML::

    [gripper]
    hue = [45, 85]
    saturation = [100, 255]
    value = [40, 255]
    min_area = 12

    [object]
    hue = [0, 22]

    [tracker]
    window = 64

    [stereo]
    tolerance = 0.02
"""

from __future__ import annotations

import colorsys
import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

#: Hue is 0..179 in OpenCV's 8-bit HSV (degrees halved).
HUE_MAX = 179
#: Saturation / value top of the 8-bit scale.
SV_MAX = 255

#: The scene colours of ``docs/design.md`` (RGB, 0..1).
GRIPPER_RGB = (0.10, 0.80, 0.20)
OBJECT_RGB = (0.90, 0.30, 0.05)


def rgb_to_opencv_hsv(rgb: tuple[float, float, float]) -> tuple[int, int, int]:
    """An RGB colour (0..1) on OpenCV's 8-bit HSV scale (hue 0..179)."""
    h, s, v = colorsys.rgb_to_hsv(*rgb)
    return (round(h * 180.0) % 180, round(s * SV_MAX), round(v * SV_MAX))


@dataclass(frozen=True)
class HSVRange:
    """An inclusive box in OpenCV HSV; ``hue[0] > hue[1]`` wraps through 0."""

    hue: tuple[int, int]
    saturation: tuple[int, int] = (100, SV_MAX)
    value: tuple[int, int] = (40, SV_MAX)

    def __post_init__(self) -> None:
        for name, (lo, hi), top in (("hue", self.hue, HUE_MAX), ("saturation", self.saturation, SV_MAX), ("value", self.value, SV_MAX)):
            if not (0 <= lo <= top and 0 <= hi <= top):
                raise ValueError(f"{name} range {lo}..{hi} outside 0..{top}")
            if name != "hue" and lo > hi:
                raise ValueError(f"{name} range {lo}..{hi} is empty")

    @property
    def wraps(self) -> bool:
        """True if the hue range runs through 0 (e.g. 170..10)."""
        return self.hue[0] > self.hue[1]

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        """uint8 mask (255 inside the range) of an HSV image."""
        (h0, h1), (s0, s1), (v0, v1) = self.hue, self.saturation, self.value
        if not self.wraps:
            return cv2.inRange(hsv, np.array((h0, s0, v0), np.uint8), np.array((h1, s1, v1), np.uint8))
        low = cv2.inRange(hsv, np.array((0, s0, v0), np.uint8), np.array((h1, s1, v1), np.uint8))
        high = cv2.inRange(hsv, np.array((h0, s0, v0), np.uint8), np.array((HUE_MAX, s1, v1), np.uint8))
        return cv2.bitwise_or(low, high)

    def contains(self, h: int, s: int, v: int) -> bool:
        """True if one HSV triple lies in the range."""
        (h0, h1), (s0, s1), (v0, v1) = self.hue, self.saturation, self.value
        in_hue = (h0 <= h <= h1) if not self.wraps else (h >= h0 or h <= h1)
        return in_hue and s0 <= s <= s1 and v0 <= v <= v1


#: Target shapes the detector knows: a ``sphere`` (or flat disc) must look round and is
#: checked for a cut-off outline; a ``cylinder`` / ``blob`` only for size, compactness
#: and convexity.
SHAPES = ("sphere", "cylinder", "blob")
#: Centroid methods: ``mask`` (binary moments of the thresholded pixels: shading does
#: not bias it) or ``chroma`` (weighted by max-min colour, which is linear in the mixing
#: ratio at anti-aliased edges: more exact for flat discs, biased towards the lit side of
#: a shaded sphere).
CENTROIDS = ("mask", "chroma")


@dataclass(frozen=True)
class TargetConfig:
    """What one target looks like and what a valid blob of it must satisfy."""

    name: str
    colour: HSVRange
    shape: str = "blob"
    #: Connected components smaller than this (px) are noise, ignored entirely.
    noise_area: int = 4
    #: A candidate's area must lie within [min_area, max_area] px or it is rejected.
    min_area: int = 12
    max_area: int = 40000
    #: Largest ratio of the blob's principal axes (from second moments).
    max_aspect: float = 2.0
    #: Smallest area / bounding-box area (a disc has pi/4 = 0.785).
    min_extent: float = 0.45
    #: Smallest area / convex-hull area; a bite out of the outline lowers it.
    min_solidity: float = 0.85
    #: ``sphere`` only: smallest area / area of the minimum enclosing circle. An arm
    #: cutting into the disc leaves the enclosing circle and lowers this.
    min_fill: float = 0.93
    #: A second plausible candidate with at least this fraction of the best one's area
    #: makes the detection ambiguous (invalid).
    ambiguity_ratio: float = 0.4
    #: Area below this fraction of the expected area: partially occluded (invalid). The
    #: expected area follows depth only through the tracker's history: keep this loose.
    occlusion_fraction: float = 0.7
    #: Area below this fraction of the area expected for the blob's own length and width
    #: (ratios learned by the tracker; depth-invariant): partially occluded (invalid).
    shape_fraction: float = 0.9
    #: Area above this multiple of the expected area: not the target alone (invalid).
    oversize_factor: float = 1.8
    #: A fixed expected area (px); ``None`` lets the tracker learn it from valid detections.
    expected_area: float | None = None
    #: A blob within this many pixels of the image border may be cut off (invalid).
    border_margin: int = 1
    centroid: str = "mask"

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"{self.name}: shape {self.shape!r} not one of {SHAPES}")
        if self.centroid not in CENTROIDS:
            raise ValueError(f"{self.name}: centroid {self.centroid!r} not one of {CENTROIDS}")
        if not 0 < self.min_area <= self.max_area:
            raise ValueError(f"{self.name}: need 0 < min_area <= max_area")


def default_gripper() -> TargetConfig:
    """The green marker sphere (hue ~64 on OpenCV's scale)."""
    return TargetConfig(name="gripper", colour=HSVRange(hue=(45, 85)), shape="sphere", min_area=12, max_area=8000, max_aspect=1.6, min_extent=0.5, min_solidity=0.8)


def default_object() -> TargetConfig:
    """The orange cylinder (hue ~9 on OpenCV's scale)."""
    return TargetConfig(name="object", colour=HSVRange(hue=(0, 22)), shape="cylinder", min_area=20, max_area=40000, max_aspect=3.0, min_extent=0.5, min_solidity=0.9)


@dataclass(frozen=True)
class TrackerConfig:
    """Window tracking around the last position, with full-frame fallback."""

    #: Smallest side (px) of the square search window around the last position.
    window: int = 64
    #: The window is at least the last blob's larger bbox side plus this margin (px) on
    #: each side: how far the target may move between two frames and stay tracked.
    margin: int = 24
    #: Valid areas remembered to estimate the expected area (median), per camera.
    area_history: int = 5
    #: After this many consecutive "area too small/large" flags whose areas agree with
    #: each other (and whose shape checks pass), accept the new size as the expected one
    #: (the target changed depth, not occlusion). 0 disables re-learning.
    relearn_after: int = 4
    #: Areas agree for re-learning if max/min is below this.
    relearn_spread: float = 1.15


@dataclass(frozen=True)
class StereoConfig:
    """Pairing of the two cameras' frames."""

    #: Two frames pair if their timestamps differ by at most this (s).
    tolerance: float = 0.02
    #: Default time to wait for a fresh pair (s).
    timeout: float = 1.0
    #: Frames buffered per camera by the grabber threads.
    buffer: int = 8
    #: How long a grabber thread's single read may block before it re-checks for stop (s).
    poll: float = 0.1


@dataclass(frozen=True)
class VisionConfig:
    """The whole vision configuration."""

    gripper: TargetConfig = field(default_factory=default_gripper)
    object: TargetConfig = field(default_factory=default_object)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    #: Nominal (width, height) until the first frame says otherwise.
    image_size: tuple[int, int] = (512, 512)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> VisionConfig:
        """Defaults overridden by a TOML-shaped mapping; unknown keys are an error."""
        unknown = set(data) - {"gripper", "object", "tracker", "stereo", "image_size"}
        if unknown:
            raise ValueError(f"unknown vision config sections: {sorted(unknown)}")
        base = cls()
        return cls(
            gripper=_target_from(base.gripper, data.get("gripper", {})),
            object=_target_from(base.object, data.get("object", {})),
            tracker=_replace_checked(base.tracker, data.get("tracker", {}), "tracker"),
            stereo=_replace_checked(base.stereo, data.get("stereo", {}), "stereo"),
            image_size=tuple(data.get("image_size", base.image_size)),  # type: ignore[arg-type]
        )

    def to_dict(self) -> dict[str, Any]:
        """The TOML-shaped mapping (inverse of :meth:`from_dict`)."""
        out: dict[str, Any] = {}
        for key in ("gripper", "object"):
            t: TargetConfig = getattr(self, key)
            d = {k: v for k, v in dataclasses.asdict(t).items() if k not in ("colour", "name")}
            d = {"hue": list(t.colour.hue), "saturation": list(t.colour.saturation), "value": list(t.colour.value), **d}
            out[key] = {k: v for k, v in d.items() if v is not None}
        out["tracker"] = dataclasses.asdict(self.tracker)
        out["stereo"] = dataclasses.asdict(self.stereo)
        out["image_size"] = list(self.image_size)
        return out


def _replace_checked(obj: Any, values: Mapping[str, Any], section: str) -> Any:
    names = {f.name for f in dataclasses.fields(obj)}
    unknown = set(values) - names
    if unknown:
        raise ValueError(f"unknown keys in [{section}]: {sorted(unknown)}")
    return dataclasses.replace(obj, **values)


def _target_from(base: TargetConfig, values: Mapping[str, Any]) -> TargetConfig:
    values = dict(values)
    colour = base.colour
    hsv = {k: tuple(values.pop(k)) for k in ("hue", "saturation", "value") if k in values}
    if hsv:
        colour = dataclasses.replace(colour, **hsv)
    return _replace_checked(dataclasses.replace(base, colour=colour), values, base.name)


def load_config(path: str | Path) -> VisionConfig:
    """A :class:`VisionConfig` from a TOML file (missing keys keep their defaults)."""
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    return VisionConfig.from_dict(data.get("vision", data))


def to_toml(data: Mapping[str, Any]) -> str:
    """A small TOML writer for the flat sections this module uses (no dependency)."""

    def fmt(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        return repr(v)

    lines: list[str] = []
    for key, value in data.items():
        if not isinstance(value, Mapping):
            lines.append(f"{key} = {fmt(value)}")
    for key, value in data.items():
        if isinstance(value, Mapping):
            lines.append(f"\n[{key}]")
            lines.extend(f"{k} = {fmt(v)}" for k, v in value.items() if v is not None)
    return "\n".join(lines).lstrip() + "\n"
