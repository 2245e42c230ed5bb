"""The vision package's exception tree.

    VisionError
    +-- CameraTimeout  (also TimeoutError): a source delivered no fresh frame in time
    |   +-- EndOfStream: a finite source (file, folder, replay) has no more frames
    +-- CameraError    (also OSError): a source cannot be opened or stopped working
    +-- NotVisibleError: a target is not seen (validly) by the cameras the caller needs

Imports nothing of this package: every other module may import it. Every one pickles
with its fields (a worker's error reaches its parent whole).
"""

from __future__ import annotations

from typing import Any


def _rebuild(cls: type[BaseException], args: tuple[Any, ...]) -> BaseException:
    """Unpickle an exception without calling its ``__init__`` (whose required fields
    pickle's default would not pass); the fields come back from the pickled ``__dict__``."""
    exc = cls.__new__(cls)
    BaseException.__init__(exc, *args)
    return exc


class VisionError(Exception):
    """Base of every error raised by the ``vision`` package."""

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle with every field (a worker's error reaches its parent whole)."""
        return _rebuild, (type(self), self.args), self.__dict__


class CameraTimeout(VisionError, TimeoutError):
    """No fresh frame arrived in time. ``source`` names the camera."""

    def __init__(self, message: str, *, source: str = "") -> None:
        super().__init__(message)
        self.source = source


class EndOfStream(CameraTimeout):
    """A finite source (file, folder, replay) has no more frames: raised at once, as
    there is nothing to wait for. A ``CameraTimeout``, so code that only waits for
    frames treats it as one; code that reads to the end catches it first."""


class CameraError(VisionError, OSError):
    """A frame source cannot be opened, or failed while running."""


class NotVisibleError(VisionError):
    """A target (gripper or object) is not validly seen in one or both images."""
