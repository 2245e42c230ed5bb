"""One writer per knowledge-base file: an advisory lock beside it (``FILE.lock``).

``fcntl.flock`` on the lock file, which holds the writer's pid; released on
:meth:`WriterLock.release`, when the lock object is collected, at interpreter exit, and
by the kernel when the process dies. A second writer gets
:class:`~kb.errors.KnowledgeBaseLockedError` naming the file and the pid. A child forked
from the holder closes its copy of the descriptor (the lock stays the parent's).
"""

from __future__ import annotations

import contextlib
import fcntl
import gc
import os
import weakref
from pathlib import Path

from .errors import KnowledgeBaseLockedError


class WriterLock:
    """The advisory lock of one base's writer: ``flock`` on ``FILE.lock`` (or ``lock_path``),
    which holds the pid.

    Released by :meth:`release`, when the object is collected, at interpreter exit, and by
    the kernel when the process dies. A child forked from the holder closes its copy of
    the descriptor (the lock stays the parent's) and may not write.
    """

    #: What a second writer gets (a subclass that locks something else names its own).
    error: type[Exception] = KnowledgeBaseLockedError

    def __init__(self, base: str | Path, lock_path: str | Path | None = None) -> None:
        self.base = Path(base)
        self.path = Path(lock_path) if lock_path is not None else self.base.with_name(self.base.name + ".lock")
        self._fd: int | None = None
        self._finalizer: weakref.finalize | None = None
        self.inherited = False

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> WriterLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        collected = False
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = _read_pid(fd)
                os.close(fd)
                if pid == os.getpid() and not collected:  # perhaps a base of ours that is garbage already
                    gc.collect()
                    collected = True
                    continue
                raise self.error(self.busy_message(pid)) from None
            except BaseException:
                os.close(fd)
                raise
            try:  # a holder that released it may have removed the file we opened: lock the one on disk
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        self._finalizer = weakref.finalize(self, _release, fd, str(self.path))
        _HELD.add(self)
        return self

    def busy_message(self, pid: int | None) -> str:
        who = "pid unknown" if pid is None else f"pid {pid}, this process" if pid == os.getpid() else f"pid {pid}"
        return (f"{self.base} is being written by another writer ({who}; lock file {self.path}): a knowledge base has "
                "one writer. Close that session (or let it end) first; reading it needs no lock")

    def release(self) -> None:
        if self._finalizer is not None:
            self._finalizer()
        self._fd = None

    def _forked(self) -> None:
        if self._fd is not None:
            if self._finalizer is not None:
                self._finalizer.detach()
            with contextlib.suppress(OSError):
                os.close(self._fd)  # not LOCK_UN: that would release the parent's lock
            self._fd, self.inherited = None, True


def _read_pid(fd: int) -> int | None:
    try:
        return int(os.pread(fd, 32, 0).decode("ascii").strip())
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def _release(fd: int, path: str) -> None:
    with contextlib.suppress(OSError):
        if os.path.samestat(os.fstat(fd), os.stat(path)):
            os.unlink(path)  # while still holding it; a waiting opener re-checks the inode
    with contextlib.suppress(OSError):
        os.close(fd)


_HELD: weakref.WeakSet[WriterLock] = weakref.WeakSet()


def _after_fork_in_child() -> None:
    for lock in list(_HELD):
        lock._forked()


os.register_at_fork(after_in_child=_after_fork_in_child)


__all__ = ["WriterLock"]
