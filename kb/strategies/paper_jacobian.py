"""``paper-jacobian``: the paper's grid of support points, each carrying the derivatives
of its control words, so that the recall goes to the target directly.

Source: the paper, section 3.1 ("if the derivatives of the transformation from image
coordinates to control words are recorded in the knowledge base, e.g., in the form of
a Jacobian, and if the remaining distance to the target is not too long, the target
may be directly approached") and section 6, future work 1 ("using only one support
point and the local Jacobian to compute the correct motor control commands may be a
better approach"); the derivatives are kept up to date by Broyden's secant update
(Broyden 1965).

**What it stores.** The paper's grid (eq. 1: 9^4 = 6,561 support points for 64 px
over 512x512 images; ``grid_constant`` and the update rule come from the campaign as
for ``paper``). A support point that holds data has: its anchor, the image point its
vector belongs to (4); the vector ``y = (c, v)``, control words and the goal's
vertical (7, see :mod:`._common`); the derivatives ``dy/dP`` (7x4), started from the
pseudo-inverse of the servo's Jacobian and then corrected by every lesson that lands
near it (Broyden: the secant from its anchor to the lesson); the servo's Jacobian
(4x3) for the recall; an update count. 54 numbers, 432 bytes a point; the file
holds only the points with data (about 2,600 after 200 grasps on the twin: 1.1 MB),
the arrays in memory are the grid's (2.8 MB).

**Learning** (the paper's 4.2 and 4.3 with its eq. 4 weights ``w``): a corner without
data takes the lesson (4.3); a corner with data first corrects its derivatives by
``w`` times Broyden's step, then moves its vector and its anchor toward the lesson by
eq. (6), ``y += w (y_lesson - y)``, when the recalled motion alone was not close
enough (or always, with ``update_rule="always"``).

**Recall.** The corners of the target's cell that hold data, each vector carried from
its anchor to the target by its derivatives, ``y_s + B_s (P - a_s)``; weighed by eq.
(4), by the corner's updates (up to ``trust_updates``) and by how near its anchor is
to the target (``1 / (1 + (|P - a_s| / near_px)^2)``), so that the support point
nearest the target and best taught dominates: future work 1's "one support point and
the local Jacobian", blended smoothly with its neighbours.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..knowledge_base import PAPER_GRID_CONSTANT_PX, UPDATE_RULES, Grid, KnowledgeBase
from ..memory import N_CONTROL, N_IMAGE, Recall, Recalled
from ._common import N_OUT, FileMemory, RateLimit, Reading, as_point, blend, check_arrays, slope_prior

_ROW_FIELDS: dict[str, tuple[int, ...]] = {"anchor": (N_IMAGE,), "y": (N_OUT,), "slope": (N_OUT, N_IMAGE),
                                           "jacobian": (N_IMAGE, N_CONTROL), "has_vertical": (), "updates": ()}


class PaperJacobianMemory(FileMemory):
    """The paper's grid with derivatives per support point (section 3.1, future work 1)."""

    name = "paper-jacobian"
    source = ("the paper, section 3.1 and section 6 (future work 1): one support point and its recorded "
              "derivatives; Broyden's update (Broyden 1965) keeps them")

    def __init__(self, image_size: tuple[int, int] | KnowledgeBase = (512, 512), *,
                 grid_constant: float = PAPER_GRID_CONSTANT_PX, update_rule: str = "paper", near_px: float = 24.0,
                 trust_updates: int = 4, min_secant_px: float = 8.0, **lesson_options: float) -> None:
        """``image_size``, or a paper knowledge base to start from (its grid, support points,
        anchors, Jacobians and verticals; the derivatives start from the Jacobians)."""
        super().__init__(**lesson_options)
        if update_rule not in UPDATE_RULES:
            raise ValueError(f"update rule {update_rule!r} is not one of {UPDATE_RULES}")
        base = image_size if isinstance(image_size, KnowledgeBase) else None
        self.grid = base.grid if base is not None else Grid(grid_constant, tuple(image_size))  # type: ignore[arg-type]
        self.update_rule = update_rule
        self.near_px, self.trust_updates, self.min_secant_px = float(near_px), int(trust_updates), float(min_secant_px)
        self.limit = RateLimit()
        self.forget()
        if base is not None:
            self._take_base(base)

    def _take_base(self, kb: KnowledgeBase) -> None:
        r, n = self.rows, kb.valid
        r["anchor"][n], r["y"][n, :N_CONTROL], r["updates"][n] = kb.anchor[n], kb.control[n], kb.updates[n]
        v = n & kb.has_vertical
        r["y"][v, N_CONTROL:], r["has_vertical"][v] = kb.vertical[v], True
        for k in np.flatnonzero(n & kb.has_jacobian):
            r["jacobian"][k], r["slope"][k] = kb.jacobian[k], slope_prior(kb.jacobian[k])
        self.valid[:] = n

    def forget(self) -> None:
        super().forget()  # the descents every memory keeps (kb.memory)
        n = self.grid.size
        self.rows = {k: np.zeros((n, *s), dtype=np.int64 if k == "updates" else bool if k == "has_vertical" else float)
                     for k, s in _ROW_FIELDS.items()}
        self.valid = np.zeros(n, dtype=bool)
        self.lessons = 0
        self.limit.clear()

    # -- file ------------------------------------------------------------------------------
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        idx = np.flatnonzero(self.valid)
        meta = {"lessons": self.lessons, "grid_constant": self.grid.grid_constant, "image_size": list(self.grid.image_size)}
        return meta, {"index": idx, **{k: v[idx] for k, v in self.rows.items()}, **self.limit.arrays()}

    def _restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        if float(meta["grid_constant"]) != self.grid.grid_constant or list(meta["image_size"]) != list(self.grid.image_size):
            raise ValueError(f"grid {meta['grid_constant']} px over {meta['image_size']}, not {self.grid}")
        check_arrays(arrays, {"index": (None,), **{k: (None, *s) for k, s in _ROW_FIELDS.items()}})
        idx = arrays["index"]
        if np.any(idx < 0) or np.any(idx >= self.grid.size) or len(np.unique(idx)) != len(idx):
            raise ValueError(f"support point indices off the grid of {self.grid.size} or repeated")
        self.forget()
        for k in _ROW_FIELDS:
            self.rows[k][idx] = arrays[k]
        self.valid[idx] = True
        self.lessons = int(meta["lessons"])
        self.limit.restore(arrays)

    def stats(self) -> dict[str, Any]:
        idx = np.flatnonzero(self.valid)
        nbytes = sum(v[idx].nbytes for v in self.rows.values())
        return {"items": int(idx.size), "memory_bytes": int(nbytes), "support_points": self.grid.size, "lessons": self.lessons,
                "updates_total": int(self.rows["updates"].sum())}

    # -- recall ----------------------------------------------------------------------------
    def recall(self, target: Sequence[float]) -> Recalled | None:
        p = as_point(target)
        got = None if p is None else self.grid.corners(p)
        if got is None:
            return None
        idx, w = got
        use = self.valid[idx] & (w > 0)
        if not use.any():
            return None
        idx, w = idx[use], w[use]
        r = self.rows
        carried = r["y"][idx] + np.einsum("kij,kj->ki", r["slope"][idx], p - r["anchor"][idx])
        dist = np.linalg.norm(p - r["anchor"][idx], axis=1)
        omega = w * np.minimum(r["updates"][idx] + 1, self.trust_updates) / (1.0 + (dist / self.near_px) ** 2)
        y = blend(carried, omega)
        wv = omega * r["has_vertical"][idx]
        vertical = blend(carried[:, N_CONTROL:], wv)
        control = self.limit.clip(p, y[:N_CONTROL])
        return Recall(control, blend(r["jacobian"][idx], omega), vertical, corners=idx.tolist())

    # -- learning ----------------------------------------------------------------------------
    def _learn(self, lesson: Reading) -> int:
        got = self.grid.corners(lesson.target)
        if got is None:
            return 0
        self.lessons += 1
        self.limit.learn(lesson.target, lesson.control)
        idx, w = got
        r = self.rows
        y = lesson.y
        fresh = ~self.valid[idx]
        relearn = (self.update_rule == "always" or not lesson.close) & ~fresh & (w > 0)
        for k in np.flatnonzero(fresh):  # 4.3: corners without data take the lesson
            n = idx[k]
            r["anchor"][n], r["y"][n], r["slope"][n] = lesson.target, y, slope_prior(lesson.jacobian)
            r["has_vertical"][n] = lesson.vertical is not None
            if lesson.jacobian is not None:
                r["jacobian"][n] = lesson.jacobian
        for k in np.flatnonzero(relearn):
            self._relearn(int(idx[k]), float(w[k]) * lesson.trust, lesson.target, y, lesson.jacobian, lesson.vertical is not None)
        self.valid[idx] = True
        r["updates"][idx[relearn]] += 1
        return int(fresh.sum() + relearn.sum())

    def _relearn(self, n: int, w: float, p: np.ndarray, y: np.ndarray, jac: np.ndarray | None, has_v: bool) -> None:
        """Broyden's secant step for the derivatives, then eq. (6) for the vector and its anchor."""
        r = self.rows
        cols = slice(None) if has_v else slice(0, N_CONTROL)
        step = p - r["anchor"][n]
        if float(step @ step) >= self.min_secant_px**2:
            miss = (y - r["y"][n] - r["slope"][n] @ step)[cols]
            r["slope"][n][cols] += w * np.outer(miss, step) / float(step @ step)
        r["y"][n][cols] += w * (y[cols] - r["y"][n][cols])
        if has_v and not r["has_vertical"][n]:
            r["y"][n][N_CONTROL:], r["has_vertical"][n] = y[N_CONTROL:], True
        r["anchor"][n] += w * step
        if jac is not None:
            r["jacobian"][n] += w * (jac - r["jacobian"][n])
