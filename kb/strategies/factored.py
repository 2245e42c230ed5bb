"""``factored``: two 2-D knowledge bases and one 1-D base instead of one 4-D base.

Source: the paper, section 6, future work 4 ("using a 4-D knowledge base ... is
probably not optimal. It leads to a relatively large number of supporting points, and
some of the points on the regular supporting point grid do not correspond to any
point in the 3-D object space. We are currently studying methods of using a
combination of two 2-D and one 1-D knowledge base, or a single 3-D one").

**The reasoning.** Two cameras see a 3-D point, so the 4-D index points of all objects
lie on a 3-D set; objects standing on the table lie on a 2-D one. A regular 4-D grid
spends almost all its support points where no object can appear (on the twin, 271 of
6,561 held data after 300 grasps), and a cell's 16 corners lie mostly off the set,
their vectors extrapolations. One camera's image point alone already names the table
point an object stands on: a 2-D base over each camera's image is indexed only where
objects appear. What one camera cannot tell, the height above the table, is one more
dimension, given by the other camera (the disparity): a 1-D base.

**What it stores.**
* Base 1 over camera 1's ``(u1, v1)`` and base 2 over camera 2's ``(u2, v2)``: support
  points on a 2-D grid (``grid_constant``, default 48 px: 11x11 = 121 points at most
  per 512x512 image; 32 px was no better late and twice as slow to learn), each a local
  linear model of the control words and the goal's vertical with two covariances,
  Kalman-updated (:mod:`._support`, 248 bytes a point: at most 30 KB a base).
* The correspondence: where camera 2 sees a point of the table that camera 1 sees at
  ``(u1, v1)``, a quadratic fit of ``u2`` (6 coefficients and their 6x6 information,
  recursive least squares). Its residual ``s = u2 - u2_table(u1, v1)`` (px) is the
  1-D index: zero for an object of the height the bases were taught, growing with the
  height difference.
* The 1-D base over ``s`` (support points every 8 px over +-96 px, a local linear
  correction ``dy(s)`` each): what a different height changes.
* Per 2-D base, a running mean of its squared innovation (px^2 at the target).

**Recall.** Both 2-D bases predict; the two predictions are fused with weights
inversely proportional to each base's recent squared error (and its uncertainty
there), then the 1-D correction at ``s`` is added (only within the range of ``s`` it
has seen). A camera that turned or moved leaves the other camera's base right: after
one grasp its base's error is large and the other base carries the recall, while it
relearns.

**Learning.** Each 2-D base learns the lesson less the 1-D correction, the 1-D base
the lesson less the fused 2-D prediction, the correspondence the lesson's ``u2``
(lessons with ``|s|`` under ``table_px`` only).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..memory import N_CONTROL, Recall, Recalled
from ._common import N_OUT, FileMemory, RateLimit, Reading, as_point, check_arrays, slope_prior
from ._support import SupportGrid

#: The 1-D base's range (px of disparity residual) and grid constant.
S_RANGE_PX = 96.0
S_GRID_PX = 8.0


def _quad(u: float, v: float) -> np.ndarray:
    x, y = (u - 256.0) / 256.0, (v - 256.0) / 256.0
    return np.array([1.0, x, y, x * x, x * y, y * y])


class FactoredMemory(FileMemory):
    """Two 2-D bases (one per camera) and a 1-D base over the disparity residual."""

    name = "factored"
    source = "the paper, section 6, future work 4 (two 2-D and one 1-D knowledge base instead of one 4-D)"

    def __init__(self, image_size: tuple[int, int] = (512, 512), *, grid_constant: float = 48.0,
                 q: tuple[float, float] = (0.02, 0.002), error_memory: float = 0.3, table_px: float = 6.0,
                 nearest: int = 4, prior_scale: float = 1.5, **lesson_options: float) -> None:
        """``prior_scale``: a new support point's slope starts at this times the Jacobian's
        pseudo-inverse in its camera's two coordinates (the other camera's image moves too
        when an object on the table does, which one camera's columns leave out)."""
        super().__init__(**lesson_options)
        w, h = image_size
        self.image_size = (int(w), int(h))
        self.bases = [SupportGrid(2, grid_constant, (w, h), slope_var=(100.0, 0.2)) for _ in range(2)]
        self.heights = SupportGrid(1, S_GRID_PX, (2 * S_RANGE_PX,), value_var=1.0, slope_var=(1.0, 0.05))
        self.q, self.error_memory, self.table_px = tuple(q), float(error_memory), float(table_px)
        self.nearest, self.prior_scale = int(nearest), float(prior_scale)
        self.limit = RateLimit()
        self.forget()

    def forget(self) -> None:
        super().forget()  # the descents every memory keeps (kb.memory)
        for b in (*self.bases, self.heights):
            b.clear()
        self.corr_info = np.eye(6) * 1e-3  # the correspondence's information matrix and vector
        self.corr_vec = np.zeros(6)
        self.s_seen = np.zeros(2)  # the range of s the 1-D base has been taught
        self.err2 = np.ones(2)  # per 2-D base: running mean squared innovation (px^2)
        self.lessons = 0
        self.limit.clear()

    # -- file ------------------------------------------------------------------------------
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta = {"lessons": self.lessons, "grid_constant": self.bases[0].g, "image_size": list(self.image_size)}
        arrays = {**self.bases[0].arrays("b1_"), **self.bases[1].arrays("b2_"), **self.heights.arrays("h_"),
                  "corr_info": self.corr_info, "corr_vec": self.corr_vec, "s_seen": self.s_seen, "err2": self.err2,
                  **self.limit.arrays()}
        return meta, arrays

    def _restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        if float(meta["grid_constant"]) != self.bases[0].g or list(meta["image_size"]) != list(self.image_size):
            raise ValueError(f"grid {meta['grid_constant']} px over {meta['image_size']}, not {self.bases[0].g} px over {list(self.image_size)}")
        for b, prefix in ((self.bases[0], "b1_"), (self.bases[1], "b2_"), (self.heights, "h_")):
            b.restore(arrays, prefix)
        check_arrays(arrays, {"corr_info": (6, 6), "corr_vec": (6,), "s_seen": (2,), "err2": (2,)})
        self.corr_info, self.corr_vec, self.s_seen, self.err2 = (arrays[k].astype(float) for k in ("corr_info", "corr_vec", "s_seen", "err2"))
        self.lessons = int(meta["lessons"])
        self.limit.restore(arrays)

    def stats(self) -> dict[str, Any]:
        return {"items": sum(len(b) for b in (*self.bases, self.heights)), "memory_bytes": self.memory_bytes(),
                "base1_points": len(self.bases[0]), "base2_points": len(self.bases[1]), "height_points": len(self.heights),
                "lessons": self.lessons, "base_error_px": np.sqrt(self.err2).round(2).tolist()}

    # -- the parts ---------------------------------------------------------------------------
    def _base(self, k: int, uv: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray | None] | None:
        """Base ``k``'s (y, variance factor, lessons' weight in the cell, Jacobian) at ``uv``."""
        got = self.bases[k].estimate(uv, self.nearest)
        return None if got is None else (got[0], got[2], got[3], got[4])

    def _s(self, p: np.ndarray) -> float:
        """The disparity residual: u2 less where camera 2 sees the table point camera 1 sees."""
        coef = np.linalg.solve(self.corr_info, self.corr_vec)
        return float(p[2] - _quad(p[0], p[1]) @ coef)

    def _height(self, s: float) -> np.ndarray:
        """The 1-D base's correction at ``s`` (zero outside the range it was taught)."""
        g = self.heights
        if len(g) == 0 or not (self.s_seen[0] - S_GRID_PX <= s <= self.s_seen[1] + S_GRID_PX):
            return np.zeros(N_OUT)
        x = np.array([np.clip(s + S_RANGE_PX, 0.0, 2 * S_RANGE_PX)])
        flat, pos, w = g.corners(x)  # type: ignore[misc]
        rows = g.rows(flat)
        keep = (rows >= 0) & (w > 0)
        if not keep.any():
            return np.zeros(N_OUT)
        ys, _ = g.predict(rows[keep], g.phi(x, pos[keep]))
        return (w[keep] @ ys) / w[keep].sum()

    def _fused(self, p: np.ndarray) -> tuple[np.ndarray, list, np.ndarray | None] | None:
        parts = [self._base(k, p[2 * k: 2 * k + 2]) for k in (0, 1)]
        have = [k for k in (0, 1) if parts[k] is not None]
        if not have:
            return None
        inv = np.array([1.0 / (self.err2[k] * (1.0 + parts[k][1])) for k in have])  # type: ignore[index]
        inv /= inv.sum()
        y = sum(wk * parts[k][0] for wk, k in zip(inv, have))  # type: ignore[index]
        jacs = [(wk, parts[k][3]) for wk, k in zip(inv, have) if parts[k][3] is not None]  # type: ignore[index]
        jac = sum(wk * j for wk, j in jacs) / sum(wk for wk, _ in jacs) if jacs else None
        return y, parts, jac

    # -- recall ----------------------------------------------------------------------------
    def recall(self, target: Sequence[float]) -> Recalled | None:
        p = as_point(target)
        if p is None:
            return None
        got = self._fused(p)
        if got is None:
            return None
        y, parts, jac = got
        s = self._s(p)
        y = y + self._height(s)
        control = self.limit.clip(p, y[:N_CONTROL])
        return Recall(control, jac, y[N_CONTROL:], s=s, parts=[None if q is None else q[0] for q in parts], version=self.lessons)

    # -- learning ----------------------------------------------------------------------------
    def _learn(self, lesson: Reading) -> int:
        p, y = lesson.target, lesson.y
        weight = lesson.weight(self.close_trust)
        got = self._fused(p)
        s = self._s(p)
        dy = self._height(s)
        if got is not None and lesson.jacobian is not None:
            self._track_errors(lesson, got[1])
        vw = 1.0 if lesson.vertical is not None else 0.0
        prior = slope_prior(lesson.jacobian)
        changed = 0
        for k in (0, 1):  # the pseudo-inverse of the Jacobian in this camera's two coordinates as the prior slope
            changed += self.bases[k].teach(p[2 * k: 2 * k + 2], y - dy, weight, self.lessons, self.prior_scale * prior[:, 2 * k: 2 * k + 2],
                                           self.q, vw, lesson.jacobian)
        if got is not None and self.lessons >= 10 and abs(s) < S_RANGE_PX:  # the 1-D base, once the 2-D bases know the table
            changed += self.heights.teach(np.array([s + S_RANGE_PX]), y - got[0], weight, self.lessons,
                                          np.zeros((N_OUT, 1)), self.q, vw)
            self.s_seen = np.array([min(self.s_seen[0], s), max(self.s_seen[1], s)])
        if self.lessons < 10 or abs(s) < self.table_px:
            f = _quad(p[0], p[1])
            self.corr_info += np.outer(f, f)
            self.corr_vec += f * p[2]
        self.limit.learn(p, lesson.control)
        self.lessons += 1
        return changed

    def _track_errors(self, lesson: Reading, parts: list) -> None:
        """Each 2-D base's innovation at the target (px, through the Jacobian) into its running mean."""
        a = self.error_memory
        for k in (0, 1):
            if parts[k] is not None:
                e = lesson.jacobian @ (lesson.control - parts[k][0][:N_CONTROL])  # type: ignore[operator]
                self.err2[k] = (1 - a) * self.err2[k] + a * max(float(e @ e) / 2.0, 0.25)
