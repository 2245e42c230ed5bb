"""The one way the project opens a file to write: never through a symbolic link, and
every failure naming the file.

* :func:`open_output` opens with ``O_NOFOLLOW``: a symbolic link at the path (planted,
  or left over) is refused with :class:`OutputFileError`, never followed, so its target
  is never overwritten.
* :func:`naming` gives an ``OSError`` raised without a file name (``ENOSPC`` from a
  ``write`` or ``flush``: "No space left on device") the name of the file it was
  writing, so the user knows which file, and on which disk, ran out.
* :func:`check_output` is asked before the work (a campaign, a fit): an output path
  that cannot be written (a symbolic link, a folder, a read-only file or folder) is
  refused with a ``ValueError`` naming the option, before anything has run.

Here, at the bottom of the layers, so every package may use it.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

#: ``open`` modes :func:`open_output` knows, and the ``os.open`` flags of each.
_MODES = {"w": os.O_WRONLY | os.O_CREAT | os.O_TRUNC, "a": os.O_WRONLY | os.O_CREAT | os.O_APPEND,
          "r+": os.O_RDWR}
#: Permissions of a file created (less the umask), as ``open`` gives.
NEW_FILE_MODE = 0o666


class OutputFileError(OSError):
    """An output path the project will not write through (a symbolic link)."""


def _symlink_error(path: Path) -> OutputFileError:
    return OutputFileError(errno.ELOOP, f"{path} is a symbolic link: refusing to write through it "
                                        "(remove the link or choose another path)", str(path))


def open_output(path: str | os.PathLike[str], mode: str = "w", *, encoding: str | None = "utf-8",
                newline: str | None = None) -> IO[Any]:
    """``open(path, mode)`` for writing (``w``, ``a``, ``r+``, each with ``b`` for bytes)
    that refuses a symbolic link at ``path`` (:class:`OutputFileError`) instead of
    following it; other ``OSError`` carry the file name as ``open`` gives them."""
    binary = "b" in mode
    base = mode.replace("b", "")
    if base not in _MODES:
        raise ValueError(f"open_output mode {mode!r} is not one of w, a, r+ (with b)")
    target = Path(path)
    try:
        fd = os.open(target, _MODES[base] | os.O_NOFOLLOW | os.O_CLOEXEC, NEW_FILE_MODE)
    except OSError as exc:
        if exc.errno == errno.ELOOP and target.is_symlink():
            raise _symlink_error(target) from None
        raise
    try:
        if binary:
            return os.fdopen(fd, mode)
        return os.fdopen(fd, mode, encoding=encoding, newline=newline)
    except BaseException:
        os.close(fd)
        raise


def refuse_symlink(path: str | os.PathLike[str]) -> None:
    """:class:`OutputFileError` if ``path`` is a symbolic link (a write that would replace
    or follow it is refused)."""
    if Path(path).is_symlink():
        raise _symlink_error(Path(path))


@contextlib.contextmanager
def naming(path: str | os.PathLike[str]) -> Iterator[None]:
    """Give an ``OSError`` that names no file (``ENOSPC`` on ``write``/``flush``) the name of
    ``path``, the file being written; errors that name one already pass unchanged."""
    try:
        yield
    except OSError as exc:
        if exc.filename is not None or exc.errno is None:
            raise
        raise type(exc)(exc.errno, f"{exc.strerror} (writing {path})", str(path)) from exc


def check_output(path: str | os.PathLike[str], what: str) -> Path:
    """Make sure ``path`` can be written as an output file, before the work that ends by
    writing it; ``ValueError`` naming ``what`` (the option) if it is a symbolic link, a
    folder, or cannot be written (a read-only file, file system or folder, a missing
    folder). An existing file is opened for appending and closed (nothing changes); for
    a new one a probe file is created in its folder and removed (root passes permission
    bits, so asking ``os.access`` would not do)."""
    target = Path(path)
    if target.is_symlink():
        raise ValueError(f"{what} {target}: a symbolic link; refusing to write through it "
                         "(remove the link or choose another path)")
    if target.is_dir():
        raise ValueError(f"{what} {target}: a folder, not a file")
    folder = target.parent
    try:
        if target.exists():
            os.close(os.open(target, os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC))
        else:
            probe = folder / f".{target.name}.{os.getpid()}.probe"
            os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, NEW_FILE_MODE))
            os.unlink(probe)
    except OSError as exc:
        where = "the file" if target.exists() else f"its folder {folder}"
        raise ValueError(f"{what} {target}: {where} cannot be written: {exc.strerror or exc}") from exc
    return target


__all__ = ["OutputFileError", "check_output", "naming", "open_output", "refuse_symlink"]
