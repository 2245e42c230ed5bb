"""Configuration of the vision pipeline: colour models, blob checks, the partly hidden
marker's estimate, tracking, stereo pairing.

Why about 680 lines in one file: it is the one place that names every number of the
pipeline, and the numbers agree with each other (a colour model's floor with the blob
checks, the sphere fit's sigma terms with the tracker's gates) and with the twin's
scene; split up, the defaults that must be read together would not be.

Every number the detector, tracker and grabber use is named once here, with defaults
that match the twin's scene (``docs/design.md``): a green marker sphere RGB (0.10, 0.80,
0.20) on the gripper, an orange cylinder RGB (0.90, 0.30, 0.05) as the object, and
everything else unsaturated (HSV saturation below 0.25, i.e. below 64 of 255).

Two colour models decide which pixels belong to a target (``colour_model``):

* ``chroma`` (the default, :class:`ChromaRange`): normalised chromaticity
  ``(r, g) = (R, G) / (R + G + B)``, which a change of exposure or a shadow (all three
  channels scaled alike) leaves unchanged. A pixel belongs to the target when its
  chromaticity lies at least ``chroma_min`` of the way from grey to the target's
  ``chroma``, no further sideways than ``chroma_spread`` times that distance, and its
  colour signal (mean channel times that fraction) is above ``brightness_floor`` grey
  levels (darker pixels' chromaticity is mostly sensor noise). All three tests are
  linear in (B, G, R), so one ``cv2.transform`` and one ``cv2.inRange`` do them.
* ``hsv`` (:class:`HSVRange`): an inclusive box in OpenCV's HSV, as configuration files
  written before the chroma model had it. A target table that sets ``hue``,
  ``saturation`` or ``value`` and no ``colour_model`` keeps this model, so old files load
  and behave as they did. Its ``value`` floor is an absolute brightness: a darker light
  can push a whole marker below it.

OpenCV's HSV scale is used throughout: hue 0..179 (degrees / 2), saturation and value
0..255. A hue range whose lower end is larger than its upper end wraps through 0 (for
reds). The configuration loads from TOML::

    [gripper]
    chroma = [0.091, 0.727]
    chroma_min = 0.4
    min_area = 12

    [object]
    colour_model = "hsv"
    hue = [0, 22]

    [sphere]
    max_sigma = 0.3

    [tracker]
    window = 64

    [stereo]
    tolerance = 0.02

The tables are read by the project's one settings loader,
:func:`movemaster.tomlconf.build`: unknown keys, wrong types and values outside a
field's bounds raise :class:`~movemaster.tomlconf.ConfigError` naming the file and the
key. The file may also hold these tables under ``[vision]`` (``[vision.gripper]`` ...).
Imports ``observation`` (the nominal image size, the targets' names) of this package and
``movemaster.tomlconf`` of the rest of the project.
"""

from __future__ import annotations

import colorsys
import dataclasses
import functools
import logging
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from movemaster.tomlconf import ConfigError, build, load_toml, setting

from .observation import NOMINAL_IMAGE_SIZE, TARGETS

log = logging.getLogger(__name__)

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

    hue: tuple[int, int] = setting(ge=0, le=HUE_MAX, doc="hue range, 0..179 (degrees / 2); lower > upper wraps through 0")
    saturation: tuple[int, int] = setting((100, SV_MAX), ge=0, le=SV_MAX, doc="saturation range, 0..255")
    value: tuple[int, int] = setting((40, SV_MAX), ge=0, le=SV_MAX, doc="value (brightness) range, 0..255")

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

    def reference_rgb(self) -> tuple[float, float, float]:
        """An RGB colour (0..1) in the middle of the hue range at its saturation floor's
        midpoint to full: the direction the sub-pixel edge finder looks along."""
        h0, h1 = self.hue
        mid = ((h0 + ((h1 - h0) % (HUE_MAX + 1))) / 2.0) % (HUE_MAX + 1)
        sat = (self.saturation[0] + SV_MAX) / 2.0 / SV_MAX
        return colorsys.hsv_to_rgb(mid / (HUE_MAX + 1), sat, 1.0)


#: Chromaticity of neutral grey: (1/3, 1/3, 1/3).
GREY_CHROMA = 1.0 / 3.0
#: ``cv2.transform`` rounds to uint8: its outputs are scaled by this before the >= 1 test,
#: so each linear test is exact to 1/32 of a grey level.
CHROMA_TEST_SCALE = 16.0


@dataclass(frozen=True)
class ChromaRange:
    """Pixels whose normalised chromaticity lies near the target's: survives exposure
    changes and shadows (see the module's description)."""

    chroma: tuple[float, float] = setting((0.0909, 0.7273), gt=0, lt=1,
                                          doc="the target's (r, g) = (R, G) / (R + G + B); b = 1 - r - g")
    #: 0.4: an anti-aliased edge pixel half covered by the marker, half by the table, lies
    #: ~0.4 of the way from grey to the marker's chromaticity (the marker is darker than
    #: the table): the mask's outline then runs at half coverage.
    chroma_min: float = setting(0.4, gt=0, lt=1, doc="smallest fraction of the way from grey to the target's chromaticity")
    #: 0.35 (~19 deg about grey): lets white-balance drift and sensor noise pass, keeps
    #: the other target and look-alike hues (yellow, cyan, red) out.
    chroma_spread: float = setting(0.35, gt=0, doc="largest sideways offset from the grey-target line, per unit along it")
    #: 6 grey levels: three times the twin's pixel noise (2 levels); a dark pixel whose
    #: colour signal is below it has a chromaticity made of noise.
    brightness_floor: float = setting(6.0, ge=0, unit="grey levels", doc="smallest colour signal (mean channel x fraction toward the target)")

    def __post_init__(self) -> None:
        r, g = self.chroma
        if not (0 < r < 1 and 0 < g < 1 and r + g < 1):
            raise ValueError(f"chroma ({r}, {g}) is not a chromaticity: need 0 < r, g and r + g < 1")
        if abs(r - GREY_CHROMA) + abs(g - GREY_CHROMA) < 0.02:
            raise ValueError(f"chroma ({r}, {g}) is grey: a target needs a colour")

    @classmethod
    def from_rgb(cls, rgb: tuple[float, float, float], **kw: Any) -> ChromaRange:
        """The range around one RGB colour (any scale)."""
        total = float(sum(rgb))
        if total <= 0:
            raise ValueError(f"colour {rgb} is black: no chromaticity")
        return cls(chroma=(round(rgb[0] / total, 4), round(rgb[1] / total, 4)), **kw)

    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        """(e / |e|^2, p / |e|^2) in BGR order: e from grey to the target's chromaticity,
        p the sideways direction of the same length, both orthogonal to grey (1, 1, 1)."""
        r, g = self.chroma
        t = np.array([1.0 - r - g, g, r])
        e = t - GREY_CHROMA
        e2 = float(e @ e)
        p = np.cross(e, np.ones(3))
        p *= math.sqrt(e2) / np.linalg.norm(p)
        return e / e2, p / e2

    @functools.cached_property
    def matrix(self) -> np.ndarray:
        """The 3x4 ``cv2.transform`` matrix of the three tests (each >= 1 when passed)."""
        along, side = self._axes()
        k = self.chroma_spread
        m = np.zeros((3, 4))
        m[0, :3] = along - self.chroma_min  # fraction toward the target >= chroma_min
        m[1, :3] = (along - side / k) / 3.0  # sideways within the spread, signal above the floor
        m[2, :3] = (along + side / k) / 3.0
        m[1:, 3] = -self.brightness_floor
        return (m * CHROMA_TEST_SCALE).astype(np.float32)

    @functools.cached_property
    def signal_vector(self) -> np.ndarray:
        """BGR weights of the colour signal: mean channel x fraction toward the target.
        Linear in an edge pixel's coverage (grey contributes nothing)."""
        return (self._axes()[0] / 3.0).astype(np.float32).reshape(1, 3)

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        """uint8 mask (255 inside the range) of a BGR image."""
        return cv2.inRange(cv2.transform(bgr, self.matrix), _ONES, _FULL)

    def signal(self, bgr: np.ndarray) -> np.ndarray:
        """float32 colour signal (grey levels) of a BGR image: 0 for grey, the mean
        channel for a pixel of exactly the target's chromaticity."""
        return cv2.transform(bgr.astype(np.float32), self.signal_vector)

    def contains(self, b: float, g: float, r: float) -> bool:
        """True if one BGR pixel (0..255) passes the three tests."""
        m = self.matrix.astype(np.float64)
        out = m[:, :3] @ np.array([b, g, r], dtype=float) + m[:, 3]
        return bool(np.all(out >= 0.5))


_ONES = np.array((1, 1, 1), np.uint8)
_FULL = np.array((255, 255, 255), np.uint8)


#: A learned target's HSV range (:meth:`TargetConfig.learned`) spans this many hue units
#: (degrees / 2) either side of its colour's hue: as wide as the default marker's 45..85.
LEARNED_HUE_HALF_WIDTH = 20

#: Target shapes the detector knows: a ``sphere`` (or flat disc) is measured by a circle
#: fitted to the visible part of its outline (:mod:`vision.sphere`), so a partly hidden
#: one keeps a position with a larger uncertainty; a ``cylinder`` / ``blob`` is checked
#: for size, compactness and convexity and measured by its centroid.
Shape = Literal["sphere", "cylinder", "blob"]
SHAPES: tuple[str, ...] = typing.get_args(Shape)
#: Centroid methods of non-spheres: ``mask`` (binary moments of the thresholded pixels:
#: shading does not bias it) or ``chroma`` (weighted by max-min colour, which is linear
#: in the mixing ratio at anti-aliased edges: more exact for flat discs, biased towards
#: the lit side of a shaded sphere).
Centroid = Literal["mask", "chroma"]
CENTROIDS: tuple[str, ...] = typing.get_args(Centroid)
#: Colour models (see the module's description).
ColourModel = Literal["chroma", "hsv"]
COLOUR_MODELS: tuple[str, ...] = typing.get_args(ColourModel)
#: The keys of a target's table that set its HSV range and its chromaticity range (the
#: rest are TargetConfig fields).
COLOUR_KEYS = tuple(f.name for f in dataclasses.fields(HSVRange))
CHROMA_KEYS = tuple(f.name for f in dataclasses.fields(ChromaRange))
#: TargetConfig fields a file does not set directly.
TARGET_CODE_FIELDS = ("name", "colour", "chroma")
#: Keys older files may hold that no longer do anything, with what replaced them.
RETIRED_KEYS = {"min_fill": "a partly hidden marker is now measured from the visible part of its outline ([sphere] table)"}


@dataclass(frozen=True)
class TargetConfig:
    """What one target looks like and what a valid blob of it must satisfy."""

    #: Set in code (``gripper`` / ``object``), not by files.
    name: str
    #: Read from the ``hue``, ``saturation`` and ``value`` keys of the target's table.
    colour: HSVRange
    #: Read from the ``chroma``, ``chroma_min``, ``chroma_spread`` and
    #: ``brightness_floor`` keys of the target's table.
    chroma: ChromaRange = field(default_factory=ChromaRange)
    colour_model: ColourModel = "chroma"
    shape: Shape = "blob"
    #: Connected components smaller than this (px) are noise, ignored entirely.
    noise_area: int = setting(4, ge=0, unit="px")
    #: A candidate's area must lie within [min_area, max_area] px or it is rejected.
    min_area: int = setting(12, gt=0, unit="px")
    max_area: int = setting(40000, gt=0, unit="px")
    #: Largest ratio of the blob's principal axes (from second moments).
    max_aspect: float = setting(2.0, ge=1)
    #: Smallest area / bounding-box area (a disc has pi/4 = 0.785).
    min_extent: float = setting(0.45, ge=0, le=1)
    #: Smallest area / convex-hull area; a bite out of the outline lowers it (not used
    #: for spheres: their outline fit sees the bite).
    min_solidity: float = setting(0.85, ge=0, le=1)
    #: Retired (spheres are measured by their outline fit); accepted so that old files
    #: load, with a warning.
    min_fill: float = setting(0.93, ge=0, le=1)
    #: A second plausible candidate with at least this fraction of the best one's area
    #: makes the detection ambiguous (invalid).
    ambiguity_ratio: float = setting(0.4, gt=0, le=1)
    #: Area below this fraction of the expected area: partially occluded (invalid). The
    #: expected area follows depth only through the tracker's history: keep this loose.
    occlusion_fraction: float = setting(0.7, ge=0, le=1)
    #: Area below this fraction of the area expected for the blob's own length and width
    #: (ratios learned by the tracker; depth-invariant): partially occluded (invalid).
    shape_fraction: float = setting(0.9, ge=0, le=1)
    #: Area above this multiple of the expected area: not the target alone (invalid).
    oversize_factor: float = setting(1.8, ge=1)
    #: A fixed expected area (px); ``None`` lets the tracker learn it from valid detections.
    expected_area: float | None = setting(None, gt=0, unit="px")
    #: A blob within this many pixels of the image border may be cut off (invalid).
    border_margin: int = setting(1, ge=0, unit="px")
    centroid: Centroid = "mask"
    #: The target stands still (the object on the table): its image size changes only
    #: slowly, with the turret's rotation. The tracker then re-learns a new size only if
    #: the blob's length, width and area agree on one change of scale; a blob that
    #: shrank in one direction only is partly hidden, not further away.
    at_rest: bool = False
    #: Seen from grey, a candidate whose interior's mean chromaticity lies off the
    #: target's (configured, then learned; :mod:`vision.lookalike`) direction, or short
    #: of it, by more than this fraction of the target's distance from grey is a
    #: look-alike of another hue or a paler one. 0.15: on the twin's lab renders (JPEG,
    #: defocus, shadows) the marker's and the object's blobs lie 0.93-1.0 of the way and
    #: within 0.03 to the side; the realistic scene's look-alikes 0.6-0.8 of the way.
    colour_tolerance: float = setting(0.15, gt=0)
    #: ... and up to this fraction beyond the target's colour still fits: a blob's own
    #: interior split from a look-alike, or one less mixed with its edges than those the
    #: colour was learned from, reads purer (measured: up to 1.15).
    colour_purer: float = setting(0.3, gt=0)
    #: A candidate's colour is measured on at least this many interior pixels (its mask
    #: eroded by one); a smaller one (a sliver) is not judged by colour.
    colour_min_px: int = setting(8, ge=1, unit="px")
    #: A blob refused for its colour is split into the target and a touching look-alike
    #: when its pixels form two populations this far apart in the fraction of the way
    #: from grey to the target's colour (Otsu's threshold between them). 0.15: the
    #: realistic scene's look-alikes lie at 0.6-0.8 of the way, the target's pixels at
    #: 0.9-1.0; one population's pixel noise spreads ~0.05 at JPEG 75.
    split_contrast: float = setting(0.15, gt=0, lt=1)
    #: 1-sigma uncertainty (px per coordinate) of a valid non-sphere centroid. 0.15:
    #: measured on the twin's renders, the object's mask centroid lies a median 0.12 px
    #: (99 %: 0.35 px) from its segmentation centroid (tools/bench_occlusion).
    centroid_sigma: float = setting(0.15, gt=0, unit="px")
    #: ... plus (in quadrature) this times the edges' 25-75 % width beyond ``sharp_edge``
    #: (px; from the colour signal's slope around the outline): the twin's sharp renders
    #: measure 1.0-1.5 px, defocus 1.25 ~2.0, JPEG 60 and the lab camera 2.4-2.8, and the
    #: centroid's real rms error per coordinate goes 0.09 -> 0.23 -> 0.25-0.27 (0.20 ->
    #: 0.39-0.46 under the realistic scene's lamp; tools/bench_occlusion).
    centroid_blur: float = setting(0.2, ge=0)
    sharp_edge: float = setting(1.2, ge=0, unit="px")

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"{self.name}: shape {self.shape!r} not one of {SHAPES}")
        if self.centroid not in CENTROIDS:
            raise ValueError(f"{self.name}: centroid {self.centroid!r} not one of {CENTROIDS}")
        if self.colour_model not in COLOUR_MODELS:
            raise ValueError(f"{self.name}: colour_model {self.colour_model!r} not one of {COLOUR_MODELS}")
        if not 0 < self.min_area <= self.max_area:
            raise ValueError(f"{self.name}: need 0 < min_area <= max_area")

    @property
    def classifier(self) -> HSVRange | ChromaRange:
        """The colour test in force (``colour_model``)."""
        return self.chroma if self.colour_model == "chroma" else self.colour

    @functools.cached_property
    def edge_colour(self) -> ChromaRange:
        """The chromaticity whose colour signal locates sub-pixel edges: the chroma range,
        or one around the middle of the HSV range in the ``hsv`` model."""
        if self.colour_model == "chroma":
            return self.chroma
        return ChromaRange.from_rgb(self.colour.reference_rgb())

    def learned(self, chroma: ChromaRange, **fields: Any) -> TargetConfig:
        """This target with a chromaticity range learned from images in force, and other
        learned ``fields`` (shape, areas, ...): the chroma model, the HSV range's hue
        re-centred on the learned colour (a file switched to ``colour_model = "hsv"``
        still looks for it), the expected area left to the tracker."""
        r, g = chroma.chroma
        hue = rgb_to_opencv_hsv((r, g, 1.0 - r - g))[0]
        width = LEARNED_HUE_HALF_WIDTH
        colour = dataclasses.replace(self.colour, hue=((hue - width) % (HUE_MAX + 1), (hue + width) % (HUE_MAX + 1)))
        return dataclasses.replace(self, chroma=chroma, colour=colour, colour_model="chroma", expected_area=None, **fields)


def default_gripper() -> TargetConfig:
    """The green marker sphere (hue ~64 on OpenCV's scale). ``max_aspect`` 2.6 and
    ``min_extent`` 0.35: a marker with 60 % of it hidden behind a straight edge has
    principal axes ~2.4 : 1, one with 40 % hidden behind a corner fills ~0.45 of its
    bounding box; the outline fit, not these, decides whether it is round."""
    return TargetConfig(name="gripper", colour=HSVRange(hue=(45, 85)), chroma=ChromaRange.from_rgb(GRIPPER_RGB), shape="sphere",
                        min_area=12, max_area=8000, max_aspect=2.6, min_extent=0.35, min_solidity=0.8)


def default_object() -> TargetConfig:
    """The orange cylinder (hue ~9 on OpenCV's scale), at rest on the table."""
    return TargetConfig(name="object", colour=HSVRange(hue=(0, 22)), chroma=ChromaRange.from_rgb(OBJECT_RGB), shape="cylinder",
                        min_area=20, max_area=40000, max_aspect=3.0, min_extent=0.5, min_solidity=0.9, at_rest=True)


@dataclass(frozen=True)
class SphereFitConfig:
    """Measuring a sphere target (the marker) from the visible part of its outline.

    Rays from a first centre estimate find the sub-pixel silhouette (where the colour
    signal falls to half its value inside); a circle fitted to the rays that agree with
    one circle is the marker's image (the outline of a sphere images as a near-circle:
    within 4 % of one across these cameras' fields of view). Rays that end short of it
    end at an occluder's edge and are dropped; the fraction of rays left is the visible
    arc. See :mod:`vision.sphere` for the method, the 1-sigma uncertainty and when an
    estimate is refused.
    """

    #: 48 rays: one per pixel of a radius-8 marker's outline; 64 gave the same errors on
    #: the twin (tools/bench_occlusion) for a third more time.
    rays: int = setting(48, ge=12)
    #: The silhouette is searched this far (px) inside and outside the first estimate's
    #: radius (the pixel-level fit is within ~1 px of it); at least the interior and
    #: exterior reference windows' 2.5 px.
    ray_span: float = setting(2.5, ge=2.5, unit="px")
    #: Sampling step along each ray (px, bilinear).
    ray_step: float = setting(0.25, gt=0, unit="px")
    #: A ray's silhouette point within this distance (px) of the circle is part of the
    #: outline; further inside, it ended at an occluder. 0.45 px: three times the rms
    #: residual of whole twin markers (0.15 px).
    inlier_tolerance: float = setting(0.45, gt=0, unit="px")
    #: ... or this many times the outline's own noise (the robust scale of the rays'
    #: residuals), if more: lab images' edges (defocus, JPEG) scatter 0.2-0.3 px rms, and
    #: a tolerance of three times that keeps a whole marker's rays on its outline instead
    #: of reading their scatter as a hidden part.
    inlier_noise: float = setting(3.0, gt=0)
    #: ... but never more than this (px): an occluder's edge ends rays further inside.
    inlier_cap: float = setting(0.75, gt=0, unit="px")
    #: Smallest fraction of rays on the fitted outline: less arc than this is "too little
    #: of the outline left". 0.35: about 40 % of the outline, where a radius-8 fit's
    #: centre error reaches half a pixel on the twin.
    min_arc: float = setting(0.35, gt=0, le=1)
    #: A fit whose outline residual (rms, px) exceeds this is not round: a blob of the
    #: marker's colour that is not the marker, or two merged. 0.5: a whole marker's rays
    #: scatter up to 0.4 px rms after JPEG 60 (0.15 px on sharp renders); a box or a
    #: cylinder of its colour leaves a pixel and more.
    max_rms: float = setting(0.5, gt=0, unit="px")
    #: Largest fraction of the blob's outline pixels outside the fitted circle: an
    #: occluder only takes pixels away, so outline outside the circle belongs to
    #: something else (a look-alike merged with the marker, a blob that is not round).
    max_outside: float = setting(0.06, ge=0, le=1)
    #: Largest hidden fraction (1 - visible area / fitted circle's area) still measured.
    #: 0.46: at half hidden the twin's largest errors reach 1 px with sigmas near 0.2 px;
    #: up to 40 % they stay below 0.5 px (tools/bench_occlusion). The estimate of the
    #: fraction is good to ~0.02, so 40 % cases pass and 50 % ones mostly do not.
    max_hidden: float = setting(0.46, ge=0, le=1)
    #: Largest reported 1-sigma (px per coordinate) of a valid estimate: a fit this
    #: uncertain is refused as too uncertain. 2 px: under lab images a point is less
    #: certain, not absent (a whole marker after defocus and JPEG 75 under a lamp reports
    #: ~0.5 px, a partly hidden one up to ~1 px), so it is reported with its sigma and the
    #: controller decides what to trust (kb's trust_sigma_px); only an estimate whose
    #: 95 % region spans several pixels is refused.
    max_sigma: float = setting(2.0, gt=0, unit="px")
    #: The tracker's radius (from recent whole views) enters the fit as a prior with this
    #: relative 1-sigma: the marker's depth changes a few per cent between two views.
    radius_prior: float = setting(0.04, gt=0)
    #: A fitted radius further than this (relative) from the tracker's: a look-alike of
    #: another size, or a jump in depth (flagged as size; re-learned if it persists).
    radius_tolerance: float = setting(0.25, gt=0, lt=1)
    #: A partly hidden marker's fitted radius further than this (relative) from the
    #: tracker's: the arc's circle is wrong and its centre with it (refused). 0.05: the
    #: twin's estimates with 0.5 px or more error had radii 5-10 % off; most good ones
    #: within 4 %. The marker's depth changes far less between two views of a grasp.
    partial_radius_tolerance: float = setting(0.05, gt=0, lt=1)
    #: Views whose rays agree with one circle on at least this fraction teach the tracker
    #: the radius and the fill (whole views; 0.8: a sliver hidden still gives the radius
    #: to a few hundredths of a pixel).
    learn_arc: float = setting(0.8, gt=0, le=1)
    #: The fill the tracker learns (mask pixels per pi radius^2 of whole views) is kept
    #: within this range: whole markers' masks cover 0.85-1.1 of their fitted circle on
    #: the twin's renders, sharp or blurred and compressed; a view outside it was not
    #: the marker alone.
    fill_range: tuple[float, float] = setting((0.7, 1.3), gt=0)
    #: Uncertainty model (vision.sphere.model_sigma): sigma^2 = floor^2 + (gain * fit)^2
    #: + (slope * hidden)^2 + (blur * rms * max(edge width - sharp_edge, 0) * (1 +
    #: blur_hidden * hidden))^2 + (shade * shading * edge width)^2 + (radius * shift)^2.
    #: Fitted by maximum likelihood (vision.calibrate; ``python -m tools.bench_occlusion
    #: --fit``) to 14000 estimates on the twin's renders: painted occluders 0-40 % and the
    #: arm's own, every effect, and views under the realistic scene's lamp with its camera
    #: (defocus 1, noise 3, JPEG 75) and a harder one (1.25, 5, JPEG 60). The real rms
    #: error per coordinate then lies within 0.87-1.12 of the mean sigma for every effect
    #: (0.95-0.99 for the default scene's sharp renders, 0.87-0.98 blurred or compressed,
    #: 1.01-1.12 under the lamp); tools/bench_occlusion prints both per hidden fraction.
    #: floor: what no fit residual shows (the renderer's rasterisation).
    sigma_floor: float = setting(0.067, gt=0, unit="px")
    #: gain: the fit's own covariance (independent residuals) understates the error of
    #: rasterised outlines, whose residuals are correlated along the arc.
    sigma_gain: float = setting(1.15, ge=0)
    #: slope: px per unit hidden fraction not already in the fit's covariance.
    sigma_hidden: float = setting(0.26, ge=0, unit="px")
    #: The twin's sharp renders have a 25-75 % edge width of ~0.8 px (from the slope at
    #: the crossing); defocus (1.25 px) widens it to ~1.7 px and JPEG 60 to ~2.3 px.
    sharp_edge: float = setting(0.8, ge=0, unit="px")
    #: blur, blur_hidden: compression and defocus let the colours of neighbours shift the
    #: outline, more so on a short arc: px per px of residual and of extra edge width.
    sigma_blur: float = setting(0.93, ge=0)
    blur_hidden: float = setting(0.9, ge=0)
    #: shade: an unevenly lit marker (a lamp to one side) under blurred or compressed
    #: edges: the lit side's edge reads further out, the dark side's further in, which
    #: shifts the centre toward the light by about this times the shading (first
    #: harmonic of the edge's interior level, relative: ~0.13 under the default scene's
    #: soft light, ~0.3-0.4 under the realistic scene's lamp) times the edge width.
    sigma_shade: float = setting(0.16, ge=0)
    #: What of that shift is predictable is taken off the centre: this times the shading
    #: vector (toward the lit side) times the edge width beyond sharp_edge (px). 0.63: the
    #: least-squares factor on the twin's estimates (tools/bench_occlusion views under the
    #: realistic scene's lamp with its camera: rms error 0.41 -> 0.34 px; the default
    #: scene's soft light: unchanged).
    shade_correction: float = setting(0.63, ge=0)
    #: radius: a partly hidden marker whose arc's circle disagrees with the tracker's
    #: radius is refitted with the radius held; this times the shift between the two
    #: centres (px) is one more term of its sigma.
    sigma_radius: float = setting(0.41, ge=0)


@dataclass(frozen=True)
class TrackerConfig:
    """Window tracking around the last position, with full-frame fallback."""

    #: Smallest side (px) of the square search window around the last position.
    window: int = setting(64, gt=0, unit="px")
    #: The window is at least the last blob's larger bbox side plus this margin (px) on
    #: each side: how far the target may move between two frames and stay tracked.
    margin: int = setting(24, ge=0, unit="px")
    #: After a prediction moved the window (:meth:`vision.track.Tracker.predict`), the
    #: last sighting still counts for continuity for this many updates (looks): a few
    #: relooks at one pose, not a stale place after several motions. On the realistic
    #: scene's renders a step whose prediction was 22 px off, the marker 3 px from where
    #: it was seen and a look-alike 29 px from the prediction, ended a grasp as ambiguous.
    seen_updates: int = setting(4, ge=0)
    #: Valid areas remembered to estimate the expected area (median), per camera.
    area_history: int = setting(5, ge=1)
    #: After this many consecutive "area too small/large" flags whose areas agree with
    #: each other (and whose shape checks pass), accept the new size as the expected one
    #: (the target changed depth, not occlusion). 0 disables re-learning.
    relearn_after: int = setting(4, ge=0)
    #: Areas agree for re-learning if max/min is below this.
    relearn_spread: float = setting(1.15, ge=1)
    #: A target at rest (``at_rest``) re-learns a new size only if its length and width
    #: changed by the same factor as the square root of its area, within this (relative):
    #: a change of depth scales all three alike, a partial occlusion does not. 0.08: twice
    #: the spread of whole objects' length/width ratios over the turret's rotation.
    relearn_scale_tolerance: float = setting(0.08, gt=0)
    #: After the cameras turned round a target at rest (:meth:`vision.track.Tracker.
    #: expect_rescale`) its depth-invariant shape check (``shape_fraction``) loosens to
    #: this for the next view, which then teaches the size and shape afresh: the turn
    #: changes the angle the object is seen from, not only its distance. On the held-out
    #: labs a cylinder flagged as partly hidden while the waist turned read 0.82-0.90 of
    #: its old shape from every pose after (the arm well clear, from above and from the
    #: ready height), and the approach stalled on a carried point 10 to 500 px off.
    turned_shape_fraction: float = setting(0.75, ge=0, le=1)
    #: A non-sphere's edge width (its sigma's blur term) is measured again after this
    #: many updates: it is the camera's focus and compression, which change slowly (a
    #: scene event), and measuring it every frame would double the object's tracked cost.
    edge_every: int = setting(10, ge=1)
    #: What a target looks like, kept across resets (:mod:`vision.lookalike`): the
    #: colours and shapes of this many recent valid sightings ...
    appearance_history: int = setting(20, ge=1)
    #: ... of which this many make a learned colour / shape (fewer: the configured colour).
    appearance_min: int = setting(3, ge=1)
    #: Look-alikes stand still: a candidate within ``static_px`` (and ``static_area``
    #: times the area) of where a candidate stood at the first looks of this many earlier
    #: grasps, never chosen there, is a fixed look-alike. One: the object is placed anew
    #: every grasp, so a candidate where one stood last grasp is not it. 3 px: the ready
    #: pose repeats to a fraction of a pixel in the images; a new placement lands that
    #: close to an old one rarely, and then only a tie is decided by it.
    static_grasps: int = setting(1, ge=1)
    static_px: float = setting(3.0, gt=0, unit="px")
    static_area: float = setting(1.25, ge=1)
    #: Places remembered (the least seen is forgotten first).
    spots_kept: int = setting(64, ge=1)
    #: First looks' choices remembered, and how near one a candidate must be to count as
    #: at home (the object: where the arm reaches; the marker: its ready pose). 48 px:
    #: about a tenth of the image, the spacing of a few dozen placements over the region.
    homes_kept: int = setting(50, ge=1)
    home_px: float = setting(48.0, gt=0, unit="px")
    #: A non-sphere's shape ratios within this (relative) of the learned ones fit it.
    #: 0.1: the object's vary by +-5 % over its placements; the realistic scene's cylinder
    #: and box look-alikes' area / width**2 lies 10-20 % below it.
    shape_tolerance: float = setting(0.1, gt=0)


@dataclass(frozen=True)
class StereoConfig:
    """Pairing of the two cameras' frames."""

    #: Two frames pair if their timestamps differ by at most this (s).
    tolerance: float = setting(0.02, ge=0, unit="s")
    #: Default time to wait for a fresh pair (s).
    timeout: float = setting(1.0, gt=0, unit="s")
    #: Frames buffered per camera by the grabber threads.
    buffer: int = setting(8, ge=1)
    #: How long a grabber thread's single read may block before it re-checks for stop (s).
    poll: float = setting(0.1, gt=0, unit="s")


@dataclass(frozen=True)
class VisionConfig:
    """The whole vision configuration."""

    gripper: TargetConfig = field(default_factory=default_gripper)
    object: TargetConfig = field(default_factory=default_object)
    sphere: SphereFitConfig = field(default_factory=SphereFitConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    #: Nominal (width, height) until the first frame says otherwise.
    image_size: tuple[int, int] = setting(NOMINAL_IMAGE_SIZE, gt=0, unit="px")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, origin: str = "", section: str = "") -> VisionConfig:
        """Defaults overridden by a TOML-shaped mapping; :class:`ConfigError` for unknown
        keys, wrong types and values out of range (naming ``origin``, a file, and the key).
        ``section``: the table ``data`` came from, for the messages (``vision``)."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{origin or 'vision settings'}: expected a table, got {data!r}")
        base = cls()
        targets = {key: _target_from(getattr(base, key), data[key], origin, f"{section}.{key}" if section else key)
                   for key in TARGETS if key in data}
        rest = {k: v for k, v in data.items() if k not in TARGETS}
        return dataclasses.replace(build(cls, rest, origin=origin, section=section, base=base), **targets)

    def to_dict(self) -> dict[str, Any]:
        """The TOML-shaped mapping (inverse of :meth:`from_dict`)."""
        out: dict[str, Any] = {}
        for key in TARGETS:
            t: TargetConfig = getattr(self, key)
            d = {k: v for k, v in dataclasses.asdict(t).items() if k not in TARGET_CODE_FIELDS and k not in RETIRED_KEYS}
            colour = {k: list(getattr(t.colour, k)) for k in COLOUR_KEYS}
            chroma = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(t.chroma).items()}
            d = {"colour_model": d.pop("colour_model"), **chroma, **colour, **d}
            out[key] = {k: v for k, v in d.items() if v is not None}
        out["sphere"] = dataclasses.asdict(self.sphere)
        out["tracker"] = dataclasses.asdict(self.tracker)
        out["stereo"] = dataclasses.asdict(self.stereo)
        out["image_size"] = list(self.image_size)
        return out


def _target_from(base: TargetConfig, values: Any, origin: str, section: str) -> TargetConfig:
    """``base`` with a target's table applied: its HSV keys to the HSV range, its chroma
    keys to the chromaticity range, the rest to the TargetConfig fields. A table that
    sets HSV keys and no ``colour_model`` (written before the chroma model) keeps the
    ``hsv`` model."""
    where = f"{origin + ': ' if origin else ''}[{section}]"
    if not isinstance(values, Mapping):
        raise ConfigError(f"{origin + ': ' if origin else ''}{section}: expected a table, got {values!r}")
    known = COLOUR_KEYS + CHROMA_KEYS + tuple(f.name for f in dataclasses.fields(TargetConfig) if f.name not in TARGET_CODE_FIELDS)
    unknown = sorted(set(values) - set(known))
    if unknown:  # checked here so that the message lists the colour keys too
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(known)}")
    for key in sorted(set(values) & set(RETIRED_KEYS)):
        log.warning("%s %s is no longer used: %s", where, key, RETIRED_KEYS[key])
    colour = build(HSVRange, {k: v for k, v in values.items() if k in COLOUR_KEYS}, origin=origin, section=section, base=base.colour)
    chroma = build(ChromaRange, {k: v for k, v in values.items() if k in CHROMA_KEYS}, origin=origin, section=section, base=base.chroma)
    fields = {k: v for k, v in values.items() if k not in COLOUR_KEYS and k not in CHROMA_KEYS}
    if "colour_model" not in fields and any(k in values for k in COLOUR_KEYS):
        if any(k in values for k in CHROMA_KEYS):
            raise ConfigError(f"{where}: both HSV keys ({', '.join(k for k in COLOUR_KEYS if k in values)}) and chroma keys "
                              f"({', '.join(k for k in CHROMA_KEYS if k in values)}): say which to use with colour_model = \"hsv\" or \"chroma\"")
        fields["colour_model"] = "hsv"
    return dataclasses.replace(build(TargetConfig, fields, origin=origin, section=section, base=base, skip=TARGET_CODE_FIELDS),
                               colour=colour, chroma=chroma)


def load_config(path: str | Path) -> VisionConfig:
    """A :class:`VisionConfig` from a TOML file (missing keys keep their defaults); a
    :class:`ConfigError` naming the file and the key when something does not fit."""
    data = load_toml(path)
    if "vision" in data:
        return VisionConfig.from_dict(data["vision"], origin=str(path), section="vision")
    return VisionConfig.from_dict(data, origin=str(path))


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
