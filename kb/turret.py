"""The observer of cameras that ride on the waist (:class:`TurretObserver`)."""

from __future__ import annotations

import numpy as np

from movemaster.arm import Arm
from vision.observation import Observation, Observer, ObserverWrapper


class TurretObserver(ObserverWrapper):
    """The observer, told when a motion changed a target's distance from the cameras.

    The cameras ride on the waist, so a waist turn changes the object's distance from
    them and with it its size in the images (on the realistic rig its area fell to 0.70
    over the recall motion's 25-29 degrees), and a long motion of the tool in the
    turret's frame (a lift to look past the hand) changes the marker's (its radius grew
    by a quarter over an 80 mm lift in camera 1 of the realistic rig). The vision learns
    a target's size from its recent views to flag a partly hidden one or a look-alike;
    after such a motion it flagged the whole target: the approach looked for the
    object from above in a third of the grasps, and a grasp ended on a marker of the
    "wrong" radius. So before each observation the observer is told of a depth change
    (:meth:`Observer.depth_changed`) of the object when the waist is ``waist_deg`` or
    more from where it was last seen in both cameras, and of the gripper when the tool
    point, in the turret's frame, is ``tool_mm`` or more from where it was last seen
    (the arm's own kinematics, not a camera model). Everything else passes through.
    """

    #: A waist turn of this much or more since the object's last sighting is told to
    #: the vision (deg): about 4 % of the object's image area at 1.2 % per degree, well
    #: inside the 30 % at which a smaller view counts as partly hidden.
    WAIST_DEG = 3.0
    #: A tool motion of this much or more in the turret's frame since the marker's last
    #: sighting is told to the vision (mm): half the lifts that look past the hand, and
    #: about 8 % of the marker's radius at the realistic rig's nearer camera, inside its
    #: 25 % radius check; servo steps near the goal stay below it.
    TOOL_MM = 40.0

    def __init__(self, inner: Observer, arm: Arm, waist_deg: float = WAIST_DEG, tool_mm: float = TOOL_MM) -> None:
        super().__init__(inner)
        self.arm, self.waist_deg, self.tool_mm = arm, waist_deg, tool_mm
        self._waist: float | None = None  # the waist at the object's last sighting in both cameras
        self._tool: np.ndarray | None = None  # the tool point (turret frame) at the marker's last sighting
        #: Observations made through it (the grasp cycle counts its looks by this).
        self.looks = 0

    def _tool_point(self) -> np.ndarray:
        """The tool point in the turret's frame (the waist at 0: the cameras turn with it)."""
        q = list(self.arm.joints)
        q[0] = 0.0
        return np.array(self.arm.model.forward(q)[:3])

    def observe(self) -> Observation:
        waist = float(self.arm.joints[0])
        tool = self._tool_point()
        if self._waist is not None and abs(waist - self._waist) >= self.waist_deg:
            self.inner.depth_changed("object")
        if self._tool is not None and float(np.linalg.norm(tool - self._tool)) >= self.tool_mm:
            self.inner.depth_changed("gripper")
        obs = self.inner.observe()
        self.looks += 1
        if obs.object.valid:
            self._waist = waist
        if obs.gripper.valid:
            self._tool = tool
        return obs

    def reset(self) -> None:
        self.inner.reset()
        self._waist = None
        self._tool = None
