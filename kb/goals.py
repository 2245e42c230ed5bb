"""The servo's goals: what it drives ``d = G - O`` to (:class:`ServoGoal`), a fixed one
(the grasp point's), and the approach's, "hover_mm above the object", in the images,
without calibration (:class:`HoverGoal`).

The approach's goal is the point ``hover_mm`` above the object, expressed in the images as
``G - O = hover_mm * v``, where ``v`` (px per mm, both cameras) is the image velocity of
the gripper for a vertical tool motion. A fixed pixel offset in each image would name a
4-D point that is generally the image of *no* 3-D point (in the default scene 2.5 px
median off the reachable set, so 1.5 px could not be reached); ``v`` measured by a
vertical motion, or recalled from the knowledge base, names a consistent one.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from movemaster.arm import Arm, JointVector
from vision.observation import Observation


class ServoGoal(Protocol):
    """What the servo drives d = G - O to: ``goal(observation, jacobian, arm)``."""

    def __call__(self, obs: Observation, jacobian: np.ndarray | None, arm: Arm, /) -> np.ndarray: ...


@runtime_checkable
class ProbingGoal(ServoGoal, Protocol):
    """A goal that measures part of itself: when ``wants_probe(error_px)`` says so, the
    servo makes one vertical motion of the tool (the first of ``probe_lengths()``, mm up,
    the joint limits allow; counted as a test motion), looks as after any motion (looks
    again, returns, the hint of where the gripper should appear from ``velocity``) and
    hands it the gripper's image displacement (``record_probe``; None if its end was not
    seen). The goal never moves the arm itself."""

    def wants_probe(self, error_px: float) -> bool: ...

    def velocity(self, jacobian: np.ndarray | None, arm: Arm, /) -> np.ndarray | None: ...

    def probe_lengths(self) -> tuple[float, ...]: ...

    def record_probe(self, moved_px: np.ndarray | None, dz: float, /) -> None: ...


class FixedGoal:
    """A goal that is one fixed value of d = G - O."""

    def __init__(self, value: np.ndarray) -> None:
        self.value = np.asarray(value, dtype=float)

    def __call__(self, obs: Observation, jacobian: np.ndarray | None, arm: Arm, /) -> np.ndarray:
        return self.value


def vertical_joint_direction(arm: Arm, joints: JointVector | None = None) -> np.ndarray:
    """d(waist, shoulder, elbow)/dz for the arm's vertical tool motion (deg per mm).

    The arm's own kinematics (those the drive unit uses for DW), not a camera model.
    """
    q = arm.joints if joints is None else joints
    model = arm.model
    x, y, z, _, _ = model.forward(q)
    h = 1.0
    up = np.array(model.inverse_vertical(x, y, z + h, q[4])[:3])
    down = np.array(model.inverse_vertical(x, y, z - h, q[4])[:3])
    return (up - down) / (2 * h)


def vertical_image_velocity(jacobian: np.ndarray, arm: Arm) -> np.ndarray:
    """Image velocity of the gripper (px per mm up, both cameras) for a vertical motion."""
    return np.asarray(jacobian, dtype=float) @ vertical_joint_direction(arm)


def height_above(d_cam: np.ndarray, v_cam: np.ndarray) -> tuple[float, float]:
    """(height in mm along v, lateral distance in px) of an image offset in one camera."""
    n2 = float(v_cam @ v_cam)
    if n2 < 1e-9:
        return float("nan"), float("inf")
    along = float(d_cam @ v_cam) / n2
    lateral = abs(float(d_cam[0] * v_cam[1] - d_cam[1] * v_cam[0])) / n2**0.5
    return along, lateral


class HoverGoal:
    """The approach goal ``G - O = hover_mm * v`` with ``v`` measured, not extrapolated.

    ``v`` is the image velocity (px per mm up, both cameras) of the arm's own vertical
    tool motion at the target. A goal computed from an *estimated* Jacobian would
    extrapolate its errors over the whole hover height and name a 4-D point that is the
    image of no 3-D point (unreachable: the servo stalls). A measured ``v`` is the image
    of a real displacement, so the goal is consistent. It comes from the knowledge base
    (recalled) or from one vertical probe motion near the target; until then the goal is
    provisional, from the Jacobian. If the servo makes no progress with a recalled ``v``
    (after a camera moved, say), it is measured afresh.
    """

    def __init__(self, hover_mm: float, probe_mm: float, probe_below_px: float, vertical: np.ndarray | None = None, max_probes: int = 3) -> None:
        self.hover_mm = hover_mm
        self.probe_mm = probe_mm
        self.probe_below_px = probe_below_px
        self.vertical = None if vertical is None else np.asarray(vertical, dtype=float)
        self.recalled = vertical is not None
        self.max_probes = max_probes
        self.probes = 0  # measurements made; the goal uses their mean
        self.attempts = 0  # probe motions made and looked at (one whose end was not seen measures nothing)
        self._sum = np.zeros(4)
        self._stalls = 0
        self._last_err = float("inf")

    @property
    def measured(self) -> bool:
        return self.probes > 0

    def __call__(self, obs: Observation, jacobian: np.ndarray | None, arm: Arm) -> np.ndarray:
        if self.vertical is not None:
            return self.hover_mm * self.vertical
        if jacobian is None:
            raise ValueError("a provisional hover goal needs a Jacobian")
        return self.hover_mm * vertical_image_velocity(jacobian, arm)

    def wants_probe(self, error_px: float) -> bool:
        """Measure v when close to a provisional goal; measure (again) when the servo makes
        no progress toward a recalled or measured one: a stale v after a camera moved, or
        image noise in one measurement, leaves the goal slightly out of reach."""
        if self.attempts >= 2 * self.max_probes:
            return False
        if self.vertical is None:
            return error_px < self.probe_below_px
        if self.probes >= self.max_probes:
            return False
        self._stalls = self._stalls + 1 if error_px > 0.8 * self._last_err else 0
        self._last_err = error_px
        return self._stalls >= 2 and error_px > 1.0

    def velocity(self, jacobian: np.ndarray | None, arm: Arm) -> np.ndarray | None:
        """The best estimate of ``v`` now: measured or recalled, else the Jacobian's."""
        if self.vertical is not None:
            return self.vertical
        return None if jacobian is None else vertical_image_velocity(jacobian, arm)

    def probe_lengths(self) -> tuple[float, ...]:
        """The vertical probe motion's lengths to try, in order (mm, up positive): up by
        ``probe_mm`` (away from the object); where that leaves the joint limits, down by
        half of it (the fingers still clear the object's top from the hover). The servo
        makes the first the joint limits allow and looks (:meth:`record_probe`)."""
        return (self.probe_mm, -0.5 * self.probe_mm)

    def record_probe(self, moved_px: np.ndarray | None, dz: float) -> None:
        """A probe motion of ``dz`` mm was made. ``moved_px`` (4,): the gripper's image
        displacement over it, None if its end was not seen (it measures nothing; at most
        ``2 * max_probes`` are tried). v is the mean over the probes measured (a
        recalled v is replaced)."""
        self.attempts += 1
        if moved_px is None:
            return
        self._sum += np.asarray(moved_px, dtype=float) / dz
        self.probes += 1
        self.vertical = self._sum / self.probes
        self._stalls, self._last_err = 0, float("inf")
