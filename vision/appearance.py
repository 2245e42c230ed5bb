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
reference is followed through the station's looks (the nearest blob of its colour and
size): *still* (within ``STILL_PX``), *moved* (``MOVE_PX`` or more) or lost. Then:

1. **The marker**, per station: a blob that moved in a gripper look, never shifted in a
   turret look, and in both images moved in step (in the same gripper looks) with a blob
   of its colour in the other image. Several such pairs: that station says nothing;
   stations whose marker's colour differs from the others' are outvoted.
2. **The object**, at the first station with a turret look that shows one: a whole blob
   in both images (paired by colour) that shifted with the waist turn and stayed put
   under the gripper's motions. Things fixed to the arm's turret stay put in both and
   are not it. Several candidates: a :class:`Hint` (a point in one image, ``CAM:U,V``)
   picks among them, or the rule ``"nearest"``: the candidate nearest the marker in both
   images (the ready pose stands over the placement area; look-alikes stand beyond the
   arm's reach), taken only when every other candidate is ``NEAREST_MARGIN`` times as far.
   Else the learner refuses (:class:`AmbiguousObjectError`, listing them).
3. **Their appearance** is fitted to every sighting of each
   (:func:`vision.appearance_model.fit_model`); the pixel noise (for the brightness floor)
   is measured between each station's looks.

Honest: the learner sees only the images and the motions' labels; the base configuration
given to it lends its blob checks and other settings, never its colours.

Imports ``appearance_model``, ``config``, ``errors`` and ``saturated`` of this package.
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

from .appearance_model import TargetModel, View, fit_model
from .config import VisionConfig, to_toml
from .errors import VisionError
from .saturated import Blob, colour_distance, find_blobs

log = logging.getLogger(__name__)

#: What moved since a station's reference look (see the module's description).
Motion = Literal["none", "gripper", "turret"]
MOTIONS: tuple[str, ...] = typing.get_args(Motion)
#: How to choose between several object candidates without a hint.
Rule = Literal["refuse", "nearest"]
RULES: tuple[str, ...] = typing.get_args(Rule)

#: A blob within this (px) of where it was in the reference is still: centroid noise is
#: ~0.1 px, the arm's shadow or a finger passing over a blob moves its centroid less.
STILL_PX = 1.0
#: ... and one this far or further moved. Between the two: not counted either way. A
#: wrist motion of a few degrees or a few mm moves the marker 3-20 px in 512-px images.
MOVE_PX = 2.0
#: A blob is followed to the nearest one within this (px) of its colour (``colour_distance``
#: within PAIR_TOLERANCE) and size (MATCH_AREA): the learning motions move nothing further.
MAX_SHIFT_PX = 60.0
#: Areas of one blob in two looks differ by less than this factor (depth changes a few
#: per cent; a blob the arm half hides is not followed but lost).
MATCH_AREA = 1.5
#: Blobs of the two cameras (and of two stations) with colours closer than this are one
#: thing: white balance and shading move a colour ~0.1; hues 60 degrees apart lie ~1.7.
PAIR_TOLERANCE = 0.3
#: A hint picks the candidate it lies on, or the nearest one within this (px).
HINT_PX = 10.0
#: The "nearest" rule takes the candidate nearest the marker only when every other one is
#: at least this many times as far (summed over both images).
NEAREST_MARGIN = 1.5
#: The pixel noise is measured on every NOISE_STEP-th pixel of each row and column: a
#: 512x512 image still gives 16000 pixels, and the median's cost is a sixteenth.
NOISE_STEP = 4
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
class Look:
    """One stereo look: BGR uint8 images of camera 1 and 2, and what moved since the
    station's reference look (``"none"``: this look is a new reference)."""

    images: tuple[np.ndarray, np.ndarray]
    moved: Motion = "none"

    def __post_init__(self) -> None:
        if self.moved not in MOTIONS:
            raise ValueError(f"moved must be one of {MOTIONS}, got {self.moved!r}")
        if len(self.images) != 2:
            raise ValueError(f"a look needs the images of both cameras, got {len(self.images)}")
        for n, img in enumerate(self.images, 1):
            if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise ValueError(f"camera {n}: expected a BGR uint8 image (H, W, 3), got "
                                 f"{getattr(img, 'dtype', type(img).__name__)} {getattr(img, 'shape', '')}")


@dataclass(frozen=True)
class Hint:
    """A point on the object in one image (camera 1 or 2), in the reference look of the
    station the object is found at (the first with a turret look)."""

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


@dataclass(frozen=True)
class _Track:
    """A station's reference blob in one camera, followed through the station's looks:
    (look index, "still" / "moved" / "between" / "lost", the blob there)."""

    blob: Blob
    states: tuple[tuple[int, str, Blob | None], ...]

    def count(self, state: str, looks: Sequence[int]) -> int:
        return sum(1 for i, s, _ in self.states if s == state and i in looks)

    def sightings(self) -> list[Blob]:
        return [self.blob] + [b for _, s, b in self.states if b is not None]


@dataclass
class _Station:
    """A reference look and the looks made from it, with each camera's tracks."""

    ref: int
    gripper: list[int]
    turret: list[int]
    tracks: tuple[list[_Track], list[_Track]]


def _follow(ref: Blob, blobs: Sequence[Blob]) -> tuple[str, Blob | None]:
    """Where ``ref`` went among a look's ``blobs``: the nearest of its colour and size."""
    near = [(math.dist(ref.centroid, b.centroid), b) for b in blobs
            if colour_distance(b.chroma, ref.chroma) <= PAIR_TOLERANCE and max(b.area / ref.area, ref.area / b.area) <= MATCH_AREA]
    near = [(d, b) for d, b in near if d <= MAX_SHIFT_PX]
    if not near:
        return "lost", None
    d, b = min(near, key=lambda x: x[0])
    return ("still" if d <= STILL_PX else "moved" if d >= MOVE_PX else "between"), b


def _stations(looks: Sequence[Look]) -> list[_Station]:
    """The looks in stations, each camera's reference blobs followed through them."""
    if not looks:
        raise ValueError("no looks to learn from")
    if looks[0].moved != "none":
        raise ValueError(f"the first look must be a reference (moved='none'), got {looks[0].moved!r}")
    shapes = {img.shape for look in looks for img in look.images}
    if len(shapes) != 1:
        raise ValueError(f"all images must have one size, got {sorted(shapes)}")
    blobs = [tuple(find_blobs(img) for img in look.images) for look in looks]
    out: list[_Station] = []
    for i, look in enumerate(looks):
        if look.moved == "none":
            out.append(_Station(i, [], [], ([], [])))
        else:
            (out[-1].gripper if look.moved == "gripper" else out[-1].turret).append(i)
    for st in out:
        for cam in (0, 1):
            for ref in blobs[st.ref][cam]:
                st.tracks[cam].append(_Track(ref, tuple((i, *_follow(ref, blobs[i][cam])) for i in st.gripper + st.turret)))
    return out


def _noise(looks: Sequence[Look], stations: Sequence[_Station]) -> float | None:
    """Pixel noise (grey levels, 1 sigma): the median absolute difference between a
    station's looks and its reference (most pixels did not change), as a Gaussian's sigma."""
    est = []
    for st in stations:
        for i in st.gripper + st.turret:
            for cam in (0, 1):
                a, b = (looks[k].images[cam][::NOISE_STEP, ::NOISE_STEP].astype(np.int16) for k in (i, st.ref))
                d = a - b
                est.append(1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0))
    return float(np.median(est)) if est else None


def _marker_at(st: _Station) -> tuple[tuple[_Track, _Track] | None, str]:
    """The marker's tracks in both cameras at one station, or None and why not."""
    if not st.gripper:
        return None, "no gripper look"
    moving = [[t for t in st.tracks[cam] if t.count("moved", st.gripper) and not t.count("moved", st.turret)] for cam in (0, 1)]
    scored = []
    for a in moving[0]:
        for b in moving[1]:
            if colour_distance(b.blob.chroma, a.blob.chroma) > PAIR_TOLERANCE:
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


def _markers(stations: Sequence[_Station]) -> tuple[list[tuple[int, tuple[_Track, _Track]]], list[str]]:
    """The marker's tracks at each station where it was found (outvoting stations whose
    marker's colour disagrees with most), and notes."""
    found, notes = [], []
    for n, st in enumerate(stations):
        pair, why = _marker_at(st)
        if pair is None:
            notes.append(f"station {n + 1}: {why}")
        else:
            found.append((n, pair))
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


def _world(st: _Station, cam: int) -> list[_Track]:
    """A station's whole blobs in one camera that stand in the world: shifted with a waist
    turn, still under every gripper motion that saw them."""
    return [t for t in st.tracks[cam] if t.blob.whole and t.count("moved", st.turret)
            and not t.count("moved", st.gripper) and not t.count("between", st.gripper)]


def _candidate(a: _Track, b: _Track) -> ObjectCandidate:
    return ObjectCandidate((a.blob.centroid, b.blob.centroid), (a.blob.area, b.blob.area), a.blob.chroma)


def _object(stations: Sequence[_Station], markers: dict[int, tuple[_Track, _Track]], hints: Sequence[Hint],
            rule: Rule) -> tuple[int, tuple[_Track, _Track]]:
    """The station the object was found at and its tracks in both cameras."""
    turret = [n for n, st in enumerate(stations) if st.turret]
    if not turret:
        raise ObjectNotFoundError("no turret look (moved='turret'): a small waist turn is what tells a thing standing in the "
                                  "world from one on the arm")
    for n in turret:
        st = stations[n]
        world = (_world(st, 0), _world(st, 1))
        pairs = [(a, b) for a in world[0] for b in world[1] if colour_distance(b.blob.chroma, a.blob.chroma) <= PAIR_TOLERANCE]
        if pairs:
            break
    else:
        raise ObjectNotFoundError("no saturated blob shifted with the waist turn and stayed put under the gripper's motions "
                                  "in both images")
    for h in hints:
        tracks = world[h.camera - 1]
        on = [t for t in tracks if t.blob.contains(h.u, h.v)]
        near = on or [t for t in tracks if math.dist(t.blob.centroid, (h.u, h.v)) <= HINT_PX]
        if not near:
            raise ObjectNotFoundError(f"no object candidate at the hint {h.camera}:{h.u:g},{h.v:g}; candidates: "
                                      + "; ".join(_candidate(a, b).describe() for a, b in pairs))
        pick = min(near, key=lambda t: math.dist(t.blob.centroid, (h.u, h.v)))
        pairs = [p for p in pairs if p[h.camera - 1] is pick]
    if len(pairs) > 1 and rule == "nearest":
        if n not in markers:
            raise ObjectNotFoundError(f"the rule 'nearest' needs the marker at station {n + 1}, where the object was found")
        m = markers[n]
        pairs.sort(key=lambda p: sum(math.dist(p[c].blob.centroid, m[c].blob.centroid) for c in (0, 1)))
        far = [sum(math.dist(p[c].blob.centroid, m[c].blob.centroid) for c in (0, 1)) for p in pairs]
        if far[1] >= NEAREST_MARGIN * far[0]:
            pairs = pairs[:1]
    if not pairs:
        raise ObjectNotFoundError("the hints point at candidates that are not one thing in both images")
    if len(pairs) > 1:
        cands = [_candidate(a, b) for a, b in pairs]
        raise AmbiguousObjectError(f"{len(cands)} object candidates stand in the world in both images: "
                                   + "; ".join(c.describe() for c in cands)
                                   + ": give a hint (CAM:U,V) or the rule 'nearest'", cands)
    return n, pairs[0]


def _object_views(looks: Sequence[Look], stations: Sequence[_Station], at: int, found: tuple[_Track, _Track],
                  markers: dict[int, tuple[_Track, _Track]]) -> list[View]:
    """The object's sightings: all at the station it was found at; at the others, the one
    reference blob per camera of its colour and size that did not move with the gripper."""
    views = []
    for n, st in enumerate(stations):
        for cam in (0, 1):
            if n == at:
                track: _Track | None = found[cam]
            else:
                ref = found[cam].blob
                like = [t for t in st.tracks[cam] if t.blob.whole and not t.count("moved", st.gripper)
                        and colour_distance(t.blob.chroma, ref.chroma) <= PAIR_TOLERANCE
                        and max(t.blob.area / ref.area, ref.area / t.blob.area) <= MATCH_AREA
                        and (n not in markers or t is not markers[n][cam])]
                track = like[0] if len(like) == 1 else None
            if track is not None:
                views += _views(looks, st, cam, track)
    return views


def _views(looks: Sequence[Look], st: _Station, cam: int, track: _Track) -> list[View]:
    """A track's sightings as views (the reference's and every look's where it was found)."""
    index = [st.ref] + [i for i, _, b in track.states if b is not None]
    return [View(looks[i].images[cam], b) for i, b in zip(index, track.sightings())]


def _confidence(model: TargetModel) -> float:
    return min(1.0, model.views / FULL_VIEWS) * (1.0 - min(model.scatter / model.colour_tolerance, 1.0) / 2.0)


def learn_appearance(looks: Sequence[Look], *, hint: Hint | Sequence[Hint] | None = None, rule: Rule = "nearest",
                     base: VisionConfig | None = None) -> LearnedAppearance:
    """Learn the gripper marker's and the object's appearance from ``looks`` taken in
    stations around known motions (see the module's description).

    ``hint``: a point on the object in one image (or one per camera), for when several
    candidates stand in the world; ``rule``: ``"nearest"`` takes the candidate nearest the
    marker when it is clearly nearest, ``"refuse"`` raises instead. ``base``: the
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
    stations = _stations(looks)
    kept, notes = _markers(stations)
    markers = dict(kept)
    at, found = _object(stations, markers, hints, rule)
    noise = _noise(looks, stations)
    marker_views = [v for n, pair in kept for cam in (0, 1) for v in _views(looks, stations[n], cam, pair[cam])]
    gripper = fit_model("gripper", marker_views, noise=noise, base_floor=base.gripper.chroma.brightness_floor)
    obj = fit_model("object", _object_views(looks, stations, at, found, markers), noise=noise,
                    base_floor=base.object.chroma.brightness_floor)
    if len(kept) < 2:
        notes.append("the marker was seen at one station only: lit and shaded views may not both be covered")
    if colour_distance(obj.chroma, gripper.chroma) <= PAIR_TOLERANCE:
        notes.append("the marker and the object are of one colour: only their motion told them apart")
    conf = {"gripper": round(_confidence(gripper), 3), "object": round(_confidence(obj), 3)}
    h, w = looks[0].images[0].shape[:2]
    report = LearnReport(len(looks), len(stations), len(kept), gripper, obj, conf, tuple(notes))
    log.info("appearance learned: %s", report.summary())
    return LearnedAppearance(gripper, obj, base, report, (w, h))
