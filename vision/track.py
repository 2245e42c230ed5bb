"""Tracking one target in one camera: window search around the last position.

The first detection searches the full frame. Afterwards only a square window around
the last known position is searched (the paper's tracking); when the target is lost in
the window (nothing there, only misfitting blobs, or the blob runs into the window
edge) the full frame is searched at once, and the result says so (``fallback`` and a
``note``), as does a log message.

The tracker also learns, from recent valid detections, the target's expected area (the
median: it varies with depth) and its depth-invariant shape ratios ``area / length**2``
and ``area / width**2`` (see :mod:`vision.detect`), which let the detector flag partial
occlusion; for a sphere, the silhouette radius and fill of recent whole views (rays
agreeing on one circle: ``learn_arc``), the prior of its outline fit. A partly hidden view teaches it
nothing about size. When the target changes depth or viewing angle a lot between
observations a whole target may be flagged; after ``relearn_after`` consecutive flags of
that kind with mutually consistent sizes that pass every other check, the tracker
accepts the new size (with a warning in the log). A target ``at_rest`` (the object)
must also have changed scale alike in length, width and area: a blob that shrank in one
direction only (a finger over it) is partly hidden, not further away.

Imports ``config`` and ``detect`` of this package.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import statistics
from collections import deque

import numpy as np

from .config import SphereFitConfig, TargetConfig, TrackerConfig
from .detect import SPLIT_NOTE, Detection, ImageView, Rect, as_view, clip_rect, detect
from .lookalike import Appearance

log = logging.getLogger(__name__)

#: Window-search results that send the tracker to a full-frame search at once. The
#: others (occluded, ambiguous, border) describe the target where it is: a full search
#: would find the same blob. So does a sphere's outline fit, whatever it found.
FALLBACK_KINDS = frozenset({"none", "window", "shape", "size", "colour"})
#: A sphere falls back only when nothing of its colour is in the window or it runs into
#: the window's edge: a blob there that fails the shape or size checks is the marker
#: mostly hidden, and a full search would take a look-alike elsewhere for it.
SPHERE_FALLBACK_KINDS = frozenset({"none", "window", "colour"})
#: A window widened to hold both a prediction and the last sighting is at most this
#: many times its usual side (a prediction far off is the controller's problem: the
#: full-frame fallback still finds the target).
MAX_WINDOW_FACTOR = 3


class Tracker:
    """Follows one target in one camera's images."""

    def __init__(self, target: TargetConfig, config: TrackerConfig | None = None, name: str = "", *,
                 sphere: SphereFitConfig | None = None) -> None:
        self.target = target
        self.config = config or TrackerConfig()
        self.sphere = sphere or SphereFitConfig()
        self.name = name or target.name
        self._last: tuple[float, float] | None = None
        self._last_side = 0
        # The last valid detection's position and the updates since (a prediction moves
        # ``_last`` away from it; see :meth:`predict`).
        self._seen: tuple[float, float] | None = None
        self._seen_age = 0
        # ``_last`` is a sighting at the pose the arm is back at (see :meth:`predict`).
        self._exact = False
        # Size samples of recent valid (whole) detections.
        self._history: deque[_Sample] = deque(maxlen=max(self.config.area_history, 1))
        self._pending: list[_Sample] = []
        self.fallbacks = 0
        self.updates = 0
        #: What the target looks like and where it and its look-alikes stood, learned
        #: across grasps (:mod:`vision.lookalike`): a reset does not forget it.
        self.appearance = Appearance(target, self.config)
        # True until the first valid detection after a reset: the grasp's first look.
        self._first_look = True
        # A non-sphere's edge width (px) and the updates since it was measured.
        self._edge_width: float | None = None
        self._edge_age = 0
        # The target's distance may have changed since its size was learned (see
        # :meth:`expect_rescale`); until its next valid view.
        self._rescale_pending = False

    def retarget(self, target: TargetConfig) -> None:
        """Detect with ``target`` from now on (the same target's settings, followed: a
        learned appearance following the light, :mod:`vision.following`); what was
        learned of where it and its look-alikes stand is kept."""
        self.target = target
        self.appearance.retarget(target)

    def reset(self) -> None:
        """Forget position and learned area: the next update searches the full frame. What
        the target looks like (:attr:`appearance`) is kept."""
        self._last = None
        self._last_side = 0
        self._seen = None
        self._exact = False
        self._history.clear()
        self._pending.clear()
        self._first_look = True
        self._rescale_pending = False
        self.appearance.new_grasp()

    def forget_position(self) -> None:
        """Forget where the target was, not what it looks like nor the grasp's first look:
        the next update searches the full frame with no anchor (the arm moved in a way
        nobody predicted; see :meth:`vision.observation.Observer.moved_unseen`)."""
        self._last = None
        self._last_side = 0
        self._seen = None
        self._exact = False
        self._pending.clear()

    def expect_rescale(self) -> None:
        """The target's distance from the camera may have changed since its size was
        learned (the cameras ride on the arm's waist, which turned round the object): a
        view flagged only for its size is re-learned at once, without waiting for
        ``relearn_after`` such flags, when its length, width and area changed by one
        factor (:meth:`_rescaled`). A view shrunk one way only (a finger over it) is still
        partly hidden. Holds until the next valid view."""
        self._rescale_pending = True

    def predict(self, uv: tuple[float, float], *, exact: bool = False, sure: bool = False) -> None:
        """Expect the target near ``uv`` at the next update (its controller knows how it
        is about to move): the window is centred there, and among look-alikes of similar
        size a candidate within the continuity distance of it, or of the last sighting,
        is the target (a prediction can be wrong: a step the arm did not make in full).
        After an ambiguous view, where the window was dropped, this is what finds it
        again. ``exact``: ``uv`` is where the target was seen at the pose the arm is back
        at, so the last sighting elsewhere says nothing and a look-alike a few pixels
        off is not it (:data:`vision.lookalike.EXACT_ANCHOR_FLOOR_PX`); until the next
        update. ``sure``: the arm made the motion in full (a straight motion along a
        line it measured), so where the target was seen before it says nothing either."""
        self._last = (float(uv[0]), float(uv[1]))
        self._exact = exact
        if exact or sure:
            self._seen = None

    @property
    def position(self) -> tuple[float, float] | None:
        """Where the next window search is centred (None: next search is full-frame)."""
        return self._last

    @property
    def expected_area(self) -> float | None:
        """The configured expected area, else the median of recent valid areas."""
        if self.target.expected_area is not None:
            return self.target.expected_area
        return float(statistics.median(h.area for h in self._history)) if self._history else None

    @property
    def expected_shape(self) -> tuple[float, float] | None:
        """Median ``area / length**2`` and ``area / width**2`` of recent valid detections."""
        if not self._history:
            return None
        return (float(statistics.median(h.per_length for h in self._history)),
                float(statistics.median(h.per_width for h in self._history)))

    @property
    def expected_radius(self) -> float | None:
        """Spheres: the median silhouette radius (px) of recent whole views."""
        radii = [h.radius for h in self._history if h.radius is not None]
        return float(statistics.median(radii)) if radii else None

    @property
    def expected_fill(self) -> float:
        """Spheres: the median pixel count / (pi radius^2) of recent whole views (1 if none):
        how the colour mask's area relates to the fitted silhouette (blur, compression)."""
        fills = [h.area / (math.pi * h.radius**2) for h in self._history if h.radius]
        lo, hi = self.sphere.fill_range
        return min(max(float(statistics.median(fills)), lo), hi) if fills else 1.0

    def _detect(self, view: ImageView, roi: Rect | None, expected: float | None, shape: tuple[float, float] | None) -> Detection:
        prior = self.appearance.prior(first_look=self._first_look and roi is None, last=self._last, seen=self._recent_sighting(),
                                      exact=self._exact)
        fresh = self._edge_width is None or self._edge_age >= self.config.edge_every
        target = self.target
        if self._turned():
            target = dataclasses.replace(target, shape_fraction=min(target.shape_fraction, self.config.turned_shape_fraction))
        det = detect(view, target, roi, expected, shape, expected_radius=self.expected_radius, sphere=self.sphere,
                     expected_fill=self.expected_fill, prior=prior, edge_width=None if fresh else self._edge_width)
        width = det.metrics.get("edge_width")
        if fresh and width is not None and math.isfinite(width):
            self._edge_width, self._edge_age = width, 0
        return det

    def _turned(self) -> bool:
        """The cameras turned round this target at rest since it was last seen: its
        learned shape is of another viewing angle (``turned_shape_fraction``)."""
        return self._rescale_pending and self.target.at_rest and bool(self._history)

    def _off_shape(self, det: Detection) -> bool:
        """Whether ``det`` fails the strict depth-invariant shape check (``shape_fraction``)
        against the learned shape."""
        shape, b = self.expected_shape, det.best
        if shape is None or b is None or b.length <= 0:
            return False
        return det.area < self.target.shape_fraction * max(shape[0] * b.length**2, shape[1] * b.width**2)

    def _recent_sighting(self) -> tuple[float, float] | None:
        """The last sighting, when a prediction has moved the window away from it and it
        is recent (at most ``seen_updates`` updates old); else None."""
        if self._seen is None or self._seen == self._last or self._seen_age > self.config.seen_updates:
            return None
        return self._seen

    def window(self, image_size: tuple[int, int]) -> Rect | None:
        """The search window for the next update (None if no position is known): around
        the last or predicted position, wide enough to hold a recent sighting too."""
        if self._last is None:
            return None
        side = max(self.config.window, self._last_side + 2 * self.config.margin)
        seen = self._recent_sighting()
        if seen is not None:
            side = min(max(side, int(math.ceil(2 * math.dist(seen, self._last))) + self._last_side + 2 * self.config.margin),
                       MAX_WINDOW_FACTOR * side)
        u, v = self._last
        x0, y0 = int(round(u - side / 2)), int(round(v - side / 2))
        rect = clip_rect((x0, y0, side, side), *image_size)
        return rect if rect[2] > 0 and rect[3] > 0 else None

    def update(self, image: np.ndarray | ImageView) -> Detection:
        """Detect the target in the next image (window first, full frame if lost)."""
        view = as_view(image)
        self.updates += 1
        self._edge_age += 1
        try:
            return self._update(view)
        finally:
            self._exact = False

    def _update(self, view: ImageView) -> Detection:
        """The body of :meth:`update`."""
        self._seen_age += 1
        expected, shape = self.expected_area, self.expected_shape
        roi = self.window(view.size)
        if roi is None:
            det = self._detect(view, None, expected, shape)
            if self._last is None and self.updates > 1:
                det = dataclasses.replace(det, note=_join(det.note, "no previous position: full-frame search"))
        else:
            det = self._detect(view, roi, expected, shape)
            # A sphere the outline fit judged (not round, wrong radius) is where the target
            # is: a full search would only find look-alikes elsewhere.
            if det.kind in (SPHERE_FALLBACK_KINDS if self.target.shape == "sphere" else FALLBACK_KINDS) and "sphere" not in det.metrics:
                lost = det
                det = self._detect(view, None, expected, shape)
                self.fallbacks += 1
                note = f"lost in window {roi} ({lost.reason}); searched the full frame"
                det = dataclasses.replace(det, fallback=True, note=_join(note, det.note))
                log.info("%s: %s -> %s", self.name, note, det.kind if det.valid else det.reason)
        det = self._maybe_relearn(view, det, roi, expected)
        self._learn(det)
        return det

    def _maybe_relearn(self, view: ImageView, det: Detection, roi: Rect | None, expected: float | None) -> Detection:
        """Accept a new size after consistent size-only flags (a depth change)."""
        n = self.config.relearn_after
        if n <= 0 or self.target.expected_area is not None or not det.metrics.get("area_only"):
            self._pending.clear()
            return det
        self._pending.append(_sample(det))
        if self._rescale_pending and self._rescaled(self._pending[-1:]):
            recent = self._pending[-1:]
            log.info("%s: size %s after the cameras turned (expected %s), scaled alike in length and width: "
                     "accepting it as the new size", self.name, round(recent[0].size, 1), self._expected_text(expected))
        else:
            if len(self._pending) < n:
                return det
            recent = self._pending[-n:]
            sizes = [r.size for r in recent]
            if max(sizes) > self.config.relearn_spread * min(sizes):
                return det
            if self.target.at_rest and not self._rescaled(recent):
                return det
            log.warning("%s: size %s flagged %d times running (expected %s); accepting it as the new size",
                        self.name, [round(x, 1) for x in sizes], n, self._expected_text(expected))
        self._history.clear()
        self._history.extend(recent)
        self._pending.clear()
        redo = self._detect(view, det.window if det.search == "window" else None, self.expected_area, self.expected_shape)
        return dataclasses.replace(redo, fallback=det.fallback, note=_join(det.note, "expected size re-learned"))

    def _expected_text(self, expected_area: float | None) -> str:
        r = self.expected_radius
        return f"radius {r:.1f} px" if r is not None and self.target.shape == "sphere" else f"{expected_area or 0.0:.0f} px"

    def _rescaled(self, recent: list[_Sample]) -> bool:
        """A target at rest: did length, width and sqrt(area) all change by one factor
        against the learned ones, and does the shape check pass? (An occluder shrinks
        one of them, or bites into the blob; a change of depth scales them alike.)"""
        if not self._history or not all(r.shape_ok for r in recent):
            log.info("%s: not re-learning the size: the blob is too small for its own length or width (partly hidden)", self.name)
            return False
        old = self._history
        tol = self.config.relearn_scale_tolerance
        area = statistics.median(h.area for h in old)
        length = statistics.median(h.length for h in old)
        width = statistics.median(h.width for h in old)
        for r in recent:
            k = (r.area / area) ** 0.5
            if abs(r.length / length / k - 1.0) > tol or abs(r.width / width / k - 1.0) > tol:
                log.info("%s: not re-learning the size: area x%.2f but length x%.2f and width x%.2f (partly hidden, not a "
                         "change of depth)", self.name, r.area / area, r.length / length, r.width / width)
                return False
        return True

    def _learn(self, det: Detection) -> None:
        first = self._first_look and det.search == "full"
        if det.valid or det.kind == "ambiguous":
            chosen = det.best if det.valid else None
            # A part split from a look-alike reads purer than the whole marker (the split
            # keeps the pixels nearest the learned colour): learning its colour would
            # make the next split cut deeper, a runaway (seen on the held-out lab).
            split = SPLIT_NOTE in det.note
            self.appearance.learn(chosen, det.metrics.get("chroma") if det.valid and not split else None, det.valid and not split,
                                  det.metrics.get("lookalikes", ()), first)
        if det.valid:
            if self._turned() and self._off_shape(det):  # seen from a new angle: its shape learned from here
                log.info("%s: shape seen anew after the cameras turned: re-learning its size and shape from this view", self.name)
                self._history.clear()
            self._first_look = False
            self._rescale_pending = False
        if det.valid and det.metrics.get("arc", 1.0) >= self.sphere.learn_arc and SPLIT_NOTE not in det.note:
            self._history.append(_sample(det))
        # Never centre the window on one of two look-alikes: the window would then pick
        # one of them silently. Search the full frame again instead.
        pos = det.position if det.kind != "ambiguous" else None
        if det.valid and pos is not None:
            self._seen, self._seen_age = pos, 0
        if pos is not None:
            self._last = pos
            bbox = det.bbox or (0, 0, 0, 0)
            self._last_side = max(bbox[2], bbox[3])
        else:
            self._last = None
            self._last_side = 0


@dataclasses.dataclass(frozen=True)
class _Sample:
    """A detection's size: area (px), ``area / length**2``, ``area / width**2``, the
    blob's length and width (px), a sphere's radius (px), whether its shape check passed."""

    area: int
    per_length: float
    per_width: float
    length: float
    width: float
    radius: float | None
    shape_ok: bool

    @property
    def size(self) -> float:
        """The number whose agreement decides re-learning: radius, else area."""
        return self.radius if self.radius is not None else float(self.area)


def _sample(det: Detection) -> _Sample:
    b = det.best
    length, width = (b.length, b.width) if b is not None and b.length > 0 else (1.0, 1.0)
    return _Sample(det.area, det.area / length**2, det.area / width**2, length, width, det.radius,
                   bool(det.metrics.get("shape_ok", True)))


def _join(*parts: str) -> str:
    return "; ".join(p for p in parts if p)
