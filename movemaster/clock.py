"""Clocks: simulated time for fast experiments, real time (optionally scaled) for the rest.

The emulator, the twin and the campaign share one clock so that motion durations, wire
time and camera frame time add up to the simulated seconds a grasp takes.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """What the emulator, the twin and the controller need of time."""

    def now(self) -> float:
        """Seconds since the clock's epoch."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass (simulated: advance at once; real: really wait)."""
        ...

    @property
    def simulated(self) -> bool:
        """True if time only moves when somebody advances it."""
        ...


class SimulatedClock:
    """Time that moves only by :meth:`sleep`/:meth:`advance`; instant and thread-safe."""

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance(self, seconds: float) -> float:
        """Move time forward by ``seconds`` (negative values are ignored); the new time."""
        with self._lock:
            if seconds > 0.0:
                self._t += seconds
            return self._t

    def advance_to(self, t: float) -> float:
        """Move time forward to ``t`` if it lies ahead; the new time."""
        with self._lock:
            if t > self._t:
                self._t = t
            return self._t

    def sleep(self, seconds: float) -> None:
        self.advance(seconds)


class RealClock:
    """Wall-clock time, optionally scaled: ``scale=10`` runs ten times faster than real."""

    simulated = False

    def __init__(self, scale: float = 1.0) -> None:
        if scale <= 0:
            raise ValueError("clock scale must be positive")
        self.scale = float(scale)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.scale

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.scale)

    def advance_to(self, t: float) -> float:
        """Wait until clock time ``t``; the time then."""
        self.sleep(t - self.now())
        return self.now()
