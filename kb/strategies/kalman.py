"""``kalman``: the paper's support points, each with a covariance, relearned by a Kalman
filter instead of eq. (6), and an innovation test that tells a slow drift from a
sudden change.

Source: the paper, section 6, future work 2 ("to accommodate both slow, gradual
changes and also sudden, large changes. In the first case an approach based on the
Kalman filter may be best, while in the second case a complete restart with an empty
knowledge base may be better. However, it is not clear yet how the robot can
determine the nature of changes"); the filter is the textbook one (Kalman 1960; Bar-
Shalom, Li and Kirubarajan, "Estimation with Applications to Tracking and Navigation",
2001, for the normalised innovation squared and its chi-square test).

**What it stores.** Support points on a regular 4-D grid (``grid_constant``, default
32 px: finer than the paper's 64, since each point now holds a slope), made only where
lessons fall: each a local linear model of the control words and the goal's vertical
with two covariances (:mod:`._support`, 496 bytes a point; about 16 points a grasp in
a new region, some 2,000-3,000 points and 1-1.5 MB after 200 grasps on the twin),
plus the global change of :mod:`._shift` (15 numbers and their covariance) and the log
of declared changes.

**Recall.** The corners of the target's cell that hold data, each carried to the
target by its slope, weighed by the paper's eq. (4) and by their precision there;
where the cell holds nothing yet, the nearest support points. The index point is
first carried into the memory's own coordinates by the global change, and the
control words and the vertical back into today's.

**Relearning.** A lesson updates its cell's 16 corners (new ones start from the lesson
carried by the Jacobian), each with eq. (4)'s weight as the measurement's precision,
after the process noise ``q`` for every lesson since the corner was last updated (a
slow drift is followed by the filter). Slow drift or sudden change: see
:mod:`._shift`. On a declared change every point's covariance is multiplied by
``inflate`` and the global offset is opened (``on_change="shift"``, default), or the
base is emptied (``"reset"``, the paper's complete restart).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..memory import N_CONTROL, N_IMAGE, Recall, Recalled
from ._common import FileMemory, RateLimit, Reading, as_point, slope_prior
from ._shift import Relearning
from ._support import SupportGrid


class KalmanMemory(FileMemory):
    """Support points with covariances, Kalman-updated; an innovation test for changes."""

    name = "kalman"
    source = ("the paper, section 6, future work 2 (Kalman filter for slow changes, a restart for sudden ones); "
              "normalised innovation squared after Bar-Shalom, Li and Kirubarajan 2001")

    def __init__(self, image_size: tuple[int, int] = (512, 512), *, grid_constant: float = 32.0,
                 q: tuple[float, float] = (0.05, 0.005), inflate: float = 30.0, nearest: int = 4,
                 relearning: dict[str, Any] | None = None, on_change: str = "shift", **lesson_options: float) -> None:
        """``relearning``: options of :class:`._shift.Relearning` (``sigma_px``, ``bound``,
        ``run``, ``jump``, ...); ``on_change``: ``"shift"`` or ``"reset"``."""
        super().__init__(**lesson_options)
        w, h = image_size
        self.image_size = (int(w), int(h))
        self.grid = SupportGrid(N_IMAGE, grid_constant, (w, h, w, h), slope_var=(100.0, 0.2))
        self.q, self.inflate, self.nearest = tuple(q), float(inflate), int(nearest)
        self.relearning = Relearning(on_change=on_change, **(relearning or {}))
        self.limit = RateLimit()
        self.lessons = 0

    def forget(self) -> None:
        super().forget()  # the descents every memory keeps (kb.memory)
        self.grid.clear()
        self.relearning.clear()
        self.limit.clear()
        self.lessons = 0

    # -- file ------------------------------------------------------------------------------
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta = {"lessons": self.lessons, "grid_constant": self.grid.g, "image_size": list(self.image_size),
                "detector": self.relearning.state()}
        return meta, {**self.grid.arrays(""), **self.relearning.shift.arrays(), **self.limit.arrays()}

    def _restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        if float(meta["grid_constant"]) != self.grid.g or list(meta["image_size"]) != list(self.image_size):
            raise ValueError(f"grid {meta['grid_constant']} px over {meta['image_size']}, not {self.grid.g} px over {list(self.image_size)}")
        self.grid.restore(arrays, "")
        self.relearning.restore(meta["detector"], arrays)
        self.lessons = int(meta["lessons"])
        self.limit.restore(arrays)

    def stats(self) -> dict[str, Any]:
        return {"items": len(self.grid), "memory_bytes": self.memory_bytes(), "lessons": self.lessons,
                **self.relearning.report()}

    # -- recall ----------------------------------------------------------------------------
    def recall(self, target: Sequence[float]) -> Recalled | None:
        p = as_point(target)
        if p is None:
            return None
        q = self.relearning.point(p)
        got = self.grid.estimate(q, self.nearest)
        if got is None:
            return None
        y, slope, var, support, jac = got
        control, vertical = self.relearning.outward(self.limit.clip(q, y[:N_CONTROL]), y[N_CONTROL:])
        return Recall(control, jac, vertical, slope=slope, var=var, support=support, version=self.lessons)

    # -- learning ------------------------------------------------------------------------------
    def _learn(self, lesson: Reading) -> int:
        if self.relearning.take(lesson, self.lessons) == "jump":
            if self.relearning.on_change == "reset":
                self.grid.clear()
            else:
                self.grid.inflate(None, self.inflate)
        q, y = self.relearning.inward(lesson.target, lesson.y)
        self.limit.learn(q, y[:N_CONTROL])
        self.lessons += 1
        return self.grid.teach(q, y, lesson.weight(self.close_trust), self.lessons, slope_prior(lesson.jacobian), self.q,
                               1.0 if lesson.vertical is not None else 0.0, lesson.jacobian)
