"""The observation type: what the controller receives from the cameras.

One :class:`Observation` holds the gripper marker and the object, each as a point of
the 4-D image space (u1, v1, u2, v2) with per-camera validity, the 1-sigma uncertainty
of each valid position (when the observer knows it), and the reason when a camera's
detection is not valid. The vision pipeline (real or rendered frames) and the
twin's geometric camera mode both produce it, so the controller cannot tell them apart.
Pixel convention: u to the right, v down, pixel centres at integer coordinates.

:class:`Observer` is the interface behind both: an abstract base class the vision
pipeline (:class:`~vision.pipeline.VisionObserver`) and the twin's geometric cameras
subclass; :func:`vision.contract.check_observer` tests an implementation against it.
Imports ``errors`` of this package only.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import TracebackType

import numpy as np

from .errors import NotVisibleError

N_CAMERAS = 2
#: The targets an :class:`Observation` holds (its field names); each also has a
#: :class:`~vision.config.TargetConfig` and a configuration table of that name.
TARGETS = ("gripper", "object")
#: (width, height) of each camera's image, px: the paper's 512x512 images. The size an
#: observation or the vision configuration assumes until frames say otherwise.
NOMINAL_IMAGE_SIZE = (512, 512)
#: The widest or tallest image a camera, scene or request may ask for, px: 4096 covers a
#: 4K camera (4096 x 2160); a 4096 x 4096 BGR frame is 48 MiB and the renderer's buffers
#: a few times that, where 200000 px took 3.3 GB and ended in a numpy traceback.
MAX_IMAGE_SIDE_PX = 4096
#: A valid position is *crowded* when a look-alike's centre lies within this many times
#: the two radii summed (a gap of less than the two radii): the held-out lab's marker at
#: the ready pose stood 8 px from a green cube behind it in camera 2, and the first test
#: motion merged them.
CROWDED_SPAN = 2.0


@dataclass(frozen=True)
class TargetPoint:
    """One target seen by both cameras: (u1, v1, u2, v2) with per-camera validity."""

    uv: tuple[tuple[float, float] | None, tuple[float, float] | None]
    reasons: tuple[str, str] = ("", "")
    #: Where a blob was seen in a camera whose detection is not valid (partly hidden,
    #: say): evidence for checks such as "did the object come up?", never a position
    #: to steer by. None where nothing was seen or the detection is valid.
    candidates: tuple[tuple[float, float] | None, tuple[float, float] | None] = (None, None)
    #: 1-sigma uncertainty (px per image coordinate) of each valid position: small for a
    #: whole marker, larger for a partly hidden one. None where the camera's position is
    #: not valid, and where the observer gives no uncertainty (the twin's geometric mode).
    sigma: tuple[float | None, float | None] = (None, None)
    #: What kind of refusal each invalid camera's detection was, where the observer
    #: says (the vision's :attr:`~vision.detect.Detection.kind`: "ambiguous",
    #: "occluded", "size", ...); "" where valid or not said.
    kinds: tuple[str, str] = ("", "")
    #: Per camera, for a valid position: the least distance to a look-alike of its
    #: colour over their radii summed (0: split from one; inf: none in view, or the
    #: observer cannot tell). Below ``CROWDED_SPAN`` a small motion may merge the two: the
    #: controller may start its grasp from a pose where the marker stands clear.
    clearance: tuple[float, float] = (math.inf, math.inf)

    @property
    def crowded(self) -> tuple[bool, bool]:
        """Per camera: valid but with a look-alike close beside it (:attr:`clearance`)."""
        return tuple(self.uv[c] is not None and self.clearance[c] < CROWDED_SPAN for c in (0, 1))  # type: ignore[return-value]

    @classmethod
    def from_point(cls, point: Sequence[float], sigma: Sequence[float | None] | None = None) -> TargetPoint:
        """A valid target from (u1, v1, u2, v2), with per-camera sigmas if known."""
        u1, v1, u2, v2 = (float(x) for x in point)
        s = (None, None) if sigma is None else tuple(None if x is None else float(x) for x in sigma)
        return cls(((u1, v1), (u2, v2)), sigma=s)  # type: ignore[arg-type]

    @classmethod
    def invalid(cls, reason1: str, reason2: str) -> TargetPoint:
        return cls((None, None), (reason1, reason2))

    def valid_in(self, camera: int) -> bool:
        return self.uv[camera] is not None

    def sigma_in(self, camera: int) -> float | None:
        """The 1-sigma uncertainty (px) of the camera's valid position, if given."""
        return self.sigma[camera] if self.uv[camera] is not None else None

    def refused_as(self, camera: int, kind: str) -> bool:
        """Whether the camera's detection was refused as ``kind``: by its kind where the
        observer gives one, else by the word in its reason."""
        if self.uv[camera] is not None:
            return False
        return self.kinds[camera] == kind if self.kinds[camera] else kind in self.reasons[camera]

    def seen_at(self, camera: int) -> tuple[float, float] | None:
        """The valid position, else the invalid candidate's (for evidence only)."""
        return self.uv[camera] if self.uv[camera] is not None else self.candidates[camera]

    @property
    def valid(self) -> bool:
        """Seen validly by both cameras."""
        return all(c is not None for c in self.uv)

    def point(self, name: str = "target") -> np.ndarray:
        """(u1, v1, u2, v2) as a float array; :class:`NotVisibleError` if not valid in both."""
        if not self.valid:
            why = "; ".join(f"camera {i + 1}: {r or 'not seen'}" for i, (c, r) in enumerate(zip(self.uv, self.reasons)) if c is None)
            raise NotVisibleError(f"{name} is not visible in both images ({why})")
        (u1, v1), (u2, v2) = self.uv  # type: ignore[misc]
        return np.array([u1, v1, u2, v2], dtype=float)

    def as_list(self) -> list[float]:
        """(u1, v1, u2, v2) with NaN where a camera has no valid detection."""
        out: list[float] = []
        for c in self.uv:
            out.extend(c if c is not None else (math.nan, math.nan))
        return out


@dataclass(frozen=True)
class Observation:
    """Gripper and object in both images, with the two frames' timestamps (seconds)."""

    gripper: TargetPoint
    object: TargetPoint
    timestamps: tuple[float, float] = (0.0, 0.0)
    image_size: tuple[int, int] = NOMINAL_IMAGE_SIZE
    info: dict = field(default_factory=dict, compare=False)


class Observer(ABC):
    """A source of observations: the vision pipeline or the twin's geometric cameras.

    Subclasses give :attr:`image_size` and :meth:`observe`; :meth:`reset` and
    :meth:`close` do nothing unless overridden. An observer is a context manager that
    closes on exit.
    """

    @property
    @abstractmethod
    def image_size(self) -> tuple[int, int]:
        """(width, height) of each camera's image in pixels."""

    @abstractmethod
    def observe(self) -> Observation:
        """A fresh observation of both cameras, taken after the last arm motion ended."""

    def reset(self) -> None:
        """Forget tracking state (the controller calls it at the start of every grasp:
        a new object, so the next observation searches the whole images)."""

    def predict(self, target: str, uv: Sequence[tuple[float, float] | None]) -> None:
        """A hint before the next :meth:`observe`: ``target`` ("gripper" or "object") is
        expected near ``uv`` in each camera (None: no guess there), as the controller
        predicts it from the motion it is about to make. A tracker then looks there first
        and prefers, among look-alikes, the candidate nearest it. Only a hint: what is
        observed is still what is seen. Does nothing unless overridden."""

    def back_at(self, target: str, uv: Sequence[tuple[float, float] | None]) -> None:
        """A hint before the next :meth:`observe`: the arm is back at a pose where
        ``target`` was seen at ``uv`` (per camera; None: not seen there), with the cameras
        where they were, so it is there again within a pixel or two: a look-alike a few
        pixels off is not it, and where it was seen since (at the pose just left) says
        nothing. Stronger than :meth:`predict`, which it defaults to."""
        self.predict(target, uv)

    def moved_to(self, target: str, uv: Sequence[tuple[float, float] | None]) -> None:
        """A hint before the next :meth:`observe`: ``target`` was carried to about ``uv``
        by a motion the arm made in full (a straight motion along a line the controller
        measured in the images), so where it was seen before the motion says nothing of
        where it is: among look-alikes, only nearness to ``uv`` counts. Between
        :meth:`predict` (which it defaults to) and :meth:`back_at`."""
        self.predict(target, uv)

    def depth_changed(self, target: str) -> None:
        """A hint before the next :meth:`observe`: ``target``'s distance from the cameras
        may have changed since it was last seen (the cameras ride on the waist, which
        turned round the object at rest, or the tool moved far), so a whole view of a new size is to be taken
        as the same target nearer or further, not as a partly hidden one. Only a hint: a
        blob shrunk one way only is still partly hidden. Does nothing unless overridden."""

    def moved_unseen(self, target: str) -> None:
        """A hint before the next :meth:`observe`: ``target`` moved in a way nobody
        predicted in the images (the tool lifted to look from another pose), so where it
        was says nothing of where it is: the next observation searches the whole images
        for it with no anchor. Unlike :meth:`reset`, the grasp goes on: its first look and
        what it learned stand. Does nothing unless overridden."""

    def close(self) -> None:
        """Release the cameras. Idempotent."""

    def __enter__(self) -> Observer:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class ObserverWrapper(Observer):
    """An observer around another (``inner``) that passes every call through; a subclass
    overrides what it adds to. A wrapper that forgot a hint would silently change how the
    controller behaves behind it (the recording observer once dropped the servo's
    predictions), so new hints are forwarded here once, for all."""

    def __init__(self, inner: Observer) -> None:
        self.inner = inner

    @property
    def image_size(self) -> tuple[int, int]:
        return self.inner.image_size

    def observe(self) -> Observation:
        return self.inner.observe()

    def reset(self) -> None:
        self.inner.reset()

    def predict(self, target: str, uv: Sequence[tuple[float, float] | None]) -> None:
        self.inner.predict(target, uv)

    def back_at(self, target: str, uv: Sequence[tuple[float, float] | None]) -> None:
        self.inner.back_at(target, uv)

    def moved_to(self, target: str, uv: Sequence[tuple[float, float] | None]) -> None:
        self.inner.moved_to(target, uv)

    def depth_changed(self, target: str) -> None:
        self.inner.depth_changed(target)

    def moved_unseen(self, target: str) -> None:
        self.inner.moved_unseen(target)

    def close(self) -> None:
        self.inner.close()
