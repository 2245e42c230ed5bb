"""Saturated blobs of one image, of any hue: what the appearance learner
(:mod:`vision.appearance`) watches move, with no colour known beforehand.

A pixel is *saturated* when its normalised chromaticity ``(R, G, B) / (R + G + B)``
lies at least ``SATURATED_MIN`` from grey ``(1/3, 1/3, 1/3)`` and it is bright enough
for that chromaticity to be more than noise. Two saturated pixels side by side whose
hues differ by more than ``HUE_EDGE`` are cut apart, so a marker touching a look-alike
of another hue stays a blob of its own. Each connected component is measured by the
detector's own :func:`vision.candidates.judge` (area, centroid, interior chromaticity,
aspect, extent, solidity, whether it touches the border), with checks so loose that
only specks are dropped: whether a blob is a target is the learner's question.

Imports ``candidates`` and ``config`` of this package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .candidates import Candidate, judge
from .config import GREY_CHROMA, HUE_MAX, ChromaRange, HSVRange, TargetConfig

#: Smallest distance from grey in chromaticity of a saturated pixel. 0.15: unsaturated
#: things (HSV saturation below 0.25, the twin's table, arm and walls) lie within 0.08
#: of grey whatever their hue; a saturated marker (HSV saturation 0.5 or more) lies at
#: 0.16 (yellow, the hue nearest grey) to 0.4 and more.
SATURATED_MIN = 0.15
#: Smallest channel sum (R + G + B, grey levels) of a saturated pixel. 60 (a mean channel
#: of 20): with 2 grey levels of pixel noise a darker pixel's chromaticity scatters 0.03
#: and more, a fifth of SATURATED_MIN.
DARK_SUM = 60.0
#: Neighbouring saturated pixels whose hues differ by more than this (OpenCV's hue
#: units, degrees / 2) are cut apart. 15 (30 degrees): noise moves a saturated pixel's
#: hue by a few degrees, shading not at all; targets and look-alikes to be told apart
#: differ by more.
HUE_EDGE = 15
#: Components smaller than this (px) are specks, not blobs: the detector's smallest
#: marker (``min_area`` 12 px, ~4 px across).
MIN_BLOB_PX = 12
#: A blob's colour is the mean chromaticity of at least this many interior pixels
#: (its mask eroded by one), as the detector measures a candidate's
#: (``colour_min_px``).
MIN_INTERIOR_PX = 8

#: The detector's blob checks made loose: every component of MIN_BLOB_PX or more is
#: measured and none is rejected for its shape (the hue range is unused: the chroma model
#: is in force and the mask is made here).
_MEASURE = TargetConfig(name="saturated blob", colour=HSVRange(hue=(0, HUE_MAX)), shape="blob", noise_area=MIN_BLOB_PX,
                        min_area=MIN_BLOB_PX, max_area=10**9, max_aspect=math.inf, min_extent=0.0, min_solidity=0.0,
                        colour_min_px=MIN_INTERIOR_PX)


@dataclass(frozen=True)
class Blob:
    """One saturated blob: the detector's measures of it, and its pixels."""

    candidate: Candidate
    #: uint8 mask (1 inside) of the blob's bounding box; its pixel (0, 0) is image pixel
    #: ``corner``.
    mask: np.ndarray = field(repr=False, compare=False)
    #: Area / area of the smallest circle round it: ~0.9 for a disc, less for anything else.
    roundness: float = 0.0

    @property
    def centroid(self) -> tuple[float, float]:
        return self.candidate.centroid

    @property
    def area(self) -> int:
        return self.candidate.area

    @property
    def chroma(self) -> tuple[float, float]:
        assert self.candidate.chroma is not None  # find_blobs keeps only blobs with a colour
        return self.candidate.chroma

    @property
    def corner(self) -> tuple[int, int]:
        return self.candidate.bbox[0], self.candidate.bbox[1]

    @property
    def whole(self) -> bool:
        """Not touching the image border (else it may be cut off)."""
        return not any(kind == "border" for kind, _ in self.candidate.problems)

    def contains(self, u: float, v: float) -> bool:
        """True if image point (u, v) lies on one of the blob's pixels."""
        x, y = round(u) - self.corner[0], round(v) - self.corner[1]
        h, w = self.mask.shape
        return 0 <= x < w and 0 <= y < h and bool(self.mask[y, x])


@dataclass(frozen=True)
class View:
    """One sighting of a blob: the blob and the image (BGR uint8) it was found in."""

    image: np.ndarray
    blob: Blob


def saturated_mask(bgr: np.ndarray) -> np.ndarray:
    """uint8 mask (1 inside) of an image's saturated pixels, cut apart where the hue
    jumps (see the module's description)."""
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise ValueError(f"expected a BGR uint8 image (H, W, 3), got {bgr.dtype} {bgr.shape}")
    img = bgr.astype(np.float32)
    total = img.sum(axis=2)
    chroma = img / np.maximum(total, 1.0)[..., None]
    far = np.sqrt(((chroma - GREY_CHROMA) ** 2).sum(axis=2))
    sat = (far >= SATURATED_MIN) & (total >= DARK_SUM)
    hue = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)[..., 0].astype(np.int16)
    cut = np.zeros_like(sat)
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        d = np.abs(hue[tuple(a)] - hue[tuple(b)])
        jump = (np.minimum(d, HUE_MAX + 1 - d) > HUE_EDGE) & sat[tuple(a)] & sat[tuple(b)]
        cut[tuple(a)] |= jump
        cut[tuple(b)] |= jump
    return (sat & ~cut).astype(np.uint8)


def find_blobs(bgr: np.ndarray, within: ChromaRange | None = None) -> list[Blob]:
    """The image's saturated blobs of MIN_BLOB_PX or more whose interior colour can be
    measured, largest first; only of the pixels ``within`` passes, if given (a known
    colour split from a touching look-alike of a paler shade of its hue)."""
    mask = saturated_mask(bgr)
    if within is not None:
        mask &= within.mask(bgr) > 0
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    size = (bgr.shape[1], bgr.shape[0])
    out: list[Blob] = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < MIN_BLOB_PX:
            continue
        cand = judge(labels, stats, cents, i, (0, 0), _MEASURE, None, None, size, None, bgr)
        if cand.chroma is None:
            continue
        x, y, w, h = cand.bbox
        comp = (labels[y : y + h, x : x + w] == i).astype(np.uint8)
        contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        _, radius = cv2.minEnclosingCircle(max(contours, key=len))
        # Contour points are pixel centres: the blob's pixels reach half a pixel further.
        out.append(Blob(cand, comp, cand.area / (math.pi * (radius + 0.5) ** 2)))
    return sorted(out, key=lambda b: b.area, reverse=True)


def chroma_offset(chroma: tuple[float, float], reference: tuple[float, float]) -> tuple[float, float]:
    """How far ``chroma`` lies along the direction from grey to ``reference`` and to its
    side, both in units of the reference's distance from grey (1, 0: the same colour;
    0.6, 0: a paler one; 1, 0.5: a hue ~27 degrees off). The measure of
    :attr:`vision.config.TargetConfig.colour_tolerance`."""
    ex, ey = reference[0] - GREY_CHROMA, reference[1] - GREY_CHROMA
    dx, dy = chroma[0] - GREY_CHROMA, chroma[1] - GREY_CHROMA
    e2 = ex * ex + ey * ey
    if e2 <= 0:
        raise ValueError(f"reference chromaticity {reference} is grey: it has no direction")
    return (dx * ex + dy * ey) / e2, abs(dx * ey - dy * ex) / e2


def colour_distance(chroma: tuple[float, float], reference: tuple[float, float]) -> float:
    """The larger of ``chroma``'s offsets from ``reference`` along and to the side (see
    :func:`chroma_offset`): 0 for the same colour."""
    along, side = chroma_offset(chroma, reference)
    return max(abs(along - 1.0), side)


def hue_angle_deg(chroma: tuple[float, float], reference: tuple[float, float]) -> float:
    """The angle (degrees, 0..180) between the directions from grey to ``chroma`` and to
    ``reference`` in the chromaticity plane: how far apart two colours' hues are, whatever
    their saturation (a paler shade of one hue: about 0)."""
    ax, ay = chroma[0] - GREY_CHROMA, chroma[1] - GREY_CHROMA
    bx, by = reference[0] - GREY_CHROMA, reference[1] - GREY_CHROMA
    if (ax == 0 and ay == 0) or (bx == 0 and by == 0):
        raise ValueError("a grey chromaticity has no hue")
    return abs(math.degrees(math.atan2(ax * by - ay * bx, ax * bx + ay * by)))

