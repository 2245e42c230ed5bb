"""Where the object is in the images while the gripper hides it (:class:`ObjectMemory`).

One per grasp: the object's track. Whoever runs the grasp owns it and hands it to
every servo run and look that needs it; nothing keeps one of its own.
"""

from __future__ import annotations

import logging

import numpy as np

from vision.observation import Observation

log = logging.getLogger(__name__)


class ObjectMemory:
    """Bridges gaps in the object's detection while the arm moves around it.

    The object is at rest in the world and the cameras turn with the waist, so between
    two sightings it moves in the images only by the waist motion: by ``-J[:, 0]`` per
    degree (J is the Jacobian of d = G - O; the gripper does not move in the images when
    the waist turns). A camera that does not see the object validly (the gripper or a
    finger in front of it) gets the object's last valid position in that camera carried
    over the whole waist motion since, with the Jacobian of now (not step by step, which
    would add up every step's error of the Jacobians along the way). Only for the
    object: the gripper is what is being controlled and must be seen. ``carried``: the
    last point given was carried in a camera (the servo looks again from above when it
    stalls on one).
    """

    def __init__(self) -> None:
        self.forget()

    #: A camera that sees the object again after carrying it, the waist turned less than
    #: REJOIN_WAIST_DEG since its last sighting there (the carry is then all but exact),
    #: and the sighting more than REJOIN_PX from the carried point, is still carried: the
    #: object half under the fingers passes the detector's occlusion checks now and then
    #: (solidity just at its 0.9), its centroid 2-3 px toward the visible part, and the
    #: grasp servo chased the flicker until its motions ran out (the held-out lab scene).
    REJOIN_PX = 1.0
    REJOIN_WAIST_DEG = 2.0

    def forget(self) -> None:
        """Nothing seen yet (a new grasp)."""
        self.point: np.ndarray | None = None  # the object's last point, carried where hidden
        self.bridged = 0  # points carried since the last forget
        self.carried = False
        #: The largest waist turn (deg) the last point was carried over in a camera (0:
        #: seen in both, or carried at the waist it was seen at, which is exact).
        self.carry_deg = 0.0
        self._seen: list[tuple[np.ndarray, float] | None] = [None, None]  # per camera: last valid (u, v), waist
        self._hidden = [False, False]  # per camera: carried at the last update

    def object_point(self, obs: Observation, waist: float, jacobian: np.ndarray | None, *, update: bool = True) -> np.ndarray:
        o = np.array(obs.object.as_list(), dtype=float)
        missing = [c for c in (0, 1) if not obs.object.valid_in(c)]
        if jacobian is not None:
            for c in (0, 1):
                seen = self._seen[c]
                if c in missing or not self._hidden[c] or seen is None or abs(waist - seen[1]) >= self.REJOIN_WAIST_DEG:
                    continue
                if float(np.linalg.norm(o[2 * c : 2 * c + 2] - self._carried(c, waist, jacobian))) > self.REJOIN_PX:
                    missing.append(c)  # still partly hidden, as far as can be told
        if missing:
            if any(self._seen[c] is None for c in missing) or jacobian is None:
                obs.object.point("object")  # raises NotVisibleError with the reasons
            for c in missing:
                o[2 * c : 2 * c + 2] = self._carried(c, waist, jacobian)  # type: ignore[arg-type]  # checked just above
            self.bridged += update
            log.debug("object not seen by camera(s) %s (%s): position carried over the waist motion", [c + 1 for c in missing], obs.object.reasons)
        if update:
            self.point, self.carried = o, bool(missing)
            self.carry_deg = max((abs(waist - self._seen[c][1]) for c in missing), default=0.0)  # type: ignore[index]
            for c in (0, 1):
                self._hidden[c] = c in missing
                if c not in missing:
                    self._seen[c] = (o[2 * c : 2 * c + 2].copy(), waist)
        return o

    def _carried(self, c: int, waist: float, jacobian: np.ndarray) -> np.ndarray:
        """Camera ``c``'s last valid sighting carried over the waist motion since, with
        ``jacobian`` (the object moves by -J[:, 0] per degree)."""
        seen, at = self._seen[c]  # type: ignore[misc]
        return seen - np.asarray(jacobian)[2 * c : 2 * c + 2, 0] * (waist - at)

    def difference(self, obs: Observation, waist: float, jacobian: np.ndarray | None, *, update: bool = True) -> np.ndarray:
        """d = G - O with gaps in the object's detection bridged (``update``: remember O)."""
        return obs.gripper.point("gripper") - self.object_point(obs, waist, jacobian, update=update)
