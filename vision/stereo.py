"""The two frame grabbers: a stereo pair of sources, paired by timestamp.

:class:`StereoGrabber` runs each live source in its own thread (the paper's two image
processors, one per camera), buffers a few frames of each, and pairs frames whose
timestamps differ by at most ``tolerance``. ``grab(timeout)`` blocks for a pair newer
than the last one it returned; ``latest()`` gives the newest pair without waiting (it
may be one already returned). A camera that stops delivering makes ``grab`` raise
:class:`~vision.errors.CameraTimeout` naming it; nothing blocks forever and no old
frame is handed on as new.

Sources that render on request (``on_demand = True``: files, replays, the twin's
cameras) are read synchronously instead, both in the caller's thread: no threads, no
drops, deterministic. ``threaded=None`` (the default) chooses by the sources: threads
only if one of them declares ``on_demand = False`` (a live camera).

Imports ``config``, ``errors`` and ``frame`` of this package: it works on any
:class:`~vision.frame.FrameSource` and knows none of the concrete ones.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import TracebackType

from .config import StereoConfig
from .errors import CameraError, CameraTimeout, EndOfStream
from .frame import Frame, FrameSource

log = logging.getLogger(__name__)

#: Shortest read timeout the synchronous mode gives a source (s).
MIN_READ_TIMEOUT = 0.001


@dataclass(frozen=True)
class StereoPair:
    """Two frames taken together (within the tolerance), with when the grabber got them."""

    frames: tuple[Frame, Frame]
    #: ``time.monotonic()`` when each frame reached the grabber.
    received: tuple[float, float] = (0.0, 0.0)

    @property
    def timestamps(self) -> tuple[float, float]:
        return (self.frames[0].timestamp, self.frames[1].timestamp)

    @property
    def skew(self) -> float:
        """Second camera's timestamp minus the first's (s)."""
        return self.frames[1].timestamp - self.frames[0].timestamp

    @property
    def images(self) -> tuple:
        return (self.frames[0].image, self.frames[1].image)


@dataclass
class _Slot:
    """One camera's state inside the grabber."""

    source: FrameSource
    name: str
    fresh: deque = field(default_factory=deque)  # (Frame, received) not yet consumed
    recent: deque = field(default_factory=deque)  # (Frame, received) for latest()
    last_index: int = -1  # index of the last frame handed on in a pair
    last_rx: float = -1.0
    received: int = 0
    dropped: int = 0
    timeouts: int = 0
    ended: bool = False
    error: BaseException | None = None
    thread: threading.Thread | None = None


class StereoGrabber:
    """Two sources read concurrently (or synchronously) and paired by timestamp."""

    def __init__(self, first: FrameSource, second: FrameSource, *, tolerance: float | None = None, threaded: bool | None = None,
                 lossless: bool = False, config: StereoConfig | None = None, close_sources: bool = True) -> None:
        """``lossless``: threads wait for the consumer instead of dropping old frames
        (for replays that should be processed pair by pair). ``close_sources``: stop()
        closes the sources too."""
        self.config = config or StereoConfig()
        self.tolerance = self.config.tolerance if tolerance is None else float(tolerance)
        if threaded is None:
            # Only sources that say they are live get threads: a simulated camera that
            # renders on request must not be read ahead (it would run its clock on).
            threaded = not (getattr(first, "on_demand", True) and getattr(second, "on_demand", True))
        self.threaded = threaded
        self.lossless = lossless
        self.close_sources = close_sources
        names = [getattr(first, "name", "") or "camera 1", getattr(second, "name", "") or "camera 2"]
        if names[0] == names[1]:
            names = [f"{names[0]}#1", f"{names[1]}#2"]
        n = max(self.config.buffer, 2)
        self._slots = [_Slot(s, nm, deque(maxlen=None if lossless else n), deque(maxlen=n)) for s, nm in zip((first, second), names)]
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._running = False
        self._last_pair: StereoPair | None = None
        self.pairs = 0

    # ------------------------------------------------------------------ lifecycle
    @property
    def names(self) -> tuple[str, str]:
        return (self._slots[0].name, self._slots[1].name)

    @property
    def sources(self) -> tuple[FrameSource, FrameSource]:
        return (self._slots[0].source, self._slots[1].source)

    @property
    def running(self) -> bool:
        return self._running

    def start(self) -> StereoGrabber:
        """Open both sources and, in threaded mode, start one grabber thread each. Idempotent."""
        if self._running:
            return self
        opened: list[FrameSource] = []
        try:
            for slot in self._slots:
                slot.source.open()
                opened.append(slot.source)
        except Exception:
            for src in opened:
                src.close()
            raise
        self._stop.clear()
        self._running = True
        if self.threaded:
            for k, slot in enumerate(self._slots):
                slot.thread = threading.Thread(target=self._run, args=(k,), name=f"grabber-{slot.name}", daemon=True)
                slot.thread.start()
        log.debug("stereo grabber started (%s, %s), threaded=%s", *self.names, self.threaded)
        return self

    def stop(self) -> None:
        """Stop the threads and (with ``close_sources``) close the sources. Idempotent."""
        if not self._running:
            return
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        join = self.config.poll * 4 + 1.0
        for slot in self._slots:
            if slot.thread is not None:
                slot.thread.join(timeout=join)
                if slot.thread.is_alive():
                    log.warning("grabber thread for %s did not stop within %.1f s", slot.name, join)
                slot.thread = None
        if self.close_sources:
            for slot in self._slots:
                try:
                    slot.source.close()
                except Exception:  # noqa: BLE001 - closing must not mask the caller's error
                    log.exception("closing %s failed", slot.name)
        self._running = False

    close = stop

    def __enter__(self) -> StereoGrabber:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()

    def stats(self) -> dict[str, dict[str, int]]:
        """Per camera: frames received, dropped unpaired, read timeouts."""
        with self._cond:
            return {s.name: {"received": s.received, "dropped": s.dropped, "timeouts": s.timeouts} for s in self._slots}

    # ------------------------------------------------------------------ threads
    def _run(self, k: int) -> None:
        slot = self._slots[k]
        poll = self.config.poll
        limit = max(self.config.buffer, 2)
        while not self._stop.is_set():
            try:
                frame = slot.source.read(timeout=poll)
            except EndOfStream:
                with self._cond:
                    slot.ended = True
                    self._cond.notify_all()
                return
            except CameraTimeout:
                with self._cond:
                    slot.timeouts += 1
                continue
            except Exception as exc:  # noqa: BLE001 - reported by grab()
                log.error("%s: source failed: %s", slot.name, exc)
                with self._cond:
                    slot.error = exc
                    self._cond.notify_all()
                return
            now = time.monotonic()
            with self._cond:
                if self.lossless:
                    self._cond.wait_for(lambda: len(slot.fresh) < limit or self._stop.is_set())
                elif len(slot.fresh) == slot.fresh.maxlen:
                    slot.dropped += 1
                slot.fresh.append((frame, now))
                slot.recent.append((frame, now))
                slot.received += 1
                slot.last_rx = now
                self._cond.notify_all()

    # ------------------------------------------------------------------ pairing
    def grab(self, timeout: float | None = None, *, since: float | None = None) -> StereoPair:
        """A pair newer than the last one returned, waiting up to ``timeout`` seconds.

        ``since`` (a ``time.monotonic()`` value, threaded mode) also rejects frames that
        reached the grabber before it, e.g. frames taken while the arm was still moving.
        Raises :class:`CameraTimeout` naming the camera that failed to deliver (or the
        one lagging behind when both deliver but never within the tolerance),
        :class:`EndOfStream` when a finite source has run out, :class:`CameraError` when
        a source broke. A ``timeout`` that is not a finite number of seconds from 0 to
        ``threading.TIMEOUT_MAX`` is refused with ``ValueError`` (``nan`` spun at 100 % CPU,
        ``inf`` overflowed the wait).
        """
        timeout = self.config.timeout if timeout is None else timeout
        if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not 0.0 <= timeout <= threading.TIMEOUT_MAX:
            raise ValueError(f"grab: timeout must be a finite number of seconds from 0 to {threading.TIMEOUT_MAX:g}, "
                             f"got {timeout!r}")
        if not self._running:
            self.start()
        pair = self._grab_threaded(timeout, since) if self.threaded else self._grab_sync(timeout)
        self._last_pair = pair
        self.pairs += 1
        return pair

    def latest(self) -> StereoPair | None:
        """The newest pair available now (possibly one already returned); None if none yet."""
        if not self.threaded:
            return self._last_pair
        with self._cond:
            found = self._match([list(s.recent) for s in self._slots], newest=True)
        if found is None:
            return self._last_pair
        (fa, ra), (fb, rb) = found
        return StereoPair((fa, fb), (ra, rb))

    def __iter__(self) -> Iterator[StereoPair]:
        """Pairs until a source ends."""
        while True:
            try:
                yield self.grab()
            except EndOfStream:
                return

    def _grab_sync(self, timeout: float) -> StereoPair:
        deadline = time.monotonic() + timeout
        a, b = self._slots

        def read(slot: _Slot) -> Frame:
            # Past the deadline a source still gets a moment: one that renders on request
            # answers at once, a slow one raises its own timeout naming itself.
            remaining = max(deadline - time.monotonic(), MIN_READ_TIMEOUT)
            frame = slot.source.read(timeout=remaining)
            slot.received += 1
            return frame

        fa, fb = read(a), read(b)
        while abs(fa.timestamp - fb.timestamp) > self.tolerance:
            behind = a if fa.timestamp < fb.timestamp else b
            behind.dropped += 1
            if time.monotonic() >= deadline:
                raise CameraTimeout(self._mismatch_message(fa, fb, behind.name), source=behind.name)
            if behind is a:
                fa = read(a)
            else:
                fb = read(b)
        now = time.monotonic()
        a.last_index, b.last_index = fa.index, fb.index
        return StereoPair((fa, fb), (now, now))

    def _mismatch_message(self, fa: Frame, fb: Frame, behind: str) -> str:
        return (f"{behind} is behind: no frames within {self.tolerance:.3f} s of each other "
                f"({self.names[0]} t={fa.timestamp:.3f} s, {self.names[1]} t={fb.timestamp:.3f} s)")

    def _usable(self, slot: _Slot, since: float | None) -> list[tuple[Frame, float]]:
        return [(f, r) for f, r in slot.fresh if f.index > slot.last_index and (since is None or r >= since)]

    def _match(self, lists: list[list[tuple[Frame, float]]], newest: bool) -> tuple | None:
        """The newest (or oldest) pair within tolerance from two lists of (frame, received)."""
        la, lb = lists
        if not la or not lb:
            return None
        order = reversed(la) if newest else iter(la)
        for fa, ra in order:
            best = min(lb, key=lambda e: abs(e[0].timestamp - fa.timestamp))
            if abs(best[0].timestamp - fa.timestamp) <= self.tolerance:
                return (fa, ra), best
        return None

    def _prune(self) -> None:
        """Drop frames that can no longer pair: older than the other camera's oldest minus tolerance."""
        a, b = self._slots
        for me, other in ((a, b), (b, a)):
            if not other.fresh:
                continue
            floor = other.fresh[0][0].timestamp - self.tolerance
            while me.fresh and me.fresh[0][0].timestamp < floor:
                me.fresh.popleft()
                me.dropped += 1

    def _grab_threaded(self, timeout: float, since: float | None) -> StereoPair:
        start = time.monotonic()
        deadline = start + timeout
        with self._cond:
            while True:
                for slot in self._slots:
                    if slot.error is not None:
                        raise CameraError(f"{slot.name} failed: {slot.error}") from slot.error
                self._prune()
                usable = [self._usable(s, since) for s in self._slots]
                found = self._match(usable, newest=not self.lossless)
                if found is not None:
                    (fa, ra), (fb, rb) = found
                    for slot, f in zip(self._slots, (fa, fb)):
                        slot.last_index = f.index
                        while slot.fresh and slot.fresh[0][0].index <= f.index:
                            slot.fresh.popleft()
                    self._cond.notify_all()  # lossless producers may continue
                    return StereoPair((fa, fb), (ra, rb))
                for slot, mine in zip(self._slots, usable):
                    if slot.ended and not mine:
                        raise EndOfStream(f"{slot.name}: end of stream", source=slot.name)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise self._timeout(usable, start, timeout)
                self._cond.wait(remaining)

    def _timeout(self, usable: list[list[tuple[Frame, float]]], start: float, timeout: float) -> CameraTimeout:
        silent = [s.name for s, mine in zip(self._slots, usable) if not mine]
        if silent:
            return CameraTimeout(f"{' and '.join(silent)} delivered no fresh frame within {timeout:.3f} s", source=", ".join(silent))
        fa, fb = usable[0][-1][0], usable[1][-1][0]
        behind = self.names[0] if fa.timestamp < fb.timestamp else self.names[1]
        return CameraTimeout(self._mismatch_message(fa, fb, behind), source=behind)
