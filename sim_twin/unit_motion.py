"""The drive unit's motion commands: joint and Cartesian moves, stored positions, hand, timer.

A mixin of :class:`~sim_twin.unit.DriveUnit` (split from it by responsibility; the
dispatch table finds these ``_cmd_<mnemonic>`` handlers on the class). How the unit
carries motions out:

* joint-interpolated (MJ, DJ, MP, DW, MO, MA, MT, IP, DP, OG): one backend move from
  the start joints to the target joints, taking ``RobotModel.move_duration`` at the SP
  level; MC passes through its positions as one continuous motion;
* NT: the backend is put at the nest at once (``MotionBackend.home``) and the unit stays
  busy for the limit-switch search's time, :func:`movemaster.model.nest_search_seconds`
  from the joints it started at (a [guess] model: J2-J4 to their switches, back off to
  the Z phase, to the nest; then J1/J5), whatever the SP level;
* straight-line (DS, MS): a sequence of joint waypoints along the line
  (:func:`movemaster.arm.straight_line_path`, a few mm apart) handed to the backend as
  one path (:meth:`MotionBackend.move_path`), taking
  :func:`movemaster.arm.straight_line_seconds`. Every waypoint is checked against the
  joint limits, so a line that leaves them is refused whole (error mode II).

Joint limits are checked at every target and waypoint, not along joint-interpolated paths.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from movemaster.arm import JointVector, quantize, straight_line_path, straight_line_seconds
from movemaster.model import nest_search_seconds

from .origin import og_posture

if TYPE_CHECKING:  # pragma: no cover - annotations only
    from movemaster.model import RobotModel

    from .backend import MotionBackend

log = logging.getLogger(__name__)

Pose = tuple[float, float, float, float, float]
#: Decimal digits the unit keeps of a joint angle (its encoders are far finer than the
#: wire's 0.1; Cartesian targets are reached exactly, not rounded to 0.1 deg joints).
JOINT_DIGITS = 6
#: TI counts tenths of a second [guess].
TIMER_UNIT_S = 0.1


class Rejected(Exception):
    """A command the unit refuses: error mode II, no motion."""


def tool_direction(pose: Sequence[float]) -> tuple[float, float, float]:
    """Unit vector along the gripper axis of ``pose`` (pointing away from the flange):
    straight down at pitch -90; its horizontal part points away from the waist axis."""
    x, y, _, p, _ = pose
    w, pr = math.atan2(x, y), math.radians(p)
    return (math.cos(pr) * math.sin(w), math.cos(pr) * math.cos(w), math.sin(pr))


class MotionCommands:
    """Motion handlers; the state they use (``joints``, ``model``, ``backend``, ...) is
    :class:`~sim_twin.unit.DriveUnit`'s."""

    model: RobotModel
    backend: MotionBackend
    joints: JointVector
    positions: dict[int, Pose]
    settings: Any
    clock: Any
    homed: bool
    speed_level: int
    high_accel: bool
    gripper_open: bool
    busy_until: float
    origin_joints: JointVector | None
    current_position: int | None
    _elapse: Any

    # -- helpers ----------------------------------------------------------------------
    @property
    def pose(self) -> Pose:
        """Forward kinematics of :attr:`joints` at the current tool length (WH)."""
        return self.model.forward(self.joints)

    def _require_nest(self) -> None:
        if self.settings.motion_requires_nest and not self.homed:
            raise Rejected("no motion before NT (nesting)")

    def _check(self, joints: Sequence[float]) -> JointVector:
        """``joints`` as the unit keeps them, or LimitError outside a joint range."""
        target: JointVector = tuple(round(float(j), JOINT_DIGITS) + 0.0 for j in joints)  # type: ignore[assignment]
        self.model.check_joints(target, margin=0.0)
        return target

    def _ik(self, pose: Sequence[float]) -> JointVector:
        x, y, z, p, r = pose
        return self._check(self.model.inverse(x, y, z, p, r, check=False))

    def _stored(self, n: int) -> Pose:
        try:
            return self.positions[int(n)]
        except KeyError:
            raise Rejected(f"position {n} is not defined") from None

    def _duration(self, start: Sequence[float], target: Sequence[float]) -> float:
        delta = [b - a for a, b in zip(start, target)]
        return self.model.move_duration(delta, self.speed_level, self.high_accel)

    def _elapse_from(self, t0: float, seconds: float) -> None:
        """A motion started at ``t0`` takes ``seconds``: note its end and let it pass."""
        self.busy_until = max(self.busy_until, t0 + max(0.0, seconds))
        self._elapse(t0, seconds)

    def _move_to(self, target: JointVector) -> None:
        self._move_path([target])

    def _move_path(self, waypoints: Sequence[JointVector]) -> None:
        """One continuous joint-interpolated motion through ``waypoints`` (checked).

        Its duration is that of a joint move over each joint's total travel; the
        segments share it in proportion to their own durations.
        """
        points = [self.joints, *waypoints]
        segs = [self._duration(a, b) for a, b in zip(points, points[1:])]
        travel = [sum(abs(b[j] - a[j]) for a, b in zip(points, points[1:])) for j in range(5)]
        total = self.model.move_duration(travel, self.speed_level, self.high_accel)
        seg_sum = sum(segs)
        for a, b, d in zip(points, points[1:], segs):
            duration = total * d / seg_sum if seg_sum > 0 else 0.0
            t0 = self.clock.now()
            if a != b:
                self.backend.move(a, b, duration)
            self.joints = b
            self._elapse_from(t0, duration)

    def _straight_to(self, end_pose: Sequence[float], min_segments: int = 1) -> list[JointVector]:
        """The checked joint path of a straight line from here to ``end_pose``."""
        return straight_line_path(self.model, self.joints, end_pose, margin=0.0, min_segments=min_segments)

    def _move_straight(self, path: Sequence[JointVector]) -> None:
        """Carry a straight-line ``path`` (from :meth:`_straight_to`) out as one motion:
        the segments share the straight-line duration by their length along the line."""
        duration = straight_line_seconds(self.model, path, self.speed_level, self.high_accel)
        tips = [self.model.forward(q)[:3] for q in path]
        lengths = [math.dist(a, b) for a, b in zip(tips, tips[1:])]
        total = sum(lengths)
        n = len(lengths)
        shares = [duration * (d / total if total > 0 else 1.0 / n) for d in lengths]
        t0 = self.clock.now()
        self.backend.move_path(list(path), shares)
        self.joints = path[-1]
        self._elapse_from(t0, duration)

    def _hand(self, open_: bool) -> None:
        t0 = self.clock.now()
        self.backend.gripper(open_, self.model.gripper_seconds)
        self.gripper_open = open_
        self._elapse_from(t0, self.model.gripper_seconds)

    def _with_hand(self, hand: str | None, move: Any, *args: Any) -> None:
        if hand is not None and self.settings.hand_before_move:
            self._hand(hand == "O")
        move(*args)
        if hand is not None and not self.settings.hand_before_move:
            self._hand(hand == "O")

    # -- joint moves ------------------------------------------------------------------
    def _cmd_mj(self, *delta: float) -> None:
        self._require_nest()
        self._move_to(self._check([a + d for a, d in zip(self.joints, delta)]))

    def _cmd_dj(self, joint: int, degrees: float) -> None:
        if self.settings.dj_requires_nest:
            self._require_nest()
        target = list(self.joints)
        target[int(joint) - 1] += degrees
        self._move_to(self._check(target))

    def _cmd_mp(self, x: float, y: float, z: float, p: float, r: float) -> None:
        self._require_nest()
        self._move_to(self._ik((x, y, z, p, r)))

    def _cmd_dw(self, dx: float, dy: float, dz: float) -> None:
        self._require_nest()
        x, y, z, p, r = self.pose
        self._move_to(self._ik((x + dx, y + dy, z + dz, p, r)))

    def _cmd_ds(self, dx: float, dy: float, dz: float) -> None:
        self._require_nest()
        x, y, z, p, r = self.pose
        self._move_straight(self._straight_to((x + dx, y + dy, z + dz, p, r)))

    # -- stored positions -------------------------------------------------------------
    def _to_position(self, n: int, pose: Sequence[float], hand: str | None) -> None:
        target = self._ik(pose)
        self._with_hand(hand, self._move_to, target)
        self.current_position = int(n)

    def _cmd_mo(self, n: int, hand: str | None = None) -> None:
        self._require_nest()
        self._to_position(n, self._stored(n), hand)

    def _cmd_ms(self, n: int, k: int, hand: str | None = None) -> None:
        self._require_nest()
        path = self._straight_to(self._stored(n), min_segments=int(k) + 1)
        self._with_hand(hand, self._move_straight, path)
        self.current_position = int(n)

    def _cmd_mc(self, a: int, b: int) -> None:
        self._require_nest()
        step = 1 if b >= a else -1
        slots = range(int(a), int(b) + step, step)
        self._move_path([self._ik(self._stored(n)) for n in slots])
        self.current_position = int(b)

    def _cmd_ma(self, a: int, b: int, hand: str | None = None) -> None:
        self._require_nest()
        base, offset = self._stored(a), self._stored(b)
        self._to_position(a, [u + v for u, v in zip(base, offset)], hand)

    def _cmd_mt(self, a: int, mm: float, hand: str | None = None) -> None:
        self._require_nest()
        pose = list(self._stored(a))
        for i, d in enumerate(tool_direction(pose)):
            pose[i] += mm * d
        self._to_position(a, pose, hand)

    def _step_position(self, up: bool) -> None:
        self._require_nest()
        here = self.current_position
        slots = sorted(self.positions)
        if here is None:
            candidates = slots[:1]
        else:
            candidates = [n for n in slots if n > here] if up else [n for n in reversed(slots) if n < here]
        if not candidates:
            raise Rejected(f"no defined position {'above' if up else 'below'} {here}")
        n = candidates[0]
        self._to_position(n, self.positions[n], None)

    def _cmd_ip(self) -> None:
        self._step_position(up=True)

    def _cmd_dp(self) -> None:
        self._step_position(up=False)

    # -- origin, nest, hand, timer ----------------------------------------------------
    def _cmd_nt(self) -> None:
        target = quantize(self.model.nest_joints_deg)
        duration = nest_search_seconds(self.model, self.joints)
        log.debug("%s: NT searches its limit switches and Z phases for %.2f s", getattr(self, "name", "unit"),
                  duration)
        t0 = self.clock.now()
        self.backend.home(target)
        self.joints = target
        self.homed = True
        self._elapse_from(t0, duration)

    def _cmd_og(self) -> None:
        self._require_nest()
        origin = og_posture(self.settings.og_target, self.origin_joints, self.settings.origin_joints,
                            self.model.nest_joints_deg)  # sim_twin.origin: the sources disagree
        self._move_to(self._check(origin))

    def _cmd_ho(self) -> None:
        if not self.settings.ho_allowed:
            raise Rejected("HO is refused with DIP switch SW1 bit 4 down (ControllerSettings.ho_allowed)")
        self._require_nest()
        self.origin_joints = self.joints

    def _cmd_go(self) -> None:
        self._hand(True)

    def _cmd_gc(self) -> None:
        self._hand(False)

    def _cmd_ti(self, tenths: int) -> None:
        self._elapse_from(self.clock.now(), int(tenths) * TIMER_UNIT_S)


__all__ = ["JOINT_DIGITS", "MotionCommands", "Rejected", "TIMER_UNIT_S", "tool_direction"]
