"""The driver's exception tree.

Every error the driver raises derives from :class:`MovemasterError`. Subclasses also
derive from the matching builtin, so callers can catch ``TimeoutError`` or
``ValueError`` without knowing this module::

    MovemasterError
    +-- NotConnectedError   (also ConnectionError): port closed, vanished, or never opened
    +-- NotHomedError       : a motion was asked for before NT (homing)
    +-- CommunicationTimeout (also TimeoutError): no complete reply in time
    +-- ProtocolError       (also ValueError): a reply or command line that does not parse
    +-- ControllerError     : the controller reports error mode I or II (``code``)
    +-- LimitError          (also ValueError): a command outside the model's limits,
    |                         refused before anything was sent
    +-- SyncError           : host joint count and the arm's WH disagree

Every one pickles with its fields (``code``, ``history``, ``command`` ...), so an error
raised in a worker process reaches the parent whole (error mode I's power-cycle
instruction included).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def _rebuild(cls: type[BaseException], args: tuple[Any, ...]) -> BaseException:
    """Unpickle an exception without calling its ``__init__`` (whose keyword-only fields,
    such as :class:`ControllerError`'s ``code``, pickle's default would not pass); the
    fields come back from the pickled ``__dict__``."""
    exc = cls.__new__(cls)
    BaseException.__init__(exc, *args)
    return exc


class MovemasterError(Exception):
    """Base of every error raised by the ``movemaster`` package.

    ``history`` holds the last lines sent (``>``) and received (``<``) on the port when
    the error was raised, so a failure report shows the conversation that led to it.
    """

    def __init__(self, message: str, *, history: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.history: tuple[str, ...] = tuple(history)

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle with every field (a worker's error reaches its parent whole)."""
        return _rebuild, (type(self), self.args), self.__dict__

    def __str__(self) -> str:
        base = super().__str__()
        if not self.history:
            return base
        return base + "\n  last exchange:\n    " + "\n    ".join(self.history)


class NotConnectedError(MovemasterError, ConnectionError):
    """The port is not open, was closed, or vanished during a session."""


class NotHomedError(MovemasterError):
    """A motion was requested before the arm was homed with NT."""


class CommunicationTimeout(MovemasterError, TimeoutError):
    """No complete reply arrived in time. Carries the command and any partial reply."""

    def __init__(
        self,
        message: str,
        *,
        command: str = "",
        partial: bytes = b"",
        history: Sequence[str] = (),
    ) -> None:
        super().__init__(message, history=history)
        self.command = command
        self.partial = partial


class ProtocolError(MovemasterError, ValueError):
    """A line that does not follow the protocol. ``line`` quotes it."""

    def __init__(self, message: str, *, line: str | bytes = "", history: Sequence[str] = ()) -> None:
        super().__init__(message, history=history)
        self.line = line


class ControllerError(MovemasterError):
    """The controller reports an error. ``code`` is the ER reply: 1 (mode I, hardware,
    not cleared by RS) or 2 (mode II, command/format/range, cleared by RS)."""

    def __init__(self, message: str, *, code: int, history: Sequence[str] = ()) -> None:
        super().__init__(message, history=history)
        self.code = code

    @property
    def fatal(self) -> bool:
        """Error mode I cannot be reset from the host: power-cycle the drive unit."""
        return self.code == 1


class LimitError(MovemasterError, ValueError):
    """A command outside the robot model's limits; it was not sent."""


class SyncError(MovemasterError):
    """The host's joint count disagrees with the pose the arm reports (WH)."""
