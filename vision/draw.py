"""Detections drawn into an image: :func:`draw_detections` (for ``rvm2 vision view``,
recorded videos and the annotated frames of :class:`~vision.pipeline.VisionObserver`).

Draws what ``detect`` found: it imports ``detect``, never the other way round.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
import cv2
import numpy as np

from .detect import HIDDEN_NOTE, Detection

#: Drawing colours (BGR) per target name; others are white.
DRAW_COLOURS = {"gripper": (60, 220, 60), "object": (0, 140, 255)}
_INVALID_BGR = (0, 0, 255)


def draw_detections(image: np.ndarray, detections: Iterable[Detection], *, label: str = "") -> np.ndarray:
    """A copy of ``image`` with detections drawn: a cross and circle for valid ones, a red
    box with the reason for invalid ones, the search window as a thin rectangle."""
    out = image.copy()
    font = cv2.FONT_HERSHEY_SIMPLEX
    line = 0
    for det in detections:
        colour = DRAW_COLOURS.get(det.target, (255, 255, 255))
        if det.window is not None:
            x, y, w, h = det.window
            cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), colour, 1)
        if det.valid and det.uv is not None:
            u, v = det.uv
            r = max(3, int(round(math.sqrt(det.area / math.pi))) + 2)
            shift = 4  # sub-pixel drawing: coordinates scaled by 2**shift
            c = (int(round(u * 16)), int(round(v * 16)))
            cv2.circle(out, c, r * 16, colour, 1, cv2.LINE_AA, shift)
            cv2.drawMarker(out, (int(round(u)), int(round(v))), colour, cv2.MARKER_CROSS, 2 * r + 6, 1)
            text = f"{det.target} ({u:.1f},{v:.1f}) +-{det.sigma or 0.0:.2f}" + (f" {det.hidden:.0%} hidden" if det.hidden >= HIDDEN_NOTE else "")
        else:
            if det.bbox is not None:
                x, y, w, h = det.bbox
                cv2.rectangle(out, (x - 2, y - 2), (x + w + 1, y + h + 1), _INVALID_BGR, 1)
            text = f"{det.target}: {det.kind}"
        cv2.putText(out, text, (5, 15 + 15 * line), font, 0.45, colour if det.valid else _INVALID_BGR, 1, cv2.LINE_AA)
        line += 1
    if label:
        cv2.putText(out, label, (5, out.shape[0] - 8), font, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out
