"""What a grasp controller remembers between grasps: one interface for every strategy.

Like river's incremental learners (``learn_one``/``predict_one``), a :class:`Memory` has
two verbs, so any strategy can replace another without the grasp cycle, the servo or
the campaign changing:

* :meth:`Memory.recall` ``(target)``: for the index point of a grasp (``P0``, the 4-D
  image point derived from the object, see ``kb.controller``), the control words
  ``(C0', C1, C2)`` to move to in one motion, with the image Jacobian and the vertical's
  image velocity there if the memory holds them; ``None`` when it knows nothing near.
* :meth:`Memory.learn` ``(lesson)``: one :class:`Lesson`, built by the grasp controller:
  the control words that did reach the approach target for ``target``, with what was
  recalled for it (so a memory can tell how wrong it was: the Kalman strategy's
  innovation), the Jacobian and vertical measured on the way and the hover height the
  approach goal was built with.

:func:`check_memory` is the contract every strategy passes (``tests/test_kb_memory.py``),
as ``check_arm`` is for arms. The strategies themselves: ``kb.strategies``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import KW_ONLY, dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

#: Control words per recall: C0' (waist increment), C1 (shoulder), C2 (elbow).
N_CONTROL = 3
#: The 4-D image space: (u1, v1, u2, v2).
N_IMAGE = 4
#: The suffix of a memory's file: a checksummed binary file (``kb.storage`` for the
#: paper's base, ``kb.strategies._file`` for the others), not text.
MEMORY_SUFFIX = ".rvm2kb"
#: The suffix memory files were named with before, binary all the same (only the paper's
#: base's format version 1 was JSON). Files are told apart by their content, never by
#: their name, so files of either name are read alike.
LEGACY_MEMORY_SUFFIX = ".json"


@runtime_checkable
class Recalled(Protocol):
    """What a recall gives: control words, and optionally the local Jacobian (4x3, of
    d = G - O by the control words) and the vertical's image velocity (4, px per mm)."""

    @property
    def control(self) -> np.ndarray: ...

    @property
    def jacobian(self) -> np.ndarray | None: ...

    @property
    def vertical(self) -> np.ndarray | None: ...


class Recall:
    """A plain :class:`Recalled` for memories that compute it in one go."""

    def __init__(self, control: Sequence[float], jacobian: np.ndarray | None = None, vertical: np.ndarray | None = None,
                 **info: Any) -> None:
        self.control = np.asarray(control, dtype=float)
        self.jacobian = None if jacobian is None else np.asarray(jacobian, dtype=float)
        self.vertical = None if vertical is None else np.asarray(vertical, dtype=float)
        self.info = info

    def __repr__(self) -> str:
        return f"Recall(control={np.round(self.control, 2).tolist()}, jacobian={self.jacobian is not None}, vertical={self.vertical is not None})"


@dataclass(frozen=True, eq=False)
class Lesson:
    """What one grasp teaches a memory: ``control`` (C0', C1, C2) reached the approach
    target for the index point ``target`` (P0, 4-D). The grasp controller builds it; every
    memory takes what it needs and ignores the rest (the paper's base: the target, the
    control words, ``recalled_was_close``, the Jacobian and the vertical).

    * ``hover_mm``: the height above the object the approach goal was built for
      (``G - O = hover_mm * v``, the grasp cycle's ``GraspConfig.hover_mm``): a memory
      that compares verticals does so in pixels at the goal.
    * ``recalled``: what :meth:`Memory.recall` gave for this grasp (None if nothing, or
      if it was not used); ``recalled_was_close``: the recalled motion alone reached the
      target.
    * ``jacobian`` (4x3) and ``vertical`` (4, px per mm): measured on the way, None if not.
    * ``error`` (4, px, None if not known): ``d - goal`` where the approach ended, the
      servo stopping anywhere within its tolerance of the goal. A memory told it can
      learn where the goal is rather than where the servo stopped (the strategies of
      ``kb.strategies`` but ``paper`` do).

    Values are kept as given: each memory checks what it reads (control words that are
    not 3 finite values: ``ValueError``; a target that is not a finite 4-D point: nothing
    learned).
    """

    target: Sequence[float]
    control: Sequence[float]
    _: KW_ONLY
    hover_mm: float
    recalled: Recalled | None = None
    recalled_was_close: bool = False
    jacobian: np.ndarray | None = None
    vertical: np.ndarray | None = None
    error: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.hover_mm, int | float) and not isinstance(self.hover_mm, bool)
                and np.isfinite(self.hover_mm) and self.hover_mm > 0):
            raise ValueError(f"a lesson's hover height must be a positive number of mm, got {self.hover_mm!r}")


def _finite4(v: Sequence[float] | None) -> np.ndarray | None:
    """``v`` as a finite 4-vector, else None."""
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return a if a.shape == (N_IMAGE,) and np.all(np.isfinite(a)) else None


@dataclass(frozen=True)
class DescentRecall:
    """What the memory knows of the descent near an index point (see
    :meth:`Memory.recall_descent`): how far below the hover the tool closed (mm, the
    arm's own tool motion) and the image offset ``G - O`` it closed at (px, u1 v1 u2 v2),
    weighted means of the ``count`` nearest successful grasps (by inverse square distance)."""

    depth_mm: float
    offset_px: np.ndarray
    count: int
    #: What a straight drop to that depth did in the images, near here (px, the change of
    #: G - O from the hover to the bottom; :meth:`Memory.learn_drop`), or None.
    drop_px: np.ndarray | None = None


#: The descents a memory keeps (the most recent), how near (px, in the 4-D index space)
#: a kept one must lie to count for a recall (two spacings of the paper's support points:
#: the grasp's image offset changes by a pixel or two over it, which the look at the
#: bottom corrects), and how many of the nearest count.
DESCENTS_KEPT = 4096
DESCENT_NEAR_PX = 80.0
DESCENT_NEIGHBOURS = 5
#: ... and the nearest within this (px): elsewhere the descent is measured (and learned),
#: so the memory's descents spread over the workspace as its grasps do.
DESCENT_TRUST_PX = 30.0
#: Inverse-square distance weights among them, softened by this (px) so that a grasp at
#: the very point does not take all the weight.
DESCENT_SOFTEN_PX = 10.0


class _Descents:
    """The store behind :meth:`Memory.learn_descent` and :meth:`Memory.recall_descent`.

    Each grasp's offset is kept also in the frame of its vertical (per camera: the part
    along ``v`` in mm of ``v``, and the part across it in px): the offset at the grasp
    height is nearly ``grasp_mm * v`` and ``v`` turns over the workspace, so neighbours'
    offsets carried by this grasp's own vertical fit it better than their raw median."""

    def __init__(self) -> None:
        self.targets = np.empty((0, N_IMAGE))
        self.depths = np.empty(0)
        self.offsets = np.empty((0, N_IMAGE))
        self.framed = np.empty((0, N_IMAGE))  # per camera (along, across); NaN without a vertical
        # The straight drops seen (Memory.learn_drop): where, and the change of G - O, framed likewise.
        self.drop_targets = np.empty((0, N_IMAGE))
        self.drops = np.empty((0, N_IMAGE))
        self.drops_framed = np.empty((0, N_IMAGE))

    def add(self, target: np.ndarray, depth_mm: float, offset_px: np.ndarray, vertical: np.ndarray | None) -> None:
        framed = np.full(N_IMAGE, np.nan) if vertical is None else _to_frame(offset_px, vertical)
        self.targets = np.vstack([self.targets, target])[-DESCENTS_KEPT:]
        self.depths = np.append(self.depths, depth_mm)[-DESCENTS_KEPT:]
        self.offsets = np.vstack([self.offsets, offset_px])[-DESCENTS_KEPT:]
        self.framed = np.vstack([self.framed, framed])[-DESCENTS_KEPT:]

    def add_drop(self, target: np.ndarray, drop_px: np.ndarray, vertical: np.ndarray | None) -> None:
        framed = np.full(N_IMAGE, np.nan) if vertical is None else _to_frame(drop_px, vertical)
        self.drop_targets = np.vstack([self.drop_targets, target])[-DESCENTS_KEPT:]
        self.drops = np.vstack([self.drops, drop_px])[-DESCENTS_KEPT:]
        self.drops_framed = np.vstack([self.drops_framed, framed])[-DESCENTS_KEPT:]

    def near(self, target: np.ndarray, min_count: int, vertical: np.ndarray | None) -> DescentRecall | None:
        near = _nearest(self.targets, target, min_count)
        if near is None:
            return None
        close, w = near
        offset = _weighted(w, self.offsets[close], self.framed[close], vertical)
        drop = None
        near_drops = _nearest(self.drop_targets, target, min_count)
        if near_drops is not None:
            drop = _weighted(near_drops[1], self.drops[near_drops[0]], self.drops_framed[near_drops[0]], vertical)
        return DescentRecall(float(w @ self.depths[close]), offset, len(close), drop)


def _nearest(targets: np.ndarray, target: np.ndarray, min_count: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The ``DESCENT_NEIGHBOURS`` of ``targets`` nearest ``target`` within
    ``DESCENT_NEAR_PX`` (at least ``min_count`` of them, the nearest within
    ``DESCENT_TRUST_PX``) and their weights (inverse square distance, softened: the
    nearest count most, as the offset turns over the workspace); None if too few."""
    if len(targets) < max(min_count, 1):
        return None
    dist = np.linalg.norm(targets - target, axis=1)
    close = np.flatnonzero(dist <= DESCENT_NEAR_PX)
    if len(close) < min_count or float(dist.min()) > DESCENT_TRUST_PX:
        return None
    close = close[np.argsort(dist[close])[:max(DESCENT_NEIGHBOURS, min_count)]]
    w = 1.0 / (dist[close] + DESCENT_SOFTEN_PX) ** 2
    return close, w / w.sum()


def _weighted(w: np.ndarray, raw: np.ndarray, framed: np.ndarray, vertical: np.ndarray | None) -> np.ndarray:
    """The weighted mean of image offsets, carried by ``vertical`` when all are framed by theirs."""
    if vertical is not None and np.all(np.isfinite(framed)):
        return _from_frame(w @ framed, vertical)
    return w @ raw


def _to_frame(offset: np.ndarray, vertical: np.ndarray) -> np.ndarray:
    """Per camera, ``offset``'s part along ``vertical`` (in units of it) and across it (px)."""
    out = np.empty(N_IMAGE)
    for c in (0, 2):
        v, o = vertical[c : c + 2], offset[c : c + 2]
        n = float(np.hypot(*v))
        out[c], out[c + 1] = (float(o @ v) / n**2, float(o[0] * v[1] - o[1] * v[0]) / n) if n > 1e-9 else (np.nan, np.nan)
    return out


def _from_frame(framed: np.ndarray, vertical: np.ndarray) -> np.ndarray:
    """The offset whose parts along and across ``vertical`` are ``framed`` (:func:`_to_frame`)."""
    out = np.empty(N_IMAGE)
    for c in (0, 2):
        v = vertical[c : c + 2]
        n = float(np.hypot(*v))
        across = np.array([v[1], -v[0]]) / n if n > 1e-9 else np.zeros(2)
        out[c : c + 2] = framed[c] * v + framed[c + 1] * across
    return out


class Memory(ABC):
    """A strategy's long-term memory. Subclasses name themselves and their source.

    Besides the approach (:meth:`recall`, :meth:`learn`), every memory remembers how its
    grasps ended (:meth:`learn_descent`, :meth:`recall_descent`): the same for every
    strategy, kept with the memory object (not in its file: a resumed campaign learns it
    again within a few grasps, measuring the descent meanwhile)."""

    #: The name ``--strategies`` knows it by.
    name: ClassVar[str] = ""
    #: Where the method comes from (paper section or reference), for docs and reports.
    source: ClassVar[str] = ""
    #: Names it was known by before: still accepted where a strategy is named, and in its files.
    former_names: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def recall(self, target: Sequence[float]) -> Recalled | None:
        """Control words for ``target`` (4-D image point), or None if nothing is known near it."""

    @abstractmethod
    def learn(self, lesson: Lesson) -> int:
        """Take in one grasp's :class:`Lesson`; returns how many stored items changed."""

    def learn_descent(self, target: Sequence[float], depth_mm: float, offset_px: Sequence[float],
                      vertical: Sequence[float] | None = None) -> None:
        """A successful grasp for index point ``target`` closed ``depth_mm`` below the
        hover, the gripper at image offset ``offset_px`` (G - O) from the object; its
        approach's vertical (px per mm up), if known. Values that are not finite are
        ignored."""
        t, off = np.asarray(target, dtype=float), np.asarray(offset_px, dtype=float)
        v = _finite4(vertical)
        if t.shape != (N_IMAGE,) or off.shape != (N_IMAGE,) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(off))
                                                                   and math.isfinite(depth_mm) and depth_mm > 0):
            return
        self._descent_store().add(t, float(depth_mm), off, v)

    def learn_drop(self, target: Sequence[float], drop_px: Sequence[float], vertical: Sequence[float] | None = None) -> None:
        """A straight drop from the hover to a recalled depth, for index point ``target``,
        changed G - O by ``drop_px`` in the images (the lateral step made on the way
        accounted for): the next straight descents near here aim by it. Values that are
        not finite are ignored."""
        t, d = np.asarray(target, dtype=float), np.asarray(drop_px, dtype=float)
        if t.shape != (N_IMAGE,) or d.shape != (N_IMAGE,) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(d))):
            return
        self._descent_store().add_drop(t, d, _finite4(vertical))

    def recall_descent(self, target: Sequence[float], min_count: int = 2, vertical: Sequence[float] | None = None
                       ) -> DescentRecall | None:
        """How the grasps nearest ``target`` ended (the ``DESCENT_NEIGHBOURS`` nearest
        within ``DESCENT_NEAR_PX``; at least ``min_count`` of them, the nearest within
        ``DESCENT_TRUST_PX``), the offset carried by this grasp's ``vertical`` if given;
        or None."""
        t = np.asarray(target, dtype=float)
        if t.shape != (N_IMAGE,) or not np.all(np.isfinite(t)):
            return None
        return self._descent_store().near(t, min_count, _finite4(vertical))

    def _descent_store(self) -> _Descents:
        store = self.__dict__.get("_descents")
        if store is None:
            store = self.__dict__["_descents"] = _Descents()
        return store

    def stats(self) -> dict[str, Any]:
        """Figures for reports (plain JSON values), the only way to them: at least ``items``
        (stored points or nodes) and ``memory_bytes`` (what the memory holds). A memory on
        the paper's grid of support points whose fill is reported as the base's adds
        ``filled`` (support points holding data) and ``updates_total`` (eq. 6 updates)."""
        return {"items": 0, "memory_bytes": 0}

    def forget(self) -> None:
        """Discard everything (a complete restart with an empty memory); the base discards
        the descents (:meth:`learn_descent`), so a memory's own ``forget`` calls it too."""
        self.__dict__["_descents"] = _Descents()

    def save(self, path: str | Path | None = None) -> None:
        """Write the memory to ``path``, or to the file it was opened from (no-op without one)."""

    def close(self) -> None:
        """Release the file (and its writer's lock), if any."""

    def __enter__(self) -> Memory:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_memory(memory: Memory, *, hover_mm: float, image_size: tuple[int, int] = (512, 512), seed: int = 0) -> None:
    """Check that ``memory`` honours the :class:`Memory` contract; ``AssertionError`` naming
    the breach. The memory must be empty; it is taught a smooth synthetic mapping (lessons
    of the grasp cycle's ``hover_mm``) and must recall it near where it was taught (its own
    accuracy is the strategies' business)."""
    if not memory.name or not memory.source:
        raise AssertionError(f"{type(memory).__name__} must name itself and its source")
    rng = np.random.default_rng(seed)
    w, h = image_size
    centre = np.array([w / 2, h / 2, w / 2, h / 2])
    if memory.recall(centre) is not None:
        raise AssertionError("an empty memory recalled something")

    def truth(p: np.ndarray) -> np.ndarray:
        x = (p - centre) / 100.0
        return np.array([10 * x[0] - 3 * x[2], 40 + 5 * x[1] + x[3], -90 + 4 * x[3] - x[1]])

    jac_true = np.linalg.pinv(np.array([[10, 0, -3, 0], [0, 5, 0, 1], [0, -1, 0, 4]], dtype=float) / 100.0)  # d(point)/d(control)
    for i in range(60):
        p = centre + rng.uniform(-80, 80, 4)
        got = memory.recall(p)
        if got is not None and not isinstance(got, Recalled):
            raise AssertionError(f"recall gave {type(got).__name__}, not a Recalled")
        if got is not None and (np.shape(got.control) != (N_CONTROL,) or not np.all(np.isfinite(got.control))):
            raise AssertionError(f"recall gave control words {got.control!r}")
        changed = memory.learn(Lesson(p, truth(p), hover_mm=hover_mm, recalled=got, recalled_was_close=False, jacobian=jac_true,
                                      vertical=np.array([0.0, -1.0, 0.0, -1.0]), error=np.zeros(4) if i % 2 else None))
        if not isinstance(changed, int | np.integer) or changed < 0:
            raise AssertionError(f"learn returned {changed!r}, not a count")
    p = centre + rng.uniform(-40, 40, 4)
    got = memory.recall(p)
    if got is None:
        raise AssertionError("after 60 lessons around the centre, nothing is recalled there")
    if np.max(np.abs(got.control - truth(p))) > 15.0:
        raise AssertionError(f"recall {got.control} is far from the taught {truth(p)} (> 15 deg)")
    for attr in ("jacobian", "vertical"):
        v = getattr(got, attr)
        if v is not None and not np.all(np.isfinite(v)):
            raise AssertionError(f"recalled {attr} is not finite")
    st = memory.stats()
    if not {"items", "memory_bytes"} <= set(st) or st["items"] <= 0 or st["memory_bytes"] <= 0:
        raise AssertionError(f"stats() must report items and memory_bytes after learning, got {st}")
    if memory.recall(np.array([np.nan, 0, 0, 0])) is not None:
        raise AssertionError("a non-finite target must recall nothing")
    for i in range(3):
        memory.learn_descent(p + i, 40.0, np.array([0.0, -30.0, 0.0, -30.0]))
    if memory.recall_descent(p) is None:
        raise AssertionError("three descents taught at the point are not recalled there")
    memory.forget()
    if memory.recall(p) is not None:
        raise AssertionError("forget() left something recallable")
    if memory.recall_descent(p) is not None:
        raise AssertionError("forget() left a descent recallable (a memory's forget must call the base's)")


__all__ = ["DESCENTS_KEPT", "DESCENT_NEAR_PX", "DESCENT_NEIGHBOURS", "DESCENT_SOFTEN_PX", "DESCENT_TRUST_PX", "DescentRecall", "LEGACY_MEMORY_SUFFIX", "MEMORY_SUFFIX", "Lesson", "Memory", "N_CONTROL", "N_IMAGE", "Recall", "Recalled", "check_memory"]
