"""``broyden``: one Jacobian for the whole workspace, Broyden-updated from grasp to grasp,
with a trust region: uncalibrated visual servoing's memory.

Source: M. Jägersand, O. Fuentes and R. Nelson, "Experimental evaluation of
uncalibrated visual servoing for precision manipulation", ICRA 1997 (and Jägersand's
thesis, Rochester 1996): the visual-motor Jacobian estimated online by Broyden's
rank-one secant update (Broyden 1965), the steps limited to a trust region whose
radius follows how well the model predicted. Here the Jacobian is the one from the
index point to what a grasp needs, ``dy/dP`` with ``y = (c, v)`` (control words and
the goal's vertical, :mod:`._common`), and it is kept from grasp to grasp.

**What it stores.** The one matrix ``dc/dP`` (3x4); the last lesson, from which the
next recall starts: its index point (4), control words and vertical (7) and the servo's
Jacobian there (4x3, handed to the servo with the recall); the trust radius (px). 35
numbers, 280 bytes, whatever the number of grasps.

**Recall.** ``c = c_last + A (P' - P_last)``, ``v = v_last``, where ``P'`` is the target, or the point
``radius`` px from the last target toward it when the target lies beyond the trust
region (the recall then goes part of the way and the servo the rest); in control
words no joint changes faster than 1.5 times the fastest any secant between two
lessons went (deg per px), plus 1 degree (a single matrix extrapolated across the
table once sent the shoulder 9 degrees back, and the servo never found its way).

**Learning.** Broyden's update of ``A`` with the secant from the last lesson to this
one (when they are at least ``min_secant_px`` apart), then this lesson becomes the
last. The radius follows the trust-region rule on the ratio of the error the recall
removed to the error it was asked to remove, ``rho = 1 - e_after / e_before``, with
``e_before`` the distance from the last target (what staying put would have missed by)
and ``e_after`` the recall's miss at the target (px, through the Jacobian): the
radius doubles (up to ``max_radius_px``) when ``rho > 0.75`` and halves (down to
``min_radius_px``) when ``rho < 0.25``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..memory import N_CONTROL, N_IMAGE, Recall, Recalled
from ._common import N_OUT, FileMemory, Reading, as_point, check_arrays, slope_prior


class BroydenMemory(FileMemory):
    """One Broyden-updated Jacobian dc/dP, the last lesson and a trust radius."""

    name = "broyden"
    source = ("Jägersand, Fuentes and Nelson, ICRA 1997: uncalibrated visual servoing with a Broyden-updated "
              "Jacobian and a trust region (Broyden 1965), kept from grasp to grasp")

    def __init__(self, image_size: tuple[int, int] = (512, 512), *, radius_px: float = 64.0, min_radius_px: float = 16.0,
                 max_radius_px: float = 512.0, min_secant_px: float = 8.0, far_px: float = 80.0,
                 **lesson_options: float) -> None:
        super().__init__(**lesson_options)
        self.radius0, self.min_radius, self.max_radius = float(radius_px), float(min_radius_px), float(max_radius_px)
        self.min_secant_px, self.far_px = float(min_secant_px), float(far_px)
        self.forget()

    def forget(self) -> None:
        super().forget()  # the descents every memory keeps (kb.memory)
        self.a = np.zeros((N_CONTROL, N_IMAGE))
        self.last_p: np.ndarray | None = None
        self.last_y = np.zeros(N_OUT)
        self.last_jac: np.ndarray | None = None
        self.has_vertical = False
        self.radius = self.radius0
        self.rates = np.zeros(N_CONTROL)  # the largest |dc| / |dP| of the secants seen (deg per px)
        self.lessons = 0

    # -- file ------------------------------------------------------------------------------
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta = {"lessons": self.lessons, "radius_px": self.radius, "has_last": self.last_p is not None,
                "has_jacobian": self.last_jac is not None, "has_vertical": self.has_vertical}
        arrays = {"a": self.a, "last_p": self.last_p if self.last_p is not None else np.zeros(N_IMAGE), "last_y": self.last_y,
                  "last_jac": self.last_jac if self.last_jac is not None else np.zeros((N_IMAGE, N_CONTROL)), "rates": self.rates}
        return meta, arrays

    def _restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        check_arrays(arrays, {"a": (N_CONTROL, N_IMAGE), "last_p": (N_IMAGE,), "last_y": (N_OUT,), "last_jac": (N_IMAGE, N_CONTROL),
                              "rates": (N_CONTROL,)})
        radius = float(meta["radius_px"])
        if not self.min_radius <= radius <= self.max_radius:
            raise ValueError(f"a trust radius of {radius} px, outside {self.min_radius}..{self.max_radius}")
        self.a, self.last_y, self.radius, self.rates = arrays["a"], arrays["last_y"], radius, arrays["rates"]
        self.last_p = arrays["last_p"] if meta["has_last"] else None
        self.last_jac = arrays["last_jac"] if meta["has_jacobian"] else None
        self.has_vertical, self.lessons = bool(meta["has_vertical"]), int(meta["lessons"])

    def stats(self) -> dict[str, Any]:
        return {"items": 1 if self.last_p is not None else 0, "memory_bytes": self.memory_bytes(),
                "lessons": self.lessons, "radius_px": self.radius}

    # -- recall and learning --------------------------------------------------------------------
    def recall(self, target: Sequence[float]) -> Recalled | None:
        p = as_point(target)
        if p is None or self.last_p is None:
            return None
        step = p - self.last_p
        n = float(np.linalg.norm(step))
        if n > self.radius:
            step *= self.radius / n
        change = self.a @ step
        if self.rates.any():  # the trust region in control words: no faster than any secant went
            allowed = 1.5 * self.rates * float(np.linalg.norm(step)) + 1.0
            change = np.clip(change, -allowed, allowed)
        control = self.last_y[:N_CONTROL] + change
        # The last Jacobian is handed on near the last target only: the servo bridges the
        # object's image over a waist turn with it, and one from far away sends it astray.
        jac = self.last_jac if n <= self.far_px else None
        return Recall(control, jac, self.last_y[N_CONTROL:] if self.has_vertical else None, partial=n > self.radius)

    def _learn(self, lesson: Reading) -> int:
        y = lesson.y
        if lesson.vertical is None:
            y[N_CONTROL:] = self.last_y[N_CONTROL:]  # no vertical this time: the last one stands
        if self.last_p is None:
            self.a = slope_prior(lesson.jacobian)[:N_CONTROL]
        else:
            step = lesson.target - self.last_p
            if float(step @ step) >= self.min_secant_px**2:
                dc = lesson.control - self.last_y[:N_CONTROL]
                miss = dc - self.a @ step
                self.a += np.outer(miss, step) / float(step @ step)
                self.rates = np.maximum(self.rates, np.abs(dc) / float(np.linalg.norm(step)))
            err = lesson.innovation_px()
            before = float(np.linalg.norm(step))
            if err is not None and before > 0 and lesson.recalled is not None:
                rho = 1.0 - err / before
                if rho > 0.75:
                    self.radius = min(2.0 * self.radius, self.max_radius)
                elif rho < 0.25:
                    self.radius = max(0.5 * self.radius, self.min_radius)
        self.last_p, self.last_y = lesson.target, y
        self.has_vertical = self.has_vertical or lesson.vertical is not None
        if lesson.jacobian is not None:
            self.last_jac = lesson.jacobian
        self.lessons += 1
        return 1
