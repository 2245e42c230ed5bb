"""Where a motion of the twin needs physics: nothing can touch along it, or something can.

Stepping the dynamics at 240 Hz costs most of a campaign's time, and most motions are
in free space, where stepping changes nothing: the motors track their set-points to
~0.001 deg and every other body rests. :class:`FreeSpace` says how far along a motion
the arm (gripper and fingers included) stays at least ``margin`` away from every other
body (the table, the object, the distractors), using PyBullet's closest-point queries
along the path; up to there the twin may move the arm kinematically (joint states set
to the set-points), and from there on it steps the physics.

The check is conservative, not sampled at a guessed spacing: every point of the arm
moves at most ``sum(|dq_i| * lever_i)`` metres for joint changes ``dq``
(:attr:`FreeSpace.lever`, from the link frames and collision boxes), and the distance
between the arm and a body changes no faster than its points move. From a configuration at distance d,
the path may advance until the bound of its travel reaches ``d - margin`` before the
next query (conservative advancement), so no configuration between two queries comes
closer than ``margin``. Near bodies the queries get denser; in open space one query
with a long enough range covers the whole motion.

Kinematic moves also need the world at rest (:meth:`FreeSpace.at_rest`): the object
not moving (a released object still rocking, a falling one), the fingers not moving,
the arm where it was commanded (not pushed off by a contact). Only what moves along a
path needs the clearance: a finger that stays at its target beside the object while
the other one opens needs only to be at rest.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

#: Default clearance (mm) the arm keeps from every other body along a kinematic motion.
MARGIN_MM = 5.0
#: Closest-point queries look no farther than this (m): beyond, the path advances in steps.
QUERY_RANGE_M = 0.3
#: A query closer than margin + this (m) ends the free part (no creeping in tiny steps).
MIN_ADVANCE_M = 5e-4
#: Queries one check may make before it gives up (the rest counts as not free).
MAX_QUERIES = 200
#: At rest: the object's speed (m/s) and turn rate (rad/s), the fingers' speed (m/s) and
#: the arm's offset from its commanded joints (rad) and joint speed (rad/s) below these.
REST_SPEED_M_S = 2e-3
REST_TURN_RAD_S = 0.05
REST_JOINT_RAD = 1e-3
REST_JOINT_RAD_S = 0.01


class Path(Protocol):
    """What :meth:`FreeSpace.free_until` walks: a parameter from its start to ``end``;
    ``links``: the arm links that move along it (None: all); ``nearly``: links that move
    by at most so many metres (they must stay clear by more than that)."""

    end: float
    links: Sequence[int] | None
    nearly: dict[int, float]

    def config(self, u: float) -> tuple[np.ndarray | None, np.ndarray | None]: ...

    def bound(self, u0: float, u1: float) -> float: ...

    def advance(self, u: float, budget: float) -> float: ...


class FreeSpace:
    """Free-space checks of one arm among ``obstacles()`` (body ids, asked each time:
    distractors and the object may change) in a PyBullet ``client``.

    ``arm_joints``/``finger_joints``: joint indices; ``object_id()``: the body whose rest
    matters (asked each time: a scene may change its object). The caller holds the
    twin's lock: the checks move the arm to sample configurations and put it back before
    they return."""

    def __init__(self, client: Any, arm_id: int, arm_joints: Sequence[int], finger_joints: Sequence[int],
                 object_id: Callable[[], int], obstacles: Callable[[], Sequence[int]], *,
                 margin_mm: float = MARGIN_MM) -> None:
        if not margin_mm > 0:
            raise ValueError(f"the free-space margin must be positive, got {margin_mm!r} mm")
        self.client = client
        self.arm_id = arm_id
        self.arm_joints = list(arm_joints)
        self.finger_joints = list(finger_joints)
        self.all_joints = self.arm_joints + self.finger_joints
        self.object_id = object_id
        self.obstacles = obstacles
        self.margin = margin_mm * 1e-3
        #: Metres any point of the arm can move per radian of each arm joint.
        self.lever = self._levers()
        #: Closest-point queries made so far (for benchmarks).
        self.queries = 0

    def _levers(self) -> np.ndarray:
        """Per arm joint, an upper bound on any arm point's distance from the joint's axis
        whatever the joints: for the joint's own link, its collision box's corners; for
        each link beyond, the (rigid) distance of the next joint's origin from the axis
        plus the chain of joint-to-joint distances and the farthest box corner of each
        link from its own frame, a finger's travel added to its distance from the hand."""
        c, arm = self.client, self.arm_id
        n = c.getNumJoints(arm)
        states = [c.getLinkState(arm, j, computeForwardKinematics=True) for j in range(n)]
        origin = [np.array(s[4]) for s in states]
        infos = [c.getJointInfo(arm, j) for j in range(n)]
        parent = [info[16] for info in infos]
        corners = []
        for j in range(n):
            lo, hi = c.getAABB(arm, j)
            corners.append(np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]))
        length = []
        for j in range(n):
            p = parent[j]
            base = origin[p] if p >= 0 else np.array(c.getBasePositionAndOrientation(arm)[0])
            extra = max(abs(infos[j][8]), abs(infos[j][9])) if infos[j][2] == 1 else 0.0  # prismatic travel
            length.append(float(np.linalg.norm(origin[j] - base)) + extra)

        def beyond(j: int) -> float:  # farthest point of link j or its descendants from j's origin
            own = float(np.max(np.linalg.norm(corners[j] - origin[j], axis=1)))
            return max([own] + [length[k] + beyond(k) for k in range(n) if parent[k] == j])

        def from_axis(j: int) -> float:
            rot = np.array(c.getMatrixFromQuaternion(states[j][5])).reshape(3, 3)
            axis = rot @ np.array(infos[j][13], dtype=float)
            axis /= np.linalg.norm(axis)

            def dist(points: np.ndarray) -> np.ndarray:
                rel = np.atleast_2d(points) - origin[j]
                return np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)

            own = float(np.max(dist(corners[j])))
            extra = max([0.0] + [length[k] - float(np.linalg.norm(origin[k] - origin[j])) for k in range(n) if parent[k] == j])
            return max([own] + [float(dist(origin[k])[0]) + extra + beyond(k) for k in range(n) if parent[k] == j])

        return np.array([from_axis(j) for j in self.arm_joints])

    # -- the world's state --------------------------------------------------------------
    def at_rest(self, commanded_rad: Sequence[float], velocity_rad_s: Sequence[float] | None = None, *,
                fingers: bool = True) -> bool:
        """Nothing moves that the dynamics would move on: the object still, the fingers
        still (unless not ``fingers``: a gripper action moves them), the arm at
        ``commanded_rad`` (physical radians) with ``velocity_rad_s`` (default still)."""
        c = self.client
        v, w = c.getBaseVelocity(self.object_id())
        if np.linalg.norm(v) > REST_SPEED_M_S or np.linalg.norm(w) > REST_TURN_RAD_S:
            return False
        states = c.getJointStates(self.arm_id, self.all_joints)
        na = len(self.arm_joints)
        if fingers and any(abs(s[1]) > REST_SPEED_M_S for s in states[na:]):
            return False
        qd = np.zeros(na) if velocity_rad_s is None else velocity_rad_s
        return all(abs(s[0] - q) <= REST_JOINT_RAD and abs(s[1] - dq) <= REST_JOINT_RAD_S
                   for s, q, dq in zip(states[:na], commanded_rad, qd))

    def clearance(self, reach: float = QUERY_RANGE_M, links: Sequence[int] | None = None) -> float:
        """Least distance (m) between the arm's ``links`` (default: every moving one; the
        fixed base on the table is left out) and any obstacle now, or ``reach`` if
        nothing is that close."""
        best = reach
        for body in self.obstacles():
            for p in self.client.getClosestPoints(self.arm_id, body, reach):
                if p[3] >= 0 and p[8] < best and (links is None or p[3] in links):
                    best = p[8]
        self.queries += 1
        return best

    # -- along a path -------------------------------------------------------------------
    def free_until(self, path: Path, start: float = 0.0) -> float:
        """How far (path parameter, ``start`` .. ``path.end``) the arm keeps the margin;
        ``path.end`` if all the way. The joint states are restored before returning."""
        c, arm = self.client, self.arm_id
        for link, travel in path.nearly.items():  # what barely moves must not reach anything
            if self.clearance(travel + MIN_ADVANCE_M, [link]) <= travel:
                return start
        saved = c.getJointStates(arm, self.all_joints)
        u = start
        try:
            for _ in range(MAX_QUERIES):
                q_arm, q_fingers = path.config(u)
                if q_arm is not None:
                    c.resetJointStatesMultiDof(arm, self.arm_joints, [[float(v)] for v in q_arm])
                if q_fingers is not None:
                    c.resetJointStatesMultiDof(arm, self.finger_joints, [[float(v)] for v in q_fingers])
                left = path.bound(u, path.end)
                d = self.clearance(min(QUERY_RANGE_M, self.margin + left + MIN_ADVANCE_M), path.links)
                if d > self.margin + left:
                    return path.end
                if d < self.margin + MIN_ADVANCE_M:
                    return u
                u = path.advance(u, d - self.margin)
                if u >= path.end:
                    return path.end
            return u
        finally:
            c.resetJointStatesMultiDof(arm, self.all_joints, [[s[0]] for s in saved], targetVelocities=[[s[1]] for s in saved])


__all__ = ["MARGIN_MM", "QUERY_RANGE_M", "FreeSpace", "Path"]
