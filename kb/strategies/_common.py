"""What the strategies beside the paper's share: how they read the lesson a grasp
teaches, the local linear fit most of them recall with, and the file a memory lives in
(:mod:`._file`).

**Reading a lesson.** A grasp teaches (:class:`kb.memory.Lesson`) the control words
``c = (C0', C1, C2)`` that reached the approach target for the index point ``P0`` and,
as the recall's second half, the vertical ``v`` the approach goal
``G - O = hover_mm * v`` was built from (kb.goals). :func:`read_lesson` turns it into a
:class:`Reading`: what the memories here learn from.
The recalled motion alone can only land within 1.5 px of a goal whose ``v`` is
*consistent* with the control words recalled beside it: ``c`` and ``v`` must be
predicted from the same lessons with the same weights, and each lesson's ``v`` must be
the one its control words were reached with. The controller hands over the vertical
the descent measured (a secant below the hover), which differs from the one the goal
used: by 3-4 px at the goal on the twin when the servo measured ``v`` with its probe
motion (over a stretch 25 mm higher: perspective), by image noise otherwise. So a
lesson's vertical is the *recalled* one whenever a recall was used and the descent's
measurement agrees with it (the servo kept that goal); otherwise the measured one,
and the lesson counts less (:data:`UNKNOWN_GOAL_TRUST`). One part of the goal no
motion can change: its component along the left null space of the 4x3 Jacobian
(:func:`unreachable_direction`: two cameras see a 3-D point, so the reachable image
points lie on a 3-D set in 4-D). A goal off that set by ``e`` px leaves every approach
``e`` px short; a recalled vertical, fed back grasp after grasp, drifted 0.8 px off it
on the twin. That component is taken from the measurement (a secant between two real
gripper positions lies in the set, to first order), the others from the recall, drawn
by :data:`TANGENT_ANCHOR` toward the measurement.

**Outputs.** Every strategy here predicts the 7-vector ``y = (c, v)`` (:data:`N_OUT`)
and the servo's 4x3 Jacobian of ``d = G - O``; :func:`local_fit` is a weighted least
squares fit of ``y = a + B (P - P0)`` with the slope of the control words pulled
toward the recorded Jacobian's pseudo-inverse (the only information off the 2-D set
of index points that objects on the table produce).
"""

from __future__ import annotations

import copy
import math
from abc import abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..memory import N_CONTROL, N_IMAGE, Lesson, Memory, Recalled
from ..storage import KnowledgeBaseFileError
from ._file import MemoryFile

#: y = (C0', C1, C2, v_u1, v_v1, v_u2, v_v2): control words and the goal's vertical.
N_OUT = N_CONTROL + N_IMAGE
#: The descent's vertical and the recalled one agree when they put the goal this close (px).
AGREE_PX = 4.0
#: How far a lesson's vertical is drawn from the recalled one toward the descent's
#: measurement along the reachable directions: the recalled vertical alone, fed back
#: grasp after grasp, keeps whatever it was, and after a camera turned it put the
#: hover 2-3 mm beside the object and grasps failed; the measurement alone breaks the
#: goal's agreement with the control words (by 3-4 px after a probe). A fifth per lesson.
TANGENT_ANCHOR = 0.2
#: Weight of a lesson whose goal's vertical is not known (no recall, or the servo measured anew).
UNKNOWN_GOAL_TRUST = 0.2


def camera_norm(e: np.ndarray) -> float:
    """The larger of the two cameras' Euclidean norms of a 4-D image vector (as the tolerance)."""
    return float(max(math.hypot(e[0], e[1]), math.hypot(e[2], e[3])))


def as_point(target: Sequence[float]) -> np.ndarray | None:
    """``target`` as a finite 4-D image point, or None."""
    try:
        p = np.asarray(target, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    return p if p.shape == (N_IMAGE,) and np.all(np.isfinite(p)) else None


def _finite(x: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    if x is None:
        return None
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return None
    return a if a.shape == shape and np.all(np.isfinite(a)) else None


@dataclass
class Reading:
    """A :class:`kb.memory.Lesson` as the memories here read it (see the module
    docstring): the control words carried onto the goal if the error was told, the
    goal's vertical as best known, and how much the lesson counts."""

    target: np.ndarray  # P0 (4)
    control: np.ndarray  # c (3)
    jacobian: np.ndarray | None  # the servo's 4x3 Jacobian of d at the target
    vertical: np.ndarray | None  # the goal's vertical, as best known (4, px per mm)
    measured: np.ndarray | None  # the descent's vertical (4)
    goal_known: bool  # ``vertical`` is the one the goal was built from
    close: bool  # the recalled motion alone reached the target
    recalled: Recalled | None
    told_error: bool = False  # the controller said how far from the goal the approach ended

    @property
    def y(self) -> np.ndarray:
        return np.concatenate([self.control, self.vertical if self.vertical is not None else np.zeros(N_IMAGE)])

    @property
    def trust(self) -> float:
        return 1.0 if self.goal_known else UNKNOWN_GOAL_TRUST

    def weight(self, close_trust: float) -> float:
        """How much the lesson counts: a close recall's lesson is the recall itself, the
        unknown rest of its error (up to the tolerance) included, unless it was told."""
        return self.trust * (close_trust if self.close and not self.told_error else 1.0)

    def innovation_px(self) -> float | None:
        """How far the recalled control words were from the learned ones, in pixels at
        the target (through the learned Jacobian); None without a recall or a Jacobian."""
        if self.recalled is None or self.jacobian is None:
            return None
        return camera_norm(self.jacobian @ (self.control - np.asarray(self.recalled.control, dtype=float)))


def read_lesson(lesson: Lesson, agree_px: float = AGREE_PX) -> Reading | None:
    """The reading of ``lesson``; None for a target that is not a finite 4-D point;
    ``ValueError`` for control words that are not 3 finite values. The descent's vertical
    and the recalled one agree when they put the goal (``lesson.hover_mm`` below the
    hover) within ``agree_px`` of each other. ``lesson.error`` (``d - goal`` at the end of
    the approach, if the controller tells it): the control words are carried onto the
    goal by the Jacobian, and the goal's unreachable part is taken from it instead of
    from the descent's measurement."""
    c = _finite(lesson.control, (N_CONTROL,))
    if c is None:
        raise ValueError(f"a control-word vector needs {N_CONTROL} finite values, got {lesson.control!r}")
    p = as_point(lesson.target)
    if p is None:
        return None
    hover_mm = float(lesson.hover_mm)
    jac = _finite(lesson.jacobian, (N_IMAGE, N_CONTROL))
    measured = _finite(lesson.vertical, (N_IMAGE,))
    recalled = lesson.recalled
    rv = None if recalled is None else _finite(recalled.vertical, (N_IMAGE,))
    known = rv is not None and (measured is None or hover_mm * camera_norm(measured - rv) <= agree_px)
    v = rv if known else measured if measured is not None else rv
    e = _finite(lesson.error, (N_IMAGE,))
    if known and jac is not None and (e is not None or measured is not None):
        n = unreachable_direction(jac)
        v = v + n * (float(n @ e) / hover_mm if e is not None else float(n @ (measured - v)))
        if measured is not None:  # the rest drawn toward the measurement, so that the goal stays over the object
            t = measured - v
            v = v + TANGENT_ANCHOR * (t - n * float(n @ t))
    if e is not None and jac is not None and known:
        c = c - np.linalg.pinv(jac) @ e
    return Reading(p, c, jac, v, measured, bool(known), bool(lesson.recalled_was_close), recalled, e is not None)


def unreachable_direction(jacobian: np.ndarray) -> np.ndarray:
    """The unit 4-vector no control-word change moves d = G - O along (the left null
    space of the 4x3 Jacobian): the direction of the epipolar constraint."""
    return np.linalg.svd(jacobian)[0][:, N_CONTROL]


def slope_prior(jacobian: np.ndarray | None) -> np.ndarray:
    """The slope dy/dP that a Jacobian of d alone suggests (N_OUT x 4): its pseudo-inverse
    for the control words (first order, a waist turn taken as moving the object's image
    rigidly), none for the vertical."""
    b = np.zeros((N_OUT, N_IMAGE))
    if jacobian is not None:
        b[:N_CONTROL] = np.linalg.pinv(jacobian)
    return b


def local_fit(offsets: np.ndarray, y: np.ndarray, w: np.ndarray, prior: np.ndarray, ridge: float,
              scale: float = 32.0, v_weight: np.ndarray | None = None, ridge_v: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares ``y_i = a + B x_i`` (``x_i = offsets[i]``, px, ``y`` n x
    N_OUT) with the penalty ``ridge * |(B - prior) * scale|^2`` (``ridge_v`` for the
    vertical's rows, default ``ridge``): the prior counts as ``ridge`` lessons ``scale``
    px away along each axis. Returns (a, B). ``v_weight`` (n, optional) weighs each
    row's vertical apart from its control words (0 for a lesson without one)."""
    x = offsets / scale
    phi = np.hstack([np.ones((len(x), 1)), x])
    resid = y - offsets @ prior.T
    a = np.empty(y.shape[1])
    b = np.empty((y.shape[1], N_IMAGE))
    wv = w if v_weight is None else w * v_weight
    for cols, ww, lam in ((slice(0, N_CONTROL), w, ridge), (slice(N_CONTROL, N_OUT), wv, ridge if ridge_v is None else ridge_v)):
        pw = phi * ww[:, None]
        reg = lam * np.eye(1 + N_IMAGE)
        reg[0, 0] = 1e-9
        theta = np.linalg.solve(pw.T @ phi + reg, pw.T @ resid[:, cols])
        a[cols] = theta[0]
        b[cols] = theta[1:].T / scale
    return a, b + prior


class RateLimit:
    """A trust region for extrapolation: a recall may differ from the nearest of the last
    ``keep`` lessons' control words by at most ``factor`` times the largest rate of
    change (deg per px) seen between two lessons at least ``min_px`` apart, times the
    distance, plus ``slack_deg``; before two lessons that far apart are known, at most the
    part of the way that lies within ``radius_px`` of the nearest lesson. Early on, with
    two or three lessons, a slope taken from the Jacobian alone can send the arm 15
    degrees off along a joint that barely moves over the whole table (the shoulder, on
    the twin: once into the table); the lessons' own spread says how far it may go."""

    def __init__(self, factor: float = 1.5, min_px: float = 20.0, slack_deg: float = 1.0, radius_px: float = 96.0,
                 keep: int = 64) -> None:
        self.factor, self.min_px, self.slack_deg, self.radius_px = float(factor), float(min_px), float(slack_deg), float(radius_px)
        self.keep = int(keep)
        self.clear()

    def clear(self) -> None:
        self.rates = np.zeros(N_CONTROL)
        self.known = False
        self.points = np.zeros((0, N_IMAGE))
        self.controls = np.zeros((0, N_CONTROL))

    def learn(self, p: np.ndarray, c: np.ndarray) -> None:
        """Take in the rates between the lesson (p, c) and the kept ones, and keep it."""
        if len(self.points):
            dist = np.linalg.norm(self.points - p, axis=1)
            far = dist >= self.min_px
            if far.any():
                self.rates = np.maximum(self.rates, (np.abs(self.controls[far] - c) / dist[far, None]).max(axis=0))
                self.known = True
        self.points = np.vstack([self.points, p])[-self.keep:]
        self.controls = np.vstack([self.controls, c])[-self.keep:]

    def clip(self, p: np.ndarray, control: np.ndarray) -> np.ndarray:
        if not len(self.points):
            return control
        dist = np.linalg.norm(self.points - p, axis=1)
        k = int(np.argmin(dist))
        near, distance = self.controls[k], float(dist[k])
        if not self.known:
            return near + min(1.0, self.radius_px / max(distance, 1e-9)) * (control - near)
        allowed = self.factor * self.rates * distance + self.slack_deg
        return np.clip(control, near - allowed, near + allowed)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"limit_rates": self.rates, "limit_known": np.array([self.known]), "limit_points": self.points,
                "limit_controls": self.controls}

    def restore(self, arrays: Mapping[str, np.ndarray]) -> None:
        n = check_arrays(arrays, {"limit_rates": (N_CONTROL,), "limit_known": (1,), "limit_points": (None, N_IMAGE),
                                  "limit_controls": (None, N_CONTROL)})
        if n > self.keep:
            raise ValueError(f"{n} kept lessons for the rate limit, over {self.keep}")
        self.rates, self.known = arrays["limit_rates"].astype(float), bool(arrays["limit_known"][0])
        self.points, self.controls = arrays["limit_points"].astype(float), arrays["limit_controls"].astype(float)


def blend(values: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """The weighted mean of ``values`` (first axis) with weights ``w``; None if they sum to 0."""
    s = float(w.sum())
    if s <= 0.0:
        return None
    return np.tensordot(w, values, axes=1) / s


def check_arrays(arrays: Mapping[str, np.ndarray], shapes: Mapping[str, tuple[int | None, ...]]) -> int:
    """That ``arrays`` holds each named array with its shape (None: any length, the same
    for every None); the common length. ``ValueError`` naming the first that does not."""
    n = None
    for name, shape in shapes.items():
        if name not in arrays:
            raise ValueError(f"no array {name!r}")
        got = arrays[name].shape
        if len(got) != len(shape) or any(s is not None and g != s for g, s in zip(got, shape)):
            raise ValueError(f"array {name!r} has the shape {got}, not {shape}")
        for g, s in zip(got, shape):
            if s is None:
                if n is not None and g != n:
                    raise ValueError(f"array {name!r} holds {g} rows, the others {n}")
                n = g
    return 0 if n is None else n


#: How much a close recall's lesson counts (see :meth:`Reading.weight`).
CLOSE_TRUST = 0.3


class FileMemory(Memory):
    """A memory kept in a file of :mod:`._file`: subclasses say what to keep
    (:meth:`_state`), how to take it back (:meth:`_restore`, ``ValueError`` if wrong) and
    what to make of a lesson's reading (:meth:`_learn`). ``agree_px`` and ``close_trust``:
    how a lesson is read (:func:`read_lesson`, :meth:`Reading.weight`)."""

    _file: MemoryFile | None = None

    def __init__(self, *, agree_px: float = AGREE_PX, close_trust: float = CLOSE_TRUST) -> None:
        self.agree_px, self.close_trust = float(agree_px), float(close_trust)

    @classmethod
    def create(cls, *, image_size: tuple[int, int], path: Path | None = None, lock: bool = False,
               **options: Any) -> FileMemory:
        """The registry's factory: a new memory for cameras of ``image_size``, resumed from
        ``path`` if it exists (``lock``: as its one writer)."""
        return cls(tuple(image_size), **options)._opened(path, lock)  # type: ignore[call-arg]

    def learn(self, lesson: Lesson) -> int:
        reading = read_lesson(lesson, self.agree_px)
        return 0 if reading is None else self._learn(reading)

    @abstractmethod
    def _learn(self, lesson: Reading) -> int:
        """Take in one grasp's lesson, as read; the number of stored items it changed."""

    @abstractmethod
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """(meta, arrays) to write: plain JSON and numpy arrays."""

    @abstractmethod
    def _restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        """Take the state back from a file's (meta, arrays)."""

    def _opened(self, path: Path | None, lock: bool) -> FileMemory:
        """This memory resumed from ``path`` if it exists (``lock``: as its one writer)."""
        if path is None:
            return self
        f = MemoryFile(path, self.name, lock=lock, former=self.former_names)
        try:
            got = f.load()
            if got is not None:
                self._restore_from(path, *got)
        except BaseException:
            f.close()
            raise
        self._file = f
        return self

    def _restore_from(self, path: Path, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        """:meth:`_restore`, its complaints as :class:`KnowledgeBaseFileError` naming ``path``."""
        try:
            self._restore(meta, arrays)
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise KnowledgeBaseFileError(f"{path} is not a valid {self.name!r} memory file: {exc}") from exc

    def _would_take(self, path: Path) -> Callable[[dict, dict[str, np.ndarray]], None]:
        """A check that a file's contents would restore (on a copy of this memory)."""
        def check(meta: dict, arrays: dict[str, np.ndarray]) -> None:
            f, self._file = self._file, None
            try:
                scratch = copy.deepcopy(self)
            finally:
                self._file = f
            scratch._restore_from(path, meta, arrays)
        return check

    def save(self, path: str | Path | None = None) -> None:
        if path is None and self._file is None:
            return
        meta, arrays = self._state()
        if self._file is None:
            self._file = MemoryFile(Path(path), self.name, former=self.former_names)  # type: ignore[arg-type]
        target = self._file.path if path is None else Path(path)
        self._file.save(meta, arrays, path, check=self._would_take(target))

    def close(self) -> None:
        if self._file is not None:
            self._file.close()

    def memory_bytes(self) -> int:
        """Bytes of the arrays the memory holds (what its file holds, bar the header)."""
        return int(sum(np.asarray(a).nbytes for a in self._state()[1].values()))
