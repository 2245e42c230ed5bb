"""The set-points of the twin's motions: where the arm or the fingers should be at time t.

* :class:`JointPath`: a polyline through joint waypoints (physical radians) traversed
  with one synchronised trapezoid (a quarter of the time in each ramp) over the
  motion's duration. A joint move is a polyline of two points; a straight line (DS,
  MS) is the drive unit's waypoints a few mm apart, blended into one motion: the
  path's fraction is shared among the segments by their weights (the drive unit's
  durations per segment, proportional to their lengths along the line), so the tool
  moves at the profile's speed along the line without stopping at any waypoint.
* :class:`FingerPath`: both fingers from where they are toward a target gap at the
  gripper's finger speed (position control with a velocity cap, as the twin drives them).

Both tell :class:`~.freespace.FreeSpace` how far any point of the arm can move between
two of their parameters (``bound``/``advance``), so a free-space check along them is
conservative.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from movemaster.model import trapezoid_position

#: Step for the numerical derivative of the set-point profile (s).
PROFILE_DT = 1e-4
#: A finger this close to its target (m) counts as staying put (its motor still creeps).
NEAR_TARGET_M = 5e-4


def profile(t: float, duration: float) -> tuple[float, float]:
    """(fraction done, its rate per second) of the synchronised trapezoid at ``t``."""
    f = trapezoid_position(t, 1.0, duration)
    fd = (trapezoid_position(t + PROFILE_DT, 1.0, duration) - trapezoid_position(t - PROFILE_DT, 1.0, duration)) / (2 * PROFILE_DT)
    return f, fd


def _fractions(t: np.ndarray, duration: float) -> np.ndarray:
    """:func:`movemaster.model.trapezoid_position` of each time in ``t`` (the same
    arithmetic, element by element, so the same floats)."""
    if duration <= 0.0:
        return np.ones_like(t)
    ramp = duration / 4.0
    vpeak = 1.0 / (duration - ramp)
    a = vpeak / ramp
    tr = duration - t
    f = np.where(t < ramp, 0.5 * a * t * t,
                 np.where(t <= duration - ramp, 0.5 * a * ramp * ramp + vpeak * (t - ramp), 1.0 - 0.5 * a * tr * tr))
    f = np.where(t <= 0.0, 0.0, f)
    return np.where(t >= duration, 1.0, f)


def profiles(t: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`profile` at each time in ``t`` at once."""
    f = _fractions(t, duration)
    fd = (_fractions(t + PROFILE_DT, duration) - _fractions(t - PROFILE_DT, duration)) / (2 * PROFILE_DT)
    return f, fd


class JointPath:
    """Set-points along joint ``points`` (m x 5, radians; the first is the start) over
    ``duration`` seconds. ``weights``: each segment's share of the path's fraction
    (default: equal shares); ``lever``: metres a point of the arm can move per radian of
    each joint (:attr:`.freespace.FreeSpace.lever`), for the free-space check."""

    def __init__(self, points: np.ndarray, duration: float, weights: Sequence[float] | None = None,
                 lever: np.ndarray | None = None) -> None:
        self.points = np.asarray(points, dtype=float)
        if self.points.ndim != 2 or len(self.points) < 2:
            raise ValueError("a joint path needs at least two points")
        self.duration = float(duration)
        m = len(self.points) - 1
        w = np.ones(m) if weights is None else np.asarray(weights, dtype=float)
        if len(w) != m or np.any(w < 0) or not np.all(np.isfinite(w)):
            raise ValueError(f"a path of {m} segments needs {m} non-negative weights, got {list(w)}")
        if w.sum() <= 0.0:
            w = np.ones(m)
        #: Path fraction at each point (0 .. 1).
        self.cuts = np.concatenate(([0.0], np.cumsum(w) / w.sum()))
        self.cuts[-1] = 1.0
        self.deltas = np.diff(self.points, axis=0)
        lever = np.ones(self.points.shape[1]) if lever is None else np.asarray(lever, dtype=float)
        #: Bound on any arm point's travel (m) over each segment.
        self.seg_bound = np.abs(self.deltas) @ lever
        self.end = 1.0
        #: Every link moves along a joint path.
        self.links = None
        self.nearly: dict[int, float] = {}

    def _segment(self, f: float) -> int:
        return int(min(max(np.searchsorted(self.cuts, f, side="right") - 1, 0), len(self.deltas) - 1))

    def at(self, f: float) -> np.ndarray:
        """Joints (radians) at path fraction ``f``."""
        if len(self.deltas) == 1:  # a joint move: exactly start + f * delta
            return self.points[0] + f * self.deltas[0]
        i = self._segment(f)
        span = self.cuts[i + 1] - self.cuts[i]
        u = (f - self.cuts[i]) / span if span > 0 else 1.0
        return self.points[i] + min(max(u, 0.0), 1.0) * self.deltas[i]

    def tangent(self, f: float) -> np.ndarray:
        """d joints / d fraction at ``f``."""
        if len(self.deltas) == 1:
            return self.deltas[0]
        i = self._segment(f)
        span = self.cuts[i + 1] - self.cuts[i]
        return self.deltas[i] / span if span > 0 else np.zeros_like(self.deltas[i])

    def setpoint(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(joints, joint velocities) at ``t`` seconds into the motion."""
        f, fd = profile(t, self.duration)
        return self.at(f), fd * self.tangent(f)

    def setpoints(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`setpoint` at each time in ``t``: (len(t) x 5 joints, velocities)."""
        f, fd = profiles(np.asarray(t, dtype=float), self.duration)
        if len(self.deltas) == 1:
            return self.points[0] + f[:, None] * self.deltas[0], fd[:, None] * self.deltas[0]
        i = np.clip(np.searchsorted(self.cuts, f, side="right") - 1, 0, len(self.deltas) - 1)
        span = self.cuts[i + 1] - self.cuts[i]
        safe = np.where(span > 0, span, 1.0)
        u = np.clip(np.where(span > 0, (f - self.cuts[i]) / safe, 1.0), 0.0, 1.0)
        q = self.points[i] + u[:, None] * self.deltas[i]
        qd = np.where((span > 0)[:, None], fd[:, None] * self.deltas[i] / safe[:, None], 0.0)
        return q, qd

    def fraction(self, t: float) -> float:
        return profile(t, self.duration)[0]

    def last_step_before(self, f_limit: float, dt: float, n: int) -> int:
        """The last step k (0..n) whose set-point fraction is at most ``f_limit``."""
        lo, hi = 0, n  # the fraction rises with time: bisect
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if self.fraction(min(mid * dt, self.duration)) <= f_limit:
                lo = mid
            else:
                hi = mid - 1
        return lo

    # -- for the free-space check ---------------------------------------------------
    def config(self, f: float) -> tuple[np.ndarray, None]:
        """(arm joints, fingers: None = unchanged) at fraction ``f``."""
        return self.at(f), None

    def bound(self, f0: float, f1: float) -> float:
        """Upper bound on how far (m) any point of the arm moves from fraction f0 to f1."""
        total = 0.0
        for i in range(len(self.deltas)):
            a, b = max(f0, self.cuts[i]), min(f1, self.cuts[i + 1])
            span = self.cuts[i + 1] - self.cuts[i]
            if b > a and span > 0:
                total += self.seg_bound[i] * (b - a) / span
        return total

    def advance(self, f: float, budget: float) -> float:
        """The fraction beyond ``f`` at which the bound of the travel reaches ``budget`` (m)."""
        for i in range(self._segment(f), len(self.deltas)):
            a, b = max(f, self.cuts[i]), self.cuts[i + 1]
            span = b - self.cuts[i]
            if b <= a or span <= 0:
                continue
            cost = self.seg_bound[i] * (b - a) / span
            if cost >= budget:
                return a + budget / self.seg_bound[i] * span
            budget -= cost
            f = b
        return 1.0


class FingerPath:
    """Both fingers (their half gaps, m) from ``start`` toward ``target`` at ``speed``
    m/s, each stopping when it gets there; the parameter is time (s). ``joints``: the
    fingers' joint (= link) indices, for :attr:`links`."""

    def __init__(self, start: Sequence[float], target: float, speed: float, joints: Sequence[int] | None = None) -> None:
        self.start = np.asarray(start, dtype=float)
        self.target = float(target)
        self.speed = float(speed)
        gap = np.abs(self.target - self.start)
        #: The links that move along the path, and those that move by less than
        #: :data:`NEAR_TARGET_M` (a finger at or almost at its target): those only
        #: need to be farther than that from everything, and at rest.
        self.links = None if joints is None else [j for j, g in zip(joints, gap) if g > NEAR_TARGET_M]
        self.nearly = {} if joints is None else {j: float(g) for j, g in zip(joints, gap) if g <= NEAR_TARGET_M}
        #: When the last finger arrives (s).
        self.end = float(gap.max() / self.speed) if self.speed > 0 and gap.size else 0.0

    def at(self, t: float) -> np.ndarray:
        step = self.speed * max(t, 0.0)
        return np.where(np.abs(self.target - self.start) <= step, self.target,
                        self.start + np.sign(self.target - self.start) * step)

    def velocity(self, t: float) -> np.ndarray:
        moving = np.abs(self.target - self.start) > self.speed * max(t, 0.0)
        return np.where(moving, np.sign(self.target - self.start) * self.speed, 0.0)

    def config(self, t: float) -> tuple[None, np.ndarray]:
        return None, self.at(t)

    def bound(self, t0: float, t1: float) -> float:
        return self.speed * max(0.0, min(t1, self.end) - t0)

    def advance(self, t: float, budget: float) -> float:
        return min(self.end, t + budget / self.speed) if self.speed > 0 else self.end


def steps_for(duration: float, dt: float) -> int:
    """Physics steps a motion of ``duration`` seconds spans (at least one if it moves)."""
    return max(1, math.ceil(duration / dt - 1e-9)) if duration > 0 else 0


__all__ = ["NEAR_TARGET_M", "PROFILE_DT", "FingerPath", "JointPath", "profile", "profiles", "steps_for"]
