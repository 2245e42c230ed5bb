"""A camera image as the detectors see it: :class:`ImageView` (the image with its colour
masks and HSV conversion computed at most once, or per region) and rectangles;
:func:`frame_view` for a frame that may be a window of its image.

Imports ``config`` and ``frame`` of this package only.
"""

from __future__ import annotations

import cv2
import numpy as np

from .config import ChromaRange, HSVRange, TargetConfig
from .frame import Frame, Rect

#: The full-frame colour search looks at every COARSE_STEP-th pixel first, then tests
#: every pixel around what it found. 2: a blob of min_area (12 px, ~4 px across) always
#: has pixels on a 2-pixel grid.
COARSE_STEP = 2


class ImageView:
    """A BGR image whose HSV conversion is computed at most once, or per region.

    Several detectors (gripper, object) share one view of a frame; a tracked window only
    converts its own region unless the full frame has already been converted.
    """

    __slots__ = ("bgr", "_hsv", "_masks", "_coarse")

    def __init__(self, bgr: np.ndarray) -> None:
        if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise ValueError(f"expected a BGR uint8 image (H, W, 3), got {bgr.dtype} {bgr.shape}")
        self.bgr = bgr
        self._hsv: np.ndarray | None = None
        self._masks: dict[ChromaRange, np.ndarray] = {}
        self._coarse: np.ndarray | None = None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.bgr.shape[1], self.bgr.shape[0]

    def hsv(self, roi: Rect | None = None) -> np.ndarray:
        """HSV of the whole image (cached) or of one region."""
        if roi is None:
            if self._hsv is None:
                self._hsv = cv2.cvtColor(self.bgr, cv2.COLOR_BGR2HSV)
            return self._hsv
        x, y, w, h = roi
        if self._hsv is not None:
            return self._hsv[y : y + h, x : x + w]
        return cv2.cvtColor(self.bgr[y : y + h, x : x + w], cv2.COLOR_BGR2HSV)

    def _full_mask(self, test: ChromaRange) -> np.ndarray:
        """The whole image's mask, computed only around what a coarse pass over every
        COARSE_STEP-th pixel finds (a blob of min_area or more always has pixels on that
        grid): ~3x cheaper than testing every pixel of a mostly empty image."""
        h, w = self.bgr.shape[:2]
        if self._coarse is None:  # pixels (k * COARSE_STEP, l * COARSE_STEP), contiguous
            self._coarse = cv2.resize(self.bgr, (-(-w // COARSE_STEP), -(-h // COARSE_STEP)), interpolation=cv2.INTER_NEAREST)
        x, y, cw, ch = cv2.boundingRect(test.mask(self._coarse))
        out = np.zeros((h, w), np.uint8)
        if cw == 0:
            return out
        x0, y0 = max(x * COARSE_STEP - COARSE_STEP, 0), max(y * COARSE_STEP - COARSE_STEP, 0)
        x1, y1 = min((x + cw) * COARSE_STEP + COARSE_STEP, w), min((y + ch) * COARSE_STEP + COARSE_STEP, h)
        out[y0:y1, x0:x1] = test.mask(self.bgr[y0:y1, x0:x1])
        return out

    def mask(self, target: TargetConfig, roi: Rect | None = None) -> np.ndarray:
        """The target's colour mask (uint8, 255 inside) of the whole image (cached per
        colour range) or of one region."""
        test = target.classifier
        if isinstance(test, HSVRange):
            return test.mask(self.hsv(roi))
        full = self._masks.get(test)
        if roi is None:
            if full is None:
                full = self._masks[test] = self._full_mask(test)
            return full
        x, y, w, h = roi
        if full is not None:
            return full[y : y + h, x : x + w]
        return test.mask(self.bgr[y : y + h, x : x + w])


class WindowedView(ImageView):
    """The view of a windowed frame (:class:`~vision.frame.Frame`): the full image's
    size and coordinates, its window's pixels in place (the rest black). A search of a
    region the window does not hold, or of the whole image, first completes the image
    (``Frame.full_image``), so detections are the full frame's whatever the source sent."""

    __slots__ = ("_frame", "_box")

    def __init__(self, frame: Frame) -> None:
        w, h = frame.size
        x, y = frame.origin
        canvas = np.zeros((h, w, 3), np.uint8)
        canvas[y : y + frame.image.shape[0], x : x + frame.image.shape[1]] = frame.image
        super().__init__(canvas)
        self._frame: Frame | None = frame
        self._box = (x, y, x + frame.image.shape[1], y + frame.image.shape[0])

    @property
    def whole(self) -> bool:
        """Whether the full image is here (completed, or never windowed)."""
        return self._frame is None

    def _cover(self, roi: Rect | None) -> None:
        """Complete the image unless ``roi`` lies inside the window."""
        if self._frame is None:
            return
        if roi is not None:
            x, y, w, h = roi
            x0, y0, x1, y1 = self._box
            if x >= x0 and y >= y0 and x + w <= x1 and y + h <= y1:
                return
        self.bgr = self._frame.full_image()
        self._frame = None
        self._hsv, self._coarse = None, None
        self._masks.clear()

    def hsv(self, roi: Rect | None = None) -> np.ndarray:
        self._cover(roi)
        return super().hsv(roi)

    def mask(self, target: TargetConfig, roi: Rect | None = None) -> np.ndarray:
        self._cover(roi)
        return super().mask(target, roi)


def frame_view(frame: Frame) -> ImageView:
    """The view of ``frame``: a :class:`WindowedView` if it is a window of its image."""
    return WindowedView(frame) if frame.windowed else ImageView(frame.image)


def as_view(image: np.ndarray | ImageView) -> ImageView:
    """``image`` as an :class:`ImageView` (unchanged if it already is one)."""
    return image if isinstance(image, ImageView) else ImageView(image)


def clip_rect(rect: Rect, width: int, height: int) -> Rect:
    """``rect`` clipped to a width x height image (may become empty)."""
    x, y, w, h = rect
    x0, y0 = max(int(x), 0), max(int(y), 0)
    x1, y1 = min(int(x + w), width), min(int(y + h), height)
    return (x0, y0, max(x1 - x0, 0), max(y1 - y0, 0))
