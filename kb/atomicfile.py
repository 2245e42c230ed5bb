"""The one atomic file write of the project: a file is either its old self or its new one.

A temporary file in the same folder is written, flushed to disk (``fsync``), renamed
over the target (``os.replace``, atomic on POSIX) and the folder itself is flushed, so
the rename survives a power cut too. A crash at any moment leaves the old file intact
and at worst a ``NAME.*.tmp`` beside it (:func:`remove_stale_temporaries`).

Used for memory files, the knowledge base's compactions, campaign and sweep results.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from movemaster.outfiles import naming, refuse_symlink

#: A temporary file older than this (s) is left over from a crash, not being written.
STALE_TEMPORARY_S = 60.0


def fsync_folder(folder: str | Path) -> None:
    """Flush a folder's entries (a rename in it) to disk."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s new content to; on leaving the block without
    an exception it is flushed and renamed over ``path`` (and the folder flushed), on an
    exception it is removed and ``path`` is untouched. A symbolic link at ``path`` is
    refused (:class:`~movemaster.outfiles.OutputFileError`), not replaced; an ``OSError``
    that names no file (a full disk) is given ``path``'s name."""
    target = Path(path)
    refuse_symlink(target)
    fd, name = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        with naming(target):
            yield tmp
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_folder(target.parent)


def write_atomic(path: str | Path, data: bytes | str) -> None:
    """``data`` (text is written as UTF-8) as the whole new content of ``path``."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_path(path) as tmp:
        tmp.write_bytes(raw)


def remove_stale_temporaries(path: str | Path, age_s: float = STALE_TEMPORARY_S) -> None:
    """Remove the temporaries of writes of ``path`` that a crash interrupted."""
    target = Path(path)
    now = time.time()
    for p in target.parent.glob(target.name + ".*.tmp"):
        with contextlib.suppress(OSError):
            if now - p.stat().st_mtime > age_s:
                p.unlink()


__all__ = ["STALE_TEMPORARY_S", "atomic_path", "fsync_folder", "remove_stale_temporaries", "write_atomic"]
