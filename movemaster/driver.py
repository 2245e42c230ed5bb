"""``MovemasterArm``: the :class:`~movemaster.arm.Arm` interface over the serial line.

Every command goes through :mod:`movemaster.protocol` (validated, never invalid on the
wire) and :class:`~movemaster.transport.LineTransport` (one line in flight, timeouts
that raise). The drive unit replies only to read-outs, so after every command the driver
learns how it went:

* after a motion (MJ, DJ, MP, DS, MO, NT, GO, GC) it waits for completion (the
  transport's barrier: CTS, or an ER round trip) and reads the error status;
* after a set-up command (SP, TL, GP, PD, HE, PC, RS) it reads the error status;
* an ER reply of 1 or 2 raises :class:`ControllerError` with the code;
* with ``verify=True`` (default) every motion is cross-checked against WH through the
  model's forward kinematics; a disagreement beyond :data:`SYNC_TOLERANCE_MM` /
  :data:`SYNC_TOLERANCE_DEG` raises :class:`SyncError`.

Read-outs are validated and asked again before anything is declared
(:mod:`movemaster.readout`): an error status other than 0, or a WH that disagrees with the
joint count, counts only when several replies agree (field by field for WH: a lost byte
spoils one field, not five); an implausible reply (pitch -900, a point out of reach) is
never accepted. Once error mode I has been seen, the arm
refuses every further command that could move it (:class:`ControllerError`, ``fatal``)
until it is closed and connected again after the drive unit was power-cycled;
:meth:`MovemasterArm.home` reads ER before it sends NT.

A motion whose exchange went wrong is **never re-sent** (MJ is relative: a repeat would
move the arm twice). The driver re-synchronises with ER and WH instead and raises the
original kind of error with a report of what the arm now says; the joint count follows
what WH shows (start, target, or unknown -- then the arm must be homed again).

:meth:`MovemasterArm.home` sends NT, then TL and SP, so the controller's tool length and
speed agree with the host's model (WH and the motion-time estimates depend on them).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from . import protocol as P
from .arm import Arm, JointVector, Pose, quantize, straight_line_path, straight_line_seconds
from .errors import (
    CommunicationTimeout,
    ControllerError,
    LimitError,
    MovemasterError,
    NotConnectedError,
    ProtocolError,
    SyncError,
)
from .model import JOINT_NAMES, RV_M2, RobotModel
from .readout import judge_pose, pose_problem, read_confirmed, read_judged, word_problem
from .transport import LineTransport

log = logging.getLogger(__name__)

#: Largest tool-point distance between WH and the host's forward kinematics that counts
#: as "in sync", mm. WH has 0.1 mm resolution; 1 mm leaves room for rounding of joints.
SYNC_TOLERANCE_MM = 1.0
#: Same for pitch and roll, degrees.
SYNC_TOLERANCE_DEG = 0.5
#: How long the line must stay quiet before a re-synchronisation asks ER/WH.
RESYNC_QUIET_S = 0.05
#: Characters of a barrier exchange allowed for on the wire (ER, its reply, line ends).
_BARRIER_CHARS = 16

# Lines without fields, encoded once.
_WH, _ER, _NT, _GO, _GC, _RS = (P.encode(P.Command(m)) for m in ("WH", "ER", "NT", "GO", "GC", "RS"))


def _rebuild(exc: MovemasterError, message: str) -> MovemasterError:
    """A copy of ``exc`` (same class and attributes) with another message."""
    h = exc.history
    if isinstance(exc, CommunicationTimeout):
        return CommunicationTimeout(message, command=exc.command, partial=exc.partial, history=h)
    if isinstance(exc, ProtocolError):
        return ProtocolError(message, line=exc.line, history=h)
    if isinstance(exc, ControllerError):
        return ControllerError(message, code=exc.code, history=h)
    try:
        return type(exc)(message, history=h)
    except TypeError:  # pragma: no cover - a subclass with another signature
        return MovemasterError(message, history=h)


class MovemasterArm(Arm):
    """A Movemaster RV-M2 (or RV-M1) drive unit on a serial port.

    ``port``: anything ``serial.serial_for_url`` accepts, or a ready
    :class:`LineTransport`. ``transport_options`` go to :class:`LineTransport` (framing,
    ``reply_timeout``, ``barrier_mode`` ...). ``probe``: read ER on connect to make sure
    a controller answers (it never moves the arm). ``limits``: protocol bounds
    (default: :meth:`Limits.for_model`).
    """

    def __init__(
        self,
        port: str | LineTransport,
        model: RobotModel = RV_M2,
        *,
        verify: bool = True,
        sync_tolerance_mm: float = SYNC_TOLERANCE_MM,
        sync_tolerance_deg: float = SYNC_TOLERANCE_DEG,
        probe: bool = True,
        limits: P.Limits | None = None,
        **transport_options: Any,
    ) -> None:
        super().__init__(model)
        if isinstance(port, LineTransport):
            self.transport = port
        else:
            transport_options.setdefault("settings", model.serial)
            self.transport = LineTransport(port, open=False, **transport_options)
        self.verify = verify
        self.sync_tolerance_mm = float(sync_tolerance_mm)
        self.sync_tolerance_deg = float(sync_tolerance_deg)
        self.probe = probe
        #: Validation bounds of the protocol ([guess] ranges can be corrected here).
        self.limits = limits if limits is not None else P.Limits.for_model(model)
        #: ER status read when connecting (None without ``probe``).
        self.status_on_connect: int | None = None
        #: The error mode I that stopped this arm (until it is connected again).
        self.fatal_error: ControllerError | None = None

    def __repr__(self) -> str:
        return f"MovemasterArm({self.transport.port!r}, {self.model.name}, homed={self.homed})"

    # -- life cycle -----------------------------------------------------------------
    def _do_connect(self) -> None:
        self.fatal_error = None
        self.transport.open()
        if not self.probe:
            return
        try:
            self.status_on_connect = self._read_status()
        except MovemasterError:
            self.transport.close()
            raise
        if self.status_on_connect == 1:
            self._note_fatal("at connect")
            log.error("%s reports error mode I (hardware): power-cycle the drive unit", self.transport.port)
        elif self.status_on_connect == 2:
            log.warning("%s is in error mode II from before: reset() (RS) clears it", self.transport.port)

    def _do_close(self) -> None:
        if not self.transport.is_open:
            return
        try:
            self.transport.barrier()  # let a motion in progress finish before letting go
        except MovemasterError as exc:
            log.warning("closing %s without confirmed standstill: %s", self.transport.port, exc)
        finally:
            self.transport.close()

    # -- exchanges --------------------------------------------------------------------
    def _read_status(self, first: int | None = None) -> int:
        """ER, believed at once if 0, otherwise only when CONFIRMATIONS replies agree."""
        return read_confirmed(self.transport, _ER, P.parse_error_status, ordinary=lambda code: code == 0,
                              first=first)

    def _read_pose(self, line: str = _WH, expected: Sequence[JointVector] = ()) -> Pose:
        """A validated WH (or PR) reply; with ``expected`` joint counts, judged field by
        field (:func:`~movemaster.readout.judge_pose`): in step with one of them as soon as
        the replies' fields make it, a pose matching none believed only when every field
        is confirmed by :data:`~movemaster.readout.POSE_CONFIRMATIONS` replies."""
        poses = [self.model.forward(j) for j in expected]
        values = read_judged(
            self.transport, line, P.parse_pose,
            lambda replies: judge_pose(replies, poses, self._fits),
            problem=lambda pose: pose_problem(self.model, pose, allow_zero=line != _WH))
        return Pose(*values)

    def _fits(self, pose: Sequence[float], expected: Sequence[float]) -> bool:
        """True if two poses agree within the sync tolerance."""
        mm, deg = Pose(*pose).mismatch(Pose(*expected))
        return mm <= self.sync_tolerance_mm and deg <= self.sync_tolerance_deg

    def _status_after(self, line: str, timeout: float | None = None) -> int:
        """Wait for ``line`` to finish and return the (confirmed) ER status."""
        try:
            reply = self.transport.barrier(timeout=timeout)
        except (CommunicationTimeout, ProtocolError) as exc:  # ER is a read-out: ask again, never re-send
            log.warning("%s: no usable barrier reply after %r (%s): asking ER again", self.transport.port, line,
                        exc.args[0].splitlines()[0])
            return self._read_status()
        first: int | None = None
        if reply is not None:
            try:
                first = P.parse_error_status(reply)
            except ProtocolError as exc:
                log.warning("%s: garbled barrier reply after %r (%s): asking ER again", self.transport.port, line,
                            exc.args[0])
            if first == 0:
                return 0
        return self._read_status(first)

    def _note_fatal(self, where: str) -> ControllerError:
        exc = ControllerError(f"error mode I (hardware) {where}: power-cycle the drive unit (RS cannot clear it)",
                              code=1, history=self.transport.history)
        self.fatal_error = exc
        return exc

    def _require_alive(self) -> None:
        """Refuse to send anything that could move the arm once error mode I was seen."""
        if self.fatal_error is not None:
            raise ControllerError(
                f"the arm stopped at error mode I ({self.fatal_error.args[0].splitlines()[0]}): nothing more is "
                "sent; power-cycle the drive unit, then close and connect again", code=1,
                history=self.transport.history)

    def _raise_for_status(self, code: int, line: str) -> None:
        if code == 0:
            return
        if code == 1:
            raise self._note_fatal(f"after {line!r}")
        msg = f"error mode II after {line!r}: the controller rejected a command (format or range); reset() clears it"
        raise ControllerError(msg, code=code, history=self.transport.history)

    def _setup(self, line: str) -> None:
        """Send a set-up command (no reply, no motion) and check the error status."""
        self._require_alive()
        self.transport.send(line)
        self._raise_for_status(self._status_after(line), line)

    def _motion(self, line: str, seconds: float, start: JointVector | None, target: JointVector | None,
                *, bounded: bool = False) -> None:
        """Send a motion, wait for it and check the status; never re-send on failure.

        ``bounded``: allow exactly the announced time plus the reply timeout (NT, whose
        time is already a worst case), not the transport's multiple of it."""
        self._require_alive()
        try:
            self.transport.send(line, busy_seconds=seconds)
            timeout = None
            if bounded:
                t = self.transport
                timeout = t.expected_busy_seconds + t.reply_timeout + t.wire_seconds(_BARRIER_CHARS)
            code = self._status_after(line, timeout)
        except (CommunicationTimeout, ProtocolError, NotConnectedError) as exc:
            report = self._resync(line, start, target)
            raise _rebuild(exc, f"{exc.args[0]}\n  {report}") from exc
        if code != 0:
            try:
                self._raise_for_status(code, line)
            except ControllerError as exc:
                report = self._resync(line, start, target, status=code)
                raise _rebuild(exc, f"{exc.args[0]}\n  {report}") from exc
        if target is not None:
            self._joints = target
            if self.verify:
                self._check_sync(target, after=line)

    def _resync(self, line: str, start: JointVector | None, target: JointVector | None, *, status: int | None = None) -> str:
        """After a failed motion exchange: ask ER and WH (safe to repeat), update the
        joint count to what WH shows, and return a one-line report."""
        head = f"{line!r} was not re-sent"
        try:
            if self.transport.is_open:
                self.transport.drain(quiet_s=RESYNC_QUIET_S)
            if status is None:
                status = self._read_status()
            pose = self._read_pose(expected=[j for j in (start, target) if j is not None])
        except MovemasterError as exc:
            if start is not None:
                self._joints = None
                return f"{head}; re-synchronisation failed ({exc.args[0]}): joint count unknown, home the arm again"
            return f"{head}; re-synchronisation failed ({exc.args[0]})"
        if status == 1:
            self._note_fatal(f"after {line!r}")
        where = f"ER {status}, WH {P.format_pose(pose.as_tuple())}"
        if start is None or target is None:
            return f"{head}; the arm now reports {where}"
        if self._matches(pose, target):
            self._joints = target
            verdict = "the arm reached the target: joint count updated"
        elif self._matches(pose, start):
            self._joints = start
            verdict = "the arm did not move: joint count unchanged"
        else:
            self._joints = None
            verdict = "the arm is neither at the start nor at the target: joint count unknown, home the arm again"
        log.warning("%s: %s; %s; %s", self.transport.port, head, where, verdict)
        return f"{head}; the arm now reports {where}; {verdict}"

    def _matches(self, pose: Pose, joints: Sequence[float]) -> bool:
        return self._fits(pose.as_tuple(), self.model.forward(joints))

    # -- sync -----------------------------------------------------------------------
    def check_sync(self) -> Pose:
        """Compare the host's joint count with WH (one read-out); :class:`SyncError` on a
        mismatch beyond the tolerance. Returns the pose WH reported."""
        self._require_homed()
        return self._check_sync(self.joints)

    def _check_sync(self, joints: JointVector, *, after: str = "") -> Pose:
        pose = self._read_pose(expected=[joints])
        expected = Pose(*self.model.forward(joints))
        mm, deg = pose.mismatch(expected)
        if mm > self.sync_tolerance_mm or deg > self.sync_tolerance_deg:
            when = f" after {after!r}" if after else ""
            raise SyncError(
                f"joint count and WH disagree{when}: host joints {joints} give "
                f"{P.format_pose(expected.as_tuple())}, the arm reports {P.format_pose(pose.as_tuple())} "
                f"({mm:.1f} mm, {deg:.1f} deg; tolerance {self.sync_tolerance_mm:g} mm, "
                f"{self.sync_tolerance_deg:g} deg). Wrong robot model or tool length, or the arm was moved.",
                history=self.transport.history,
            )
        return pose

    # -- timing estimates -----------------------------------------------------------
    def _joint_seconds(self, start: Sequence[float], target: Sequence[float]) -> float:
        delta = [t - s for s, t in zip(start, target)]
        return self.model.move_duration(delta, self._speed_level, self._high_accel)

    def nest_seconds(self) -> float:
        """Allowance for NT: the slowest full-range move at SP 0 (NT's own speed is unknown)."""
        full = [hi - lo for lo, hi in self.model.joint_limits_deg]
        return self.model.move_duration(full, 0, False)

    # -- Arm backend ----------------------------------------------------------------
    def _do_home(self) -> None:
        self._require_alive()
        code = self._read_status()  # never NT a unit in an error mode: it would not move, or must not
        if code == 1:
            raise self._note_fatal("before NT: NT was not sent")
        if code == 2:
            raise ControllerError("the drive unit is in error mode II from before, so it would ignore NT: "
                                  "reset() (RS) clears it; NT was not sent", code=2, history=self.transport.history)
        self._joints = None  # from here on the arm is on its way to the nest: count unknown
        self._motion(_NT, self.nest_seconds(), None, None, bounded=True)
        self._setup(P.encode_tl(self.model.tool_length_mm))
        self._setup(P.encode_sp(self._speed_level, "H" if self._high_accel else "L"))

    def home(self) -> JointVector:
        """NT, then TL and SP from the model; with ``verify``, WH is checked at the nest."""
        joints = super().home()
        if self.verify:
            self._check_sync(joints, after="NT")
        return joints

    def _do_move_joints(self, delta: JointVector, target: JointVector) -> None:
        start = self.joints
        self._motion(P.encode_mj(delta, limits=self.limits), self._joint_seconds(start, target), start, target)

    def _do_move_pose(self, pose: Pose, target: JointVector) -> None:
        start = self.joints
        self._motion(P.encode_mp(pose, limits=self.limits), self._joint_seconds(start, target), start, target)

    def _do_move_straight(self, delta_xyz: tuple[float, float, float], target: JointVector) -> None:
        """DS: the straight line (DW is the joint-interpolated move by the same increments)."""
        start = self.joints
        x, y, z, p, r = self.model.forward(start)
        dx, dy, dz = delta_xyz
        path = straight_line_path(self.model, start, (x + dx, y + dy, z + dz, p, r), margin=None)
        seconds = straight_line_seconds(self.model, path, self._speed_level, self._high_accel)
        self._motion(P.encode_ds(delta_xyz, limits=self.limits), seconds, start, target)

    def _do_gripper(self, open_: bool) -> None:
        line = _GO if open_ else _GC
        self._motion(line, self.model.gripper_seconds, None, None)

    def _do_grip_force(self, start: int, retained: int, start_time: int) -> None:
        self._setup(P.encode_gp(start, retained, start_time))

    def _do_speed(self, level: int, high_accel: bool) -> None:
        self._setup(P.encode_sp(level, "H" if high_accel else "L"))

    def _do_tool_length(self, mm: float) -> None:
        self._setup(P.encode_tl(mm))

    def _do_where(self) -> Pose:
        return self._read_pose()

    def _do_error_status(self) -> int:
        code = self._read_status()
        if code == 1:
            self._note_fatal("reported by ER")
        return code

    def _do_reset(self) -> None:
        line = _RS
        self.transport.send(line)
        code = self._status_after(line)
        if code == 1:
            self._raise_for_status(code, line)
        if code != 0:
            raise ControllerError(f"error status {code} persists after RS", code=code, history=self.transport.history)

    # -- stored positions -----------------------------------------------------------
    def define_position(self, n: int, pose: Pose | Sequence[float]) -> None:
        """PD: store ``pose`` as position ``n`` (1..position_slots)."""
        self._require_connected()
        self._setup(P.encode_pd(n, pose, limits=self.limits))

    def store_here(self, n: int) -> None:
        """HE: store the current pose as position ``n``."""
        self._require_homed()
        self._setup(P.encode_he(n, limits=self.limits))

    def clear_positions(self, a: int, b: int | None = None) -> None:
        """PC: clear position ``a`` (or ``a..b``)."""
        self._require_connected()
        self._setup(P.encode_pc(a, b, limits=self.limits))

    def read_position(self, n: int) -> Pose:
        """PR: the pose stored as position ``n`` (all zeros if empty [guess])."""
        self._require_connected()
        return self._read_pose(P.encode_pr(n, limits=self.limits))

    def read_counter(self, n: int) -> int:
        """CR: the value of counter ``n`` (validated, asked again if garbled)."""
        self._require_connected()
        return read_confirmed(self.transport, P.encode_cr(n, limits=self.limits), P.parse_word, problem=word_problem)

    def read_register(self) -> int:
        """DR: the internal register (the last input or compared counter)."""
        self._require_connected()
        return read_confirmed(self.transport, P.encode_dr(), P.parse_word, problem=word_problem)

    def turn_joint(self, joint: int, degrees: float) -> JointVector:
        """DJ: turn one joint (1 waist .. 5 roll, or its name) by ``degrees``; the same
        checks as :meth:`move_joints` apply before anything is sent. Returns the new
        joint count."""
        if isinstance(joint, str):
            if joint.lower() not in JOINT_NAMES:
                raise LimitError(f"unknown joint {joint!r}; joints: {', '.join(JOINT_NAMES)} or 1-5")
            joint = JOINT_NAMES.index(joint.lower()) + 1
        if isinstance(joint, bool) or not isinstance(joint, int) or not 1 <= joint <= len(JOINT_NAMES):
            raise LimitError(f"joint {joint!r} is not one of 1..{len(JOINT_NAMES)}")
        delta = [0.0] * len(JOINT_NAMES)
        delta[joint - 1] = degrees
        start = self.joints if self.homed else None
        d, target = self._joint_target(delta)
        if any(d) and start is not None:
            line = P.encode_dj(joint, d[joint - 1], limits=self.limits)
            self._motion(line, self._joint_seconds(start, target), start, target)
        self._joints = target
        return target

    def read_program_line(self, n: int) -> str:
        """LR: the text of program line ``n`` (1..2048)."""
        self._require_connected()
        return self.transport.query(P.encode_lr(n, limits=self.limits))

    def move_to_position(self, n: int, hand: str | None = None) -> JointVector:
        """MO: move to stored position ``n`` (hand ``"O"``/``"C"``); the joint count
        becomes the model's inverse kinematics of the stored pose (read with PR first)."""
        start = self._require_homed()
        pose = self.read_position(n)
        if not any(pose.as_tuple()):
            raise LimitError(f"position {n} is empty (PR reports all zeros): define it first")
        self.model.check_workspace(pose.as_tuple()[:3], f"position {n}'s")
        target = quantize(self.model.inverse(*pose.as_tuple(), check=False))
        self.model.check_joints(target)
        self.model.check_joint_path(start, target, f"the MO move to position {n}")
        seconds = self._joint_seconds(start, target) + (self.model.gripper_seconds if hand else 0.0)
        if hand:
            self._gripper_open = None
        self._motion(P.encode_mo(n, hand, limits=self.limits), seconds, start, target)
        if hand:
            self._gripper_open = hand.upper() == "O"
        return target
