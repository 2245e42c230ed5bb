"""A change of the whole mapping, told from a slow drift by an innovation test and then
estimated once for the whole memory: how ``kalman`` (and ``adaptive``) relearn.

**Telling a drift from a sudden change.** After every grasp whose recall was used,
the innovation ``nu = c - c_recalled`` (control words, 3) is compared with its
predicted covariance ``S``: the memory's own uncertainty there plus the lesson's
(``sigma_px`` of image error at the target, carried into control words by the
Jacobian). The normalised innovation squared ``NIS = nu^T S^-1 nu`` follows a
chi-square law with 3 degrees of freedom while the memory is right. A slow drift
raises it a little, grasp after grasp, and stays under the bound: the process noise
of the local models follows it. A sudden change is declared when ``NIS`` exceeds the
chi-square bound (:data:`CHI2_3_999`, 0.1 % false alarms) on ``run`` consecutive
lessons, or once by far (``jump``, default 100: a 10-sigma error); a single outlier
(a bad sighting) is taken in like any lesson. A drift is declared, separately, when the
innovations lean one way: a running mean of the whitened innovations (rate
``drift_rate``, each clipped at 3 sigma so that one outlier does not make a drift)
whose chi-square statistic exceeds :data:`CHI2_3_9999`; it opens the global change
with a weight on recent lessons, and ends when the lean falls back. Measured on the
twin (``docs/strategies.md``): no change declared in 600 grasps without an event;
``camera1.yaw+5@100`` declared a jump at lesson 99-101 on every seed; the drift
``camera1.yaw+0.05/trial@50`` declared 4-5 drifts (lessons 63-186) and no jump.

**What a sudden change is taken to be.** Something that moved the whole mapping: a
camera turned or moved (every object appears shifted in that camera: an offset
``delta`` of the index point) or a joint's zero slipped (an offset ``b`` of the
control words, 3): ``c(P) = base(P - delta) + b``. This :class:`GlobalShift` is a
Kalman filter of its own over ``x = (delta, b)``, linearised with the base's slope at
the target; it is held at zero (a tiny covariance) until a change is declared, then
opened (``sigma_delta_px``, ``sigma_b_deg``) so that the next lessons go into it first
and every region of the memory is corrected at once; the memory's own points are
re-weighted too (their covariances inflated) so that they take up what the global
offset does not explain. The paper's alternative, a complete restart, is an option
of the strategies (``on_change="reset"``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..memory import N_CONTROL, N_IMAGE

#: chi-square quantiles with 3 degrees of freedom: 99 % and 99.9 %.
CHI2_3_99 = 11.345
CHI2_3_999 = 16.266
CHI2_3_9999 = 21.108
#: The linear parts of the cameras' affine maps are per this many px from the image centre.
SCALE_PX = 256.0


class ChangeDetector:
    """The innovation tests (see the module docstring); ``events`` lists every declared change."""

    def __init__(self, bound: float = CHI2_3_999, run: int = 2, jump: float = 100.0, drift_rate: float = 0.2,
                 drift_bound: float = CHI2_3_9999) -> None:
        self.bound, self.run, self.jump, self.alpha = float(bound), int(run), float(jump), float(drift_rate)
        self.drift_bound = float(drift_bound)
        self.outliers = 0
        self.mean = np.zeros(N_CONTROL)  # running mean of the whitened innovations
        self.drifting = False
        self.events: list[tuple[int, float, str]] = []  # (lesson, statistic, "jump" or "drift") of each change
        self.last_nis: float | None = None
        self.history: list[float] = []  # this session's values, for reports (not saved)

    def test(self, nu: np.ndarray, cov: np.ndarray, lesson: int) -> str | None:
        """``"jump"`` when the innovation ``nu`` (with covariance ``cov``) of lesson number
        ``lesson`` makes a sudden change, ``"drift"`` while the innovations lean one way,
        else None."""
        z = np.linalg.solve(np.linalg.cholesky(cov), nu)  # whitened: N(0, I) while the memory is right
        value = float(z @ z)
        self.last_nis = value
        self.history = [*self.history[-999:], value]
        self.outliers = self.outliers + 1 if value > self.bound else 0
        if value > self.jump or self.outliers >= self.run:
            self.events.append((int(lesson), value, "jump"))
            self.outliers, self.mean, self.drifting = 0, np.zeros(N_CONTROL), False
            return "jump"
        a = self.alpha
        self.mean = (1 - a) * self.mean + a * np.clip(z, -3.0, 3.0)  # one outlier does not make a drift
        lean = float(self.mean @ self.mean) * (2 - a) / a  # chi-square, 3 degrees of freedom, without a drift
        if not self.drifting and lean > self.drift_bound:
            self.drifting = True
            self.events.append((int(lesson), lean, "drift"))
        elif self.drifting and lean < CHI2_3_99 / 2:
            self.drifting = False
        return "drift" if self.drifting else None

    def state(self) -> dict:
        return {"outliers": self.outliers, "events": [list(e) for e in self.events], "mean": self.mean.tolist(),
                "drifting": self.drifting}

    def restore(self, meta: dict) -> None:
        self.outliers, self.drifting = int(meta["outliers"]), bool(meta["drifting"])
        self.events = [(int(a), float(b), str(c)) for a, b, c in meta["events"]]
        self.mean = np.asarray(meta["mean"], dtype=float).reshape(N_CONTROL)


def lesson_cov(jacobian: np.ndarray, sigma_px: float) -> np.ndarray:
    """Covariance of a lesson's control words for ``sigma_px`` of image error per coordinate."""
    jtj = jacobian.T @ jacobian
    return sigma_px**2 * np.linalg.inv(jtj + 1e-6 * np.eye(N_CONTROL))


class GlobalShift:
    """``x = (a1, A1, a2, A2, b)``: each camera's image moved by an affine map (offset
    ``a_k``, px, and linear part ``A_k``, px per ``SCALE_PX`` from the image centre), and
    the control words' offset ``b`` (deg). A turned camera shifts and slightly rotates
    its image (on the twin, 5 deg of yaw: 43 px along u, +-4 px with v, +-7 px of v with
    u); an affine map per camera explains that to 0.5 px, an offset alone to 7 px."""

    N = 2 * 6 + N_CONTROL

    def __init__(self, sigma_delta_px: float = 30.0, sigma_b_deg: float = 0.5, sigma_linear_px: float = 5.0,
                 drift_px: float = 0.5, drift_deg: float = 0.05, rest_sigma: float = 1e-3,
                 centre_px: float = 256.0) -> None:
        self.sigma_delta, self.sigma_b, self.sigma_lin = float(sigma_delta_px), float(sigma_b_deg), float(sigma_linear_px)
        self.drift_px, self.drift_deg, self.rest, self.centre = float(drift_px), float(drift_deg), float(rest_sigma), float(centre_px)
        self.clear()

    def clear(self) -> None:
        self.x = np.zeros(self.N)
        self.cov = np.eye(self.N) * self.rest**2

    def _prior(self, offset: float, linear: float, control: float) -> np.ndarray:
        cam = [offset] * 2 + [linear] * 4
        return np.array(cam + cam + [control] * N_CONTROL) ** 2

    @property
    def b(self) -> np.ndarray:
        return self.x[12:]

    def _m(self, p: np.ndarray) -> np.ndarray:
        """d(delta)/d(x[:12]) at the index point ``p`` (4 x 12)."""
        m = np.zeros((N_IMAGE, 12))
        for k in (0, 1):
            qx, qy = (p[2 * k: 2 * k + 2] - self.centre) / SCALE_PX
            blk = np.hstack([np.eye(2), qx * np.eye(2), qy * np.eye(2)])
            m[2 * k: 2 * k + 2, 6 * k: 6 * k + 6] = blk
        return m

    def delta(self, p: np.ndarray) -> np.ndarray:
        """How far the index point ``p`` has moved in the images."""
        return self._m(p) @ self.x[:12]

    def point(self, p: np.ndarray) -> np.ndarray:
        """The index point in the memory's own coordinates."""
        return p - self.delta(p)

    def vertical(self, v: np.ndarray) -> np.ndarray:
        """An image velocity of the memory's coordinates in today's (the linear parts)."""
        out = np.array(v, dtype=float)
        for k in (0, 1):
            lin = self.x[6 * k + 2: 6 * k + 6].reshape(2, 2, order="F") / SCALE_PX
            out[2 * k: 2 * k + 2] = v[2 * k: 2 * k + 2] + lin @ v[2 * k: 2 * k + 2]
        return out

    def vertical_back(self, v: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`vertical`: today's image velocity in the memory's coordinates."""
        out = np.array(v, dtype=float)
        for k in (0, 1):
            lin = self.x[6 * k + 2: 6 * k + 6].reshape(2, 2, order="F") / SCALE_PX
            out[2 * k: 2 * k + 2] = np.linalg.solve(np.eye(2) + lin, v[2 * k: 2 * k + 2])
        return out

    def open(self) -> None:
        """A sudden change was declared: the offsets may now be anything within their priors."""
        self.cov = self.cov + np.diag(self._prior(self.sigma_delta, self.sigma_lin, self.sigma_b))

    def drift(self) -> None:
        """A drift is going on: one lesson's worth of process noise."""
        self.cov = self.cov + np.diag(self._prior(self.drift_px, self.drift_px / 2, self.drift_deg))

    @property
    def active(self) -> bool:
        """Whether the offsets are being estimated (after a change, or during a drift)."""
        return float(np.trace(self.cov)) > 1e-4

    def h(self, p: np.ndarray, slope: np.ndarray) -> np.ndarray:
        """d(control words)/d(x) at index point ``p`` where the base's slope is ``slope`` (3x4)."""
        return np.hstack([-slope @ self._m(p), np.eye(N_CONTROL)])

    def predicted_cov(self, p: np.ndarray, slope: np.ndarray) -> np.ndarray:
        h = self.h(p, slope)
        return h @ self.cov @ h.T

    def update(self, p: np.ndarray, nu: np.ndarray, slope: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Take in the innovation ``nu`` (control words) at ``p`` with the other covariance
        ``r``; returns the change of the recalled control words it made (``H dx``)."""
        h = self.h(p, slope)
        s = h @ self.cov @ h.T + r
        gain = self.cov @ h.T @ np.linalg.inv(s)
        dx = gain @ nu
        self.x = self.x + dx
        self.cov = (np.eye(self.N) - gain @ h) @ self.cov
        self.cov = 0.5 * (self.cov + self.cov.T)
        return h @ dx

    def report(self) -> dict:
        return {"shift_px": [self.x[0:2].round(2).tolist(), self.x[6:8].round(2).tolist()],
                "shift_linear": [self.x[2:6].round(2).tolist(), self.x[8:12].round(2).tolist()],
                "shift_deg": self.b.round(3).tolist()}

    def arrays(self) -> dict[str, np.ndarray]:
        return {"shift": self.x, "shift_cov": self.cov}

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        x, cov = arrays["shift"], arrays["shift_cov"]
        if x.shape != (self.N,) or cov.shape != (self.N, self.N):
            raise ValueError(f"a global shift of shape {x.shape}, covariance {cov.shape}")
        self.x, self.cov = x.astype(float), cov.astype(float)


#: What a memory does on a declared jump: carry on through the global change (its own
#: points re-weighted), or restart empty as the paper suggests.
ON_CHANGE = ("shift", "reset")


class Relearning:
    """The innovation tests and the global change, for a memory that keeps its points in
    its own coordinates: :meth:`point` and :meth:`outward` carry a recall between those
    and today's, :meth:`inward` a lesson, :meth:`take` tests a lesson and updates the
    change (see the module docstring). ``sigma_px``: a lesson's error at the target
    (px), the servo's tolerance and image noise included; lessons whose recall leaned
    on less than ``min_support`` lessons' weight are not tested (a sparse region's
    error is no news)."""

    def __init__(self, *, sigma_px: float = 1.25, min_support: float = 3.0, on_change: str = "shift",
                 bound: float = CHI2_3_999, run: int = 2, jump: float = 100.0, sigma_delta_px: float = 30.0,
                 sigma_b_deg: float = 0.5) -> None:
        if on_change not in ON_CHANGE:
            raise ValueError(f"on_change {on_change!r} is not one of {ON_CHANGE}")
        self.sigma_px, self.min_support, self.on_change = float(sigma_px), float(min_support), on_change
        self._detector = (float(bound), int(run), float(jump))
        self.detector = ChangeDetector(*self._detector)
        self.shift = GlobalShift(sigma_delta_px, sigma_b_deg)

    def clear(self) -> None:
        self.shift.clear()
        self.detector = ChangeDetector(*self._detector)

    def point(self, p: np.ndarray) -> np.ndarray:
        return self.shift.point(p)

    def outward(self, control: np.ndarray, vertical: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """Recalled control words and vertical from the memory's coordinates into today's."""
        return control + self.shift.b, None if vertical is None else self.shift.vertical(vertical)

    def inward(self, target: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A lesson's index point and outputs in the memory's coordinates."""
        y = np.array(y, dtype=float)
        y[:N_CONTROL] -= self.shift.b
        y[N_CONTROL:] = self.shift.vertical_back(y[N_CONTROL:])
        return self.shift.point(target), y

    def take(self, lesson: Any, lessons: int) -> str | None:
        """Test the lesson against its recall (``recalled.info`` with ``version`` equal to
        ``lessons``, the ``slope`` of the control words, their ``var`` and ``support``)
        and update the change; the verdict (``"jump"``: the memory must re-weight or, with
        ``on_change="reset"``, empty itself; the change is then cleared here)."""
        r = lesson.recalled
        info = getattr(r, "info", {}) if r is not None else {}
        if r is None or lesson.jacobian is None or info.get("version") != lessons or "slope" not in info:
            return None
        if lesson.close or float(info.get("support", 0.0)) < self.min_support:
            return None  # a close recall's lesson is the recall itself; a sparse region's error is no news
        nu = lesson.control - np.asarray(r.control, dtype=float)
        slope = np.asarray(info["slope"])[:N_CONTROL]
        r_lesson = lesson_cov(lesson.jacobian, self.sigma_px) * (1.0 + float(info.get("var", 0.0)))
        verdict = self.detector.test(nu, self.shift.predicted_cov(lesson.target, slope) + r_lesson, lessons)
        if verdict == "jump":
            if self.on_change == "reset":
                self.shift.clear()
                return verdict
            self.shift.open()
        elif verdict == "drift":
            self.shift.drift()
        if self.shift.active:
            self.shift.update(lesson.target, nu, slope, r_lesson)
        return verdict

    def state(self) -> dict:
        return self.detector.state()

    def restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        self.detector.restore(meta)
        self.shift.restore(arrays)

    def report(self) -> dict:
        hist = self.detector.history
        return {"changes": len(self.detector.events), "change_lessons": [f"{e[2]}@{e[0]}" for e in self.detector.events],
                **self.shift.report(), "last_nis": self.detector.last_nis,
                "nis_median": float(np.median(hist)) if hist else None,
                "nis_p99": float(np.percentile(hist, 99)) if hist else None}


class Remap:
    """After a sudden change, where today's index points lie in the memory's own frame.

    Each lesson after the change is looked up in the memory as it was (the point of its
    2-D set of index points whose recalled control words are the lesson's: a 2-D search,
    3 equations), which gives that object's displacement in both images, 4 numbers from
    one grasp, and what of the control words no displacement explains. A camera that
    moved or turned displaces its image affinely (an offset and a linear part: on the
    twin, 5 deg of yaw is 43 px along u, +-4 px with v, +-7 px of v with u, explained to
    0.5 px), so an affine map per camera is fitted to the displacements (least squares,
    ``ridge`` on the linear parts, recent lessons weighing more: half of them every
    ``half_life``), and the mean of what is left is the control words' offset (a joint
    whose zero slipped). The lesson's measured vertical against the old points' there
    gives each camera's change of image velocities (a 2x2 map per camera, least squares
    drawn toward the identity by ``v_ridge``): a turned camera turns the image of the
    vertical too (3 px at the goal on the twin after 5 deg of yaw), which the affine map's
    linear part, fitted to the positions, learns far more slowly. The old points are carried forward by the map for every recall,
    never stored moved, so the map can improve with each lesson; after ``max_samples``
    lessons the old points are moved for good (:meth:`forward`) and the map is closed.
    """

    #: A sample: today's point, its displacement, the control words left over, the old
    #: points' vertical there and the measured one, and whether those two are known (1/0).
    WIDTH = 2 * N_IMAGE + N_CONTROL + 2 * N_IMAGE + 1

    def __init__(self, ridge: float = 2.0, half_life: float = 10.0, max_samples: int = 20, v_ridge: float = 0.01) -> None:
        self.ridge, self.half_life, self.max_samples, self.v_ridge = float(ridge), float(half_life), int(max_samples), float(v_ridge)
        self.stop()

    def stop(self) -> None:
        self.active = False
        self.samples = np.zeros((0, self.WIDTH))
        self.coef = np.zeros((2, 3, 2))  # per camera: offset, then the linear part's rows
        self.b = np.zeros(N_CONTROL)
        self.vmap = np.stack([np.eye(2), np.eye(2)])  # per camera: old image velocity -> today's

    def start(self) -> None:
        self.stop()
        self.active = True

    @staticmethod
    def _features(p: np.ndarray, k: int) -> np.ndarray:
        q = (np.atleast_2d(p)[:, 2 * k: 2 * k + 2] - 256.0) / SCALE_PX
        return np.hstack([np.ones((len(q), 1)), q])

    def add(self, p_today: np.ndarray, displacement: np.ndarray, left: np.ndarray,
            v_old: np.ndarray | None = None, v_now: np.ndarray | None = None) -> None:
        known = v_old is not None and v_now is not None
        vv = np.concatenate([v_old, v_now, [1.0]]) if known else np.zeros(2 * N_IMAGE + 1)  # type: ignore[list-item]
        self.samples = np.vstack([self.samples, np.concatenate([p_today, displacement, left, vv])])
        self._fit()

    def _fit(self) -> None:
        s = self.samples
        n = len(s)
        w = 0.5 ** ((n - 1 - np.arange(n)) / self.half_life)
        o = 2 * N_IMAGE + N_CONTROL
        has_v = s[:, -1] > 0.5
        for k in (0, 1):
            f = self._features(s[:, :N_IMAGE], k)
            reg = self.ridge * np.diag([1e-6, 1.0, 1.0])
            d = s[:, N_IMAGE + 2 * k: N_IMAGE + 2 * k + 2]
            self.coef[k] = np.linalg.solve((f * w[:, None]).T @ f + reg, (f * w[:, None]).T @ d)
            if has_v.any():
                vo = s[has_v, o + 2 * k: o + 2 * k + 2]
                vn = s[has_v, o + N_IMAGE + 2 * k: o + N_IMAGE + 2 * k + 2]
                wv = w[has_v][:, None]
                lam = self.v_ridge * np.eye(2)
                self.vmap[k] = ((vn * wv).T @ vo + lam) @ np.linalg.inv((vo * wv).T @ vo + lam)
        self.b = (w @ s[:, 2 * N_IMAGE:o]) / w.sum()

    @property
    def full(self) -> bool:
        return len(self.samples) >= self.max_samples

    def delta(self, p_today: np.ndarray) -> np.ndarray:
        """Today's points' displacements from the memory's frame (n x 4, or 4)."""
        out = np.hstack([self._features(p_today, k) @ self.coef[k] for k in (0, 1)])
        return out if np.ndim(p_today) == 2 else out[0]

    def forward(self, p_old: np.ndarray) -> np.ndarray:
        """Points of the memory's frame in today's: ``p`` with ``p - delta(p) = p_old``."""
        p = p_old + self.delta(p_old)
        for _ in range(3):
            p = p_old + self.delta(p)
        return p

    def vertical(self, v: np.ndarray) -> np.ndarray:
        """Image velocities (n x 4, or 4) of the memory's frame in today's."""
        vv = np.atleast_2d(np.asarray(v, dtype=float))
        out = vv.copy()
        for k in (0, 1):
            out[:, 2 * k: 2 * k + 2] = vv[:, 2 * k: 2 * k + 2] @ self.vmap[k].T
        return out if np.ndim(v) == 2 else out[0]

    def state(self) -> dict:
        return {"active": self.active}

    def arrays(self) -> dict[str, np.ndarray]:
        return {"remap_samples": self.samples}

    def restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        s = arrays["remap_samples"]
        if s.ndim != 2 or s.shape[1] != self.WIDTH or len(s) > self.max_samples:
            raise ValueError(f"remap samples of shape {s.shape}")
        self.start() if meta["active"] else self.stop()
        if len(s):
            self.samples = s.astype(float)
            self._fit()

    def report(self) -> dict:
        return {"remap_active": self.active, "remap_samples": len(self.samples),
                "remap_offsets_px": [self.coef[k][0].round(2).tolist() for k in (0, 1)], "remap_deg": self.b.round(3).tolist()}
