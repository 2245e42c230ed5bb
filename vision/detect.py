"""Colour-blob detection of one target (gripper marker or object) in one image.

The image is thresholded with the target's colour model (:class:`~vision.config.ChromaRange`,
normalised chromaticity, by default; :class:`~vision.config.HSVRange` for old
configurations), the mask split into connected components, and each component judged
against the target's :class:`~vision.config.TargetConfig`:

* *rejected* (not the target, ignored): too small or too large in absolute terms, too
  elongated, too sparse for its bounding box. Specks below ``noise_area`` are ignored
  without comment.
* *plausible*: everything else. It can still have problems that make the detection
  invalid: touching the image border (``border``) or the edge of a tracking window
  (``window``), and for non-spheres a cut-off outline or a bite out of it
  (``occluded``), an area far from the expected one (``occluded`` / ``size``), or an
  area too small for the blob's own length or width (``occluded``: the depth-invariant
  check, see below).

**Spheres** (the marker) are measured, not refused, when partly hidden: the largest
plausible blob and its fragments nearby (an occluder can cut the marker in two) go to
:func:`vision.sphere.estimate_sphere`, which fits a circle to the visible part of their
outline and reports the centre with a 1-sigma uncertainty; it refuses (``occluded``,
``shape``, ``size``, with the reason) only when the estimate cannot be trusted. The
tracker's radius from recent whole views is the fit's prior and size check.

**Other targets** (the object): occlusion by the arm only ever removes pixels, and
rarely both of a blob's extremes: the long and the short side of its minimum-area
rectangle (``length``, ``width``) mostly survive it. The tracker learns ``area /
length**2`` and ``area / width**2`` from valid detections (they do not change with
depth, only slowly with the viewing angle); the area expected for the blob's present
size is the larger of the two predictions, and an area below ``shape_fraction`` of it is
reported as partial occlusion. Their centroid is the mask's (or chroma-weighted)
moments; their sigma grows with the edges' width (``centroid_sigma``, ``centroid_blur``:
defocus and compression let shading and the background move the mask's outline).

The best plausible candidate is the largest. If a second one (not a fragment of a
sphere) has at least ``ambiguity_ratio`` of its area the detection is ``ambiguous``: two
candidates of similar size are never averaged and never guessed between. Every invalid
detection carries a ``kind`` and a human-readable ``reason``; only a detection of kind
``ok`` has a position, and it has a ``sigma`` (px, 1 sigma per coordinate). Positions
are sub-pixel, pixel centres at integer coordinates, u to the right and v down.

Imports ``candidates``, ``config``, ``lookalike``, ``sphere`` and ``view`` of this package
(``draw`` draws its detections and imports it).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from .candidates import _KERNEL3, Candidate, chroma_centroid, coloured, judge, measure_edge_width
from .config import SphereFitConfig, TargetConfig
from .lookalike import TargetPrior, choose, colour_core
from .observation import CROWDED_SPAN
from .sphere import SphereEstimate, estimate_sphere
from .view import ImageView, Rect, as_view, clip_rect

__all__ = ["HIDDEN_NOTE", "KINDS", "Candidate", "Detection", "ImageView", "Rect", "as_view", "clip_rect", "detect"]

log = logging.getLogger(__name__)

#: Detection kinds. Only ``ok`` carries a position.
KINDS = ("ok", "none", "ambiguous", "occluded", "border", "window", "shape", "size", "colour")
#: A valid sphere's summary (and its drawing) mentions its hidden fraction from this much on.
HIDDEN_NOTE = 0.05

#: A sphere blob counts as too big for the learned radius above this multiple of the
#: largest disc the radius tolerance allows (pixel counts exceed pi r^2 by ~10 %).
SIZE_SLACK = 1.15
#: A whole round marker where it is tracked may have a radius this many times further from
#: the learned one than the radius tolerance allows elsewhere: before the saturated object
#: its mask loses its edge pixels (they mix with the object's colour, and JPEG's chroma
#: with them), and it reads smaller. On the harsh held-out lab the marker at the grasp
#: point read 5.5 px against 7.8 learned at the hover and the grasp servo lost it.
TRACKED_RADIUS_SLACK = 1.5
#: Fragments of one sphere: a plausible blob within this many marker radii of the
#: largest (an occluder as wide as the marker cuts it in two pieces that far apart) ...
FRAGMENT_REACH = 1.0
#: ... whose union still fits in one marker diameter (plus this, px).
FRAGMENT_SLACK = 2.0
#: How a detection of a target's part of a blob shared with a look-alike says so (the
#: tracker learns no size from it: the part lacks its anti-aliased edge).
SPLIT_NOTE = "split from a look-alike"
#: The marker's part of a blob shared with a look-alike is clipped to its fitted circle
#: grown by this (px): within OUTSIDE_MARGIN of vision.sphere, nothing counts as outside.
CLIP_MARGIN = 0.5


@dataclass(frozen=True)
class Detection:
    """The result for one target in one image: a position only when ``kind == "ok"``."""

    target: str
    kind: str
    reason: str = ""
    uv: tuple[float, float] | None = None
    area: int = 0
    bbox: Rect | None = None
    #: Number of candidates above the noise floor (plausible and rejected).
    candidates: int = 0
    #: The best candidate even when invalid (the tracker keeps its window there).
    best: Candidate | None = None
    #: "full" or "window"; the searched region.
    search: str = "full"
    window: Rect | None = None
    #: True when a window search lost the target and the full frame was searched.
    fallback: bool = False
    note: str = ""
    metrics: dict = field(default_factory=dict, compare=False)
    #: 1-sigma uncertainty of ``uv`` (px per image coordinate); None unless valid.
    sigma: float | None = None
    #: Spheres: the estimated hidden fraction of the marker (0 = whole; of its area or of
    #: its outline, whichever is larger), also when invalid.
    hidden: float = 0.0
    #: Spheres: the fitted silhouette radius (px), None if no circle was fitted.
    radius: float | None = None

    @property
    def valid(self) -> bool:
        return self.kind == "ok" and self.uv is not None

    @property
    def occluded(self) -> bool:
        return self.kind == "occluded"

    @property
    def clearance(self) -> float:
        """Valid: the least distance from its centre to a look-alike's, over their radii
        summed (0 when split from one; inf with none in view); invalid: 0."""
        if not self.valid:
            return 0.0
        if SPLIT_NOTE in self.note:
            return 0.0
        r = self.radius if self.radius is not None else math.sqrt(self.area / math.pi)
        assert self.uv is not None
        return min((math.dist(c.centroid, self.uv) / (r + math.sqrt(c.area / math.pi)) for c in self.metrics.get("lookalikes", ())),
                   default=math.inf)

    @property
    def crowded(self) -> bool:
        """Valid, but split from a look-alike of its colour or with one close beside it
        (:attr:`clearance` below ``CROWDED_SPAN``): a small motion may merge the two, so
        sight of it is fragile here."""
        return self.valid and self.clearance < CROWDED_SPAN

    @property
    def position(self) -> tuple[float, float] | None:
        """The valid position, else the best candidate's centroid (for tracking only)."""
        if self.uv is not None:
            return self.uv
        return self.best.centroid if self.best is not None else None

    def summary(self) -> str:
        """One line for logs and the command line."""
        where = (f"({self.uv[0]:.2f}, {self.uv[1]:.2f}) +-{self.sigma or 0.0:.2f} px area {self.area}"
                 + (f", {self.hidden:.0%} hidden" if self.hidden >= HIDDEN_NOTE else "")) if self.uv else self.reason
        extra = f" [{self.note}]" if self.note else ""
        return f"{self.target}: {self.kind} {where} ({self.search}){extra}"


def detect(
    image: np.ndarray | ImageView,
    target: TargetConfig,
    roi: Rect | None = None,
    expected_area: float | None = None,
    expected_shape: tuple[float, float] | None = None,
    *,
    expected_radius: float | None = None,
    sphere: SphereFitConfig | None = None,
    expected_fill: float = 1.0,
    prior: TargetPrior | None = None,
    edge_width: float | None = None,
) -> Detection:
    """Find ``target`` in ``image`` (BGR or a shared :class:`ImageView`).

    ``roi`` limits the search to a window (x, y, w, h), clipped to the image; a blob
    touching a window edge that is not an image edge is reported as kind ``window``.
    ``expected_area`` (px, e.g. learned by the tracker; else ``target.expected_area``)
    enables the occlusion and oversize checks by area; ``expected_shape`` (the learned
    ``area / length**2`` and ``area / width**2``) the depth-invariant occlusion check.
    Spheres: ``expected_radius`` (px, the tracker's from whole views) is the outline
    fit's prior, ``expected_fill`` the mask's pixels per pi radius^2 of whole views (for
    the hidden fraction); ``sphere`` its settings (default
    :class:`~vision.config.SphereFitConfig`). ``prior``: what the tracker knows of the
    target (:class:`~vision.lookalike.TargetPrior`: its colour rejects look-alikes of
    another hue, its memory decides ties between candidates of similar size).
    ``edge_width``: a non-sphere's edge width (px) if known (the camera's blur changes
    slowly: the tracker measures it now and then); None: measured here.
    """
    view = as_view(image)
    width, height = view.size
    if roi is not None:
        roi = clip_rect(roi, width, height)
        if roi[2] <= 0 or roi[3] <= 0:
            roi = None
    ox, oy = (roi[0], roi[1]) if roi is not None else (0, 0)
    search = "window" if roi is not None else "full"
    exp = expected_area if expected_area is not None else target.expected_area

    found = _candidates(view, target, roi, exp, expected_shape, prior)
    if isinstance(found, str):
        return Detection(target.name, "none", found, search=search, window=roi)
    cands, labels, origin = found
    plausible = sorted((c for c in cands if not c.rejected), key=lambda c: c.area, reverse=True)
    aside = ""
    if prior is not None and (prior.statics or prior.seeded):
        # A first look: a fixed look-alike (where one stood at earlier first looks, or
        # where appearance learning saw one) does not hide the target by being larger.
        moving = [c for c in plausible if not prior.is_static(c)]
        if moving and len(moving) < len(plausible):
            aside = (f"chose among look-alikes: {len(plausible) - len(moving)} set aside, not where a look-alike stood at "
                     "earlier grasps' first looks")
            plausible = moving
    metrics: dict = {"expected_area": exp}
    if not plausible:
        largest = max(cands, key=lambda c: c.area)
        kind, text = largest.problems[0]
        more = f" ({len(cands)} candidates)" if len(cands) > 1 else ""
        return Detection(target.name, kind, f"no candidate fits the {target.name}: {text}{more}", area=largest.area, bbox=largest.bbox,
                         candidates=len(cands), best=None, search=search, window=roi, metrics=metrics)
    limit = math.inf
    if target.shape == "sphere" and expected_radius is not None:
        # A look-alike too big to be the marker does not hide it: the largest blob that
        # fits the learned radius comes first (a bigger one only if none does).
        limit = math.pi * (expected_radius * (1.0 + (sphere or SphereFitConfig()).radius_tolerance)) ** 2 * SIZE_SLACK
        plausible.sort(key=lambda c: c.area > limit)
    if target.shape == "sphere" and roi is not None:
        # A blob cut by the window's edge (a look-alike coming into view) does not hide
        # a whole one inside the window.
        plausible.sort(key=lambda c: bool(c.problems))
    best, group, others = _grouped(plausible[0], plausible, target, expected_radius, limit)
    total = sum(c.area for c in group)
    common = dict(candidates=len(cands), search=search, window=roi, metrics=metrics)
    decided = ""
    if others and others[0].area >= target.ambiguity_ratio * total:
        # Candidates of the target's colour and similar size: the tracker's memory may tell
        # them apart (vision.lookalike); else the view is ambiguous, never guessed.
        rivals = [best] + [c for c in others if c.area >= target.ambiguity_ratio * total]
        kept, decided = choose(rivals, prior)
        if len(kept) > 1 and target.shape == "sphere":
            # Still undecided: a look-alike's face or lit side (a box's, a cylinder's) is
            # not round, and the marker's outline fit says so.
            cfg = sphere or SphereFitConfig()
            round_ = [c for c in kept if _roundish(view, labels, origin, c, target, cfg, expected_radius)]
            if round_ and len(round_) < len(kept):
                decided = _join_note(decided, f"{len(kept) - len(round_)} not round")
                kept = round_
        if len(kept) > 1:
            other = next(c for c in kept if c is not kept[0])
            metrics["lookalikes"] = [c for c in plausible if c.fits]
            reason = (f"ambiguous: {len(kept)} candidates of similar size, {kept[0].area} px at "
                      f"({kept[0].centroid[0]:.1f}, {kept[0].centroid[1]:.1f}) and {other.area} px at "
                      f"({other.centroid[0]:.1f}, {other.centroid[1]:.1f})" + (f" (after: {decided})" if decided else ""))
            return Detection(target.name, "ambiguous", reason, area=kept[0].area, bbox=kept[0].bbox, best=kept[0], **common)
        best, group, others = _grouped(kept[0], [c for c in plausible if c is kept[0] or not _among(c, rivals)], target, expected_radius,
                                       limit)
        total = sum(c.area for c in group)
        log.debug("%s: %d candidates of similar size; chose (%.1f, %.1f): %s", target.name, len(rivals), *best.centroid, decided)
    metrics["lookalikes"] = [c for c in plausible if c.fits and not _among(c, group)]
    metrics["chroma"] = best.chroma
    metrics.update(aspect=best.aspect, extent=best.extent, solidity=best.solidity, fill=best.fill, length=best.length, width=best.width,
                   expected_shape=expected_shape)
    note = f"{len(cands) - len(group)} other candidate(s) ignored" if len(cands) > len(group) else ""
    if decided:
        note = _join_note(f"chose among look-alikes: {decided}", note)
    if aside:
        note = _join_note(aside, note)
    if best.note:
        note = _join_note(best.note, note)
    if len(group) > 1:
        note = _join_note(f"{len(group)} fragments of one marker", note)
    if best.problems:
        kinds = {k for k, _ in best.problems}
        # Flags that a change of depth or viewing angle can raise on a whole target: the
        # tracker may re-learn its expectations when they persist consistently.
        metrics["area_only"] = kinds <= {"occluded-area", "size-area", "occluded-shape"}
        metrics["shape_ok"] = "occluded-shape" not in kinds
        kind, text = _primary(best.problems)
        return Detection(target.name, kind, text, area=best.area, bbox=best.bbox, best=best, **common)
    if target.shape == "sphere":
        return _sphere_detection(view, target, sphere or SphereFitConfig(), labels, group, origin, expected_radius, expected_fill,
                                 note, common, prior)
    uv = best.centroid
    if target.centroid == "chroma":
        uv = chroma_centroid(view.bgr, labels, best, origin)
    width = edge_width if edge_width is not None else measure_edge_width(view.bgr, labels, best, origin, target.edge_colour)
    metrics["edge_width"] = width
    sigma = math.hypot(target.centroid_sigma, target.centroid_blur * max(width - target.sharp_edge, 0.0))
    return Detection(target.name, "ok", "", uv=uv, area=best.area, bbox=best.bbox, best=best, note=note, sigma=sigma, **common)


def _candidates(view: ImageView, target: TargetConfig, roi: Rect | None, exp: float | None,
                expected_shape: tuple[float, float] | None, prior: TargetPrior | None
                ) -> tuple[list[Candidate], np.ndarray, tuple[int, int]] | str:
    """Every candidate of ``target``'s colour in ``view`` (within ``roi``), judged and its
    colour checked against ``prior``, with the labels and their origin; or why there is
    none."""
    search = "window" if roi is not None else "full"
    ox, oy = (roi[0], roi[1]) if roi is not None else (0, 0)
    mask = view.mask(target, roi)
    bx, by, bw, bh = cv2.boundingRect(mask)
    if bw == 0:
        return f"nothing found: no {target.name} colour in the {_where(search)}"
    sub = mask[by : by + bh, bx : bx + bw]
    n, labels, stats, cents = cv2.connectedComponentsWithStats(sub, connectivity=8)
    labels_ok = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= target.noise_area]
    if not labels_ok:
        noise = int(stats[1:, cv2.CC_STAT_AREA].sum())
        return f"nothing found: only {noise} px of noise in the {_where(search)}"
    width, height = view.size
    region = (ox, oy, mask.shape[1], mask.shape[0])
    origin = (ox + bx, oy + by)
    cands = [
        judge(labels, stats, cents, i, origin, target, exp, expected_shape, (width, height), region if roi is not None else None,
              view.bgr)
        for i in labels_ok
    ]
    cands = [coloured(c, target, prior) for c in cands]
    if prior is not None and prior.colour is not None:
        splits = _split_lookalikes(cands, view, labels, stats, cents, origin, target, exp, expected_shape, prior,
                                   region if roi is not None else None)
        # Where the target is expected (tracked or predicted), a part split from a
        # look-alike far from there is the look-alike's lit side, not the target.
        cands += [c for c in splits if prior.may_be_here(c)]
    return cands, labels, origin


def plausible_candidates(image: np.ndarray | ImageView, target: TargetConfig, prior: TargetPrior | None = None) -> list[Candidate]:
    """The candidates of the full frame that could be ``target`` by colour, size and
    shape (what :func:`detect` chooses among), largest first: where the appearance
    learner finds a target's fixed look-alikes as the detector will see them."""
    found = _candidates(as_view(image), target, None, target.expected_area, None, prior)
    if isinstance(found, str):
        return []
    return sorted((c for c in found[0] if not c.rejected), key=lambda c: c.area, reverse=True)


def _grouped(best: Candidate, plausible: Sequence[Candidate], target: TargetConfig, expected_radius: float | None,
             limit: float) -> tuple[Candidate, list[Candidate], list[Candidate]]:
    """``best``, its group (a sphere's fragments) and the others that could be the target
    (one too big for the learned radius cannot be the marker, unless the best is too; nor,
    for a sphere, one cut by the search window's edge larger than a whole best: the
    window is centred where the marker is tracked or expected, so a blob it cuts is a
    look-alike coming into view; the harsh held-out lab's green cylinder, 600-800 px
    beside the marker's 165, made every look at the start pose ambiguous)."""
    group = [best]
    if target.shape == "sphere" and not best.problems:
        group = _fragments(best, [c for c in plausible if c is not best], expected_radius)
    cut_aside = target.shape == "sphere" and not _cut(best)
    others = [c for c in plausible if not _among(c, group) and (c.area <= limit or best.area > limit)
              and not (cut_aside and _cut(c) and c.area > best.area)]
    return best, group, others


def _cut(c: Candidate) -> bool:
    """Whether ``c`` touches the search window's edge (inside the image)."""
    return any(kind == "window" for kind, _ in c.problems)


def _roundish(view: ImageView, labels: np.ndarray, origin: tuple[int, int], c: Candidate, target: TargetConfig,
              cfg: SphereFitConfig, expected_radius: float | None) -> bool:
    """Whether candidate ``c``'s outline may be the marker's: its sphere fit does not find
    it "not round" (partly hidden, merged with another blob or of another size still may)."""
    x, y, w, h = c.bbox
    lx, ly = x - origin[0], y - origin[1]
    blob = (labels[ly : ly + h, lx : lx + w] == c.label).astype(np.uint8)
    est = estimate_sphere(view.bgr, blob, (x, y), target.edge_colour, cfg, centroid=c.centroid, prior_radius=expected_radius)
    return est is not None and (est.problem is None or not est.problem[1].startswith("not round"))


def _among(c: Candidate, group: Sequence[Candidate]) -> bool:
    """Whether ``c`` is one of ``group`` (by identity: cheaper than comparing fields)."""
    return any(c is g for g in group)


def _split_lookalikes(cands: list[Candidate], view: ImageView, labels: np.ndarray, stats: np.ndarray, cents: np.ndarray,
                      origin: tuple[int, int], t: TargetConfig, exp: float | None, expected_shape: tuple[float, float] | None,
                      prior: TargetPrior, window: Rect | None) -> list[Candidate]:
    """The target's part of blobs refused for their colour that are the target merged
    with a touching look-alike (:func:`vision.lookalike.colour_core`), as new candidates:
    their pixels get new labels in ``labels``."""
    assert prior.colour is not None
    out: list[Candidate] = []
    for c in cands:
        # Refused for its colour, or too big for the target (a learned maximum area: the
        # marker merged with a look-alike disc behind it is larger than the marker alone).
        too_big = c.problems and c.problems[0][0] == "size" and c.area > t.max_area
        if not (c.rejected and c.problems and (c.problems[0][0] == "colour" or too_big) and c.area >= 2 * t.min_area):
            continue
        x, y, w, h = c.bbox
        lx, ly = x - origin[0], y - origin[1]
        crop = labels[ly : ly + h, lx : lx + w]
        comp = (crop == c.label).astype(np.uint8)
        core = colour_core(view.bgr[y : y + h, x : x + w], comp, prior.colour, t.split_contrast)
        if core is None:
            continue
        n, sub, st, ce = cv2.connectedComponentsWithStats(core, connectivity=8)
        for j in range(1, n):
            if st[j, cv2.CC_STAT_AREA] < t.min_area:
                continue
            new = len(stats)
            crop[sub == j] = new
            stats = np.vstack([stats, st[j] + np.array([lx, ly, 0, 0, 0])])
            cents = np.vstack([cents, ce[j] + np.array([lx, ly])])
            piece = coloured(judge(labels, stats, cents, new, origin, t, exp, expected_shape, view.size, window, view.bgr), t, prior)
            if not piece.rejected:
                log.debug("%s: a blob of %d px mixes it with a look-alike: its part of %d px kept", t.name, c.area, piece.area)
                out.append(dataclasses.replace(piece, note=SPLIT_NOTE))
    return out


def _fragments(best: Candidate, rest: Sequence[Candidate], expected_radius: float | None) -> list[Candidate]:
    """``best`` and the plausible candidates near enough to be pieces of the same
    marker (an occluder across it cuts it in two): within one marker diameter."""
    r = expected_radius if expected_radius is not None else max(best.length, best.width) / 2.0
    reach = FRAGMENT_REACH * r
    bx, by, bw, bh = best.bbox
    out = [best]
    for c in rest:
        if c.problems:
            continue
        x, y, w, h = c.bbox
        gap_x = max(x - (bx + bw), bx - (x + w), 0)
        gap_y = max(y - (by + bh), by - (y + h), 0)
        far = max(x + w, bx + bw) - min(x, bx), max(y + h, by + bh) - min(y, by)
        if math.hypot(gap_x, gap_y) <= reach and max(far) <= 2.0 * r + FRAGMENT_SLACK:
            out.append(c)
    return out


def _sphere_detection(view: ImageView, target: TargetConfig, cfg: SphereFitConfig, labels: np.ndarray, group: list[Candidate],
                      origin: tuple[int, int], expected_radius: float | None, expected_fill: float, note: str,
                      common: dict, prior: TargetPrior | None) -> Detection:
    """The sphere measured from its blob(s): valid with a sigma, or the reason not."""
    best = group[0]
    x0 = min(c.bbox[0] for c in group) - origin[0]
    y0 = min(c.bbox[1] for c in group) - origin[1]
    x1 = max(c.bbox[0] + c.bbox[2] for c in group) - origin[0]
    y1 = max(c.bbox[1] + c.bbox[3] for c in group) - origin[1]
    crop = labels[y0:y1, x0:x1]
    if len(group) == 1:
        blob = (crop == best.label).astype(np.uint8)
    else:
        blob = np.isin(crop, [c.label for c in group]).astype(np.uint8)
    area = sum(c.area for c in group)
    centroid = (sum(c.centroid[0] * c.area for c in group) / area, sum(c.centroid[1] * c.area for c in group) / area)
    bbox = (x0 + origin[0], y0 + origin[1], x1 - x0, y1 - y0)
    corner = (x0 + origin[0], y0 + origin[1])
    if prior is not None and prior.tracked_here(best):
        cfg = dataclasses.replace(cfg, radius_tolerance=min(cfg.radius_tolerance * TRACKED_RADIUS_SLACK, 0.9))
    est = estimate_sphere(view.bgr, blob, corner, target.edge_colour, cfg, centroid=centroid, prior_radius=expected_radius,
                          fill=expected_fill)
    if est is not None and est.problem is not None and prior is not None and prior.colour is not None:
        # Refused (not round, not alone, too big, too much of it hidden): a look-alike of
        # a paler or other hue may touch the marker, merged with it in the mask or split
        # off it, and then the rays run on into it. Measure the marker's part alone,
        # with the look-alike's pixels taken out of the colour signal, if there is one.
        split = best.note == SPLIT_NOTE
        core = None
        if not split and est.problem[0] == "shape":  # not round, not alone: merged with one in the mask?
            core = colour_core(view.bgr[corner[1] : corner[1] + blob.shape[0], corner[0] : corner[0] + blob.shape[1]],
                               blob, prior.colour, target.split_contrast)
        # Else a blob of its own (a look-alike's beside it, or split off it already): a
        # marker partly hidden by a grey occluder is not split by colour (JPEG's bleeding
        # along the occluder's edge would split it).
        core = blob if core is None else core
        radius = expected_radius if expected_radius is not None else est.radius
        known = math.isfinite(radius)
        circle = (est.centre[0], est.centre[1], radius + 1.0) if known and all(map(math.isfinite, est.centre)) else None
        bgr = _lookalikes_greyed(view.bgr, labels, origin, core, corner, (radius if known else 0.0) + cfg.ray_span + 3.0,
                                 target.min_area, circle)
        if bgr is not view.bgr or core is not blob:
            again = _alone(view, core, corner, target, cfg, expected_radius, expected_fill, bgr)
            if again is not None:
                log.debug("%s: %s; its part of the marker's colour measured alone", target.name, est.problem[1])
                est, note = again, note if SPLIT_NOTE in note else _join_note(SPLIT_NOTE, note)
                area = int(cv2.countNonZero(core))
    metrics = common["metrics"]
    if est is None:
        return Detection(target.name, "occluded", f"partly hidden: too little of the {target.name} left to fit its outline",
                         area=area, bbox=bbox, best=best, note=note, **common)
    metrics.update(sphere=est, arc=est.arc, rms=est.rms, outside=est.outside, expected_radius=expected_radius)
    if not est.ok:
        assert est.problem is not None
        kind, text = est.problem
        metrics["area_only"] = kind == "size-radius"
        public = "size" if kind == "size-radius" else kind
        return Detection(target.name, public, text, area=area, bbox=bbox, best=best, note=note, hidden=est.hidden,
                         radius=est.radius if math.isfinite(est.radius) else None, **common)
    return Detection(target.name, "ok", "", uv=est.centre, area=area, bbox=bbox, best=best, note=note, sigma=est.sigma,
                     hidden=est.hidden, radius=est.radius, **common)


def _lookalikes_greyed(bgr: np.ndarray, labels: np.ndarray, origin: tuple[int, int], core: np.ndarray, corner: tuple[int, int],
                       reach: float, min_px: int, circle: tuple[float, float, float] | None = None) -> np.ndarray:
    """``bgr`` with the pixels of the target's colour near the marker's part ``core`` (a
    uint8 mask whose pixel (0, 0) is image pixel ``corner``) that are not in it, within
    ``reach`` px of its box, of components with at least ``min_px`` pixels there (a
    look-alike, not specks of sensor noise) and, given the refused estimate's ``circle``
    (u, v, radius), not mostly within it, set to their own grey: the colour signal
    then falls at the marker's edge against a touching look-alike as it does against the
    table, and the outline's rays end there instead of running on into it. ``labels``: the
    search region's components (its pixel (0, 0) is image pixel ``origin``). A copy,
    or ``bgr`` itself when there is nothing to grey."""
    H, W = labels.shape
    h, w = core.shape
    r = int(math.ceil(reach))
    lx0, ly0 = max(corner[0] - origin[0] - r, 0), max(corner[1] - origin[1] - r, 0)
    lx1, ly1 = min(corner[0] - origin[0] + w + r, W), min(corner[1] - origin[1] + h + r, H)
    if lx1 <= lx0 or ly1 <= ly0:
        return bgr
    sub = labels[ly0:ly1, lx0:lx1]
    n = int(sub.max()) + 1
    counts = np.bincount(sub.ravel(), minlength=n)
    big = counts >= min_px
    if circle is not None:
        # A fragment of the marker itself (an occluder's bar across it) lies mostly
        # within the refused estimate's circle; a look-alike mostly outside it.
        yy, xx = np.mgrid[ly0:ly1, lx0:lx1]
        inside = np.hypot(xx + origin[0] - circle[0], yy + origin[1] - circle[1]) <= circle[2]
        big &= np.bincount(sub[inside].ravel(), minlength=n) * 2 < counts
    big[0] = False
    other = big[sub]
    cx, cy = corner[0] - origin[0] - lx0, corner[1] - origin[1] - ly0  # the core's place in that crop
    other[cy : cy + h, cx : cx + w] &= core == 0
    if not other.any():
        return bgr
    # Grown by a pixel: the look-alike's anti-aliased edge, which the mask leaves out.
    other = cv2.dilate(other.astype(np.uint8), _KERNEL3) > 0
    other[cy : cy + h, cx : cx + w] &= core == 0
    out = bgr.copy()
    x0, y0 = origin[0] + lx0, origin[1] + ly0
    patch = out[y0 : y0 + other.shape[0], x0 : x0 + other.shape[1]]
    grey = patch.mean(axis=2).astype(patch.dtype)
    patch[other] = grey[other][:, None]
    return out


def _alone(view: ImageView, core: np.ndarray, corner: tuple[int, int], target: TargetConfig, cfg: SphereFitConfig,
           expected_radius: float | None, expected_fill: float, bgr: np.ndarray | None = None) -> SphereEstimate | None:
    """The marker measured from its part ``core`` of a blob it shares with a look-alike,
    or None if that cannot be trusted either (``bgr``: the image with the look-alike
    greyed, :func:`_lookalikes_greyed`; else the view's). The look-alike's pixels next to
    the marker take on some of its colour (blur, compression) and stay in the core: if
    they stick out of the fitted circle, only the core's pixels within it are measured
    again."""
    if int(cv2.countNonZero(core)) < target.min_area:
        return None
    bgr = view.bgr if bgr is None else bgr
    est = estimate_sphere(bgr, core, corner, target.edge_colour, cfg, prior_radius=expected_radius, fill=expected_fill)
    if est is not None and est.problem is not None and est.problem[0] == "shape" and math.isfinite(est.radius):
        disc = np.zeros_like(core)
        c = (int(round((est.centre[0] - corner[0]) * 16)), int(round((est.centre[1] - corner[1]) * 16)))
        cv2.circle(disc, c, int(round((est.radius + CLIP_MARGIN) * 16)), 1, -1, cv2.LINE_8, 4)
        est = estimate_sphere(bgr, core & disc, corner, target.edge_colour, cfg, prior_radius=expected_radius, fill=expected_fill)
    return est if est is not None and est.ok else None


def _join_note(*parts: str) -> str:
    return "; ".join(p for p in parts if p)


def _where(search: str) -> str:
    return "search window" if search == "window" else "image"


#: Problem kinds in the order they are reported when a candidate has several.
_PRIORITY = ("border", "window", "occluded", "occluded-shape", "occluded-area", "size-area")


def _primary(problems: Sequence[tuple[str, str]]) -> tuple[str, str]:
    kind, text = min(problems, key=lambda p: _PRIORITY.index(p[0]) if p[0] in _PRIORITY else len(_PRIORITY))
    public = {"occluded-area": "occluded", "occluded-shape": "occluded", "size-area": "size"}.get(kind, kind)
    return public, text


