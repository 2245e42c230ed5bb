"""The vision package's exception tree.

    VisionError
    +-- CameraTimeout  (also TimeoutError): a source delivered no fresh frame in time
    +-- CameraError    (also OSError): a source cannot be opened or stopped working
    +-- NotVisibleError: a target is not seen (validly) by the cameras the caller needs
"""

from __future__ import annotations


class VisionError(Exception):
    """Base of every error raised by the ``vision`` package."""


class CameraTimeout(VisionError, TimeoutError):
    """No fresh frame arrived in time. ``source`` names the camera."""

    def __init__(self, message: str, *, source: str = "") -> None:
        super().__init__(message)
        self.source = source


class CameraError(VisionError, OSError):
    """A frame source cannot be opened, or failed while running."""


class NotVisibleError(VisionError):
    """A target (gripper or object) is not validly seen in one or both images."""
