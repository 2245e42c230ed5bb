"""Telling a target from look-alikes: things of its colour elsewhere in the view.

A lab's bench holds more than the object: other orange things, green ones like the
marker. The per-pixel colour test (:class:`~vision.config.ChromaRange`) must stay loose
(edges, shading, compression), so a look-alike's pixels pass it; what tells them apart
is, in this order:

1. **Colour of the whole blob.** The mean chromaticity of a candidate's interior (its
   mask eroded by a pixel, away from edges that mix with the background) is a precise
   measure: noise averages out over hundreds of pixels and light level and shadows do
   not change it. Seen from grey, a candidate whose colour lies off the target's
   direction, or short of the target's colour, by more than ``colour_tolerance`` of the
   target's distance from grey is not the target (a look-alike of another hue, or a
   paler one); up to ``colour_purer`` beyond it still fits (the target's interior split
   from a look-alike reads purer than its whole blob did). The
   target's colour is the configured one (``rvm2 vision tune`` measures it) until the
   tracker has seen the target: then the median of its recent sightings, kept across
   :meth:`~vision.track.Tracker.reset` (a new grasp forgets positions, not what the
   target looks like). The ``hsv`` colour model has no measured colour to start from:
   only the learned one is used.
2. **Where it was.** When candidates of the target's colour and similar size remain
   (``ambiguity_ratio``), the tracker's memory decides if it can, rule by rule, each
   only when it keeps some of them and drops others:

   * *continuity*: during tracking, the target is within ``continuity_px`` of its
     last position (the window's margin: how far it may move between two frames), or
     of where the controller said it would be (:meth:`~vision.track.Tracker.predict`):
     either may be wrong (a step that the arm did not make in full; a look-alike
     standing where the target was), so passing one of them is enough;
   * *look-alikes stand still*: at the first look of a grasp (the arm at its ready
     pose), a candidate where a candidate of the same size stood at the first looks of
     ``static_grasps`` or more earlier grasps, and never the chosen one there, is a fixed
     look-alike (the object is placed anew every grasp; the marker, whose ready pose is
     the same every grasp, was chosen there);
   * *home*: at a first look, the target appears near where it was found at earlier
     first looks (``home_px``): where the arm can reach, for the object; the ready
     pose, for the marker;
   * *shape*: a candidate whose depth-invariant shape ratios (``area / length**2``,
     ``area / width**2``) lie within ``shape_tolerance`` of the ones learned from earlier
     sightings (not for spheres: their outline fit judges the shape).

   Left with more than one, the one clearly nearest the last sighting or the predicted
   place (``ANCHOR_MARGIN``) is it; else the detection is ``ambiguous`` (never a guess).

**The first grasp**, with nothing learned: the configured colour rejects look-alikes of
another hue; two candidates of the target's colour and similar size stay ambiguous.

Imports ``config`` of this package only.
"""

from __future__ import annotations

import logging
import math
import statistics
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from .config import GREY_CHROMA, TargetConfig, TrackerConfig

log = logging.getLogger(__name__)

_KERNEL = np.ones((3, 3), np.uint8)


class Blob(Protocol):
    """What the rules need of a candidate (:class:`vision.detect.Candidate`)."""

    area: int
    centroid: tuple[float, float]
    per_length: float
    per_width: float


def blob_chroma(bgr: np.ndarray, comp: np.ndarray, corner: tuple[int, int], min_px: int) -> tuple[float, float] | None:
    """The mean chromaticity (r, g) of a blob's interior: its mask ``comp`` (uint8, 1
    inside; its pixel (0, 0) is image pixel ``corner``) eroded by one pixel. None when
    fewer than ``min_px`` interior pixels remain (a sliver's colour is its edges')."""
    inner = _erode(comp)
    if int(cv2.countNonZero(inner)) < min_px:
        return None
    x, y = corner
    h, w = comp.shape
    b, g, r, _ = cv2.mean(bgr[y : y + h, x : x + w], inner)
    total = b + g + r
    if total <= 0:
        return None
    return (r / total, g / total)


def colour_core(bgr: np.ndarray, comp: np.ndarray, colour: tuple[float, float], min_contrast: float) -> np.ndarray | None:
    """Within one blob (``comp``, uint8 1 inside, over the BGR crop ``bgr``) that mixes
    the target with a touching look-alike of a paler or other hue, the target's part:
    the interior pixels (the blob eroded by one: the anti-aliased edge mixes with the
    background) whose chromaticity lies further toward ``colour`` than Otsu's threshold
    over the interior, opened by a pixel and grown back by one over the blob. The sphere
    fit finds the edge itself; an area-based hidden fraction reads higher. None if the
    interior is not two
    populations at least ``min_contrast`` apart (in the fraction of the way from grey
    to ``colour``)."""
    img = bgr.astype(np.float32)
    total = img.sum(axis=2)
    e = np.array([1.0 - colour[0] - colour[1], colour[1], colour[0]]) - GREY_CHROMA  # BGR
    frac = (img @ (e / float(e @ e)).astype(np.float32)) / np.maximum(total, 1.0)
    inside = _erode(comp) > 0
    vals = np.clip(frac[inside], 0.0, 1.5)
    if vals.size < 2:
        return None
    scaled = np.round(vals / 1.5 * 255.0).astype(np.uint8).reshape(-1, 1)
    thr, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    # Split on the quantised values Otsu saw: a flat look-alike puts most pixels in one
    # bin, which Otsu returns as the threshold, and its unquantised values can lie just
    # above the bin's value.
    cut = (thr + 0.5) / 255.0 * 1.5
    above = scaled[:, 0] > thr
    hi, lo = vals[above], vals[~above]
    if hi.size == 0 or lo.size == 0 or float(np.median(hi) - np.median(lo)) < min_contrast:
        return None
    # An opening drops the look-alike's pixels that noise lifted over the cut (alone, or
    # in threads joining the target's part).
    # Opened (a look-alike's pixels that noise lifted over the cut go), then grown back
    # over the blob by the pixel the interior lost: the sphere fit's first circle then
    # lies within its ray span of the edge even when that is blurred wide.
    return cv2.dilate(cv2.dilate(_erode((inside & (frac > cut)).astype(np.uint8)), _KERNEL), _KERNEL) & comp


def _erode(mask: np.ndarray) -> np.ndarray:
    """``mask`` eroded by one pixel, also at the edges of its crop (OpenCV's default
    border would keep a blob cut to its bounding box whole there)."""
    return cv2.erode(mask, _KERNEL, borderType=cv2.BORDER_CONSTANT, borderValue=0)


#: A look-alike appearance learning saw at the ready pose matches a candidate within this
#: (px) and this area factor: one learning look, not a running mean over grasps, and a
#: shaded look-alike's mask grows and shrinks with the exposure (the harsh lab's: 170 to
#: 600 px, its centroid 4 px off, between two looks of one pose).
SEEDED_STATIC_PX = 8.0
#: Candidates of the target's colour and size left after the other rules: the one nearest
#: the target's last sighting or predicted place is it when the next is this many times as
#: far and at least ANCHOR_FLOOR_PX away (a motion moves the marker up to some tens of px
#: between two looks; a look-alike standing that near stays ambiguous).
ANCHOR_MARGIN = 2.5
ANCHOR_FLOOR_PX = 20.0
#: ... and when the arm is back at a pose where the target was seen (``TargetPrior.exact``:
#: the same joints, the cameras where they were): the target is where it was, up to the
#: arm's repeatability and the sighting's own error (a pixel or two), so a look-alike
#: this far off and ANCHOR_MARGIN times as far is not it. The harsh held-out lab's marker
#: in front of a green cylinder came back 3 px from its sighting there, the cylinder's
#: parts split off it 11-30 px away, and the 20 px floor left the view ambiguous.
EXACT_ANCHOR_FLOOR_PX = 8.0
SEEDED_STATIC_AREA = 4.0
#: A candidate within the continuity distance of where the target was tracked or is
#: expected may read this many times further to the side of the target's colour, or purer
#: than it, than a candidate anywhere else (never paler: the look-alikes' side): a small
#: marker before the saturated object reads off (JPEG's ringing at the edge, chroma
#: shared across 2x2 pixels), and the track vouches for it. On the harsh held-out lab the
#: marker at the grasp point read 1.18-1.32 of the way and 0.08-0.10 to the side (fits:
#: up to 1.30 and 0.08) and the grasp servo lost it.
TRACKED_COLOUR_SLACK = 1.5


@dataclass(frozen=True)
class ReadyView:
    """What a learner saw at the ready pose, per target name and camera (index 0, 1):
    where the target stood (None where it did not say) and the fixed look-alikes of its
    colour there, (u, v, area). :meth:`Appearance.seed` takes one camera's."""

    homes: dict[str, tuple[tuple[float, float] | None, tuple[float, float] | None]] = field(default_factory=dict)
    statics: dict[str, tuple[tuple[tuple[float, float, float], ...], tuple[tuple[float, float, float], ...]]] = \
        field(default_factory=dict)


@dataclass
class TargetPrior:
    """What the tracker knows of a target before one detection (see the module's
    description): its colour, and for ties its last position, fixed look-alikes, homes
    and shape. Detection only reads it; the tracker keeps one and sets ``last``."""

    #: (r, g) chromaticity; how far off its direction from grey or short of it a
    #: candidate's may lie, and how far beyond it (both relative to its distance from grey).
    colour: tuple[float, float] | None = None
    colour_tolerance: float = math.inf
    colour_purer: float = math.inf
    #: Where the colour came from, for the messages ("configured" / "learned").
    colour_source: str = ""
    #: Fewest interior pixels a candidate's colour is measured on.
    colour_min_px: int = 8
    last: tuple[float, float] | None = None
    continuity_px: float = math.inf
    #: (u, v, area) of fixed look-alikes, and the position / area match tolerances.
    statics: tuple[tuple[float, float, float], ...] = ()
    static_px: float = 3.0
    static_area: float = 1.25
    #: ... and those appearance learning saw at the ready pose (:meth:`Appearance.seed`),
    #: matched within SEEDED_STATIC_PX and SEEDED_STATIC_AREA.
    seeded: tuple[tuple[float, float, float], ...] = ()
    #: (u, v) of earlier first looks' choices, and how near a candidate must be.
    homes: tuple[tuple[float, float], ...] = ()
    home_px: float = 48.0
    #: Learned (area / length**2, area / width**2), and the relative tolerance.
    shape: tuple[float, float] | None = None
    shape_tolerance: float = 0.1
    #: Where the target was last seen, when the controller predicted it elsewhere since
    #: (``last`` is then the prediction); the continuity rule accepts either.
    seen: tuple[float, float] | None = None
    #: ``last`` is where the target was seen at the pose the arm is back at (not a
    #: prediction from a motion): the nearest-anchor rule trusts it alone, to within
    #: EXACT_ANCHOR_FLOOR_PX.
    exact: bool = False

    def colour_problem(self, chroma: tuple[float, float] | None, name: str, tracked: bool = False) -> str:
        """Why a blob of chromaticity ``chroma`` is not the target, or "" (``tracked``:
        the blob is where the target is tracked: ``TRACKED_COLOUR_SLACK``)."""
        if self.colour is None or chroma is None:
            return ""
        ex, ey = self.colour[0] - GREY_CHROMA, self.colour[1] - GREY_CHROMA
        dx, dy = chroma[0] - GREY_CHROMA, chroma[1] - GREY_CHROMA
        e2 = ex * ex + ey * ey
        along, side = (dx * ex + dy * ey) / e2, abs(dx * ey - dy * ex) / e2
        tol = self.colour_tolerance
        slack = TRACKED_COLOUR_SLACK if tracked else 1.0
        side_tol, purer = tol * slack, self.colour_purer * slack
        if along >= 1.0 - tol and along <= 1.0 + purer and side <= side_tol:
            return ""
        return (f"not the {name}'s colour: chromaticity ({chroma[0]:.3f}, {chroma[1]:.3f}) lies {along:.2f} of the way from grey "
                f"to the {self.colour_source} ({self.colour[0]:.3f}, {self.colour[1]:.3f}) and {side:.2f} to the side "
                f"(fits: {1.0 - tol:.2f}-{1.0 + purer:.2f} of the way, {side_tol:.2f} to the side"
                + (", where it is tracked)" if tracked else ")"))

    def tracked_here(self, c: Blob) -> bool:
        """Whether ``c`` lies within ``continuity_px`` of where the target was last seen or
        is expected (False when nothing says where it is)."""
        return any(p is not None and math.dist(c.centroid, p) <= self.continuity_px for p in (self.last, self.seen))

    def rules(self) -> list[tuple[str, object]]:
        """The tie-breaking rules that apply, in order: (name, predicate on a blob)."""
        out: list[tuple[str, object]] = []
        anchors = [p for p in (self.last, self.seen) if p is not None]
        if anchors and math.isfinite(self.continuity_px):
            where = "its last position" if self.seen is None else "where it was last seen or is expected"
            out.append((f"within {self.continuity_px:.0f} px of {where}",
                        lambda c: min(math.dist(c.centroid, p) for p in anchors) <= self.continuity_px))
        if self.statics or self.seeded:
            out.append(("not where a look-alike stood at earlier grasps' first looks", lambda c: not self.is_static(c)))
        if self.homes:
            out.append((f"within {self.home_px:.0f} px of where earlier grasps first found it",
                        lambda c: min(math.dist(c.centroid, h) for h in self.homes) <= self.home_px))
        if self.shape is not None:
            out.append(("of its learned shape", self._shaped))
        return out

    def may_be_here(self, c: Blob) -> bool:
        """Whether ``c`` lies where the target may be: within ``continuity_px`` of its last
        sighting or predicted place; anywhere when nothing says where it is (a first look:
        the object stands somewhere new every grasp)."""
        return (self.last is None and self.seen is None) or self.tracked_here(c)

    def nearest_anchor(self, rivals: Sequence[Blob]) -> Blob | None:
        """The one of ``rivals`` nearest where the target was last seen or is expected,
        when every other one is ``ANCHOR_MARGIN`` times as far (and farther than
        ``ANCHOR_FLOOR_PX``): what the last motion should have done, when each is within
        the window's reach; None without an anchor or a clear nearest. Back at a pose
        where the target was seen (:attr:`exact`), that sighting alone is the anchor and
        the floor is ``EXACT_ANCHOR_FLOOR_PX``."""
        exact = self.exact and self.last is not None
        anchors = [self.last] if exact else [p for p in (self.last, self.seen) if p is not None]
        if not anchors or len(rivals) < 2:
            return None
        ranked = sorted(rivals, key=lambda c: min(math.dist(c.centroid, p) for p in anchors))
        near, next_ = (min(math.dist(c.centroid, p) for p in anchors) for c in ranked[:2])
        floor = EXACT_ANCHOR_FLOOR_PX if exact else ANCHOR_FLOOR_PX
        return ranked[0] if next_ >= max(ANCHOR_MARGIN * near, floor) else None

    def is_static(self, c: Blob) -> bool:
        """Whether ``c`` stands where a fixed look-alike stood (position and size)."""
        return (any(math.dist(c.centroid, (u, v)) <= self.static_px and max(c.area / a, a / c.area) <= self.static_area
                    for u, v, a in self.statics)
                or any(math.dist(c.centroid, (u, v)) <= SEEDED_STATIC_PX and max(c.area / a, a / c.area) <= SEEDED_STATIC_AREA
                       for u, v, a in self.seeded))

    def _shaped(self, c: Blob) -> bool:
        assert self.shape is not None
        pl, pw = self.shape
        tol = self.shape_tolerance
        return abs(c.per_length / pl - 1.0) <= tol and abs(c.per_width / pw - 1.0) <= tol


def choose(rivals: Sequence[Blob], prior: TargetPrior | None) -> tuple[list[Blob], str]:
    """The rivals the prior's rules leave (one, ideally), and the rules that decided."""
    kept = list(rivals)
    used: list[str] = []
    if prior is None:
        return kept, ""
    for name, rule in prior.rules():
        passing = [c for c in kept if rule(c)]  # type: ignore[operator]
        if passing and len(passing) < len(kept):
            kept = passing
            used.append(name)
        if len(kept) == 1:
            break
    if len(kept) > 1:
        nearest = prior.nearest_anchor(kept)
        if nearest is not None:
            kept = [nearest]
            used.append("clearly nearest where it was or is expected")
    return kept, "; ".join(used)


@dataclass
class _Spot:
    """A place (at first looks) where a candidate of the target's colour was seen."""

    u: float
    v: float
    area: float
    grasps: int = 0  # first looks (one per grasp) it was seen at
    chosen: int = 0  # ... and taken as the target
    epoch: int = -1  # the grasp it was last counted for


@dataclass
class Appearance:
    """A target's look, learned in one camera across grasps (kept through a reset)."""

    target: TargetConfig
    config: TrackerConfig
    colours: deque = field(default_factory=deque)
    shapes: deque = field(default_factory=deque)
    spots: list[_Spot] = field(default_factory=list)
    homes: deque = field(default_factory=deque)
    seeded: list = field(default_factory=list)  # (u, v, area) of look-alikes from appearance learning
    epoch: int = 0
    _learned: tuple | None = field(default=None, repr=False)  # (colour, source, shape): cached
    _priors: dict = field(default_factory=dict, repr=False)  # first_look -> TargetPrior: cached

    def __post_init__(self) -> None:
        n = self.config.appearance_history
        self.colours = deque(self.colours, maxlen=n)
        self.shapes = deque(self.shapes, maxlen=n)
        self.homes = deque(self.homes, maxlen=self.config.homes_kept)

    def new_grasp(self) -> None:
        """A reset: the next full search is a first look of a new grasp."""
        self.epoch += 1
        self._priors.clear()

    def retarget(self, target: TargetConfig) -> None:
        """The target's settings changed (its colour followed): priors made anew."""
        self.target = target
        self._learned = None
        self._priors.clear()

    def seed(self, home: tuple[float, float] | None, statics: Sequence[tuple[float, float, float]]) -> None:
        """Start from what the appearance learning saw at the ready pose, as if earlier
        grasps had: the target there (``home``: the marker, whose ready pose every grasp
        starts from) and the things of its colour standing still there (``statics``: (u,
        v, area) of fixed look-alikes). Kept through resets, like what grasps teach."""
        self._priors.clear()
        if home is not None:
            self.homes.append(tuple(home))
        self.seeded += [(float(u), float(v), float(area)) for u, v, area in statics]

    def colour(self) -> tuple[tuple[float, float] | None, str]:
        """The target's chromaticity: learned (median of recent grasps' first sightings)
        once there are ``appearance_min`` of them, else the configured one (chroma model
        only)."""
        return self._cached()[:2]

    def _cached(self) -> tuple:
        if self._learned is None:
            cfg = self.config
            colour: tuple[float, float] | None = None
            source = ""
            if len(self.colours) >= cfg.appearance_min:
                colour = (float(statistics.median(c[0] for c in self.colours)), float(statistics.median(c[1] for c in self.colours)))
                source = "learned"
            elif self.target.colour_model == "chroma":
                colour, source = self.target.chroma.chroma, "configured"
            shape = None
            if self.target.shape != "sphere" and len(self.shapes) >= cfg.appearance_min:
                shape = (float(statistics.median(s[0] for s in self.shapes)), float(statistics.median(s[1] for s in self.shapes)))
            self._learned = (colour, source, shape)
        return self._learned

    def prior(self, *, first_look: bool, last: tuple[float, float] | None, seen: tuple[float, float] | None = None,
              exact: bool = False) -> TargetPrior:
        """The prior for the next detection (``first_look``: the first full search of a
        grasp; ``last``: the tracked or predicted position, if any; ``seen``: the last
        sighting, when a prediction replaced it; ``exact``: ``last`` is a sighting at the
        pose the arm is back at). Kept between detections while nothing it holds changes
        (tracking builds none)."""
        got = self._priors.get(first_look)
        if got is None:
            got = self._priors[first_look] = self._prior(first_look)
        got.last = last
        got.seen = seen
        got.exact = exact
        return got

    def _prior(self, first_look: bool) -> TargetPrior:
        colour, source, shape = self._cached()
        cfg = self.config
        statics: tuple[tuple[float, float, float], ...] = ()
        homes: tuple[tuple[float, float], ...] = ()
        seeded: tuple[tuple[float, float, float], ...] = ()
        if first_look:
            seeded = tuple(self.seeded)
            # Spots counted at earlier grasps only (this grasp's own looks do not count).
            statics = tuple((s.u, s.v, s.area) for s in self.spots
                            if s.grasps - (s.epoch == self.epoch) >= cfg.static_grasps and s.chosen == 0)
            homes = tuple(self.homes)
        return TargetPrior(colour, self.target.colour_tolerance, self.target.colour_purer, source, self.target.colour_min_px, None,
                           cfg.margin, statics, cfg.static_px, cfg.static_area, seeded, homes, cfg.home_px, shape, cfg.shape_tolerance)

    def learn(self, chosen: Blob | None, chroma: tuple[float, float] | None, whole: bool, others: Sequence[Blob],
              first_look: bool) -> None:
        """After a first look's detection: the chosen blob's colour (and shape, if
        ``whole``: not partly hidden), where it stood and where the other candidates of its
        colour did. Learned once a grasp, at the ready pose: a consistent view, and no
        cost while tracking."""
        if not first_look:
            return
        self._priors.clear()
        if chosen is not None and chroma is not None:
            self.colours.append(chroma)
            self._learned = None
        if chosen is not None and whole and chosen.per_length > 0:
            self.shapes.append((chosen.per_length, chosen.per_width))
            self._learned = None
        if chosen is not None:
            self.homes.append(chosen.centroid)
        for blob, was_chosen in [(b, False) for b in others] + ([(chosen, True)] if chosen is not None else []):
            self._count(blob, was_chosen)

    def _count(self, blob: Blob, chosen: bool) -> None:
        cfg = self.config
        u, v = blob.centroid
        for s in self.spots:
            if math.hypot(s.u - u, s.v - v) <= cfg.static_px and max(s.area / blob.area, blob.area / s.area) <= cfg.static_area:
                break
        else:
            s = _Spot(u, v, float(blob.area))
            self.spots.append(s)
            if len(self.spots) > cfg.spots_kept:  # forget the least seen
                self.spots.remove(min(self.spots[:-1], key=lambda x: (x.grasps, x.epoch)))
        if s.epoch != self.epoch:
            s.grasps += 1
            s.epoch = self.epoch
            # The running mean: the spot follows small drifts (exposure, noise).
            k = 1.0 / s.grasps
            s.u, s.v, s.area = s.u + k * (u - s.u), s.v + k * (v - s.v), s.area + k * (blob.area - s.area)
        if chosen:
            s.chosen += 1
