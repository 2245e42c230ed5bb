"""The ``Arm`` interface: the contract the grasp controller programs against.

Backends (the serial :class:`~movemaster.driver.MovemasterArm`, the in-process PyBullet
``TwinArm``) implement the small ``_do_*`` methods; this base class owns what they all
share: the homing gate, the host's joint count, the safety checks (joint limits with a
margin, a cap on one move, a speed cap) and the vertical-gripper rule.

Motions block until the arm has finished them. Connecting never moves the arm; the
first motion needs :meth:`Arm.home` (NT), as on the real drive unit whose encoders are
incremental.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType

from .errors import LimitError, NotConnectedError, NotHomedError
from .model import (
    GRIP_FORCE_RANGE,
    GRIP_TIME_RANGE,
    N_JOINTS,
    POWER_ON_SPEED_LEVEL,
    RESOLUTION,
    TOOL_LENGTH_RANGE_MM,
    RobotModel,
    check_speed_level,
)

log = logging.getLogger(__name__)

JointVector = tuple[float, float, float, float, float]


@dataclass(frozen=True)
class Pose:
    """Tool-point pose as WH reports it: mm and degrees."""

    x: float
    y: float
    z: float
    pitch: float
    roll: float

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return (self.x, self.y, self.z, self.pitch, self.roll)

    def distance_mm(self, other: Pose) -> float:
        """Euclidean distance of the tool points."""
        return ((self.x - other.x) ** 2 + (self.y - other.y) ** 2 + (self.z - other.z) ** 2) ** 0.5

    def mismatch(self, other: Pose) -> tuple[float, float]:
        """(tool-point distance in mm, largest pitch or roll difference in degrees)."""
        return self.distance_mm(other), max(angle_diff(self.pitch, other.pitch), angle_diff(self.roll, other.roll))


def angle_diff(a: float, b: float) -> float:
    """Smallest difference of two angles in degrees (0..180)."""
    return abs((a - b + 180.0) % 360.0 - 180.0)


def quantize(values: Sequence[float]) -> JointVector:
    """Round to the wire's 0.1 resolution (what the controller will really execute)."""
    out = tuple(round(float(v) / RESOLUTION) * RESOLUTION for v in values)
    return tuple(0.0 if abs(v) < 1e-12 else round(v, 1) for v in out)  # type: ignore[return-value]


#: Spacing of the joint waypoints that carry a straight-line move (DS, MS), mm along the
#: line and degrees of pitch or roll: the chord between two waypoints strays from the line
#: by well under 0.1 mm at this spacing (an emulator choice, not a fact of the unit).
STRAIGHT_STEP_MM = 5.0
STRAIGHT_STEP_DEG = 5.0
#: A straight-line move takes this multiple of the joint-interpolated move between the
#: same end points [guess]: the unit interpolates in Cartesian space at a lower speed.
STRAIGHT_LINE_TIME_FACTOR = 1.5
#: Two waypoints of a straight line whose joints differ by more than this are a jump of
#: the inverse kinematics (a singularity on the line), degrees.
STRAIGHT_MAX_JOINT_STEP_DEG = 20.0


def straight_line_path(model: RobotModel, start: Sequence[float], end_pose: Sequence[float], *,
                       margin: float | None = 0.0, min_segments: int = 1) -> list[JointVector]:
    """Joint waypoints along the straight line from the tool point of ``start`` (joints)
    to ``end_pose`` (x, y, z, pitch, roll), pitch and roll interpolated linearly.

    The list starts with ``start`` and ends with the joints of ``end_pose``; the number
    of segments is a multiple of ``min_segments`` (MS: its intermediate points are among
    the waypoints). Raises
    :class:`LimitError` if a waypoint is out of reach or outside the joint limits (less
    ``margin``; the model's margin if None), or if the line passes a singularity.
    """
    a = model.forward(start)
    b = tuple(float(v) for v in end_pose)
    length = sum((b[i] - a[i]) ** 2 for i in range(3)) ** 0.5
    turn = max(abs(b[3] - a[3]), abs(b[4] - a[4]))
    n = max(math.ceil(length / STRAIGHT_STEP_MM), math.ceil(turn / STRAIGHT_STEP_DEG), 1)
    k = max(1, int(min_segments))
    n = k * math.ceil(n / k)  # a multiple of min_segments: MS's intermediate points are waypoints
    path: list[JointVector] = [_exact(start)]
    for i in range(1, n + 1):
        x, y, z, p, r = (a[k] + (b[k] - a[k]) * i / n for k in range(5))
        try:
            joints = _exact(model.inverse(x, y, z, p, r, check=False))
            model.check_joints(joints, margin=margin)
        except LimitError as exc:
            raise LimitError(f"the straight line to ({b[0]:.1f}, {b[1]:.1f}, {b[2]:.1f}) mm leaves the "
                             f"{model.name}'s range at ({x:.1f}, {y:.1f}, {z:.1f}) mm: {exc}") from None
        jump = max(abs(u - v) for u, v in zip(joints, path[-1]))
        if jump > STRAIGHT_MAX_JOINT_STEP_DEG:
            raise LimitError(f"the straight line to ({b[0]:.1f}, {b[1]:.1f}, {b[2]:.1f}) mm passes a singularity "
                             f"near ({x:.1f}, {y:.1f}, {z:.1f}) mm (a joint jumps {jump:.0f} deg)")
        path.append(joints)
    return path


def straight_line_seconds(model: RobotModel, path: Sequence[Sequence[float]], level: int,
                          high_accel: bool = True) -> float:
    """Duration of a straight-line move along the joint ``path`` at SP ``level``:
    :data:`STRAIGHT_LINE_TIME_FACTOR` times the joint move between its end points, and
    never less than a joint move over every joint's travel along the path."""
    direct = [b - a for a, b in zip(path[0], path[-1])]
    travel = [sum(abs(q[j] - p[j]) for p, q in zip(path, path[1:])) for j in range(N_JOINTS)]
    return max(STRAIGHT_LINE_TIME_FACTOR * model.move_duration(direct, level, high_accel),
               model.move_duration(travel, level, high_accel))


def _exact(values: Sequence[float]) -> JointVector:
    """Joint angles as the drive unit holds them: no wire rounding, float noise removed.

    The controller computes the joints of a Cartesian move (MP, DW) at its own
    resolution and adds relative increments to them, so the host's count must not round
    them to 0.1 deg (that drifts by up to ~1 mm at the tool and trips the WH check).
    """
    return tuple(0.0 if abs(v) < 1e-9 else round(float(v), 6) for v in values)  # type: ignore[return-value]


class Arm(ABC):
    """A Movemaster arm, real or simulated. Use as a context manager."""

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        self._joints: JointVector | None = None
        self._speed_level = POWER_ON_SPEED_LEVEL
        self._high_accel = True
        self._connected = False
        self._gripper_open: bool | None = None

    # -- life cycle -----------------------------------------------------------------
    def connect(self) -> None:
        """Open the connection. Never moves the arm."""
        if not self._connected:
            self._gripper_open = None  # whatever the hand did before this connection is not known
            self._do_connect()
            self._connected = True

    def close(self) -> None:
        """Finish any motion in progress and release the connection. Idempotent."""
        if self._connected:
            try:
                self._do_close()
            finally:
                self._connected = False

    def __enter__(self) -> Arm:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def homed(self) -> bool:
        return self._joints is not None

    @property
    def joints(self) -> JointVector:
        """The host's joint count (degrees): from NT plus every move sent since."""
        if self._joints is None:
            raise NotHomedError("the arm has not been homed (NT): joint angles are unknown")
        return self._joints

    @property
    def speed_level(self) -> int:
        return self._speed_level

    @property
    def gripper_commanded_open(self) -> bool | None:
        """What this host last made the hand do on this connection: True after GO, False
        after GC (or an MO with a hand), None before either, or after one that failed.
        The unit cannot report it (no read-back), so this holds only while nothing else
        drives the hand (a teaching box, a stored program run)."""
        return self._gripper_open

    # -- motions --------------------------------------------------------------------
    def home(self) -> JointVector:
        """Nest (NT): drive to the mechanical origin; the joint count starts there."""
        self._require_connected()
        self._do_home()
        self._joints = quantize(self.model.nest_joints_deg)
        log.info("homed %s at %s", self.model.name, self._joints)
        return self._joints

    def move_joints(self, delta: Sequence[float]) -> JointVector:
        """Relative joint move (MJ) by ``delta`` degrees; returns the delta sent.

        Refused with :class:`LimitError` before anything is sent if the target leaves
        the joint limits (less the margin), a joint would move more than the cap, the
        target tool point leaves the workspace box, or the hand (fingertips included)
        reaches below the workspace floor at the target or anywhere on the
        joint-interpolated path (:meth:`RobotModel.check_joint_path`). Refused, not
        rerouted: the arm moves only as the caller asked, and the caller decides how to
        go round (as a user of the real unit's MJ must).
        """
        d, target = self._joint_target(delta)
        if any(d):
            self._do_move_joints(d, target)
        self._joints = target
        return d

    def _joint_target(self, delta: Sequence[float]) -> tuple[JointVector, JointVector]:
        """The rounded increments and the checked target of a relative joint move."""
        start = self._require_homed()
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in delta):
            raise LimitError(f"joint increments must be finite numbers, got {tuple(delta)!r}")
        over = max((abs(float(v)) for v in delta), default=0.0)
        if over > self.model.max_move_deg + RESOLUTION:  # before rounding: 1e308 deg would overflow it
            raise LimitError(f"a joint increment of {over:.6g} deg exceeds the {self.model.max_move_deg:g} deg cap of one move")
        d = quantize(delta)
        if len(d) != N_JOINTS:
            raise LimitError(f"a joint move needs {N_JOINTS} increments, got {len(d)}")
        big = max(abs(v) for v in d)
        if big > self.model.max_move_deg:
            raise LimitError(f"a joint increment of {big:.1f} deg exceeds the {self.model.max_move_deg:g} deg cap of one move")
        target = _exact([a + b for a, b in zip(start, d)])
        self.model.check_joints(target)
        if any(d):
            self.model.check_workspace(self.model.forward(target)[:3])
            self.model.check_joint_path(start, target)
        return d, target

    def vertical_delta(self, d_waist: float, d_shoulder: float, d_elbow: float) -> JointVector:
        """The 5-joint increment that keeps the gripper vertical (the paper's J3 rule)."""
        return (d_waist, d_shoulder, d_elbow, -(d_shoulder + d_elbow), 0.0)

    def move_vertical(self, d_waist: float, d_shoulder: float, d_elbow: float) -> JointVector:
        """Relative move of waist, shoulder and elbow; wrist pitch keeps the gripper vertical."""
        return self.move_joints(self.vertical_delta(d_waist, d_shoulder, d_elbow))

    def move_to_joints(self, target: Sequence[float]) -> JointVector:
        """Move to absolute joint angles (as one relative MJ from the joint count)."""
        start = self.joints
        return self.move_joints([t - s for t, s in zip(target, start)])

    def move_pose(self, pose: Pose) -> JointVector:
        """Move the tool point to an absolute pose (MP); returns the new joint count.

        MP is joint-interpolated: refused with :class:`LimitError` before anything is sent
        if the hand would pass below the workspace floor on the way (as for MJ)."""
        start = self._require_homed()
        self.model.check_workspace((pose.x, pose.y, pose.z))
        target = _exact(self.model.inverse(pose.x, pose.y, pose.z, pose.pitch, pose.roll, check=False))
        self.model.check_joints(target)
        self.model.check_joint_path(start, target, "the MP move")
        self._do_move_pose(pose, target)
        self._joints = target
        return target

    def move_straight(self, dx: float, dy: float, dz: float) -> JointVector:
        """Move the tool point by increments in a straight line (DS on the serial line;
        DW is the joint-interpolated move by the same increments); returns the new joint
        count.

        The increments are rounded to the wire's resolution first: that is the move the
        drive unit makes, so the host's joint count must follow it, not the request.
        Refused with :class:`LimitError` before anything is sent if the target leaves the
        workspace, or the line leaves the joint limits (less the margin) anywhere."""
        start = self._require_homed()
        dx, dy, dz = quantize((dx, dy, dz))[:3]
        x, y, z, p, r = self.model.forward(start)
        self.model.check_workspace((x + dx, y + dy, z + dz))
        path = straight_line_path(self.model, start, (x + dx, y + dy, z + dz, p, r), margin=None)
        target = path[-1]
        self.model.check_hand_clear(target, "the straight move")  # pitch and roll stay: the hand is lowest at an end
        self._do_move_straight((dx, dy, dz), target)
        self._joints = target
        return target

    # -- gripper and settings ---------------------------------------------------------
    def open_gripper(self) -> None:
        """GO. The state cannot be read back (:attr:`gripper_commanded_open` is what was sent)."""
        self._require_connected()
        self._gripper_open = None
        self._do_gripper(True)
        self._gripper_open = True

    def close_gripper(self) -> None:
        """GC. The state cannot be read back (:attr:`gripper_commanded_open` is what was sent)."""
        self._require_connected()
        self._gripper_open = None
        self._do_gripper(False)
        self._gripper_open = False

    def ensure_gripper_open(self) -> bool:
        """GO unless this host's last hand command on this connection was a GO that
        succeeded (:attr:`gripper_commanded_open`): the hand takes ``gripper_seconds`` to act, and
        every grasp begins with an open hand. True if GO was sent."""
        if self._gripper_open is True and self._connected:
            return False
        self.open_gripper()
        return True

    def set_grip_force(self, start: int, retained: int, start_time: int) -> None:
        """GP: start force 0-15, retained force 0-15, start-force time 0-99."""
        for name, value, (lo, hi) in (("start", start, GRIP_FORCE_RANGE), ("retained", retained, GRIP_FORCE_RANGE),
                                      ("time", start_time, GRIP_TIME_RANGE)):
            if isinstance(value, bool) or not (isinstance(value, int) and lo <= value <= hi):
                raise LimitError(f"grip {name} {value!r} is outside {lo}..{hi}")
        self._require_connected()
        self._do_grip_force(start, retained, start_time)

    def set_speed(self, level: int, high_accel: bool = True) -> None:
        """SP: a speed level (``SPEED_LEVELS``), capped at the model's ``max_speed_level``."""
        check_speed_level(level)
        if level > self.model.max_speed_level:
            raise LimitError(f"speed level {level} exceeds the cap {self.model.max_speed_level}")
        self._require_connected()
        self._do_speed(level, high_accel)
        self._speed_level, self._high_accel = level, high_accel

    def set_tool_length(self, mm: float) -> None:
        """TL: tool length from the flange to the tool point."""
        lo, hi = TOOL_LENGTH_RANGE_MM
        if isinstance(mm, bool) or not isinstance(mm, int | float) or not lo <= mm <= hi:  # also refuses NaN
            raise LimitError(f"tool length {mm!r} mm is outside {lo:g}..{hi:g} mm")
        self._require_connected()
        self._do_tool_length(round(mm, 1))
        self.model = self.model.with_tool_length(round(mm, 1))

    # -- read-outs ------------------------------------------------------------------
    def where(self) -> Pose:
        """WH: the tool-point pose the arm reports."""
        self._require_connected()
        return self._do_where()

    def error_status(self) -> int:
        """ER: 0 ok, 1 error mode I (hardware), 2 error mode II (command)."""
        self._require_connected()
        return self._do_error_status()

    def reset(self) -> None:
        """RS: clear error mode II."""
        self._require_connected()
        self._do_reset()

    # -- helpers --------------------------------------------------------------------
    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnectedError("the arm is not connected")

    def _require_homed(self) -> JointVector:
        self._require_connected()
        if self._joints is None:
            raise NotHomedError("home the arm (NT) before moving it")
        return self._joints

    # -- what a backend implements ---------------------------------------------------------
    @abstractmethod
    def _do_connect(self) -> None: ...

    @abstractmethod
    def _do_close(self) -> None: ...

    @abstractmethod
    def _do_home(self) -> None: ...

    @abstractmethod
    def _do_move_joints(self, delta: JointVector, target: JointVector) -> None: ...

    @abstractmethod
    def _do_move_pose(self, pose: Pose, target: JointVector) -> None: ...

    @abstractmethod
    def _do_move_straight(self, delta_xyz: tuple[float, float, float], target: JointVector) -> None: ...

    @abstractmethod
    def _do_gripper(self, open_: bool) -> None: ...

    @abstractmethod
    def _do_grip_force(self, start: int, retained: int, start_time: int) -> None: ...

    @abstractmethod
    def _do_speed(self, level: int, high_accel: bool) -> None: ...

    @abstractmethod
    def _do_tool_length(self, mm: float) -> None: ...

    @abstractmethod
    def _do_where(self) -> Pose: ...

    @abstractmethod
    def _do_error_status(self) -> int: ...

    @abstractmethod
    def _do_reset(self) -> None: ...
