"""The virtual drive unit: a Movemaster controller emulator, bytes in and bytes out.

:class:`VirtualController` behaves as ``shared/docs/rvm2-protocol.md`` describes the
drive unit, independent of any transport (the ``rvm2sim://`` URL handler and the
pseudo-terminal server in :mod:`sim_twin.pty_port` both sit on :meth:`~VirtualController.feed`
and :meth:`~VirtualController.read_output`):

* Host lines end with CR, LF or CR LF; empty lines are ignored (so a CR before and after
  each command, as one driver sends, is harmless). Lines are parsed strictly with
  :func:`movemaster.protocol.parse_command` and executed one after another.
* Motion, gripper and set-up commands get no reply. ``WH``, ``ER``, ``PR`` and ``LR``
  reply with one line ending CR LF [multi].
* A bad command (unknown mnemonic, wrong field count, bad number, target outside the
  joint range or out of reach) puts nothing on the line, moves nothing and latches error
  mode II until ``RS``. While it is latched only ``RS`` and read-outs are accepted
  [guess; :attr:`ControllerSettings.ignore_while_latched`]. Error mode I is a fault that
  can only be injected (:class:`FaultPlan`, :meth:`VirtualController.inject_error_mode_1`)
  and that ``RS`` does not clear [guess].
* ``WH`` reports the forward kinematics of the controller's own joint count (its
  "encoders"); the :class:`~sim_twin.backend.MotionBackend` only carries motions out, so
  a twin with a mechanical offset shows it in the cameras, not in ``WH``.

Time. On a :class:`~movemaster.clock.SimulatedClock` everything is instant: each motion
advances simulated time by its duration (``RobotModel.move_duration`` at the SP level,
``gripper_seconds`` for the hand) and the controller is never seen busy. On a
:class:`~movemaster.clock.RealClock` (optionally scaled) a worker thread executes the
commands in order and waits out each motion, so a read-out's reply is released only
after every earlier motion has finished (the ``ER`` barrier works), and :attr:`busy` /
:attr:`ready` behave like the unit's handshake line (CTS).

Wire time (``wire=True``): characters travel no faster than ``model.serial`` (baud and
framing) allows, in both directions. On the simulated clock the wire time is added to
simulated time instead of being waited for.

Fidelity gaps: straight-line moves (``DW``, ``MS``) and ``MC`` are carried out as
joint-interpolated segments; the program memory is only readable (``LR``) and writable by
numbered lines, never executed; host RTS is not honoured; joint limits are checked at
the targets (and the waypoints of ``MS``/``MC``), not along the path.
"""

from __future__ import annotations

import logging
import math
import random
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from movemaster.arm import JointVector, quantize
from movemaster.clock import Clock, SimulatedClock
from movemaster.errors import LimitError, ProtocolError
from movemaster.model import RobotModel, get_model
from movemaster.protocol import COMMANDS, Command, Limits, format_error_status, format_pose, parse_command

from .backend import KinematicBackend, MotionBackend

log = logging.getLogger(__name__)

#: Bytes that end a host line [multi]: CR, LF, and (as CR then an ignored empty line) CR LF.
LINE_END_BYTES = b"\r\n"
#: What ends every reply line [multi].
REPLY_END = b"\r\n"
#: Commands that answer with one line (WH, ER, PR, LR).
READOUT_COMMANDS: frozenset[str] = frozenset(m for m, s in COMMANDS.items() if s.replies)
#: ER codes.
STATUS_OK, STATUS_MODE_I, STATUS_MODE_II = 0, 1, 2
#: Longest wall-clock slice of an interruptible wait, seconds.
WAIT_SLICE_S = 0.05
#: Decimal digits the unit keeps of a joint angle (its encoders are far finer than the
#: wire's 0.1; Cartesian targets are reached exactly, not rounded to 0.1 deg joints).
JOINT_DIGITS = 6
#: A numbered host line stores a program line [guess]: ``10 MJ +5.0,...``.
_PROGRAM_LINE = re.compile(rb"\s*(\d+)\s+(\S.*)\Z", re.DOTALL)


class PortVanishedError(OSError):
    """The (virtual) port has disappeared: every later read or write fails."""


class _Rejected(Exception):
    """A command the unit refuses: error mode II, no motion."""


@dataclass(frozen=True)
class ControllerSettings:
    """Behaviour nobody has confirmed on a real unit; each default is a [guess]."""

    #: While error mode II is latched, only RS and read-outs are executed [guess].
    ignore_while_latched: bool = True
    #: Motions before the first NT are refused with error mode II [guess].
    motion_requires_nest: bool = True
    #: PR of an empty slot replies with zeros [guess]; False: error mode II, no reply.
    empty_position_reads_zero: bool = True
    #: A host line ``<n> <command>`` stores program line n (read back by LR) [guess].
    program_entry: bool = True
    #: MO/MS with O|C set the hand before the move starts [guess]; False: after it.
    hand_before_move: bool = True
    #: SP level after power-on [guess].
    initial_speed_level: int = 4
    #: Posture of OG; None: the model's nest posture [guess].
    origin_joints: tuple[float, ...] | None = None
    #: Joint angles at power-on (before NT); None: the nest posture [guess].
    power_on_joints: tuple[float, ...] | None = None


@dataclass(frozen=True)
class FaultPlan:
    """Faults to inject: a lossy or slow line, a hardware error, a port that vanishes.

    Probabilities apply per reply byte (the CR LF included), drawn from a seeded RNG so
    runs repeat. ``delay`` (clock seconds) is added before every reply; on the simulated
    clock it advances simulated time. ``vanish_after``: the port disappears once that many
    command lines have been served (their replies can still be read; the next write, or a
    read with nothing left, fails). ``errmode1``: error mode I latched from power-on;
    ``errmode1_after``: latched after that many command lines.
    """

    drop: float = 0.0
    garble: float = 0.0
    delay: float = 0.0
    seed: int | None = None
    vanish_after: int | None = None
    errmode1: bool = False
    errmode1_after: int | None = None

    def __post_init__(self) -> None:
        for name in ("drop", "garble"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"fault probability {name}={p!r} is outside 0..1")
        if self.drop + self.garble > 1.0:
            raise ValueError("drop + garble must not exceed 1")
        if not self.delay >= 0.0:
            raise ValueError(f"fault delay {self.delay!r} must be >= 0 seconds")
        for name in ("vanish_after", "errmode1_after"):
            n = getattr(self, name)
            if n is not None and n < 0:
                raise ValueError(f"{name}={n!r} must be >= 0")

    @property
    def corrupts(self) -> bool:
        return self.drop > 0.0 or self.garble > 0.0


@dataclass
class _Chunk:
    """Reply bytes on their way to the host; byte i is there at ``start + (i+1)*per_char``."""

    data: bytes
    start: float
    per_char: float
    taken: int = 0

    def released(self, now: float) -> int:
        if self.per_char <= 0.0:
            return len(self.data) if now >= self.start - 1e-12 else 0
        n = math.floor((now - self.start) / self.per_char + 1e-9)
        return max(0, min(len(self.data), n))

    def time_of(self, index: int) -> float:
        """Clock time at which byte ``index`` has arrived."""
        return self.start + (index + 1) * self.per_char if self.per_char > 0.0 else self.start


@dataclass
class _Line:
    data: bytes
    arrival: float  # clock time its terminator arrived
    overflow: bool = False


class VirtualController:
    """A Movemaster drive unit in software. Thread-safe; see the module docstring.

    ``model``: a :class:`RobotModel`, a model name or TOML path (default: the backend's
    model, else the RV-M2). ``backend``: what carries motions out (default a
    :class:`KinematicBackend`). ``clock``: shared time (default a fresh
    :class:`SimulatedClock`). ``wire``: emulate the line's character rate.
    ``own_backend``: close the backend in :meth:`close` (default: only one it created).
    """

    def __init__(
        self,
        model: RobotModel | str | None = None,
        *,
        backend: MotionBackend | None = None,
        clock: Clock | None = None,
        faults: FaultPlan | None = None,
        settings: ControllerSettings | None = None,
        wire: bool = False,
        name: str = "rvm2sim",
        own_backend: bool | None = None,
    ) -> None:
        if model is None:
            model = backend.model if backend is not None else get_model()
        elif isinstance(model, str):
            model = get_model(model)
        self.name = name
        self.base_model: RobotModel = model
        #: The model with the tool length TL set (what WH and MP use).
        self.model: RobotModel = model
        self._owns_backend = backend is None if own_backend is None else bool(own_backend)
        self.backend: MotionBackend = backend if backend is not None else KinematicBackend(model)
        self.clock: Clock = clock if clock is not None else SimulatedClock()
        self.faults = faults or FaultPlan()
        self.settings = settings or ControllerSettings()
        self.wire = bool(wire)
        self._limits = Limits.for_model(model)
        self._char_s = model.serial.wire_seconds(1)
        self._inline = bool(getattr(self.clock, "simulated", False))
        self._scale = float(getattr(self.clock, "scale", 1.0))
        self._rng = random.Random(self.faults.seed)

        # -- unit state (changed only by the executing thread) --
        power_on = self.settings.power_on_joints or model.nest_joints_deg
        self._joints: JointVector = quantize(power_on)
        self._homed = False
        self._speed_level = self.settings.initial_speed_level
        self._high_accel = True
        self._gripper_open = True
        self._grip_force: tuple[int, int, int] | None = None
        self._positions: dict[int, tuple[float, float, float, float, float]] = {}
        self._program: dict[int, str] = {}
        self._error_i = bool(self.faults.errmode1)
        self._error_ii = False
        self.last_error: str | None = None
        self._n_lines = 0
        self._busy_until = self.clock.now()

        # -- input side --
        self._in_lock = threading.Lock()
        self._exec_lock = threading.RLock()
        self._in_cond = threading.Condition(self._in_lock)
        self._inbuf = bytearray()
        self._overflow = False
        self._pending: deque[_Line] = deque()
        self._executing = False
        self._rx_free = self.clock.now()  # clock time the input wire is free again

        # -- output side --
        self._out_cond = threading.Condition(threading.Lock())
        self._out: deque[_Chunk] = deque()
        self._tx_free = self.clock.now()
        self._cancel_reads = 0

        self._vanish_pending = False
        self._vanished = False
        self._closed = False
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        log.debug("virtual controller %s: %s, %s clock, wire=%s", name, model.name,
                  "simulated" if self._inline else f"real x{self._scale:g}", self.wire)

    # =====================================================================================
    # state, for transports and tests
    # =====================================================================================
    @property
    def joints(self) -> JointVector:
        """The unit's joint count (degrees): what its encoders say."""
        return self._joints

    @property
    def homed(self) -> bool:
        return self._homed

    @property
    def pose(self) -> tuple[float, float, float, float, float]:
        """Forward kinematics of :attr:`joints` at the current tool length (WH)."""
        return self.model.forward(self._joints)

    @property
    def speed_level(self) -> int:
        return self._speed_level

    @property
    def high_accel(self) -> bool:
        return self._high_accel

    @property
    def gripper_open(self) -> bool:
        return self._gripper_open

    @property
    def grip_force(self) -> tuple[int, int, int] | None:
        return self._grip_force

    @property
    def tool_length_mm(self) -> float:
        return self.model.tool_length_mm

    @property
    def error_status(self) -> int:
        """What ER would reply: 1 (mode I) before 2 (mode II) before 0."""
        if self._error_i:
            return STATUS_MODE_I
        return STATUS_MODE_II if self._error_ii else STATUS_OK

    @property
    def positions(self) -> dict[int, tuple[float, float, float, float, float]]:
        """A copy of the position memory."""
        return dict(self._positions)

    @property
    def program(self) -> dict[int, str]:
        """A copy of the program memory (LR reads it)."""
        return dict(self._program)

    def load_program(self, lines: dict[int, str]) -> None:
        """Put program lines into memory (as if they had been entered)."""
        self._program.update({int(k): str(v) for k, v in lines.items()})

    @property
    def busy(self) -> bool:
        """True while commands are queued or a motion is in progress (CTS low)."""
        return self._executing or bool(self._pending)

    @property
    def ready(self) -> bool:
        """The handshake output (the host's CTS): ready for the next command."""
        return not self.busy and not self._vanished

    @property
    def busy_until(self) -> float:
        """Clock time the last motion started so far ends."""
        return self._busy_until

    @property
    def vanished(self) -> bool:
        return self._vanished

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def lines_received(self) -> int:
        """Command lines received so far (empty lines not counted)."""
        return self._n_lines

    # =====================================================================================
    # faults on demand
    # =====================================================================================
    def inject_error_mode_1(self) -> None:
        """Latch error mode I (a hardware fault): ER says 1, motions stop, RS cannot clear it."""
        log.warning("%s: error mode I injected", self.name)
        self._error_i = True

    def clear_error_mode_1(self) -> None:
        """What power-cycling the unit would do to a hardware fault."""
        self._error_i = False

    def vanish(self) -> None:
        """Make the port disappear now: queued output is lost, reads and writes fail."""
        log.warning("%s: port vanished", self.name)
        self._vanished = True
        with self._in_cond:
            self._pending.clear()
            self._in_cond.notify_all()
        with self._out_cond:
            self._out.clear()
            self._out_cond.notify_all()

    # =====================================================================================
    # input
    # =====================================================================================
    def feed(self, data: bytes) -> int:
        """Bytes from the host. Complete lines are executed in order (at once on a
        simulated clock, by the worker thread on a real one). Returns ``len(data)``.

        Raises :class:`PortVanishedError` once the port has vanished.
        """
        if self._closed:
            raise PortVanishedError(f"{self.name}: the virtual controller is closed")
        if self._vanished or self._vanish_pending:
            self._vanished = True
            raise PortVanishedError(f"{self.name}: the port has disappeared")
        data = bytes(data)
        if not data:
            return 0
        if self._inline:
            with self._exec_lock:
                if self.wire:
                    self._advance(self.model.serial.wire_seconds(len(data)))
                for line in self._split(data, 0.0):
                    self._execute_line(line)
            return len(data)
        with self._in_cond:
            now = self.clock.now()
            start = max(now, self._rx_free)
            per = self._char_s if self.wire else 0.0
            self._rx_free = start + per * len(data)
            lines = self._split(data, start, per)
            if lines:
                self._pending.extend(lines)
                self._in_cond.notify_all()
            self._ensure_worker()
        return len(data)

    def _split(self, data: bytes, start: float, per_char: float = 0.0) -> list[_Line]:
        """Cut the input stream into complete lines, stamping each with its arrival time."""
        lines: list[_Line] = []
        pos = 0
        maxlen = self.model.serial.max_line_length
        n = len(data)
        while pos < n:
            cr, lf = data.find(b"\r", pos), data.find(b"\n", pos)
            end = min((i for i in (cr, lf) if i >= 0), default=-1)
            if end < 0:
                self._append_partial(data[pos:], maxlen)
                break
            self._append_partial(data[pos:end], maxlen)
            if self._inbuf or self._overflow:
                lines.append(_Line(bytes(self._inbuf), start + (end + 1) * per_char, self._overflow))
            self._inbuf.clear()
            self._overflow = False
            pos = end + 1
        return lines

    def _append_partial(self, part: bytes, maxlen: int) -> None:
        if self._overflow:
            return
        self._inbuf += part
        if len(self._inbuf) > maxlen:
            self._overflow = True  # the rest of the line is discarded; error II at its end
            del self._inbuf[maxlen:]

    def flush_input(self, timeout: float | None = None) -> bool:
        """Wait until every byte fed so far has crossed the (emulated) wire."""
        if self._inline:
            return True
        return self._wait_clock(self._rx_free, timeout)

    # =====================================================================================
    # the worker (real clock)
    # =====================================================================================
    def _ensure_worker(self) -> None:
        if self._worker is None and not self._closed:
            self._worker = threading.Thread(target=self._run, name=f"{self.name}-unit", daemon=True)
            self._worker.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._in_cond:
                while not self._pending and not self._stop.is_set():
                    self._in_cond.wait(WAIT_SLICE_S * 4)
                if self._stop.is_set():
                    return
                line = self._pending[0]
                self._executing = True
            try:
                self._wait_clock(line.arrival)
                if self._stop.is_set():
                    return
                with self._exec_lock:
                    self._execute_line(line)
            except Exception:  # keep the unit alive; a bug here is a hardware fault
                log.exception("%s: internal error executing %r", self.name, line.data)
                self._error_i = True
            finally:
                with self._in_cond:
                    if self._pending and self._pending[0] is line:
                        self._pending.popleft()
                    self._executing = False
                    self._in_cond.notify_all()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until every command fed so far has been executed (wall ``timeout``)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._in_cond:
            while self.busy and not self._vanished and not self._closed:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._in_cond.wait(WAIT_SLICE_S if left is None else min(left, WAIT_SLICE_S))
        return True

    # =====================================================================================
    # time
    # =====================================================================================
    def _advance(self, seconds: float) -> None:
        """Simulated clock: let ``seconds`` pass."""
        if seconds > 0.0:
            self._advance_to(self.clock.now() + seconds)

    def _advance_to(self, t: float) -> None:
        advance_to = getattr(self.clock, "advance_to", None)
        if advance_to is not None:
            advance_to(t)
        else:
            self.clock.sleep(t - self.clock.now())

    def _wait_clock(self, t: float, timeout: float | None = None) -> bool:
        """Real clock: wait (interruptibly) until clock time ``t``; False on timeout/stop."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = t - self.clock.now()
            if left <= 0.0:
                return True
            wall = left / self._scale
            if deadline is not None:
                wall = min(wall, deadline - time.monotonic())
                if wall <= 0.0:
                    return False
            if self._stop.wait(min(wall, WAIT_SLICE_S)):
                return False

    def _elapse_from(self, t0: float, seconds: float) -> None:
        """A motion started at ``t0`` takes ``seconds``: wait it out (or advance sim time)."""
        end = t0 + max(0.0, seconds)
        self._busy_until = max(self._busy_until, end)
        if self._inline:
            self._advance_to(end)
        else:
            self._wait_clock(end)

    # =====================================================================================
    # execution
    # =====================================================================================
    def _execute_line(self, line: _Line) -> None:
        if self._vanished or self._vanish_pending:
            return
        self._n_lines += 1
        raw = line.data
        try:
            self._dispatch(raw, line.overflow)
        finally:
            f = self.faults
            if f.errmode1_after is not None and self._n_lines >= f.errmode1_after and not self._error_i:
                self.inject_error_mode_1()
            if f.vanish_after is not None and self._n_lines >= f.vanish_after:
                log.warning("%s: port vanishes after %d command lines", self.name, self._n_lines)
                self._vanish_pending = True
                with self._out_cond:
                    self._out_cond.notify_all()

    def _dispatch(self, raw: bytes, overflow: bool) -> None:
        if overflow:
            self._reject(raw, f"line longer than {self.model.serial.max_line_length} characters")
            return
        if self.settings.program_entry:
            m = _PROGRAM_LINE.match(raw)
            if m is not None:
                self._store_program_line(raw, int(m.group(1)), m.group(2))
                return
        try:
            cmd = parse_command(raw, limits=self._limits)
        except ProtocolError as exc:
            self._reject(raw, str(exc))
            return
        mnemonic = cmd.mnemonic
        log.debug("%s < %r", self.name, raw)
        try:
            if mnemonic in READOUT_COMMANDS:
                self._emit(self._readout(cmd))
                return
            if mnemonic == "RS":
                if self._error_ii:
                    log.info("%s: RS clears error mode II", self.name)
                self._error_ii = False
                self.last_error = None
                return
            if self._error_i:
                log.info("%s: error mode I: %r ignored", self.name, raw)
                return
            if self._error_ii and self.settings.ignore_while_latched:
                log.info("%s: error mode II latched: %r ignored", self.name, raw)
                return
            handler: Callable[..., None] | None = getattr(self, f"_cmd_{mnemonic.lower()}", None)
            if handler is None:
                raise _Rejected(f"{mnemonic} is not implemented by the virtual controller")
            handler(*cmd.args)
        except (_Rejected, LimitError) as exc:
            self._reject(raw, str(exc))
        except Exception:
            log.exception("%s: backend failure on %r: error mode I", self.name, raw)
            self._error_i = True

    def _reject(self, raw: bytes, reason: str) -> None:
        """A bad command: nothing on the line, no motion, error mode II latched."""
        log.info("%s: error mode II (beep): %r: %s", self.name, raw, reason)
        self._error_ii = True
        self.last_error = reason

    def _store_program_line(self, raw: bytes, n: int, text: bytes) -> None:
        if not 1 <= n <= self._limits.program_lines:
            self._reject(raw, f"program line {n} is outside 1..{self._limits.program_lines}")
            return
        try:
            parse_command(text, limits=self._limits)
        except ProtocolError as exc:
            self._reject(raw, f"program line {n}: {exc}")
            return
        self._program[n] = text.decode("ascii").rstrip(" ")

    # -- read-outs ----------------------------------------------------------------------
    def _readout(self, cmd: Command) -> str:
        m = cmd.mnemonic
        if m == "WH":
            return format_pose(self.pose)
        if m == "ER":
            return format_error_status(self.error_status)
        if m == "PR":
            n = int(cmd.args[0])
            if n not in self._positions and not self.settings.empty_position_reads_zero:
                raise _Rejected(f"position {n} is not defined")
            return format_pose(self._positions.get(n, (0.0,) * 5))
        if m == "LR":
            return self._program.get(int(cmd.args[0]), "")
        raise _Rejected(f"read-out {m} is not implemented")

    # -- motions ------------------------------------------------------------------------
    def _require_nest(self) -> None:
        if self.settings.motion_requires_nest and not self._homed:
            raise _Rejected("no motion before NT (nesting)")

    def _check(self, joints: Sequence[float]) -> JointVector:
        """``joints`` as the unit keeps them, or LimitError outside a joint range."""
        target: JointVector = tuple(round(float(j), JOINT_DIGITS) + 0.0 for j in joints)  # type: ignore[assignment]
        self.model.check_joints(target, margin=0.0)
        return target

    def _ik(self, pose: Sequence[float]) -> JointVector:
        x, y, z, p, r = pose
        return self._check(self.model.inverse(x, y, z, p, r, check=False))

    def _stored(self, n: int) -> tuple[float, float, float, float, float]:
        try:
            return self._positions[int(n)]
        except KeyError:
            raise _Rejected(f"position {n} is not defined") from None

    def _duration(self, start: Sequence[float], target: Sequence[float]) -> float:
        delta = [b - a for a, b in zip(start, target)]
        return self.model.move_duration(delta, self._speed_level, self._high_accel)

    def _move_to(self, target: JointVector) -> None:
        self._move_path([target])

    def _move_path(self, waypoints: Sequence[JointVector]) -> None:
        """One continuous motion through ``waypoints`` (already checked).

        Its duration is that of a joint move over each joint's total travel; the
        segments share it in proportion to their own durations.
        """
        points = [self._joints, *waypoints]
        segs = [self._duration(a, b) for a, b in zip(points, points[1:])]
        travel = [sum(abs(b[j] - a[j]) for a, b in zip(points, points[1:])) for j in range(5)]
        total = self.model.move_duration(travel, self._speed_level, self._high_accel)
        seg_sum = sum(segs)
        for a, b, d in zip(points, points[1:], segs):
            duration = total * d / seg_sum if seg_sum > 0 else 0.0
            t0 = self.clock.now()
            if a != b:
                self.backend.move(a, b, duration)
            self._joints = b
            self._elapse_from(t0, duration)

    def _hand(self, open_: bool) -> None:
        t0 = self.clock.now()
        self.backend.gripper(open_, self.model.gripper_seconds)
        self._gripper_open = open_
        self._elapse_from(t0, self.model.gripper_seconds)

    def _move_with_hand(self, waypoints: Sequence[JointVector], hand: str | None) -> None:
        if hand is not None and self.settings.hand_before_move:
            self._hand(hand == "O")
        self._move_path(waypoints)
        if hand is not None and not self.settings.hand_before_move:
            self._hand(hand == "O")

    def _cmd_mj(self, *delta: float) -> None:
        self._require_nest()
        self._move_to(self._check([a + d for a, d in zip(self._joints, delta)]))

    def _cmd_mp(self, x: float, y: float, z: float, p: float, r: float) -> None:
        self._require_nest()
        self._move_to(self._ik((x, y, z, p, r)))

    def _cmd_dw(self, dx: float, dy: float, dz: float) -> None:
        self._require_nest()
        x, y, z, p, r = self.pose
        self._move_to(self._ik((x + dx, y + dy, z + dz, p, r)))

    def _cmd_mo(self, n: int, hand: str | None = None) -> None:
        self._require_nest()
        self._move_with_hand([self._ik(self._stored(n))], hand)

    def _cmd_ms(self, n: int, k: int, hand: str | None = None) -> None:
        self._require_nest()
        a, b = self.pose, self._stored(n)
        steps = int(k) + 1
        waypoints = [self._ik([pa + (pb - pa) * i / steps for pa, pb in zip(a, b)]) for i in range(1, steps + 1)]
        self._move_with_hand(waypoints, hand)

    def _cmd_mc(self, a: int, b: int) -> None:
        self._require_nest()
        step = 1 if b >= a else -1
        slots = range(int(a), int(b) + step, step)
        self._move_path([self._ik(self._stored(n)) for n in slots])

    def _cmd_nt(self) -> None:
        target = quantize(self.model.nest_joints_deg)
        duration = self._duration(self._joints, target)
        t0 = self.clock.now()
        self.backend.home(target)
        self._joints = target
        self._homed = True
        self._elapse_from(t0, duration)

    def _cmd_og(self) -> None:
        self._require_nest()
        self._move_to(self._check(self.settings.origin_joints or self.model.nest_joints_deg))

    def _cmd_go(self) -> None:
        self._hand(True)

    def _cmd_gc(self) -> None:
        self._hand(False)

    # -- set-up -------------------------------------------------------------------------
    def _cmd_sp(self, level: int, accel: str | None = None) -> None:
        self.model.speed_fraction(int(level))  # LimitError outside 0..9
        self._speed_level = int(level)
        if accel is not None:
            self._high_accel = accel == "H"

    def _cmd_tl(self, mm: float) -> None:
        self.model = self.base_model.with_tool_length(float(mm))

    def _cmd_gp(self, start: int, retained: int, start_time: int) -> None:
        self.backend.grip_force(int(start), int(retained), int(start_time))
        self._grip_force = (int(start), int(retained), int(start_time))

    def _cmd_pd(self, n: int, x: float, y: float, z: float, p: float, r: float) -> None:
        self._positions[int(n)] = (x, y, z, p, r)

    def _cmd_he(self, n: int) -> None:
        self._positions[int(n)] = quantize(self.pose)

    def _cmd_pc(self, a: int, b: int | None = None) -> None:
        lo, hi = sorted((int(a), int(a if b is None else b)))
        for n in range(lo, hi + 1):
            self._positions.pop(n, None)

    # =====================================================================================
    # output
    # =====================================================================================
    def _emit(self, text: str) -> None:
        """Queue one reply line (CR LF added), with wire time, delay and line faults."""
        raw = text.encode("ascii") + REPLY_END
        data = self._corrupt(raw) if self.faults.corrupts else raw
        delay = self.faults.delay
        if self._inline:
            wire = self.model.serial.wire_seconds(len(raw)) if self.wire else 0.0
            self._advance(delay + wire)
            chunk = _Chunk(data, self.clock.now(), 0.0)
        else:
            per = self._char_s if self.wire else 0.0
            start = max(self.clock.now() + delay, self._tx_free)
            self._tx_free = start + per * len(raw)
            # a dropped byte still took its time on the wire: spread the rest over it
            chunk = _Chunk(data, start, per * len(raw) / len(data) if data else 0.0)
        log.debug("%s > %r", self.name, data)
        if not data:
            return
        with self._out_cond:
            self._out.append(chunk)
            self._out_cond.notify_all()

    def _corrupt(self, raw: bytes) -> bytes:
        out = bytearray()
        drop, garble = self.faults.drop, self.faults.garble
        for b in raw:
            u = self._rng.random()
            if u < drop:
                continue
            if u < drop + garble:
                b ^= 1 << self._rng.randrange(7)  # one flipped bit of the 7-bit character
            out.append(b)
        return bytes(out)

    @property
    def in_waiting(self) -> int:
        """Reply bytes that have arrived at the host and not been read."""
        with self._out_cond:
            if self._vanished:
                raise PortVanishedError(f"{self.name}: the port has disappeared")
            now = self.clock.now()
            return sum(c.released(now) - c.taken for c in self._out)

    def discard_output(self) -> int:
        """Drop reply bytes that have arrived (the host's reset_input_buffer); count dropped."""
        with self._out_cond:
            now = self.clock.now()
            n = 0
            for c in self._out:
                r = c.released(now)
                n += r - c.taken
                c.taken = r
            while self._out and self._out[0].taken >= len(self._out[0].data):
                self._out.popleft()
            return n

    def cancel_read(self) -> None:
        """Wake up every blocked :meth:`read_output` (it returns what it has)."""
        with self._out_cond:
            self._cancel_reads += 1
            self._out_cond.notify_all()

    def read_output(self, size: int | None = None, timeout: float | None = 0.0, *, until: bytes | None = None) -> bytes:
        """Reply bytes for the host, as a serial port's ``read`` delivers them.

        Returns once ``size`` bytes (``None``: whatever has arrived, at least one byte
        when waiting) or the terminator ``until`` have been read, or when ``timeout`` wall
        seconds have passed (``None``: wait forever; ``0``: don't wait), with what did
        arrive. Raises :class:`PortVanishedError` when the port has gone and nothing is
        left to read.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        out = bytearray()
        with self._out_cond:
            cancel = self._cancel_reads
            while True:
                if self._vanished:
                    raise PortVanishedError(f"{self.name}: the port has disappeared")
                now = self.clock.now()
                found = self._take(out, now, size, until)
                if found or (size is not None and len(out) >= size) or (size is None and until is None and out):
                    return bytes(out)
                if not self._out and (self._vanish_pending or self._closed):
                    if out:
                        return bytes(out)
                    if self._closed and not self._vanish_pending:
                        raise PortVanishedError(f"{self.name}: the virtual controller is closed")
                    self._vanished = True
                    raise PortVanishedError(f"{self.name}: the port has disappeared")
                wait = self._next_release_wall(now)
                if deadline is not None:
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        return bytes(out)
                    wait = left if wait is None else min(wait, left)
                self._out_cond.wait(wait)
                if self._cancel_reads != cancel:
                    return bytes(out)

    def wait_output(self, timeout: float | None = None) -> bool:
        """Block until reply bytes have arrived (True), or ``timeout`` wall seconds pass.

        Returns True at once when the port has vanished, so the caller's next read raises.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._out_cond:
            cancel = self._cancel_reads
            while True:
                if self._vanished or self._closed or (self._vanish_pending and not self._out):
                    return True
                now = self.clock.now()
                if any(c.released(now) > c.taken for c in self._out):
                    return True
                wait = self._next_release_wall(now)
                if deadline is not None:
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        return False
                    wait = left if wait is None else min(wait, left)
                self._out_cond.wait(wait)
                if self._cancel_reads != cancel:
                    return False

    def read_line(self, timeout: float | None = 0.0) -> bytes:
        """Read up to and including the next CR LF (or what arrives within ``timeout``)."""
        return self.read_output(None, timeout, until=REPLY_END)

    def _take(self, out: bytearray, now: float, size: int | None, until: bytes | None) -> bool:
        """Move released bytes into ``out``; True if ``until`` was reached."""
        while self._out:
            c = self._out[0]
            avail = c.released(now) - c.taken
            if avail <= 0:
                return False
            if size is not None:
                avail = min(avail, size - len(out))
                if avail <= 0:
                    return False
            seg = c.data[c.taken:c.taken + avail]
            if until is not None:
                look_from = max(0, len(out) - len(until) + 1)
                out += seg
                i = out.find(until, look_from)
                if i >= 0:
                    extra = len(out) - (i + len(until))
                    del out[i + len(until):]
                    c.taken += avail - extra
                    if c.taken >= len(c.data):
                        self._out.popleft()
                    return True
            else:
                out += seg
            c.taken += avail
            if c.taken >= len(c.data):
                self._out.popleft()
            else:
                return False
        return False

    def _next_release_wall(self, now: float) -> float | None:
        """Wall seconds until the next unreleased byte arrives; None if none is queued."""
        for c in self._out:
            r = c.released(now)
            if r < len(c.data):
                t = c.time_of(r)
                return max(0.0, (t - now) / self._scale) + 1e-5
        return None

    # =====================================================================================
    # life cycle
    # =====================================================================================
    def close(self) -> None:
        """Stop the worker and release a backend the controller created. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        with self._in_cond:
            self._in_cond.notify_all()
        with self._out_cond:
            self._out_cond.notify_all()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(timeout=2.0)
        if self._owns_backend:
            self.backend.close()

    def __enter__(self) -> VirtualController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"VirtualController({self.name!r}, {self.model.name}, "
                f"{'sim' if self._inline else 'real'} clock, status {self.error_status})")


__all__ = [
    "ControllerSettings", "FaultPlan", "PortVanishedError", "READOUT_COMMANDS", "REPLY_END",
    "VirtualController",
]
