"""``adaptive``: support points where the data are, not on a fixed grid.

Source: the paper, section 6, future work 3 ("it may be better to let the robot
determine the number of supporting points and their locations automatically"); the
recall is locally weighted regression (Cleveland 1979; Atkeson, Moore and Schaal,
"Locally weighted learning for control", AI Review 11, 1997) with the recorded
Jacobians as the prior of the local slope.

**What it stores.** One support point per grasp, where the grasp was: its index point
``P0`` (4), the control words and the goal's vertical ``y = (c, v)`` (7, see
:mod:`._common`), the servo's Jacobian there (4x3), a trust (1, or less for a lesson
whose goal's vertical is not known, or whose neighbours' prediction it contradicted),
a count of the lessons merged into it and the lesson it was made by: 27 numbers, 216
bytes a point. A lesson within ``merge_px`` of a point is merged into it (a running
mean over at most ``max_count`` lessons, so the point follows slow changes); when the
points exceed ``max_samples`` (default 400, 86 KB) the two closest are merged into
one (count-weighted): the memory is bounded, and dense where the grasps are.

**Recall.** Locally weighted linear regression of ``y`` on ``P`` around the target:
Gaussian weights of the 4-D distance with a bandwidth of the distance to the
``neighbours``-th nearest point (at least ``min_bandwidth_px``), times the trust; the
slope of the control words is pulled (``ridge``) toward the pseudo-inverse of the
neighbourhood's mean Jacobian, which is all that is known across the 2-D set of index
points that objects on the table produce; the control words and the vertical come from
the same fit, so that the goal fits the motion. The recalled Jacobian is the weighted
mean of the neighbours'.

Below the local fit lies a quadratic over the points' two principal directions (the
table's set of index points), fitted to all of them: what the local fit then takes is
the rest, so that a few lessons far apart already give the curved trend.

**Relearning.** A lesson that contradicts the recall by more than ``stale_px`` at the
target lowers the trust of the points the recall leaned on (by up to ``stale_drop``,
by their weight in it): a region relearns where lessons come. A sudden change of the
whole mapping (a camera turned or moved, a joint slipped), told by the innovation test
of :mod:`._shift` (``ChangeDetector``), opens a :class:`._shift.Remap`: every lesson
after it is looked up among the points as they were, and the displacement of each
camera's image it shows is fitted by an affine map per camera; the old points are
carried by the map into today's images for every recall (their vertical by its linear
part, their control words by the offset left over), so that the whole table is right
again after a grasp or two, and are moved for good after ``Remap.max_samples`` lessons.
A drift the test notices opens a remap too (its fit weighs recent lessons more).
``on_change="reset"`` empties the memory instead (the paper's complete restart).

The remap adds its lessons (11 numbers each, at most 20) and the change log to the file.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..memory import N_CONTROL, N_IMAGE, Recall, Recalled
from ._common import N_OUT, FileMemory, RateLimit, Reading, as_point, blend, check_arrays, local_fit
from ._shift import CHI2_3_999, ON_CHANGE, ChangeDetector, Remap, lesson_cov

#: (name, shape per point) of the arrays a point holds.
_FIELDS: dict[str, tuple[int, ...]] = {"points": (N_IMAGE,), "outputs": (N_OUT,), "jacobian": (N_IMAGE, N_CONTROL),
                                       "has_jacobian": (), "has_vertical": (), "old": (), "trust": (), "count": (),
                                       "born": ()}
_FLOATS = ("points", "outputs", "jacobian", "trust")


class AdaptiveMemory(FileMemory):
    """Support points at the grasps, recalled by locally weighted regression."""

    name = "adaptive"
    source = ("the paper, section 6, future work 3 (support points placed by the data); locally weighted "
              "regression after Atkeson, Moore and Schaal 1997")

    def __init__(self, image_size: tuple[int, int] = (512, 512), *, max_samples: int = 400, merge_px: float = 2.0,
                 max_count: int = 4, neighbours: int = 1, min_bandwidth_px: float = 20.0, max_bandwidth_px: float = 256.0,
                 ridge: float = 0.005, ridge_v: float = 2.0, stale_px: float = 5.0, stale_drop: float = 0.7,
                 broad_factor: float = 4.0, far_px: float = 80.0, quadratic: bool = True, quad_ridge: float = 10.0,
                 on_change: str = "remap", sigma_px: float = 1.25, min_support: float = 1.5, bound: float = CHI2_3_999,
                 run: int = 2, jump: float = 100.0, min_lessons: int = 40, settle_lessons: int = 5, tangent_px: float = 60.0,
                 off_px: float = 8.0,
                 **lesson_options: float) -> None:
        """``on_change``: ``"remap"`` or ``"reset"``; ``sigma_px``, ``min_support``, ``bound``,
        ``run``, ``jump``: the innovation test's (:class:`._shift.ChangeDetector`), not made
        before ``min_lessons`` lessons nor in a remap's first ``settle_lessons``."""
        super().__init__(**lesson_options)
        if max_samples < 2 or max_count < 1 or neighbours < 1:
            raise ValueError("max_samples must be at least 2, max_count and neighbours at least 1")
        if on_change not in ("remap", ON_CHANGE[1]):
            raise ValueError(f"on_change {on_change!r} is not 'remap' or 'reset'")
        self.max_samples, self.merge_px, self.max_count = int(max_samples), float(merge_px), int(max_count)
        self.neighbours, self.min_bw, self.max_bw = int(neighbours), float(min_bandwidth_px), float(max_bandwidth_px)
        self.ridge, self.ridge_v = float(ridge), float(ridge_v)
        self.stale_px, self.stale_drop = float(stale_px), float(stale_drop)
        self.broad_factor, self.far_px = float(broad_factor), float(far_px)
        self.quadratic, self.quad_ridge = bool(quadratic), float(quad_ridge)
        self.on_change, self.sigma_px, self.min_support = on_change, float(sigma_px), float(min_support)
        self.min_lessons, self.settle_lessons, self.tangent_px = int(min_lessons), int(settle_lessons), float(tangent_px)
        self.off_px = float(off_px)
        self._detector = (float(bound), int(run), float(jump))
        self.remap = Remap()
        self.forget()

    # -- state -------------------------------------------------------------------------
    def forget(self) -> None:
        super().forget()  # the descents every memory keeps (kb.memory)
        self._clear_points()
        self.detector = ChangeDetector(*self._detector)
        self.lessons = 0

    def _clear_points(self) -> None:
        self.a = {k: np.zeros((0, *s), dtype=float if k in _FLOATS else bool if k in ("has_jacobian", "has_vertical", "old")
                              else np.int64) for k, s in _FIELDS.items()}
        self.merges = 0
        self.limit = RateLimit()
        self.remap.stop()

    def __len__(self) -> int:
        return len(self.a["points"])

    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta = {"lessons": self.lessons, "merges": self.merges, "max_samples": self.max_samples,
                "detector": self.detector.state(), "remap": self.remap.state()}
        return meta, {**self.a, **self.limit.arrays(), **self.remap.arrays()}

    def _restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        n = check_arrays(arrays, {k: (None, *s) for k, s in _FIELDS.items()})
        if n > self.max_samples:
            raise ValueError(f"{n} points, over this memory's cap of {self.max_samples}")
        self.a = {k: arrays[k] if k in _FLOATS else arrays[k].astype(bool) if arrays[k].dtype == np.uint8 else arrays[k]
                  for k in _FIELDS}
        self.lessons, self.merges = int(meta["lessons"]), int(meta["merges"])
        self.limit.restore(arrays)
        self.detector.restore(meta["detector"])
        self.remap.restore(meta["remap"], arrays)

    def stats(self) -> dict[str, Any]:
        ev = self.detector.events
        return {"items": len(self), "memory_bytes": self.memory_bytes(), "lessons": self.lessons, "merges": self.merges,
                "max_samples": self.max_samples, "changes": len(ev), "change_lessons": [f"{e[2]}@{e[0]}" for e in ev],
                **self.remap.report()}

    # -- recall ------------------------------------------------------------------------
    def _today(self) -> tuple[np.ndarray, np.ndarray]:
        """The points and their outputs in today's images: old points carried by the remap."""
        a = self.a
        old = a["old"]
        if not (self.remap.active and old.any()):
            return a["points"], a["outputs"]
        pts, out = a["points"].copy(), a["outputs"].copy()
        pts[old] = self.remap.forward(pts[old])
        out[old, :N_CONTROL] += self.remap.b
        out[old, N_CONTROL:] = self.remap.vertical(out[old, N_CONTROL:])
        return pts, out

    def _fit(self, p: np.ndarray, pts: np.ndarray, outputs: np.ndarray, mask: np.ndarray | None = None) -> dict | None:
        """The local fit at ``p`` over ``pts`` (those of ``mask``): y, slope, weights, Jacobian."""
        a = self.a
        trust = a["trust"] if mask is None else a["trust"] * mask
        if not trust.any():
            return None
        dist = np.linalg.norm(pts - p, axis=1)
        dist_in = np.where(trust > 0, dist, np.inf)
        k = min(self.neighbours, int((trust > 0).sum()))
        h = float(np.clip(np.partition(dist_in, k - 1)[k - 1], self.min_bw, self.max_bw))
        w = trust * np.exp(-0.5 * (dist / h) ** 2)
        if w.sum() < 1e-12:  # far from everything: the nearest point alone
            w = np.where(np.arange(len(dist)) == np.argmin(dist_in), 1.0, 0.0)
        jac = blend(a["jacobian"], w * a["has_jacobian"])
        prior = np.zeros((N_OUT, N_IMAGE))
        if jac is not None:
            prior[:N_CONTROL] = np.linalg.pinv(jac)
        offsets, vw = pts - p, a["has_vertical"].astype(float)
        base, base_slope = np.zeros(N_OUT), np.zeros((N_OUT, N_IMAGE))
        if self.quadratic and (trust > 0).sum() >= 6:  # the curved trend over the table first; the local fit the rest
            base, base_slope, q_all = self._quadratic(p, pts, outputs, trust)
            outputs = outputs - q_all
        if self.broad_factor > 1.0:  # the broad trend next: the local fit's prior slope
            wb = trust * np.exp(-0.5 * (dist / (self.broad_factor * h)) ** 2)
            prior = local_fit(offsets, outputs, wb, prior, self.ridge, v_weight=vw, ridge_v=self.ridge_v)[1]
        y, slope = local_fit(offsets, outputs, w, prior, self.ridge, v_weight=vw, ridge_v=self.ridge_v)
        return {"y": y + base, "slope": slope + base_slope, "w": w, "h": h, "jac": jac,
                "has_v": float((w * vw).sum()) > 0, "near": float(dist_in.min())}

    def recall(self, target: Sequence[float]) -> Recalled | None:
        p = as_point(target)
        if p is None or len(self) == 0:
            return None
        pts, outputs = self._today()
        f = self._fit(p, pts, outputs)
        if f is None:
            return None
        y = f["y"]
        control = self.limit.clip(p, y[:N_CONTROL])
        jac = None if f["near"] > self.far_px else f["jac"]  # one from far away can send the servo astray
        return Recall(control, jac, y[N_CONTROL:] if f["has_v"] else None, bandwidth=f["h"], weights=f["w"],
                      version=self.lessons, slope=f["slope"], support=float(f["w"].sum()), off=self._off_set(p, pts))

    def _tangent(self, p: np.ndarray, pts: np.ndarray, w0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The mean and the two principal directions (2 x 4) of the points around ``p``:
        the local tangent plane of the table's set of index points."""
        w = np.exp(-0.5 * (np.linalg.norm(pts - p, axis=1) / self.tangent_px) ** 2) * (1.0 if w0 is None else w0)
        if w.sum() < 1e-9:
            w = np.ones(len(pts)) if w0 is None else w0
        m = (w @ pts) / w.sum()
        return m, np.linalg.svd((pts - m) * np.sqrt(w)[:, None], full_matrices=False)[2][:2]

    def _off_set(self, p: np.ndarray, pts: np.ndarray) -> float:
        """How far ``p`` lies off the points' 2-D set (px; 0 with fewer than 6 points)."""
        if len(pts) < 6:
            return 0.0
        m, t = self._tangent(p, pts)
        d = p - m
        return float(np.linalg.norm(d - t.T @ (t @ d)))

    def _quadratic(self, p: np.ndarray, pts: np.ndarray, outputs: np.ndarray,
                   w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A quadratic in the two principal directions of ``pts`` (the table's set of index
        points), fitted with weights ``w``: its value and slope at ``p``, its values at ``pts``."""
        m = (w @ pts) / w.sum()
        t = np.linalg.svd((pts - m) * np.sqrt(w)[:, None], full_matrices=False)[2][:2]

        def feats(x: np.ndarray) -> np.ndarray:
            z = (x - m) @ t.T / 100.0
            return np.stack([np.ones(len(z)), z[:, 0], z[:, 1], z[:, 0] ** 2, z[:, 0] * z[:, 1], z[:, 1] ** 2], axis=1)

        f = feats(pts)
        reg = self.quad_ridge * np.diag([0.0, 1, 1, 1, 1, 1]) + 1e-9 * np.eye(6)
        coef = np.linalg.solve((f * w[:, None]).T @ f + reg, (f * w[:, None]).T @ outputs)
        z = (p - m) @ t.T / 100.0
        dfeat = np.array([[0.0, 0.0], [1, 0], [0, 1], [2 * z[0], 0], [z[1], z[0]], [0, 2 * z[1]]])  # d(features)/dz
        return (feats(p[None]) @ coef)[0], coef.T @ dfeat @ t / 100.0, f @ coef

    # -- learning ----------------------------------------------------------------------
    def _learn(self, lesson: Reading) -> int:
        changed = self._test(lesson)
        if self.remap.active and self.a["old"].any():
            self._look_up(lesson)
            if self.remap.full:
                changed += self._settle()
        weight = lesson.weight(self.close_trust)
        if weight <= 0.0:
            self.lessons += 1
            return changed
        changed += self._distrust(lesson)
        self.limit.learn(lesson.target, lesson.control)
        row = {"points": lesson.target, "outputs": lesson.y, "jacobian": lesson.jacobian if lesson.jacobian is not None else np.zeros((N_IMAGE, N_CONTROL)),
               "has_jacobian": lesson.jacobian is not None, "has_vertical": lesson.vertical is not None, "old": False,
               "trust": weight, "count": 1, "born": self.lessons}
        self.lessons += 1
        a = self.a
        if len(self):
            dist = np.where(a["old"], np.inf, np.linalg.norm(a["points"] - lesson.target, axis=1))
            k = int(np.argmin(dist))
            if dist[k] <= self.merge_px:
                self._merge_into(k, row, 1.0 / min(int(a["count"][k]) + 1, self.max_count))
                return changed + 1
        for key in _FIELDS:
            a[key] = np.concatenate([a[key], np.asarray(row[key], dtype=a[key].dtype)[None]])
        if len(self) > self.max_samples:
            self._merge_closest()
        return changed + 1

    def _test(self, lesson: Reading) -> int:
        """The innovation test; on a jump (or a drift) the remap opens (or the memory empties)."""
        r = lesson.recalled
        info = getattr(r, "info", {}) if r is not None else {}
        supported = float(info.get("support", 0.0)) >= self.min_support or float(info.get("off", 0.0)) > self.off_px
        if (r is None or lesson.jacobian is None or lesson.close or info.get("version") != self.lessons
                or not supported or self.lessons < self.min_lessons):
            return 0  # no news: a close recall's lesson is the recall; a sparse region's or a young memory's error
        if self.remap.active and len(self.remap.samples) < self.settle_lessons:
            return 0  # a remap under way: its first lessons are what it learns from
        nu = lesson.control - np.asarray(r.control, dtype=float)
        cov = lesson_cov(lesson.jacobian, self.sigma_px) * (1.0 + 1.0 / max(float(info["support"]), 0.5))
        verdict = self.detector.test(nu, cov, self.lessons)
        if verdict is None or (verdict == "drift" and self.remap.active):
            return 0
        if self.on_change == "reset" and verdict == "jump":
            self._clear_points()
            return 0
        changed = self._settle()  # a remap under way is made permanent first
        self.a["old"][:] = True
        self.remap.start()
        return changed + len(self)

    def _settle(self) -> int:
        """Move the old points into today's images for good and close the remap."""
        a = self.a
        old = a["old"].copy()
        if self.remap.active and old.any():
            a["points"], a["outputs"] = self._today()
        a["old"][:] = False
        self.remap.stop()
        return int(old.sum())

    def _look_up(self, lesson: Reading) -> None:
        """Where the lesson's object lay among the old points: the point of their 2-D set
        (the table's index points) whose recalled control words are the lesson's, by
        Gauss-Newton along the set's local tangent plane, projecting back onto it after each
        step; and what of the control words no displacement explains."""
        a = self.a
        old = a["old"].astype(float)
        pts = a["points"]
        p = lesson.target - self.remap.delta(lesson.target)
        for _ in range(10):
            m, t = self._tangent(p, pts, old)
            p = m + t.T @ (t @ (p - m))  # onto the set's tangent plane
            f = self._fit(p, pts, a["outputs"], old)
            if f is None:
                return
            miss = lesson.control - f["y"][:N_CONTROL]
            step = t.T @ np.linalg.lstsq(f["slope"][:N_CONTROL] @ t.T, miss, rcond=None)[0]
            n = float(np.linalg.norm(step))
            p = p + (step if n <= 30.0 else step * 30.0 / n)
            if n < 0.05:
                break
        f = self._fit(p, pts, a["outputs"], old)
        if f is not None:
            self.remap.add(lesson.target, lesson.target - p, lesson.control - f["y"][:N_CONTROL],
                           f["y"][N_CONTROL:] if f["has_v"] else None, lesson.measured)

    def _distrust(self, lesson: Reading) -> int:
        """Lower the trust of the points a recall leaned on when the lesson contradicts it."""
        r = lesson.recalled
        info = getattr(r, "info", {}) if r is not None else {}
        err = lesson.innovation_px()
        if err is None or err <= self.stale_px or info.get("version") != self.lessons or "weights" not in info:
            return 0
        w = np.asarray(info["weights"], dtype=float)
        if w.shape != (len(self),) or w.max() <= 0:
            return 0
        rel = w / w.max()
        hit = rel > 0.05
        self.a["trust"][hit] *= 1.0 - self.stale_drop * rel[hit]
        return int(hit.sum())

    def _merge_into(self, k: int, row: dict, rate: float) -> None:
        a = self.a
        for key in ("points", "trust"):
            a[key][k] += rate * (np.asarray(row[key], dtype=float) - a[key][k])
        a["outputs"][k, :N_CONTROL] += rate * (row["outputs"][:N_CONTROL] - a["outputs"][k, :N_CONTROL])
        for key, part in (("has_vertical", np.s_[k, N_CONTROL:]), ("has_jacobian", np.s_[k])):
            store = a["outputs"] if key == "has_vertical" else a["jacobian"]
            new = row["outputs"][N_CONTROL:] if key == "has_vertical" else row["jacobian"]
            if row[key]:
                store[part] = new if not a[key][k] else store[part] + rate * (new - store[part])
                a[key][k] = True
        a["count"][k] += 1
        a["born"][k] = row["born"]
        self.merges += 1

    def _merge_closest(self) -> None:
        """The cap: the two closest points (of the same frame) become one (count-weighted means)."""
        a = self.a
        pts = a["points"]
        d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)
        d2[a["old"][:, None] != a["old"][None, :]] = np.inf
        np.fill_diagonal(d2, np.inf)
        i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
        ni, nj = float(a["count"][i]), float(a["count"][j])
        row = {key: a[key][j] for key in _FIELDS}
        self._merge_into(int(i), row, nj / (ni + nj))
        a["count"][i] = int(ni + nj)
        a["born"][i] = max(int(a["born"][i]), int(row["born"]))
        for key in _FIELDS:
            a[key] = np.delete(a[key], j, axis=0)
