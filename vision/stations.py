"""Looks in stations, and each station's blobs followed through its looks: the
bookkeeping of :mod:`vision.appearance`'s learner.

A :class:`Look` is one stereo look labelled with what moved since its station's
reference look (the last look with ``moved="none"``). :func:`group` splits a session's
looks into :class:`Station` s and follows each camera's saturated blobs of a station's
reference (:func:`vision.saturated.find_blobs`) through the station's other looks
(:func:`follow`: the nearest blob of its colour and size): each :class:`Track` says, per
look, whether the blob stayed *still*, *moved*, lies *between* the two or was *lost*.
:func:`pixel_noise` measures the cameras' noise between a station's looks.

Imports ``config`` and ``saturated`` of this package.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .config import ChromaRange
from .saturated import Blob, View, colour_distance, find_blobs

#: What moved since a station's reference look (see the module's description).
Motion = Literal["none", "gripper", "turret"]
MOTIONS: tuple[str, ...] = typing.get_args(Motion)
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
#: thing: the twin's two views of one thing differ by 0.01-0.05 (realistic scene: lamp,
#: defocus, JPEG), its look-alikes lie 0.25 and more from the targets; hues 60 degrees
#: apart lie ~1.7.
PAIR_TOLERANCE = 0.2
#: The pixel noise is measured on every NOISE_STEP-th pixel of each row and column: a
#: 512x512 image still gives 16000 pixels, and the median's cost is a sixteenth.
NOISE_STEP = 4
#: A Gaussian's sigma per median absolute deviation (1 / 0.6745).
MAD_SIGMA = 1.4826


@dataclass(frozen=True)
class Look:
    """One stereo look: BGR uint8 images of camera 1 and 2, and what moved since the
    station's reference look (``"none"``: this look is a new reference).

    Optional, from the arm's own kinematics (never the cameras'): on a reference, the
    tool point's ``height_mm`` above the table; on a gripper look that only raised or
    lowered the tool point, by how much (``lift_mm``, up positive). With both the learner
    finds, in each image, the point of the table below the tool (the marker's image
    velocity along the vertical, extrapolated down): where the object is looked for.
    """

    images: tuple[np.ndarray, np.ndarray]
    moved: Motion = "none"
    height_mm: float | None = None
    lift_mm: float | None = None

    def __post_init__(self) -> None:
        if self.moved not in MOTIONS:
            raise ValueError(f"moved must be one of {MOTIONS}, got {self.moved!r}")
        if len(self.images) != 2:
            raise ValueError(f"a look needs the images of both cameras, got {len(self.images)}")
        if self.height_mm is not None and (self.moved != "none" or not math.isfinite(self.height_mm)):
            raise ValueError(f"height_mm is a reference look's (moved='none') finite height, got {self.height_mm!r} on {self.moved!r}")
        if self.lift_mm is not None and (self.moved != "gripper" or not math.isfinite(self.lift_mm) or self.lift_mm == 0):
            raise ValueError(f"lift_mm is a gripper look's non-zero finite rise, got {self.lift_mm!r} on {self.moved!r}")
        for n, img in enumerate(self.images, 1):
            if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise ValueError(f"camera {n}: expected a BGR uint8 image (H, W, 3), got "
                                 f"{getattr(img, 'dtype', type(img).__name__)} {getattr(img, 'shape', '')}")


@dataclass(frozen=True)
class Track:
    """A station's reference blob in one camera, followed through the station's looks:
    (look index, "still" / "moved" / "between" / "lost", the blob there)."""

    blob: Blob
    states: tuple[tuple[int, str, Blob | None], ...]
    #: Found among the pixels of one colour only (:func:`tracked`'s ``within``): its pixels
    #: were chosen by that colour, so it tells where the thing is, not what it looks like.
    split: bool = False

    def count(self, state: str, looks: Sequence[int]) -> int:
        return sum(1 for i, s, _ in self.states if s == state and i in looks)

    def sightings(self) -> list[Blob]:
        return [self.blob] + [b for _, s, b in self.states if b is not None]


@dataclass
class Station:
    """A reference look and the looks made from it, with each camera's tracks."""

    ref: int
    gripper: list[int]
    turret: list[int]
    tracks: tuple[list[Track], list[Track]]


def follow(ref: Blob, blobs: Sequence[Blob]) -> tuple[str, Blob | None]:
    """Where ``ref`` went among a look's ``blobs``: the nearest of its colour and size."""
    near = [(math.dist(ref.centroid, b.centroid), b) for b in blobs
            if colour_distance(b.chroma, ref.chroma) <= PAIR_TOLERANCE and max(b.area / ref.area, ref.area / b.area) <= MATCH_AREA]
    near = [(d, b) for d, b in near if d <= MAX_SHIFT_PX]
    if not near:
        return "lost", None
    d, b = min(near, key=lambda x: x[0])
    return ("still" if d <= STILL_PX else "moved" if d >= MOVE_PX else "between"), b


def group(looks: Sequence[Look]) -> list[Station]:
    """The looks in stations, each camera's reference blobs followed through them."""
    if not looks:
        raise ValueError("no looks to learn from")
    if looks[0].moved != "none":
        raise ValueError(f"the first look must be a reference (moved='none'), got {looks[0].moved!r}")
    shapes = {img.shape for look in looks for img in look.images}
    if len(shapes) != 1:
        raise ValueError(f"all images must have one size, got {sorted(shapes)}")
    out: list[Station] = []
    for i, look in enumerate(looks):
        if look.moved == "none":
            out.append(Station(i, [], [], ([], [])))
        else:
            (out[-1].gripper if look.moved == "gripper" else out[-1].turret).append(i)
    return [tracked(looks, st) for st in out]


def tracked(looks: Sequence[Look], st: Station, within: ChromaRange | None = None) -> Station:
    """``st`` with each camera's reference blobs followed through its looks; given
    ``within``, its tracks and those of the blobs of the pixels ``within`` passes that
    are not already among them."""
    tracks: tuple[list[Track], list[Track]] = ([], [])
    for cam in (0, 1):
        blobs = {i: find_blobs(looks[i].images[cam], within) for i in [st.ref] + st.gripper + st.turret}
        for ref in blobs[st.ref]:
            if within is not None and any(math.dist(ref.centroid, t.blob.centroid) < MOVE_PX for t in st.tracks[cam]):
                continue  # the blob was alone: its track is there already
            tracks[cam].append(Track(ref, tuple((i, *follow(ref, blobs[i])) for i in st.gripper + st.turret), within is not None))
    if within is not None:
        tracks = (st.tracks[0] + tracks[0], st.tracks[1] + tracks[1])
    return dataclasses.replace(st, tracks=tracks)


def pixel_noise(looks: Sequence[Look], stations: Sequence[Station]) -> float | None:
    """Pixel noise (grey levels, 1 sigma per image): the median absolute deviation of the
    difference between a station's looks and its reference (most pixels did not change;
    a change of exposure is taken off), as a Gaussian's sigma, over sqrt(2) for the
    difference of two noisy images."""
    est = []
    for st in stations:
        for i in st.gripper + st.turret:
            for cam in (0, 1):
                a, b = (looks[k].images[cam][::NOISE_STEP, ::NOISE_STEP].astype(np.int16) for k in (i, st.ref))
                d = a - b
                est.append(MAD_SIGMA * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0))
    return float(np.median(est)) if est else None


def track_views(looks: Sequence[Look], st: Station, cam: int, track: Track) -> list[View]:
    """A track's sightings as views (the reference's and every look's where it was found)."""
    index = [st.ref] + [i for i, _, b in track.states if b is not None]
    return [View(looks[i].images[cam], b) for i, b in zip(index, track.sightings())]
