"""The stack learns what its gripper marker and its object look like, from stereo looks
taken around the arm's own commanded motions: no calibration, no click, no colour known
beforehand beyond "saturated" (:func:`learn_appearance`).

The caller (who drives the arm; this module cannot) takes :class:`Look` s in
*stations*: at a pose, a reference look (``moved="none"``), then looks after small
motions made from it, each labelled with what moved since the reference:

* ``"gripper"``: a wrist pitch or roll, a few mm up or down: the marker moves in both
  images, nothing else does;
* ``"turret"``: a small waist turn (a degree or two): the cameras ride on the turret, so
  everything on the arm (the marker) stays put in both images, and everything standing
  in the world (the object, look-alikes on the table) shifts.

The next ``"none"`` look starts a new station (another pose, other light on the marker:
two or three stations cover lit and shaded views). In every look each camera's
saturated blobs are found (:mod:`vision.saturated`) and each blob of a station's
reference is followed through the station's looks (:mod:`vision.stations`: the nearest
blob of its colour and size): *still*, *moved* or lost. Then:

1. **The marker**, per station: a blob that moved in a gripper look, never shifted in a
   turret look, and in both images moved in step (in the same gripper looks) with a blob
   of its colour in the other image. Several such pairs: that station says nothing;
   stations whose marker's colour differs from the others' are outvoted; a station
   with none (the marker touches a look-alike of a paler shade of its hue: one blob) is
   looked at again within the marker's colour as the others saw it, or, where no
   station saw it in both images, as the blobs that moved with every gripper motion in
   one image saw it.
2. **The object**, at the first station with a turret look that decides: a whole blob
   in both images (paired by colour and size) that shifted with the waist turn and
   stayed put under the gripper's motions. Things fixed to the arm's turret stay put in
   both and are not it; without a hint, nor are things of the marker's hue, of any
   saturation (its look-alikes: the detector could not tell the two targets apart by
   colour). Several candidates: a :class:`Hint` (a point in one image, ``CAM:U,V``; one per camera if
   need be) picks among them, or the rule ``"nearest"`` (the default): the candidate
   nearest the point of the table below the tool in both images (summed; in the one
   image where a station's marker was found only there, a look-alike behind it in the
   other), taken only when every other one is ``NEAREST_MARGIN`` times as far. That point is the marker's
   image velocity over the lift looks (``Look.lift_mm``) extrapolated down the tool's
   height (``Look.height_mm``, the arm's own kinematics); without them, the marker. Put
   the object below the ready pose for learning (the campaign does) and it is clearly
   nearest: look-alikes stand beyond the arm's reach. Else the learner refuses (:class:`AmbiguousObjectError`, listing them). A turret look at every
   station gives the object more chances to be seen clear of the gripper.
3. **Their appearance** is fitted to every sighting of each
   (:func:`vision.appearance_model.fit_model`); the pixel noise (for the brightness floor)
   is measured between each station's looks.

Honest: the learner sees only the images and the motions' labels; the base configuration
given to it lends its blob checks and other settings, never its colours.

Imports ``appearance_model``, ``config``, ``detect``, ``errors``, ``lookalike``,
``saturated`` and ``stations`` of this package.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .appearance_model import TargetModel, fit_model
from .config import ChromaRange, VisionConfig, to_toml
from .errors import VisionError
from .detect import plausible_candidates
from .lookalike import Appearance, ReadyView
from .saturated import Blob, View, chroma_offset, colour_distance, hue_angle_deg
from .stations import MATCH_AREA, MOVE_PX, PAIR_TOLERANCE, Look, Station, Track, group, pixel_noise, track_views, tracked

log = logging.getLogger(__name__)

#: How to choose between several object candidates without a hint.
Rule = Literal["refuse", "nearest"]
RULES: tuple[str, ...] = typing.get_args(Rule)

#: Where a station shows no marker (it touches a look-alike of a paler shade of its hue in
#: one image: one blob), its blobs are found again within the marker's colour as the
#: other stations saw it: pixels at least this far of the way from grey to it, and
#: within the spread below to its side. 0.85: the realistic scene's look-alikes lie
#: 0.6-0.8 of the way, the marker's own pixels 0.9-1.0 (``split_contrast``).
SPLIT_MIN = 0.85
SPLIT_SPREAD = 0.3
#: Blobs of the two cameras paired by colour (``PAIR_TOLERANCE``) are one thing only with
#: areas within this factor of each other: both cameras ride on the turret and see the
#: workspace from similar distances (the twin's: the object's two areas lie
#: within 2.2x of each other), while two look-alikes paired by colour alone may differ 20x.
PAIR_AREA = 4.0
#: A hint picks the candidate it lies on, or the nearest one within this (px).
HINT_PX = 10.0
#: The "nearest" rule takes the candidate nearest the marker only when every other one is
#: at least this many times as far (summed over both images).
NEAREST_MARGIN = 1.5
#: Without a hint, world blobs whose hue lies within this (degrees in the chromaticity
#: plane, :func:`vision.saturated.hue_angle_deg`) of the marker's are its look-alikes, of
#: any saturation: a paler green thing is not the object beside a green marker. 30: the
#: twin's marker look-alikes lie within 10, and objects meant to be told from the marker
#: by colour differ from it by 60 degrees of hue or more.
MARKER_HUE_DEG = 30.0
#: Distances to the reference point under this (px) count as this much: the point below
#: the tool is extrapolated from the marker, some tens of px off where the object stands.
NEAR_FLOOR_PX = 30.0
#: A blob is a look-alike of a target's hue, paler, when its colour lies within this to
#: the side of the target's and at least LOOKALIKE_ALONG of its way from grey: a blob
#: mixing the marker with a look-alike's pixels reads 0.5 of the way and says nothing of
#: either.
LOOKALIKE_SIDE = 0.1
LOOKALIKE_ALONG = 0.6
#: Confidence grows with the views used up to this many per target: two stations, two
#: cameras, three looks each.
FULL_VIEWS = 12


class LearningError(VisionError):
    """The appearance could not be learned from the looks given (the message says why)."""


class MarkerNotFoundError(LearningError):
    """No saturated blob moved with the gripper's motions, in step, in both images."""


class ObjectNotFoundError(LearningError):
    """No saturated blob that stands in the world (shifts with a waist turn, stays put
    under the gripper's motions) is seen in both images, or none at the hint."""


class AmbiguousObjectError(ObjectNotFoundError):
    """Several object candidates and neither a hint nor the rule to choose between them."""

    def __init__(self, message: str, candidates: Sequence[ObjectCandidate]) -> None:
        super().__init__(message)
        self.candidates = tuple(candidates)


@dataclass(frozen=True)
class Hint:
    """A point on the object in one image (camera 1 or 2), in the reference look of the
    first station with a turret look (where hints make the object found)."""

    camera: int
    u: float
    v: float

    def __post_init__(self) -> None:
        if self.camera not in (1, 2):
            raise ValueError(f"a hint's camera is 1 or 2, got {self.camera}")


def parse_hint(text: str) -> Hint:
    """A :class:`Hint` from ``CAM:U,V`` (``2:311,240``)."""
    try:
        cam, _, point = text.partition(":")
        u, v = (float(x) for x in point.split(","))
        return Hint(int(cam), u, v)
    except ValueError as exc:
        raise ValueError(f"a hint is CAM:U,V (camera 1 or 2, a pixel), got {text!r}: {exc}") from None


@dataclass(frozen=True)
class ObjectCandidate:
    """A possible object: its blob's centroid in each camera's reference image, its areas
    (px) and colour (camera 1's)."""

    uv: tuple[tuple[float, float], tuple[float, float]]
    area: tuple[int, int]
    chroma: tuple[float, float]

    def describe(self) -> str:
        (u1, v1), (u2, v2) = self.uv
        return f"1:{u1:.0f},{v1:.0f} and 2:{u2:.0f},{v2:.0f} ({self.area[0]}/{self.area[1]} px)"


@dataclass(frozen=True)
class LearnReport:
    """How the learning went: looks and views used, the fitted figures, a confidence."""

    looks: int
    stations: int
    #: Stations whose marker was found and used.
    marker_stations: int
    gripper: TargetModel
    object: TargetModel
    #: 0..1 per target: more views, and views that agree on the colour, count more.
    confidence: dict[str, float]
    notes: tuple[str, ...] = ()

    def summary(self) -> str:
        """A few lines for logs and the command line."""
        lines = [f"learned from {self.looks} looks at {self.stations} station(s) (marker found at {self.marker_stations}); "
                 f"confidence {min(self.confidence.values()):.2f} ("
                 + ", ".join(f"{k} {v:.2f}" for k, v in self.confidence.items()) + ")",
                 self.gripper.summary(), self.object.summary()]
        return "\n".join(lines + [f"note: {n}" for n in self.notes])


@dataclass(frozen=True)
class LearnedAppearance:
    """What was learned: both targets' models, the vision configuration made from them
    over ``base``, and the report."""

    gripper: TargetModel
    object: TargetModel
    base: VisionConfig
    report: LearnReport
    image_size: tuple[int, int]
    #: What the first station's reference look (the ready pose) showed: the marker's
    #: place and the fixed look-alikes of each target's hue
    #: (:meth:`vision.pipeline.VisionObserver.use_config` seeds the trackers with it).
    ready: ReadyView = dataclasses.field(default_factory=ReadyView)

    @property
    def config(self) -> VisionConfig:
        """``base`` with both targets' colour models, shapes and sizes learned."""
        return dataclasses.replace(self.base, gripper=self.gripper.target_config(self.base.gripper),
                                   object=self.object.target_config(self.base.object), image_size=self.image_size)

    def toml(self) -> str:
        """The configuration as the TOML :func:`vision.config.load_config` reads."""
        return to_toml(self.config.to_dict())

    def with_models(self, gripper: TargetModel | None = None, object_: TargetModel | None = None) -> LearnedAppearance:
        """The same with models followed since (:func:`vision.appearance_model.follow`)."""
        return dataclasses.replace(self, gripper=gripper or self.gripper, object=object_ or self.object)


def _marker_at(st: Station) -> tuple[tuple[Track, Track] | None, str]:
    """The marker's tracks in both cameras at one station, or None and why not."""
    if not st.gripper:
        return None, "no gripper look"
    moving = [[t for t in st.tracks[cam] if t.count("moved", st.gripper) and not t.count("moved", st.turret)] for cam in (0, 1)]
    scored = []
    for a in moving[0]:
        for b in moving[1]:
            if not _paired(a, b):
                continue
            moved = [{i for i, s, _ in t.states if s == "moved" and i in st.gripper} for t in (a, b)]
            still = [{i for i, s, _ in t.states if s == "still" and i in st.gripper} for t in (a, b)]
            agree = len(moved[0] & moved[1])
            score = agree - len(moved[0] & still[1]) - len(moved[1] & still[0])
            if agree and score >= 1:
                scored.append((score, a, b))
    if not scored:
        counts = [len(m) for m in moving]
        return None, f"no blob moved with the gripper in step in both images ({counts[0]} and {counts[1]} moved in cameras 1 and 2)"
    best = max(s for s, _, _ in scored)
    top = [(a, b) for s, a, b in scored if s == best]
    if len(top) > 1:
        return None, f"{len(top)} blobs moved with the gripper alike: which is the marker is not clear"
    return top[0], ""


def _lone_colour(stations: Sequence[Station]) -> tuple[float, float] | None:
    """The marker's colour where no station saw it move in step in both images (it touched
    a look-alike in one camera at each): the colour most blobs share that moved in every
    gripper look of their station, in one camera, and never with the waist; None if none."""
    lone = [t.blob.chroma for st in stations if st.gripper for cam in (0, 1) for t in st.tracks[cam]
            if t.count("moved", st.gripper) == len(st.gripper) and not t.count("moved", st.turret)]
    if not lone:
        return None
    votes = [sum(colour_distance(c, d) <= PAIR_TOLERANCE for d in lone) for c in lone]
    lead = lone[int(np.argmax(votes))]
    return tuple(np.median([c for c in lone if colour_distance(c, lead) <= PAIR_TOLERANCE], axis=0))  # type: ignore[return-value]


def _markers(looks: Sequence[Look], stations: Sequence[Station]) -> tuple[list[tuple[int, tuple[Track, Track]]], list[str]]:
    """The marker's tracks at each station where it was found (outvoting stations whose
    marker's colour disagrees with most; looked for again within its colour where it was
    not), and notes."""
    found, missed = [], {}
    for n, st in enumerate(stations):
        pair, why = _marker_at(st)
        if pair is None:
            missed[n] = why
        else:
            found.append((n, pair))
    colour = None
    if found and missed:
        colour = tuple(np.median([p[c].blob.chroma for _, p in found for c in (0, 1)], axis=0))
    elif missed:
        colour = _lone_colour(stations)
    if colour is not None:
        within = ChromaRange(chroma=colour, chroma_min=SPLIT_MIN, chroma_spread=SPLIT_SPREAD)
        for n in [n for n in missed if stations[n].gripper]:
            pair, _ = _marker_at(tracked(looks, stations[n], within))
            if pair is not None:
                found.append((n, pair))
                del missed[n]
                log.debug("station %d: the marker found within its colour (it touches a look-alike)", n + 1)
        found.sort(key=lambda x: x[0])
    notes = [f"station {n + 1}: {why}" for n, why in missed.items()]
    if not found:
        raise MarkerNotFoundError("the gripper's marker was not found: " + "; ".join(notes)
                                  + ". The looks need gripper motions (moved='gripper') that move a saturated marker "
                                  f"at least {MOVE_PX:g} px in both images")
    votes = [sum(colour_distance(q[0].blob.chroma, p[0].blob.chroma) <= PAIR_TOLERANCE for _, q in found) for _, p in found]
    lead = found[int(np.argmax(votes))][1][0].blob.chroma
    kept = [(n, p) for n, p in found if colour_distance(p[0].blob.chroma, lead) <= PAIR_TOLERANCE]
    if 2 * len(kept) <= len(found) and len(found) > 1:
        raise MarkerNotFoundError(f"the stations disagree on the marker's colour ({len(found)} stations, at most {len(kept)} agree)")
    notes += [f"station {n + 1}: the blob that moved there is not of the marker's colour; not used"
              for n, _ in found if all(n != k for k, _ in kept)]
    return kept, notes


def _world(st: Station, cam: int) -> list[Track]:
    """A station's whole blobs in one camera that stand in the world: shifted with a waist
    turn, still under every gripper motion that saw them."""
    return [t for t in st.tracks[cam] if t.blob.whole and t.count("moved", st.turret)
            and not t.count("moved", st.gripper) and not t.count("between", st.gripper)]


def _paired(a: Track, b: Track) -> bool:
    """Camera 1's track ``a`` and camera 2's ``b`` may be one thing: of one colour, of
    comparable size."""
    return (colour_distance(b.blob.chroma, a.blob.chroma) <= PAIR_TOLERANCE
            and max(a.blob.area / b.blob.area, b.blob.area / a.blob.area) <= PAIR_AREA)


def _candidate(a: Track, b: Track) -> ObjectCandidate:
    return ObjectCandidate((a.blob.centroid, b.blob.centroid), (a.blob.area, b.blob.area), a.blob.chroma)


def _object(looks: Sequence[Look], stations: Sequence[Station], markers: dict[int, tuple[Track, Track]], hints: Sequence[Hint],
            rule: Rule) -> tuple[int, tuple[Track, Track]]:
    """The station the object was found at and its tracks in both cameras. With hints,
    the first station with a turret look decides; without, the first of them that finds
    one candidate (or picks one by the rule) does, the others that find one of another
    colour are outvoted (the ready pose stands over the object: the first station sees
    it best). None deciding: the first station's refusal (an ambiguity first)."""
    turret = [n for n, st in enumerate(stations) if st.turret]
    if not turret:
        raise ObjectNotFoundError("no turret look (moved='turret'): a small waist turn is what tells a thing standing in the "
                                  "world from one on the arm")
    found: list[tuple[int, tuple[Track, Track]]] = []
    missed: list[ObjectNotFoundError] = []
    for n in turret[:1] if hints else turret:
        try:
            found.append((n, _object_at(looks, stations[n], n, markers, hints, rule)))
        except ObjectNotFoundError as exc:
            missed.append(exc)
            log.debug("%s", exc)
    if not found:
        ambiguous = [e for e in missed if isinstance(e, AmbiguousObjectError)]
        raise (ambiguous or missed)[0]
    colour = found[0][1][0].blob.chroma
    for n, p in found[1:]:
        if colour_distance(p[0].blob.chroma, colour) > PAIR_TOLERANCE:
            log.info("station %d took %s for the object, of another colour than station %d's %s: station %d's kept",
                     n + 1, _candidate(*p).describe(), found[0][0] + 1, _candidate(*found[0][1]).describe(), found[0][0] + 1)
    return found[0]


def _object_at(looks: Sequence[Look], st: Station, n: int, markers: dict[int, tuple[Track, Track]], hints: Sequence[Hint],
               rule: Rule) -> tuple[Track, Track]:
    """The object's tracks in both cameras at station ``n`` (see the module's
    description). Without a hint, things of the marker's colour are its look-alikes."""
    world = (_world(st, 0), _world(st, 1))
    pairs = [(a, b) for a in world[0] for b in world[1] if _paired(a, b)]
    lookalikes = 0
    if not hints:
        marker = [p[c].blob.chroma for p in markers.values() for c in (0, 1)]
        kept = [p for p in pairs if all(hue_angle_deg(p[c].blob.chroma, m) > MARKER_HUE_DEG for m in marker for c in (0, 1))]
        lookalikes, pairs = len(pairs) - len(kept), kept
    if not pairs:
        raise ObjectNotFoundError(f"station {n + 1}: no saturated blob shifted with the waist turn and stayed put under the "
                                  "gripper's motions in both images" + (f" but {lookalikes} of the marker's colour (give a hint "
                                                                        "if one is the object)" if lookalikes else ""))
    for h in hints:
        tracks = world[h.camera - 1]
        on = [t for t in tracks if t.blob.contains(h.u, h.v)]
        near = on or [t for t in tracks if math.dist(t.blob.centroid, (h.u, h.v)) <= HINT_PX]
        if not near:
            raise ObjectNotFoundError(f"no object candidate at the hint {h.camera}:{h.u:g},{h.v:g}; candidates: "
                                      + "; ".join(_candidate(a, b).describe() for a, b in pairs))
        pick = min(near, key=lambda t: math.dist(t.blob.centroid, (h.u, h.v)))
        pairs = [p for p in pairs if p[h.camera - 1] is pick]
    if not pairs:
        raise ObjectNotFoundError("the hints point at candidates that are not one thing in both images")
    if len(pairs) > 1 and rule == "nearest":
        ref = _reference(looks, st, markers[n]) if n in markers else _one_camera_reference(looks, st, markers)
        if ref is not None:
            pairs = _nearest(pairs, ref) or pairs
    if len(pairs) > 1:
        cands = [_candidate(a, b) for a, b in pairs]
        if hints:
            ask = f": give a hint in camera {3 - hints[0].camera} too" if len(hints) == 1 else ""
        else:
            ask = ": give a hint (CAM:U,V)" + ("" if rule == "nearest" else " or the rule 'nearest'")
        raise AmbiguousObjectError(f"station {n + 1}: {len(cands)} object candidates stand in the world in both images: "
                                   + "; ".join(c.describe() for c in cands) + ask, cands)
    return pairs[0]


def _reference(looks: Sequence[Look], st: Station, marker: Sequence[Track]) -> tuple[tuple[float, float], ...]:
    """Where the "nearest" rule measures from, per camera: the point of the table below the
    tool (the marker's image velocity over the station's lift looks, extrapolated down the
    reference's height), or, without heights or lifts, the marker itself."""
    height = looks[st.ref].height_mm
    out = []
    for track in marker:
        ref = np.array(track.blob.centroid)
        lifts = [(looks[i].lift_mm, np.array(b.centroid) - ref) for i, _, b in track.states
                 if b is not None and looks[i].lift_mm is not None]
        if height is None or not lifts:
            out.append(tuple(ref))
            continue
        velocity = sum(h * d for h, d in lifts) / sum(h * h for h, _ in lifts)  # px per mm up
        out.append(tuple(ref - height * velocity))
    return tuple(out)  # type: ignore[return-value]


def _one_camera_reference(looks: Sequence[Look], st: Station, markers: dict[int, tuple[Track, Track]]
                          ) -> tuple[tuple[float, float] | None, ...] | None:
    """Where the "nearest" rule measures from at a station whose marker was not found in
    both images (a look-alike behind it in one): in each camera where exactly one blob of
    the marker's colour (as found at the other stations) moved with the gripper and not
    with the turret, as :func:`_reference` does; None in the other camera, and None in
    all when no camera has one."""
    if not markers or not st.gripper:
        return None
    colours = [p[c].blob.chroma for p in markers.values() for c in (0, 1)]
    colour = (float(np.median([c[0] for c in colours])), float(np.median([c[1] for c in colours])))
    out: list[tuple[float, float] | None] = []
    for cam in (0, 1):
        moving = [t for t in st.tracks[cam] if t.count("moved", st.gripper) and not t.count("moved", st.turret)
                  and colour_distance(t.blob.chroma, colour) <= PAIR_TOLERANCE]
        out.append(_reference(looks, st, (moving[0],))[0] if len(moving) == 1 else None)
    return tuple(out) if any(r is not None for r in out) else None


def _nearest(pairs: Sequence[tuple[Track, Track]], ref: Sequence[tuple[float, float] | None]) -> list[tuple[Track, Track]] | None:
    """The one candidate nearest ``ref`` in both images (summed over the cameras that have
    a reference), when every other one is ``NEAREST_MARGIN`` times as far; None when none
    is clearly nearest."""
    def far(p: tuple[Track, Track]) -> float:
        return sum(max(math.dist(p[c].blob.centroid, r), NEAR_FLOOR_PX) for c, r in enumerate(ref) if r is not None)

    ranked = sorted(pairs, key=far)
    return [ranked[0]] if far(ranked[1]) >= NEAREST_MARGIN * far(ranked[0]) else None


def _object_views(looks: Sequence[Look], stations: Sequence[Station], at: int, found: tuple[Track, Track],
                  markers: dict[int, tuple[Track, Track]]) -> list[View]:
    """The object's sightings: all at the station it was found at; at the others, the one
    reference blob per camera of its colour and size that did not move with the gripper."""
    views = []
    for n, st in enumerate(stations):
        for cam in (0, 1):
            if n == at:
                track: Track | None = found[cam]
            else:
                like = [t for t in st.tracks[cam] if t.blob.whole and _like_still(st, t, found[cam].blob)
                        and (n not in markers or t is not markers[n][cam])]
                track = like[0] if len(like) == 1 else None
            if track is not None:
                views += track_views(looks, st, cam, track)
    return views


def _object_blobs(st: Station, found: tuple[Track, Track]) -> tuple[list[Blob], list[Blob]]:
    """Station ``st``'s blobs per camera that may be the object found elsewhere (its
    colour and size, still under the gripper's motions): not look-alikes to remember,
    whichever it is."""
    return tuple([t.blob for t in st.tracks[cam] if _like_still(st, t, found[cam].blob)]  # type: ignore[return-value]
                 for cam in (0, 1))


def _like_still(st: Station, t: Track, ref: Blob) -> bool:
    """Whether station ``st``'s track ``t`` is of ``ref``'s colour and size and did not move
    with the gripper: the object ``ref`` is, seen from that station."""
    return (colour_distance(t.blob.chroma, ref.chroma) <= PAIR_TOLERANCE
            and max(t.blob.area / ref.area, ref.area / t.blob.area) <= MATCH_AREA
            and not t.count("moved", st.gripper))


def _ready_view(looks: Sequence[Look], st: Station, config: VisionConfig, targets: dict[str, Sequence[Sequence[Blob]]]
                ) -> ReadyView:
    """What station ``st``'s reference (the ready pose) showed, as the detector with
    ``config`` sees it: the marker's place and, per target, the candidates it would
    weigh there that are not the target (``targets``: the target's blobs there per
    camera; a target not placed in a camera gets no look-alikes there: the detector
    must not learn the target itself as one)."""
    homes = {"gripper": tuple(blobs[0].centroid if len(blobs) == 1 else None for blobs in targets["gripper"])}
    statics: dict = {}
    for name, per_cam in targets.items():
        target = getattr(config, name)
        prior = Appearance(target, config.tracker).prior(first_look=True, last=None)
        out = []
        for cam in (0, 1):
            if not per_cam[cam]:
                out.append(())
                continue
            cands = plausible_candidates(looks[st.ref].images[cam], target, prior)
            out.append(tuple((*c.centroid, float(c.area)) for c in cands
                             if not any(_covers(c.bbox, b.centroid) for b in per_cam[cam])))
        statics[name] = tuple(out)
    return ReadyView(homes, statics)  # type: ignore[arg-type]


def _covers(bbox: tuple[int, int, int, int], point: tuple[float, float]) -> bool:
    x, y, w, h = bbox
    return x <= point[0] <= x + w and y <= point[1] <= y + h


def _lookalike_gap(stations: Sequence[Station], chroma: tuple[float, float], own: set[int]) -> float | None:
    """How far short of ``chroma`` (the fraction of its way from grey) the nearest paler
    blob of its hue lies, among the stations' reference blobs that are not a target's
    (``own``: ids of the targets' blobs); None if there is none."""
    gaps = []
    for st in stations:
        for cam in (0, 1):
            for t in st.tracks[cam]:
                if id(t.blob) in own or t.split or t.count("moved", st.gripper):
                    continue  # a target, or on the gripper
                along, side = chroma_offset(t.blob.chroma, chroma)
                if side <= LOOKALIKE_SIDE and LOOKALIKE_ALONG <= along < 1.0:
                    gaps.append(1.0 - along)
    return round(min(gaps), 4) if gaps else None


def _confidence(model: TargetModel) -> float:
    """0..1: more views count more (up to FULL_VIEWS), views that scatter in colour up to
    the model's tolerance count half."""
    return round(float(min(1.0, model.views / FULL_VIEWS) * (1.0 - min(model.scatter / model.colour_tolerance, 1.0) / 2.0)), 3)


def learn_appearance(looks: Sequence[Look], *, hint: Hint | Sequence[Hint] | None = None, rule: Rule = "nearest",
                     base: VisionConfig | None = None) -> LearnedAppearance:
    """Learn the gripper marker's and the object's appearance from ``looks`` taken in
    stations around known motions (see the module's description).

    ``hint``: a point on the object in one image (or one per camera), for when several
    candidates stand in the world; ``rule``: ``"nearest"`` takes the candidate nearest the
    point below the tool (or the marker) when it is clearly nearest, ``"refuse"`` raises instead. ``base``: the
    configuration whose other settings (blob checks, sphere fit, tracker) the learned one
    keeps (default :class:`VisionConfig`'s); its colours are not used. Raises
    :class:`MarkerNotFoundError`, :class:`ObjectNotFoundError` or
    :class:`AmbiguousObjectError` (each says why), ``ValueError`` for malformed looks.
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    hints = [] if hint is None else [hint] if isinstance(hint, Hint) else list(hint)
    if len({h.camera for h in hints}) != len(hints):
        raise ValueError("at most one hint per camera")
    base = base or VisionConfig()
    stations = group(looks)
    kept, notes = _markers(looks, stations)
    markers = dict(kept)
    at, found = _object(looks, stations, markers, hints, rule)
    noise = pixel_noise(looks, stations)
    marker_views = [v for n, pair in kept for cam in (0, 1) if not pair[cam].split
                    for v in track_views(looks, stations[n], cam, pair[cam])]
    gripper = fit_model("gripper", marker_views, noise=noise, base_floor=base.gripper.chroma.brightness_floor)
    obj = fit_model("object", _object_views(looks, stations, at, found, markers), noise=noise,
                    base_floor=base.object.chroma.brightness_floor)
    if len(kept) < 2:
        notes.append("the marker was seen at one station only: lit and shaded views may not both be covered")
    if colour_distance(obj.chroma, gripper.chroma) <= PAIR_TOLERANCE:
        notes.append("the marker and the object are of one colour: only their motion told them apart")
    # Confidence in each target's own colour: its views' scatter against the tolerance they
    # ask for, before that is capped by the look-alikes seen.
    conf = {"gripper": _confidence(gripper), "object": _confidence(obj)}
    own = {id(b) for p in list(markers.values()) + [found] for c in (0, 1) for b in p[c].sightings()}
    own |= {id(b) for st in stations for blobs in _object_blobs(st, found) for b in blobs}
    gripper = dataclasses.replace(gripper, lookalike_gap=_lookalike_gap(stations, gripper.chroma, own))
    obj = dataclasses.replace(obj, lookalike_gap=_lookalike_gap(stations, obj.chroma, own))
    h, w = looks[0].images[0].shape[:2]
    report = LearnReport(len(looks), len(stations), len(kept), gripper, obj, conf, tuple(notes))
    log.info("appearance learned: %s", report.summary())
    learned = LearnedAppearance(gripper, obj, base, report, (w, h))
    at_ready = {"gripper": tuple([markers[0][c].blob] if 0 in markers else [] for c in (0, 1)),
                "object": tuple([found[c].blob] for c in (0, 1)) if at == 0 else _object_blobs(stations[0], found)}
    return dataclasses.replace(learned, ready=_ready_view(looks, stations[0], learned.config, at_ready))
