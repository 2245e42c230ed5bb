"""A target's appearance learned from images (:class:`TargetModel`): fitted to views of
it (:func:`fit_model`), written as the detector's :class:`~vision.config.TargetConfig`,
and followed through slow changes of the light (:func:`follow`, :class:`LossWatch`).

**Fit.** Each view is one blob of the target in one image (from
:mod:`vision.appearance`, which finds them by motion). From the views:

* *colour*: the median over the views of each blob's interior mean chromaticity (as the
  detector measures a candidate's); its *scatter* is the largest offset of a view's
  colour from it (:func:`vision.saturated.colour_distance`): lit and shaded views,
  both cameras;
* *spread*: the interior pixels' sideways offset per unit along the grey-to-colour
  line (the chroma model's ``chroma_spread``), 99th percentile with a margin;
* *edge threshold* (``chroma_min``): an edge pixel half covered by the target lies
  ``S_t / (S_t + S_b)`` of the way from grey to its colour, ``S`` the channel sums of
  the target's interior and of the background round it: the mask's outline then runs
  at half coverage whatever the target's brightness against its background;
* *brightness*: the interior's colour signal (5th..95th percentile) and a floor of three
  times the pixel noise (measured by the learner between looks), kept well below the
  darkest interior so a dimmer light still passes;
* *size and shape*: the whole views' areas, and whether they are round in the median (a
  sphere: measured from its outline by :mod:`vision.sphere`) or not (a blob: by its
  centroid), with their aspect, extent and solidity.

**Following the light.** :func:`follow` moves the colour and the brightness a fraction
``FOLLOW_RATE`` towards a confident detection's pixels: never from pixels further than
``FOLLOW_GATE`` from the model's colour (a look-alike, or a change too sudden) nor further
than ``FOLLOW_DRIFT_MAX`` from what was learned (look-alikes of other hues stay out);
:class:`LossWatch` says when a change lost both targets and calls for relearning.

Imports ``config``, ``detect`` (the detection type), ``lookalike`` and ``saturated`` of
this package.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .config import ChromaRange, Shape, TargetConfig
from .detect import Detection
from .lookalike import _erode
from .saturated import MIN_BLOB_PX, MIN_INTERIOR_PX, View, colour_distance

log = logging.getLogger(__name__)

#: The spread is this times the 99th percentile of the interior pixels' sideways offset.
SPREAD_MARGIN = 1.5
#: ... but at least this: a white-balance shift of 10 % on one channel moves a saturated
#: colour up to 0.17 of its distance from grey sideways (yellow under a red cast), and a
#: shaded pixel's noise adds ~0.1. 0.35, the built-in detector's: at 0.3 the held-out
#: lab's marker lost shaded edge pixels and its centre 30 mm over the object erred 0.88 px
#: median, 1.41 px at the 90th percentile (0.68 and 1.18 at 0.35 with the edge floor
#: below; built-in colours 0.64 and 1.01) ...
SPREAD_MIN = 0.35
#: ... and at most this (~29 degrees about grey): targets and look-alikes 60 degrees
#: apart in hue stay out of each other's masks.
SPREAD_MAX = 0.55
#: The edge threshold (see the module's description) is kept within this range: below
#: it a tinted table's pixels pass and, measured from a learned colour paler than the
#: paint (lit and shaded views' median), the mask takes the blurred rim the sphere fit
#: then misplaces (the held-out lab's learned 0.33-0.39 put the marker's centre further
#: off than the built-in 0.4, above); above it a dark target's shaded edge is lost.
CHROMA_MIN_RANGE = (0.4, 0.6)
#: The brightness floor is this many times the pixel noise: the default's 6 grey levels
#: over the twin's 2 ...
FLOOR_NOISE = 3.0
#: ... at least this (grey levels; an 8-bit image's own quantisation) ...
FLOOR_MIN = 2.0
#: ... and at most this fraction of the interior's 5th-percentile colour signal: a light
#: 30 % dimmer (or half as bright) still leaves the target's darkest pixels above it.
FLOOR_DARK = 0.35
#: Interior percentiles reported as the brightness range.
BRIGHTNESS_PCT = (5.0, 95.0)
#: A target's blob area may lie within its learned range narrowed by this factor below
#: (a partly hidden view has fewer px; a lab's workspace may span more depth) ...
AREA_BAND = 8.0
#: ... and widened by this factor above: on the twin the marker's image spans 170-470 px
#: between the ready pose and grasp heights over the placement region, 1.6x the largest
#: the learning motions see at the ready pose; a look-alike sphere twice the marker's
#: size (four times its area) at the same depth is too big.
AREA_BAND_ABOVE = 3.5
#: A target whose whole views fill at least this much of their smallest enclosing circle
#: and have principal axes within ROUND_ASPECT, in the median (a finger in front of the
#: marker makes a few views less round, not most), is round (a sphere): a disc fills ~0.9
#: (pixelated), a cylinder seen at an angle ~0.77 with axes 1.3 : 1.
ROUND_MIN = 0.8
ROUND_ASPECT = 1.15
#: A blob target's shape checks are loosened (never tightened) to let every view pass
#: with this margin: its aspect times it, its extent divided by it ...
SHAPE_SLACK = 1.25
#: ... its solidity less this.
SOLIDITY_SLACK = 0.1
#: The colour tolerance (look-alikes' blob colours) is this times the views' scatter ...
TOLERANCE_MARGIN = 2.0
#: ... at least this: the detector's default, measured on the twin's lab renders (a
#: target's blobs within 0.03 of its colour sideways, 0.93-1.0 of the way). A sudden
#: white-balance shift of 10 % on one channel moves a colour up to 0.17 (yellow under a
#: red cast): the pixel test still passes it (SPREAD_MIN), the blob test of a first look
#: not until :func:`follow` or the tracker has seen the change ...
TOLERANCE_MIN = 0.15
#: ... and at most this: on the realistic scene's renders a look-alike's highlights, split
#: from it by the detector (``split_contrast``), lie 0.2-0.25 paler than the marker's
#: colour and became its rival at 0.2; its whole look-alikes lie 0.33 paler.
TOLERANCE_MAX = 0.18
#: Where the learner saw look-alikes of a target's hue, paler than it by a gap (their
#: blobs' colours, in the fraction of the way from grey), the tolerance stops this share of
#: the way to them: the harsh lab's marker reads 0.97-0.99 of the way to its colour, its
#: look-alikes 0.79-0.83, the default tolerance (0.15) stops at 0.85, within their noise.
LOOKALIKE_SHARE = 0.5
#: ... but never below this: the views of one target differ by up to ~0.05 (two stations'
#: light, both cameras).
TOLERANCE_FLOOR = 0.07
#: A detection's colour moves the model this fraction of the way: one noisy frame moves it
#: little, a changed light is followed within ~10 detections.
FOLLOW_RATE = 0.2
#: A detection whose colour lies further than this from the model's (colour_distance)
#: is not followed: a sudden white-balance shift of 10 % on one channel moves a colour up
#: to 0.17, the realistic scene's nearest whole look-alikes lie 0.33 off.
FOLLOW_GATE = 0.25
#: The followed colour stays within this of the learned one (colour_distance): a white
#: balance drifting further, or a look-alike, is not followed; relearn instead.
FOLLOW_DRIFT_MAX = 0.35
#: Observations in a row that lose both targets in both cameras before relearning is
#: called for: one frame may be a glitch (a flash, a dropped frame), three are a change.
RELEARN_AFTER = 3


@dataclass(frozen=True)
class TargetModel:
    """A target's learned appearance (see the module's description for each figure)."""

    name: str
    #: (r, g) chromaticity now (followed) and as learned (the bound of following).
    chroma: tuple[float, float]
    learned_chroma: tuple[float, float]
    scatter: float
    spread: float
    chroma_min: float
    #: Pixel noise (grey levels, 1 sigma) measured between looks; None if not measured.
    noise: float | None
    #: The floor the noise asks for (FLOOR_NOISE x noise, else the base's), and the one in
    #: force: kept below the interior's darkest part (FLOOR_DARK).
    noise_floor: float
    brightness_floor: float
    #: The interior's colour signal, 5th..95th percentile (grey levels).
    brightness: tuple[float, float]
    #: Smallest and largest area (px) of the whole views.
    area: tuple[int, int]
    shape: Shape
    #: Largest aspect, smallest extent and solidity of the whole views.
    aspect: float
    extent: float
    solidity: float
    views: int
    #: How far short of the target's colour (fraction of its distance from grey) the
    #: nearest look-alike of its hue the learner saw lies (None: none seen).
    lookalike_gap: float | None = None

    @property
    def colour_tolerance(self) -> float:
        """How far a candidate's blob colour may lie off the target's (see TOLERANCE_*):
        from the views' scatter, and kept within halfway to the nearest look-alike seen
        (LOOKALIKE_SHARE of the gap; not below TOLERANCE_FLOOR)."""
        tol = min(max(TOLERANCE_MARGIN * self.scatter, TOLERANCE_MIN), TOLERANCE_MAX)
        if self.lookalike_gap is not None:
            tol = min(tol, max(LOOKALIKE_SHARE * self.lookalike_gap, TOLERANCE_FLOOR))
        return tol

    def chroma_range(self) -> ChromaRange:
        """The chroma model's pixel test for this target."""
        return ChromaRange(chroma=(round(self.chroma[0], 4), round(self.chroma[1], 4)), chroma_min=round(self.chroma_min, 3),
                           chroma_spread=round(self.spread, 3), brightness_floor=round(self.brightness_floor, 2))

    def target_config(self, base: TargetConfig) -> TargetConfig:
        """``base`` (its name, blob checks, centroid and edge settings) with what was learned."""
        fields: dict = {"shape": self.shape, "min_area": max(MIN_BLOB_PX, int(self.area[0] / AREA_BAND)),
                        "max_area": max(math.ceil(self.area[1] * AREA_BAND_ABOVE), base.min_area + 1),
                        "colour_tolerance": round(self.colour_tolerance, 3), "at_rest": self.name == "object"}
        if self.shape != "sphere":
            fields.update(max_aspect=round(max(base.max_aspect, self.aspect * SHAPE_SLACK), 2),
                          min_extent=round(min(base.min_extent, self.extent / SHAPE_SLACK), 2),
                          min_solidity=round(max(min(base.min_solidity, self.solidity - SOLIDITY_SLACK), 0.0), 2))
        return base.learned(self.chroma_range(), **fields)

    def summary(self) -> str:
        """One line for logs and the report."""
        return (f"{self.name}: chromaticity ({self.chroma[0]:.4f}, {self.chroma[1]:.4f}) scatter {self.scatter:.3f}, spread "
                f"{self.spread:.2f}, edge at {self.chroma_min:.2f} of the way, brightness {self.brightness[0]:.0f}-"
                f"{self.brightness[1]:.0f} (floor {self.brightness_floor:.1f}), area {self.area[0]}-{self.area[1]} px, "
                f"{self.shape}, {self.views} views, colour tolerance {self.colour_tolerance:.3f}"
                + ("" if self.lookalike_gap is None else f" (a look-alike {self.lookalike_gap:.2f} paler seen)"))


def _interior(view: View) -> np.ndarray:
    """The BGR pixels (N, 3 float64) of a view's blob eroded by one pixel."""
    x, y = view.blob.corner
    h, w = view.blob.mask.shape
    inner = _erode(view.blob.mask) > 0
    return view.image[y : y + h, x : x + w][inner].astype(np.float64)


def _ring_sum(view: View) -> float:
    """Median channel sum of the background round a blob (a ring 2-4 px outside it)."""
    x, y = view.blob.corner
    h, w = view.blob.mask.shape
    H, W = view.image.shape[:2]
    pad = 4
    x0, y0, x1, y1 = max(x - pad, 0), max(y - pad, 0), min(x + w + pad, W), min(y + h + pad, H)
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    m[y - y0 : y - y0 + h, x - x0 : x - x0 + w] = view.blob.mask
    ring = (cv2.dilate(m, np.ones((2 * pad + 1,) * 2, np.uint8)) > 0) & ~(cv2.dilate(m, np.ones((5, 5), np.uint8)) > 0)
    px = view.image[y0:y1, x0:x1][ring]
    return float(np.median(px.sum(axis=1))) if len(px) else math.nan


def _pixel_offsets(px: np.ndarray, test: ChromaRange) -> tuple[np.ndarray, np.ndarray]:
    """Each BGR pixel's fraction of the way from grey to ``test``'s colour and its
    sideways offset in the same unit (the chroma model's two measures)."""
    along, side = test._axes()
    total = np.maximum(px.sum(axis=1), 1.0)
    return px @ along / total, px @ side / total


def fit_model(name: str, views: Sequence[View], *, noise: float | None = None,
              base_floor: float = ChromaRange().brightness_floor) -> TargetModel:
    """A target's appearance from views of it (see the module's description). ``noise``:
    the images' pixel noise (grey levels, 1 sigma) if measured, else the floor is
    ``base_floor`` (still kept below the target's darkest interior)."""
    views = [v for v in views if v.blob.candidate.chroma is not None]
    if not views:
        raise ValueError(f"{name}: no view to learn its appearance from")
    colours = np.array([v.blob.chroma for v in views])
    chroma = (float(np.median(colours[:, 0])), float(np.median(colours[:, 1])))
    scatter = max(colour_distance(tuple(c), chroma) for c in colours)
    test = ChromaRange(chroma=chroma)
    pixels = [_interior(v) for v in views]
    px = np.concatenate([p for p in pixels if len(p)])
    along, side = _pixel_offsets(px, test)
    ok = along > 0
    spread = float(np.clip(np.percentile(np.abs(side[ok]) / along[ok], 99.0) * SPREAD_MARGIN, SPREAD_MIN, SPREAD_MAX))
    ratios = [float(np.median(p.sum(axis=1))) / (float(np.median(p.sum(axis=1))) + ring)
              for v, p in zip(views, pixels) if len(p) and math.isfinite(ring := _ring_sum(v))]
    chroma_min = float(np.clip(np.median(ratios), *CHROMA_MIN_RANGE)) if ratios else test.chroma_min
    signal = along * px.sum(axis=1) / 3.0
    lo, hi = (float(x) for x in np.percentile(signal, BRIGHTNESS_PCT))
    noise_floor = max(FLOOR_NOISE * noise if noise is not None else base_floor, FLOOR_MIN)
    whole = [v.blob for v in views if v.blob.whole] or [v.blob for v in views]
    round_ = (float(np.median([b.roundness for b in whole])) >= ROUND_MIN
              and float(np.median([b.candidate.aspect for b in whole])) <= ROUND_ASPECT)
    model = TargetModel(name, chroma, chroma, scatter, spread, chroma_min, noise, noise_floor, _floor(noise_floor, lo), (lo, hi),
                        (min(b.area for b in whole), max(b.area for b in whole)), "sphere" if round_ else "blob",
                        max(b.candidate.aspect for b in whole), min(b.candidate.extent for b in whole),
                        min(b.candidate.solidity for b in whole), len(views))
    log.debug("learned %s", model.summary())
    return model


def _floor(noise_floor: float, dark: float) -> float:
    """The brightness floor: what the noise asks for, kept below the darkest interior."""
    return float(min(noise_floor, max(FLOOR_DARK * dark, FLOOR_MIN)))


@dataclass(frozen=True)
class Followed:
    """What :func:`follow` made of one detection: the model after it, whether it moved,
    and why not (or that it reached the bound of following)."""

    model: TargetModel
    moved: bool
    reason: str = ""

    @property
    def at_bound(self) -> bool:
        """The followed colour reached FOLLOW_DRIFT_MAX from the learned one: relearn."""
        return colour_distance(self.model.chroma, self.model.learned_chroma) >= FOLLOW_DRIFT_MAX - 1e-9


def detection_pixels(image: np.ndarray, detection: Detection, target: TargetConfig) -> np.ndarray:
    """The BGR pixels (N, 3) of a valid detection's blob interior: the target's colour
    mask within the blob's box, its largest component eroded by one pixel."""
    if not detection.valid or detection.bbox is None:
        raise ValueError(f"{detection.target}: only a valid detection's pixels can be followed ({detection.kind})")
    x, y, w, h = detection.bbox
    mask = (target.classifier.mask(image[y : y + h, x : x + w]) > 0).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros((0, 3), image.dtype)
    comp = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    return image[y : y + h, x : x + w][_erode(comp) > 0]


def follow(model: TargetModel, pixels: np.ndarray) -> Followed:
    """``model`` moved towards the colour and brightness of a confident detection's
    interior ``pixels`` (BGR, N x 3; :func:`detection_pixels`), within bounds (see the
    module's description). Pure: the caller keeps the model it returns."""
    px = np.asarray(pixels, np.float64).reshape(-1, 3)
    if len(px) < MIN_INTERIOR_PX:
        return Followed(model, False, f"only {len(px)} interior pixels: too few to measure a colour")
    b, g, r = px.sum(axis=0)
    total = b + g + r
    if total <= 0:
        return Followed(model, False, "black pixels: no colour")
    seen = (float(r / total), float(g / total))
    off = colour_distance(seen, model.chroma)
    if off > FOLLOW_GATE:
        return Followed(model, False, f"colour ({seen[0]:.3f}, {seen[1]:.3f}) lies {off:.2f} from the model's, more than "
                                      f"{FOLLOW_GATE:g}: a look-alike or a change too sudden to follow, not followed")
    new = np.add(model.chroma, FOLLOW_RATE * np.subtract(seen, model.chroma))
    drift = colour_distance(tuple(new), model.learned_chroma)
    reason = ""
    if drift > FOLLOW_DRIFT_MAX:
        # Both offsets grow linearly along the line from the learned colour: scale back to the bound.
        new = np.add(model.learned_chroma, FOLLOW_DRIFT_MAX / drift * np.subtract(new, model.learned_chroma))
        reason = f"held at {FOLLOW_DRIFT_MAX:g} from the learned colour: relearn"
    chroma = (float(new[0]), float(new[1]))
    along, _ = _pixel_offsets(px, ChromaRange(chroma=chroma))
    lo, hi = np.percentile(along * px.sum(axis=1) / 3.0, BRIGHTNESS_PCT)
    brightness = (model.brightness[0] + FOLLOW_RATE * (float(lo) - model.brightness[0]),
                  model.brightness[1] + FOLLOW_RATE * (float(hi) - model.brightness[1]))
    return Followed(dataclasses.replace(model, chroma=chroma, brightness=brightness,
                                        brightness_floor=_floor(model.noise_floor, brightness[0])), True, reason)


@dataclass(frozen=True)
class LossWatch:
    """Counts observations in a row that lose both targets in both cameras; ``due`` once
    there were ``after`` of them (a sudden change of the light: relearn). Pure: ``seen``
    returns the next watch."""

    lost: int = 0
    after: int = RELEARN_AFTER

    def seen(self, gripper: Sequence[bool], object_: Sequence[bool]) -> LossWatch:
        """The watch after one observation: each target's per-camera validity."""
        both_lost = not any(gripper) and not any(object_)
        return dataclasses.replace(self, lost=self.lost + 1 if both_lost else 0)

    @property
    def due(self) -> bool:
        return self.lost >= self.after
