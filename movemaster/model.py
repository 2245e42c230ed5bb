"""Robot models: geometry, limits, speeds and serial settings of a Movemaster arm.

Every figure carries its source tag from ``shared/docs/rvm2-protocol.md``:
``[multi]`` several real-arm drivers agree, ``[single]`` one driver, ``[M2]`` RV-M2
retrofit sources (mechanical figures only), ``[guess]`` nobody has confirmed it. Each is
a setting: a TOML file can override any of them (:func:`load_model`).

Joint and frame conventions (used by the driver, the emulator, the twin and the
knowledge base alike):

* Cartesian frame: origin on the waist axis at the base mounting face, +Y ahead with
  the waist at 0, +Z up; waist angle = atan2(x, y) [multi].
* Joints in degrees, order (waist, shoulder, elbow, wrist pitch, wrist roll).
  Shoulder: angle of the upper arm above the horizontal (90 = upright). Elbow: angle of
  the forearm relative to the upper arm (0 = straight, negative = bent down). Wrist
  pitch: relative to the forearm. Pitch P = shoulder + elbow + wrist pitch, so the
  gripper points straight down at P = -90 [single, RV-M1 kinematics].
* The tool point lies ``wrist_to_flange_mm + tool_length_mm`` along the gripper axis
  from the wrist pitch axis; the tool length is what ``TL`` sets.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .errors import LimitError
from .tomlconf import ConfigError, build, check_instance, load_toml, setting

JOINT_NAMES: tuple[str, ...] = ("waist", "shoulder", "elbow", "pitch", "roll")
N_JOINTS = 5
#: Degrees of the vertical-gripper pitch P (gripper pointing down).
PITCH_DOWN_DEG = -90.0
#: Resolution of every number on the wire: 0.1 mm or 0.1 degree [multi].
RESOLUTION = 0.1
#: Speed levels of SP, slowest to fastest [multi].
SPEED_LEVELS = (0, 9)
#: SP level of the drive unit after power-on, before the host sends SP [guess].
POWER_ON_SPEED_LEVEL = 4
#: Fraction of the top speed at each SP level, 0..9: (level + 1) / 10 [guess]. A robot
#: file overrides it (``speed_fractions``), e.g. with what ``rvm2 fit-timing`` measured.
DEFAULT_SPEED_FRACTIONS: tuple[float, ...] = tuple((n + 1) / (SPEED_LEVELS[1] + 1)
                                                   for n in range(SPEED_LEVELS[1] + 1))
#: Tool length range of TL, mm [guess, from memory of the RV-M1 manual].
TOOL_LENGTH_RANGE_MM = (0.0, 300.0)
#: The longest link a model file may give, mm: the RV-M2's longest is 250 mm; 2 m is no
#: desk-top arm, and a link of 1e300 mm overflowed the kinematics into a traceback.
MAX_LINK_MM = 2000.0
#: Joint speeds, accelerations and limits a model file may give (deg/s, deg/s^2, deg):
#: well above any Movemaster's, below where the timing and kinematics overflow.
MAX_JOINT_SPEED_DEG_S = 1.0e4
MAX_JOINT_ACCEL_DEG_S2 = 1.0e6
MAX_JOINT_ANGLE_DEG = 720.0
#: Largest motion of any point of the hand between two samples of a joint-interpolated
#: path (:meth:`RobotModel.check_joint_path`), mm: a dip shallower than this between two
#: samples can go unseen (an emulator choice: a 120-degree waist turn takes ~700 samples).
PATH_SAMPLE_MM = 2.0
#: GP ranges: start force and retained force levels, start-force time [multi].
GRIP_FORCE_RANGE = (0, 15)
GRIP_TIME_RANGE = (0, 99)


def check_speed_level(level: object) -> int:
    """``level`` as an SP level, or :class:`LimitError` outside :data:`SPEED_LEVELS`."""
    lo, hi = SPEED_LEVELS
    if isinstance(level, bool) or not isinstance(level, int) or not lo <= level <= hi:
        raise LimitError(f"speed level {level!r} is outside {lo}..{hi}")
    return level


@dataclass(frozen=True)
class SerialSettings:
    """Line settings of the drive unit's RS-232 port."""

    baudrate: int = setting(9600, gt=0, unit="baud", doc="[multi]; one installation ran 4800")
    bytesize: int = setting(7, ge=5, le=8, unit="bits", doc="[multi]")
    parity: Literal["N", "E", "O"] = setting("E", doc="[multi]")
    stopbits: int = setting(2, ge=1, le=2, doc="[multi]")
    rtscts: bool = setting(True, doc="hardware flow control [multi]")
    line_end: Literal["\r", "\n", "\r\n"] = setting("\r", doc="host -> robot [multi]")
    max_line_length: int = setting(127, ge=2, doc="[guess]")

    @property
    def bits_per_char(self) -> int:
        """Start bit + data bits + parity bit + stop bits."""
        return 1 + self.bytesize + (0 if self.parity == "N" else 1) + self.stopbits

    def wire_seconds(self, n_chars: int) -> float:
        """Time that ``n_chars`` characters take on the wire at this framing."""
        return n_chars * self.bits_per_char / self.baudrate


@dataclass(frozen=True)
class RobotModel:
    """Geometry, limits, speeds and serial settings of one Movemaster model."""

    name: str = setting(doc="model name shown in messages")
    base_to_shoulder_mm: float = setting(gt=0, le=MAX_LINK_MM, unit="mm", doc="base mounting face to shoulder axis")
    shoulder_offset_mm: float = setting(ge=0, le=MAX_LINK_MM, unit="mm", doc="shoulder axis ahead of the waist axis")
    upper_arm_mm: float = setting(gt=0, le=MAX_LINK_MM, unit="mm")
    forearm_mm: float = setting(gt=0, le=MAX_LINK_MM, unit="mm")
    wrist_to_flange_mm: float = setting(ge=0, le=MAX_LINK_MM, unit="mm")
    tool_length_mm: float = setting(ge=TOOL_LENGTH_RANGE_MM[0], le=TOOL_LENGTH_RANGE_MM[1], unit="mm",
                                    doc="flange to tool point (what TL sets)")
    #: (min, max) in degrees per joint, order of :data:`JOINT_NAMES`.
    joint_limits_deg: tuple[tuple[float, float], ...] = setting(ge=-MAX_JOINT_ANGLE_DEG, le=MAX_JOINT_ANGLE_DEG, unit="deg",
                                                                doc="(min, max) per joint")
    #: Maximum joint speed at SP 9, deg/s.
    joint_speed_deg_s: tuple[float, ...] = setting(gt=0, le=MAX_JOINT_SPEED_DEG_S, unit="deg/s",
                                                    doc="per joint at the top SP level")
    #: Joint acceleration at high acceleration (SP n,H), deg/s^2 [guess].
    joint_accel_deg_s2: tuple[float, ...] = setting(gt=0, le=MAX_JOINT_ACCEL_DEG_S2, unit="deg/s^2",
                                                     doc="per joint, SP n,H")
    #: Joint angles after NT (nesting) [guess]: upper arm upright, forearm level,
    #: gripper pointing down.
    nest_joints_deg: tuple[float, ...] = setting((0.0, 90.0, -90.0, -90.0, 0.0), ge=-MAX_JOINT_ANGLE_DEG,
                                              le=MAX_JOINT_ANGLE_DEG, unit="deg", doc="posture after NT")
    #: Kept clear of each joint limit by the driver's safety checks.
    limit_margin_deg: float = setting(1.0, ge=0, unit="deg")
    #: Largest joint change of one relative move the driver sends (safety cap).
    max_move_deg: float = setting(120.0, gt=0, le=MAX_JOINT_ANGLE_DEG, unit="deg")
    #: Highest SP level the driver sends (within :data:`SPEED_LEVELS`).
    max_speed_level: int = setting(SPEED_LEVELS[1], ge=SPEED_LEVELS[0], le=SPEED_LEVELS[1])
    #: Fraction of :attr:`joint_speed_deg_s` at each SP level 0..9 [guess: (level+1)/10].
    speed_fractions: tuple[float, ...] = setting(DEFAULT_SPEED_FRACTIONS, gt=0,
                                                 doc="[guess] fraction of the top joint speed at SP 0..9")
    #: Low acceleration (SP n,L) as a fraction of the high one [guess].
    low_accel_fraction: float = setting(0.5, gt=0, le=1)
    #: Gripper open width and close time [guess].
    gripper_open_mm: float = setting(60.0, gt=0, unit="mm")
    gripper_seconds: float = setting(0.5, ge=0, unit="s")
    #: NT's search (:func:`nest_search_seconds`) [guess]: each joint runs to its limit
    #: switch and back to the nest at this fraction of its top speed.
    nest_search_fraction: float = setting(0.3, gt=0, le=1,
                                          doc="[guess] NT: search speed as a fraction of the top joint speed")
    #: NT: from the switch, back off this far to the encoder's Z phase [guess: a few
    #: degrees, one motor revolution through the gears].
    nest_z_backoff_deg: float = setting(3.0, ge=0, le=90.0, unit="deg",
                                        doc="[guess] NT: back-off from the limit switch to the Z phase")
    #: NT: the back-off's crawl speed [guess].
    nest_z_speed_deg_s: float = setting(10.0, gt=0, le=MAX_JOINT_SPEED_DEG_S, unit="deg/s",
                                        doc="[guess] NT: crawl speed while seeking the Z phase")
    #: Number of stored positions (PD, HE, MO, PR) [multi].
    position_slots: int = setting(629, ge=1)
    #: Lowest z of the hand the host sends a move to, mm [guess]: the base mounting face,
    #: which is the table top. The whole hand is kept above it, from the wrist pitch axis
    #: to the fingertips (:meth:`hand_low_z`), at the end of a move and along its path.
    workspace_floor_mm: float = setting(0.0, unit="mm",
                                        doc="[guess] lowest z of the hand, fingertips included (table top)")
    #: How far the fingertips reach beyond the tool point along the gripper axis, mm
    #: [guess: the standard hand as the twin builds it, whose fingers hang 35 mm below the
    #: tool point of a gripper pointing down].
    finger_reach_mm: float = setting(35.0, ge=0, unit="mm",
                                     doc="[guess] fingertips beyond the tool point along the gripper axis")
    #: The rest of the host's workspace box of the tool point, mm [guess: the reach, no
    #: obstacle known]: x min, x max, y min, y max, z max.
    workspace_box_mm: tuple[float, ...] = setting((-1000.0, 1000.0, -1000.0, 1000.0, 1500.0), unit="mm",
                                                  doc="[guess] x min, x max, y min, y max, z max of the tool point")
    serial: SerialSettings = field(default_factory=SerialSettings)
    sources: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("joint_limits_deg", "joint_speed_deg_s", "joint_accel_deg_s2", "nest_joints_deg"):
            if len(getattr(self, name)) != N_JOINTS:
                raise ConfigError(f"robot model {self.name!r}: {name} needs {N_JOINTS} values, got {len(getattr(self, name))}")
        n_levels = SPEED_LEVELS[1] - SPEED_LEVELS[0] + 1
        if len(self.speed_fractions) != n_levels:
            raise ConfigError(f"robot model {self.name!r}: speed_fractions needs {n_levels} values (SP "
                              f"{SPEED_LEVELS[0]}..{SPEED_LEVELS[1]}), got {len(self.speed_fractions)}")
        check_instance(self, origin=f"robot model {self.name!r}")
        for jname, (lo, hi) in zip(JOINT_NAMES, self.joint_limits_deg):
            if not lo < hi:
                raise ConfigError(f"robot model {self.name!r}: joint_limits_deg of the {jname}: {lo:g}..{hi:g} is empty")
        box = self.workspace_box_mm
        if len(box) != 5 or not (box[0] < box[1] and box[2] < box[3] and self.workspace_floor_mm < box[4]):
            raise ConfigError(f"robot model {self.name!r}: workspace_box_mm needs x min < x max, y min < y max and "
                              f"z max above workspace_floor_mm ({self.workspace_floor_mm:g}), got {box}")

    def check_workspace(self, point: Sequence[float], what: str = "the target") -> None:
        """Raise :class:`LimitError` if the tool point ``point`` (x, y, z) leaves the
        workspace: below :attr:`workspace_floor_mm` or outside :attr:`workspace_box_mm`."""
        x, y, z = (float(v) for v in point[:3])
        x_lo, x_hi, y_lo, y_hi, z_hi = self.workspace_box_mm
        floor = self.workspace_floor_mm
        if z < floor - 1e-9:
            raise LimitError(f"{what} tool point ({x:.1f}, {y:.1f}, {z:.1f}) mm is {floor - z:.1f} mm below the "
                             f"workspace floor z = {floor:g} mm of the {self.name} (workspace_floor_mm)")
        if not (x_lo <= x <= x_hi and y_lo <= y <= y_hi and z <= z_hi):
            raise LimitError(f"{what} tool point ({x:.1f}, {y:.1f}, {z:.1f}) mm is outside the workspace box "
                             f"x {x_lo:g}..{x_hi:g}, y {y_lo:g}..{y_hi:g}, z ..{z_hi:g} mm (workspace_box_mm)")

    def hand_low_z(self, joints: Sequence[float]) -> float:
        """Lowest z of the hand at ``joints``, mm: the wrist pitch axis, or the fingertips
        (:attr:`finger_reach_mm` beyond the tool point) less the open fingers' half gap
        wherever the roll turns it (a tilted gripper's fingers reach lower on one side)."""
        _, s, e, p = (math.radians(j) for j in joints[:4])
        return float(self._hand_low_z(np.array(s), np.array(e), np.array(p)))

    def check_hand_clear(self, joints: Sequence[float], what: str = "the target") -> None:
        """Raise :class:`LimitError` if the hand at ``joints`` reaches below
        :attr:`workspace_floor_mm` (the fingertips hang below the tool point)."""
        low = self.hand_low_z(joints)
        floor = self.workspace_floor_mm
        if low < floor - 1e-9:
            x, y, z = self.forward(joints)[:3]
            raise LimitError(f"{what}: the hand reaches z = {low:.1f} mm, {floor - low:.1f} mm below the workspace "
                             f"floor z = {floor:g} mm of the {self.name} (workspace_floor_mm; the fingertips reach "
                             f"{self.finger_reach_mm:g} mm beyond the tool point at ({x:.1f}, {y:.1f}, {z:.1f}) mm)")

    def joint_path_samples(self, start: Sequence[float], target: Sequence[float]) -> int:
        """Segments that sample the joint-interpolated path from ``start`` to ``target``
        so that no point of the hand moves more than :data:`PATH_SAMPLE_MM` between two
        samples (every joint's turn times the longest lever: shoulder offset, arm, hand
        and fingers)."""
        lever = self.shoulder_offset_mm + self.upper_arm_mm + self.forearm_mm + self.hand_mm + self.finger_reach_mm
        turn = sum(abs(math.radians(b - a)) for a, b in zip(start[:4], target[:4]))
        return max(1, math.ceil(turn * lever / PATH_SAMPLE_MM))

    def lowest_hand_on_path(self, start: Sequence[float], target: Sequence[float]) -> tuple[float, float]:
        """The lowest z of the hand (mm, :meth:`hand_low_z`) on the joint-interpolated path
        from ``start`` to ``target``, end poses included, and how far along it is (0..1)."""
        n = self.joint_path_samples(start, target)
        f = np.arange(n + 1) / n
        q = np.radians(np.asarray(start[:4], dtype=float) + f[:, None] * np.subtract(target[:4], start[:4]))
        lows = self._hand_low_z(q[:, 1], q[:, 2], q[:, 3])  # all samples at once: a grasp checks ~1,000 of them
        i = int(np.argmin(lows))
        return float(lows[i]), float(f[i])

    def _hand_low_z(self, s: np.ndarray, e: np.ndarray, p: np.ndarray) -> np.ndarray:
        """:meth:`hand_low_z` of shoulder, elbow and pitch angles (radians, arrays)."""
        a1, a2, a3 = s, s + e, s + e + p
        wrist_z = self.base_to_shoulder_mm + self.upper_arm_mm * np.sin(a1) + self.forearm_mm * np.sin(a2)
        tips_z = wrist_z + (self.hand_mm + self.finger_reach_mm) * np.sin(a3)
        return np.minimum(wrist_z, tips_z - self.gripper_open_mm / 2.0 * np.abs(np.cos(a3)))

    def check_joint_path(self, start: Sequence[float], target: Sequence[float], what: str = "the move") -> None:
        """Raise :class:`LimitError` if the hand dips below :attr:`workspace_floor_mm`
        anywhere on the joint-interpolated path (MJ, MP, DJ, MO: every joint turns in
        proportion, so the path is ``start + f * (target - start)``, 0 <= f <= 1), the
        end points included. Between two end poses above the table the hand can pass
        well below it (a waist, shoulder and elbow turning together). A hand already below
        the floor may move as long as it goes no lower than it starts (the way out)."""
        self.check_hand_clear(target, what)
        low, f = self.lowest_hand_on_path(start, target)
        delta = [b - a for a, b in zip(start, target)]
        floor = min(self.workspace_floor_mm, self.hand_low_z(start))
        if low < floor - 1e-9:
            x, y, z = self.forward([a + d * f for a, d in zip(start, delta)])[:3]
            table = self.workspace_floor_mm
            raise LimitError(f"{what} is joint-interpolated and its path takes the hand to z = {low:.1f} mm, "
                             f"{table - low:.1f} mm below the workspace floor z = {table:g} mm of the {self.name} "
                             f"(workspace_floor_mm), {f:.0%} of the way, tool point at ({x:.1f}, {y:.1f}, {z:.1f}) mm; "
                             "both end poses are clear: move up first, or in smaller steps")

    # -- limits -------------------------------------------------------------------
    def check_joints(self, joints: Sequence[float], *, margin: float | None = None) -> None:
        """Raise :class:`LimitError` if any joint lies outside its limit (less margin)."""
        m = self.limit_margin_deg if margin is None else margin
        if len(joints) != N_JOINTS:
            raise LimitError(f"expected {N_JOINTS} joint values, got {len(joints)}")
        for name, value, (lo, hi) in zip(JOINT_NAMES, joints, self.joint_limits_deg):
            if not math.isfinite(value):
                raise LimitError(f"{name} angle is not a finite number: {value!r}")
            if value < lo + m - 1e-9 or value > hi - m + 1e-9:
                raise LimitError(
                    f"{name} {value:.1f} deg is outside {lo + m:.1f}..{hi - m:.1f} deg "
                    f"(limit {lo:g}..{hi:g} less a {m:g} deg margin) of the {self.name}"
                )

    def within_limits(self, joints: Sequence[float], *, margin: float | None = None) -> bool:
        """True if :meth:`check_joints` would pass."""
        try:
            self.check_joints(joints, margin=margin)
        except LimitError:
            return False
        return True

    # -- kinematics ---------------------------------------------------------------
    @property
    def hand_mm(self) -> float:
        """Wrist pitch axis to tool point."""
        return self.wrist_to_flange_mm + self.tool_length_mm

    def with_tool_length(self, tool_length_mm: float) -> RobotModel:
        """A copy with another tool length (what TL changes)."""
        return dataclasses.replace(self, tool_length_mm=float(tool_length_mm))

    def forward(self, joints: Sequence[float]) -> tuple[float, float, float, float, float]:
        """Tool-point pose (x, y, z, pitch, roll) in mm and degrees: what WH reports."""
        w, s, e, p, r = (math.radians(j) for j in joints[:5])
        a1, a2, a3 = s, s + e, s + e + p
        radial = (
            self.shoulder_offset_mm
            + self.upper_arm_mm * math.cos(a1)
            + self.forearm_mm * math.cos(a2)
            + self.hand_mm * math.cos(a3)
        )
        z = (
            self.base_to_shoulder_mm
            + self.upper_arm_mm * math.sin(a1)
            + self.forearm_mm * math.sin(a2)
            + self.hand_mm * math.sin(a3)
        )
        return (
            radial * math.sin(w),
            radial * math.cos(w),
            z,
            math.degrees(a3),
            math.degrees(r),
        )

    def tool_point(self, joints: Sequence[float]) -> np.ndarray:
        """The tool point (x, y, z) in mm as an array."""
        return np.array(self.forward(joints)[:3])

    def inverse(
        self,
        x: float,
        y: float,
        z: float,
        pitch_deg: float = PITCH_DOWN_DEG,
        roll_deg: float = 0.0,
        *,
        check: bool = True,
    ) -> tuple[float, float, float, float, float]:
        """Joint angles that put the tool point at (x, y, z) with pitch and roll.

        Elbow-up solution (elbow angle <= 0). Raises :class:`LimitError` when the point
        is out of reach or (with ``check``) the solution leaves the joint limits.
        """
        w = math.atan2(x, y)
        radial = math.hypot(x, y)
        pr = math.radians(pitch_deg)
        wr = radial - self.shoulder_offset_mm - self.hand_mm * math.cos(pr)
        wz = z - self.base_to_shoulder_mm - self.hand_mm * math.sin(pr)
        l1, l2 = self.upper_arm_mm, self.forearm_mm
        d2 = wr * wr + wz * wz
        c = (d2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        if c > 1.0 + 1e-12 or c < -1.0 - 1e-12:
            raise LimitError(f"({x:.1f}, {y:.1f}, {z:.1f}) mm is out of reach of the {self.name}")
        c = max(-1.0, min(1.0, c))
        e = -math.acos(c)
        s = math.atan2(wz, wr) - math.atan2(l2 * math.sin(e), l1 + l2 * math.cos(e))
        sd, ed = math.degrees(s), math.degrees(e)
        joints = (math.degrees(w), sd, ed, pitch_deg - sd - ed, roll_deg)
        if check:
            self.check_joints(joints, margin=0.0)
        return joints

    @staticmethod
    def vertical_joints(waist: float, shoulder: float, elbow: float, roll: float = 0.0) -> tuple[float, float, float, float, float]:
        """The five joints with the wrist pitch that points the gripper straight down
        (pitch P = shoulder + elbow + wrist pitch = :data:`PITCH_DOWN_DEG`): the paper's J3 rule."""
        return (waist, shoulder, elbow, PITCH_DOWN_DEG - shoulder - elbow, roll)

    def inverse_vertical(self, x: float, y: float, z: float, roll_deg: float = 0.0) -> tuple[float, ...]:
        """Joint angles for a tool point with the gripper vertical (pointing down)."""
        return self.inverse(x, y, z, PITCH_DOWN_DEG, roll_deg)

    # -- timing -------------------------------------------------------------------
    def speed_fraction(self, level: int) -> float:
        """Fraction of the maximum joint speed at SP ``level`` (:attr:`speed_fractions`;
        default (level+1)/10 [guess])."""
        check_speed_level(level)
        return self.speed_fractions[level - SPEED_LEVELS[0]]

    def move_duration(self, delta_deg: Sequence[float], level: int, high_accel: bool = True) -> float:
        """Seconds of a joint-interpolated move by ``delta_deg`` at SP ``level``.

        All joints start and stop together; the duration is that of the slowest joint's
        trapezoidal (or triangular) profile at its speed and acceleration.
        """
        return max(
            (
                trapezoid_duration(abs(d), v, a)
                for d, v, a in zip(delta_deg, *self.joint_rates(level, high_accel))
            ),
            default=0.0,
        )

    def joint_rates(self, level: int, high_accel: bool = True) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Per-joint (speeds, accelerations) at SP ``level``."""
        f = self.speed_fraction(level)
        af = 1.0 if high_accel else self.low_accel_fraction
        speeds = tuple(v * f for v in self.joint_speed_deg_s)
        accels = tuple(a * af for a in self.joint_accel_deg_s2)
        return speeds, accels


#: NT searches in two groups of joints, one after the other: shoulder, elbow and wrist
#: pitch first, then waist and wrist roll (joint indices) [single: the issue's sources].
NEST_SEARCH_GROUPS: tuple[tuple[int, ...], ...] = ((1, 2, 3), (0, 4))


def nest_switch_deg(model: RobotModel) -> tuple[float, ...]:
    """Where each joint's limit switch sits [guess]: at the joint limit nearer the nest
    posture (the upper one on a tie)."""
    out = []
    for (lo, hi), q in zip(model.joint_limits_deg, model.nest_joints_deg):
        out.append(float(hi) if hi - q <= q - lo else float(lo))
    return tuple(out)


@dataclass(frozen=True)
class NestPhase:
    """One phase of NT's search: ``joints`` (indices) doing ``what`` for ``seconds``."""

    joints: tuple[int, ...]
    what: str
    seconds: float


def nest_search_phases(model: RobotModel, start: Sequence[float]) -> list[NestPhase]:
    """NT's search from joint angles ``start``, phase by phase [guess model].

    For each group of :data:`NEST_SEARCH_GROUPS` in turn, its joints together: run to
    the limit switch (:func:`nest_switch_deg`) at the search speed
    (``nest_search_fraction`` of the top speed, the joint's acceleration: a trapezoid),
    back off ``nest_z_backoff_deg`` to the encoder's Z phase at ``nest_z_speed_deg_s``,
    then go to the nest posture at the search speed. A phase lasts as long as its
    slowest joint. Why: the real NT finds its origin this way, so it takes seconds
    whatever the start, not the few tenths a plain move to the nest takes.
    """
    return nest_phases(start, switch=nest_switch_deg(model), nest=model.nest_joints_deg,
                       speeds=[v * model.nest_search_fraction for v in model.joint_speed_deg_s],
                       accels=model.joint_accel_deg_s2, backoff_deg=model.nest_z_backoff_deg,
                       z_speed_deg_s=model.nest_z_speed_deg_s)


def nest_phases(start: Sequence[float], *, switch: Sequence[float], nest: Sequence[float], speeds: Sequence[float],
                accels: Sequence[float], backoff_deg: float, z_speed_deg_s: float) -> list[NestPhase]:
    """:func:`nest_search_phases` on plain numbers (search speeds, not fractions), so that
    ``rvm2 fit-timing`` predicts NT with the same maths while it varies them."""
    phases: list[NestPhase] = []
    for group in NEST_SEARCH_GROUPS:
        seek = max(trapezoid_duration(abs(switch[j] - float(start[j])), speeds[j], accels[j]) for j in group)
        z_at = {j: switch[j] - math.copysign(backoff_deg, switch[j] - nest[j]) for j in group}
        ret = max(trapezoid_duration(abs(nest[j] - z_at[j]), speeds[j], accels[j]) for j in group)
        phases += [NestPhase(group, "to the limit switch", seek),
                   NestPhase(group, "back off to the Z phase", backoff_deg / z_speed_deg_s),
                   NestPhase(group, "to the nest", ret)]
    return phases


def nest_search_seconds(model: RobotModel, start: Sequence[float]) -> float:
    """Seconds NT takes from joint angles ``start`` (:func:`nest_search_phases`)."""
    return sum(p.seconds for p in nest_search_phases(model, start))


def trapezoid_duration(distance: float, vmax: float, amax: float) -> float:
    """Duration of a rest-to-rest move over ``distance`` with speed and acceleration caps."""
    if distance <= 0.0:
        return 0.0
    ramp = vmax / amax  # time to reach vmax
    if distance <= vmax * ramp:  # never reaches vmax: triangular profile
        return 2.0 * math.sqrt(distance / amax)
    return distance / vmax + ramp


def trapezoid_position(t: float, distance: float, duration: float) -> float:
    """Fraction (0..1) of a synchronised trapezoidal move done at time ``t``.

    The profile is scaled to ``duration`` with a quarter of the time in each ramp, the
    shape the emulator and the twin both use for set-points; callers multiply by the
    per-joint delta. ``distance`` is unused beyond the zero check and kept for clarity.
    """
    if duration <= 0.0 or distance == 0.0 or t >= duration:
        return 1.0
    if t <= 0.0:
        return 0.0
    ramp = duration / 4.0
    vpeak = 1.0 / (duration - ramp)  # area of the trapezoid is 1
    a = vpeak / ramp
    if t < ramp:
        return 0.5 * a * t * t
    if t <= duration - ramp:
        return 0.5 * a * ramp * ramp + vpeak * (t - ramp)
    tr = duration - t
    return 1.0 - 0.5 * a * tr * tr


_M2_SOURCES = {
    "base_to_shoulder_mm": "[M2]",
    "shoulder_offset_mm": "[M2, 3 of 4 sources]",
    "upper_arm_mm": "[M2, 4 sources]",
    "forearm_mm": "[M2, 3 of 4; one says 260]",
    "wrist_to_flange_mm": "[M2, weak]",
    "tool_length_mm": "[guess]: flange to the fingertips' centre of the standard hand",
    "joint_limits_deg": "[M2] waist, shoulder, elbow, roll; pitch [M2, 'about']",
    "joint_speed_deg_s": "[M2, weak]",
    "joint_accel_deg_s2": "[guess]",
    "speed_fractions": "[guess]: (level + 1) / 10",
    "low_accel_fraction": "[guess]",
    "gripper_seconds": "[guess]",
    "nest_joints_deg": "[guess]",
    "nest_search_fraction": "[guess]",
    "nest_z_backoff_deg": "[guess]",
    "nest_z_speed_deg_s": "[guess]",
    "serial": "[multi]",
    "workspace_floor_mm": "[guess]: the table top at the base mounting face",
    "finger_reach_mm": "[guess]: the standard hand's fingers as the twin builds them",
    "workspace_box_mm": "[guess]: no obstacle known",
}

RV_M2 = RobotModel(
    name="RV-M2",
    base_to_shoulder_mm=400.0,
    shoulder_offset_mm=120.0,
    upper_arm_mm=250.0,
    forearm_mm=200.0,
    wrist_to_flange_mm=65.0,
    tool_length_mm=100.0,
    joint_limits_deg=((-150.0, 150.0), (-30.0, 100.0), (-120.0, 0.0), (-110.0, 110.0), (-180.0, 180.0)),
    joint_speed_deg_s=(140.0, 79.0, 140.0, 163.0, 223.0),
    joint_accel_deg_s2=(400.0, 250.0, 400.0, 500.0, 700.0),
    sources=_M2_SOURCES,
)

RV_M1 = RobotModel(
    name="RV-M1",
    base_to_shoulder_mm=300.0,
    shoulder_offset_mm=0.0,
    upper_arm_mm=250.0,
    forearm_mm=160.0,
    wrist_to_flange_mm=72.0,
    tool_length_mm=100.0,
    joint_limits_deg=((-150.0, 150.0), (-30.0, 100.0), (-110.0, 0.0), (-90.0, 90.0), (-180.0, 180.0)),
    joint_speed_deg_s=(120.0, 72.0, 109.0, 100.0, 163.0),
    joint_accel_deg_s2=(350.0, 220.0, 330.0, 350.0, 500.0),
    # Gripper down (P = -90) with the wrist pitch inside its +-90 range.
    nest_joints_deg=(0.0, 80.0, -90.0, -80.0, 0.0),
    sources={
        "base_to_shoulder_mm": "[single]",
        "upper_arm_mm": "[multi]",
        "forearm_mm": "[multi]",
        "wrist_to_flange_mm": "[multi]",
        "joint_limits_deg": "[multi]",
        "joint_speed_deg_s": "[guess]: no source; scaled from the RV-M2",
        "joint_accel_deg_s2": "[guess]",
        "nest_joints_deg": "[guess]",
        "nest_search_fraction": "[guess]",
        "nest_z_backoff_deg": "[guess]",
        "nest_z_speed_deg_s": "[guess]",
        "serial": "[multi]",
    },
)

MODELS: dict[str, RobotModel] = {"RV-M2": RV_M2, "RV-M1": RV_M1}


def get_model(name_or_path: str | Path | None = None) -> RobotModel:
    """A named model (``RV-M2``, ``RV-M1``, case-insensitive) or one loaded from TOML."""
    if name_or_path is None:
        return RV_M2
    key = str(name_or_path).upper().replace("_", "-")
    if key in MODELS:
        return MODELS[key]
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return load_model(path)
    raise ValueError(f"unknown robot model {name_or_path!r}; known: {', '.join(MODELS)} or a .toml file")


def load_model(path: str | Path) -> RobotModel:
    """Load a TOML robot file: ``base = "RV-M2"`` plus any fields to override.

    Example::

        base = "RV-M2"
        name = "our RV-M2"
        forearm_mm = 260.0
        [serial]
        baudrate = 4800

    Wrong keys, types or values raise :class:`~movemaster.tomlconf.ConfigError` (a
    ``ValueError``) naming the file and the key.
    """
    return model_from_mapping(load_toml(path), origin=str(path))


def model_from_mapping(data: Mapping[str, Any], *, origin: str = "<mapping>") -> RobotModel:
    """Build a model from a base model and overrides (the TOML file's content)."""
    data = dict(data)
    base_name = data.pop("base", "RV-M2")
    base = MODELS.get(str(base_name).upper()) if isinstance(base_name, str) else None
    if base is None:
        raise ConfigError(f"{origin}: base: unknown base model {base_name!r}; known: {', '.join(MODELS)}")
    model = build(RobotModel, data, origin=origin, base=base, skip=("sources",))
    sources = dict(base.sources)
    sources.update({k: f"override from {origin}" for k in data})
    return dataclasses.replace(model, sources=sources)
