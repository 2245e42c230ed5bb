"""The tools' worker processes: one runner for a campaign's strategies and a sweep's cells.

:class:`ProcessRunner` runs jobs in forked child processes, a few at a time, one process
per job (a crash costs that job only). If the parent is killed (SIGKILL, a closed
terminal), its workers must not live on rewriting its files: each child asks the kernel
to kill it when its parent dies (:func:`die_with_parent`), and the runner kills the
children it still has when it is interrupted. Also the campaign's progress bar.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import multiprocessing as mp
import os
import pickle
import queue as queue_module
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, TextIO

#: prctl option: the signal a process gets when its parent dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1
#: Wall seconds the runner waits for a message before it looks at its children again.
POLL_S = 0.2
#: Wall seconds a child that ended is given for its last messages to arrive.
LAST_WORDS_S = 1.0


def die_with_parent() -> None:
    """Workers must not outlive a killed campaign (they would go on rewriting its base):
    ask Linux to send SIGKILL when the parent dies; elsewhere, poll for a new parent."""
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    except (OSError, AttributeError):
        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


#: What a job is handed to send messages to the parent while it runs (picklable values).
Post = Callable[[Any], None]


@dataclass(frozen=True)
class Job:
    """One job: ``fn(post, *args)`` in a child process, known by ``key``. ``fn`` and
    ``args`` reach the child by fork, unpickled; its messages and result are pickled."""

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()


@dataclass(frozen=True)
class JobOutcome:
    """How a job ended: ``value`` (what it returned) if ``ok``, else ``error`` (the
    exception as ``Type: message``, or how its process died) and its ``traceback``."""

    key: str
    ok: bool
    value: Any = None
    error: str = ""
    traceback: str = ""


_POSTED, _RETURNED, _RAISED = "posted", "returned", "raised"


def _child(job: Job, messages: Any) -> None:
    """A child process: die with the parent, leave interrupts to it, run the job."""
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt means

    def post(message: Any) -> None:
        messages.put((_POSTED, job.key, _checked(message)))

    try:
        value = _checked(job.fn(post, *job.args))
    except BaseException as exc:  # noqa: BLE001 - a job's failure is its outcome, sent to the parent
        messages.put((_RAISED, job.key, (f"{type(exc).__name__}: {exc}", traceback.format_exc())))
    else:
        messages.put((_RETURNED, job.key, value))


def _checked(value: Any) -> Any:
    """``value`` if it pickles; else a ``TypeError`` here, in the job, where it becomes the
    job's outcome (the queue pickles in a thread of its own, which would drop the message
    and leave only "the worker process died")."""
    try:
        pickle.dumps(value)
    except Exception as exc:  # noqa: BLE001 - any pickling failure is the same fault
        raise TypeError(f"the worker's message cannot be sent to the parent ({type(value).__name__}): "
                        f"{type(exc).__name__}: {exc}") from exc
    return value


class ProcessRunner:
    """Jobs in forked child processes, at most ``workers`` at a time, one process per job.

    :meth:`run` returns when every job has ended; what each job posts goes to
    ``on_post(key, message)`` and how it ended to ``on_outcome`` (a child that dies
    without a word ends its job as failed), in the order each child sent them. Every
    child dies with this process; an interrupt (or any exception) in :meth:`run` kills
    the children still running before it propagates.
    """

    def __init__(self, workers: int, *, name: str = "worker") -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers!r}")
        self.workers = workers
        self.name = name

    def run(self, jobs: Iterable[Job], on_outcome: Callable[[JobOutcome], None], *,
            on_post: Callable[[str, Any], None] | None = None, tick: Callable[[], None] | None = None) -> None:
        """Run ``jobs`` (see the class docstring); ``tick()`` is called between looks."""
        todo = list(jobs)
        if len({job.key for job in todo}) != len(todo):
            raise ValueError(f"jobs need distinct keys, got {[job.key for job in todo]}")
        ctx = mp.get_context("fork")  # the children share this process's modules and arguments
        messages = ctx.Queue()
        running: dict[str, Any] = {}
        ended: set[str] = set()

        def receive(timeout: float) -> bool:
            try:
                kind, key, payload = messages.get(timeout=timeout) if timeout > 0 else messages.get_nowait()
            except queue_module.Empty:
                return False
            if kind == _POSTED:
                if on_post is not None:
                    on_post(key, payload)
            else:
                ended.add(key)
                on_outcome(JobOutcome(key, True, value=payload) if kind == _RETURNED
                           else JobOutcome(key, False, error=payload[0], traceback=payload[1]))
            return True

        try:
            while todo or running:
                while todo and len(running) < self.workers:
                    job = todo.pop(0)
                    proc = ctx.Process(target=_child, args=(job, messages), name=f"{self.name}-{job.key}")
                    proc.start()
                    running[job.key] = proc
                if receive(POLL_S):
                    while receive(0.0):
                        pass
                for key, proc in list(running.items()):
                    if key not in ended and not proc.is_alive():
                        while key not in ended and receive(LAST_WORDS_S):  # its last messages may be on their way
                            pass
                        if key not in ended:
                            ended.add(key)
                            on_outcome(JobOutcome(key, False, error=f"the worker process died (exit code {proc.exitcode})"))
                    if key in ended:
                        proc.join()
                        del running[key]
                if tick is not None:
                    tick()
        finally:
            for proc in running.values():
                if proc.is_alive():
                    proc.kill()
            for proc in running.values():
                proc.join(timeout=5)
            messages.close()


class ProgressBar:
    """A one-line progress bar on a terminal stream (nothing when it is not a TTY)."""

    def __init__(self, total: int, stream: TextIO = sys.stderr) -> None:
        self.total, self.stream, self.done, self.t0 = total, stream, 0, time.perf_counter()
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def update(self, n: int = 1, label: str = "") -> None:
        self.done += n
        if not self.tty:
            return
        frac = self.done / self.total
        bar = "#" * int(30 * frac)
        rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
        self.stream.write(f"\r[{bar:<30}] {self.done}/{self.total} grasps {rate:5.1f}/s {label:<20}")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


__all__ = ["Job", "JobOutcome", "PR_SET_PDEATHSIG", "Post", "ProcessRunner", "ProgressBar", "die_with_parent"]
