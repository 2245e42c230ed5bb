"""The frame-source interface: one camera (or a stand-in for one) delivering BGR frames.

:class:`Frame` and :class:`FrameSource`, and :func:`as_bgr` for sources that read grey
or BGRA images.

A reader that needs only part of the image (the vision, tracking its targets in windows)
tells the source so with :meth:`FrameSource.request_window`. A source that can deliver
less (the twin's rendered cameras: rendering is what costs) may then return a *windowed*
frame: its image is that region, ``origin`` says where it sits in the full image and
``full_size`` how big that is, and ``complete()`` gives the full image of the same
exposure when the reader needs it after all (a target lost in its window). Every other
source ignores the hint and returns full frames, and readers handle both alike. The concrete sources are in :mod:`vision.sources` (files, folders,
replays, synthetic) and :mod:`vision.camera` (live OpenCV cameras). Imports nothing
else of ``vision``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType

import cv2
import numpy as np


Rect = tuple[int, int, int, int]  # x, y, width, height in full-image pixels


@dataclass(frozen=True)
class Frame:
    """One image: BGR uint8 (H, W, 3), a timestamp in seconds, and its running index.

    A windowed frame's image is the region of the full image from ``origin`` (x, y);
    ``full_size`` (width, height) is the full image's size (None: the image is the full
    image), and ``complete`` (if the source can) returns the full image of the same
    exposure."""

    image: np.ndarray
    timestamp: float
    index: int
    source: str = ""
    origin: tuple[int, int] = (0, 0)
    full_size: tuple[int, int] | None = None
    complete: Callable[[], np.ndarray] | None = field(default=None, compare=False, repr=False)

    @property
    def windowed(self) -> bool:
        """Whether the image is a region of the full image, not all of it."""
        return self.full_size is not None and (self.origin != (0, 0) or self.full_size != self.image.shape[1::-1])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the full image."""
        return self.full_size if self.full_size is not None else (self.image.shape[1], self.image.shape[0])

    @property
    def window(self) -> Rect:
        """The image's region of the full image (x, y, width, height)."""
        return (*self.origin, self.image.shape[1], self.image.shape[0])

    def full_image(self) -> np.ndarray:
        """The full image: the image itself, or (windowed) the source's completion of it.
        Raises ValueError for a windowed frame whose source cannot complete it."""
        if not self.windowed:
            return self.image
        if self.complete is None:
            raise ValueError(f"{self.source}: frame #{self.index} is a window {self.window} of a {self.size[0]}x{self.size[1]} "
                             "image and its source cannot complete it")
        return self.complete()


def as_bgr(image: np.ndarray) -> np.ndarray:
    """Grey or BGRA images as BGR uint8 (BGR images unchanged)."""
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


class FrameSource(ABC):
    """A camera, a video file, a folder of images, or a simulated camera.

    ``read`` blocks until a frame newer than the last one returned arrives and raises
    :class:`~vision.errors.CameraTimeout` naming the source if none comes in time; it
    never hands on a stale frame as new.
    """

    name: str = "source"

    def open(self) -> None:
        """Acquire the device or file. Idempotent."""

    def request_window(self, window: Rect | None) -> None:
        """A hint for the reads from now on: the reader needs only ``window`` (x, y,
        width, height of the full image; None: all of it). A source may return windowed
        frames covering it (see :class:`Frame`) or ignore it (the default: full frames)."""

    def close(self) -> None:
        """Release it. Idempotent."""

    @abstractmethod
    def read(self, timeout: float = 1.0) -> Frame:
        """The next fresh frame."""

    def __enter__(self) -> FrameSource:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
