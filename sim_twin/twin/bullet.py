"""PyBullet, imported here once and without its banner.

PyBullet's C code prints ``pybullet build time: ...`` to standard error when it is
imported, and ``argv[0]=`` to standard output when a client connects. Programs whose
output is read (``rvm2 virtual-port`` prints the device path first, ``--json`` prints one
document) or watched must not carry those lines, so both happen with the C-level outputs
muted (:func:`muted`). Every module of the twin takes ``pb`` and ``bullet_client`` from
here; none imports ``pybullet`` itself.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def muted(*fds: int) -> Iterator[None]:
    """File descriptors ``fds`` (default 1 and 2: standard output and error) go to the null
    device meanwhile; what C code buffered for them is flushed there before they come back
    (a pipe's stdio buffer would otherwise flush it at exit)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved: dict[int, int] = {}
    try:
        with open(os.devnull, "wb") as null:
            for fd in fds or (1, 2):
                try:
                    saved[fd] = os.dup(fd)
                except OSError:  # not open: nothing to protect
                    continue
                os.dup2(null.fileno(), fd)
            yield
    finally:
        _flush_c_stdio()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to ask (not on this platform's builds)
        pass


with muted():
    import pybullet as pb
    from pybullet_utils import bullet_client


__all__ = ["bullet_client", "muted", "pb"]
