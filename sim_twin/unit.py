"""The drive unit's logic: its state and the handler of every command, no bytes, no threads.

:meth:`DriveUnit.execute` takes one command line and returns the reply text (without
CR LF) or ``None``, the way pymodbus's request handlers take a decoded request and
return the response; the line layer (:mod:`sim_twin.line`) and the controller
(:mod:`sim_twin.controller`) carry bytes and threads. Behaviour, as ``docs/protocol.md``
describes the unit:

* Lines are parsed strictly with :func:`movemaster.protocol.parse_command`. Motion,
  gripper and set-up commands get no reply; ``WH``, ``ER``, ``PR``, ``LR``, ``CR`` and
  ``DR`` reply [multi for the first four]. Mnemonics are upper-case; a lower-case one is
  rejected as the real unit would, with a log message that says so.
* A bad command (unknown mnemonic, wrong field count, bad number, target outside the
  joint range or out of reach) moves nothing and latches error mode II until ``RS``.
  While it is latched only the commands of :attr:`ControllerSettings.accepted_while_latched`
  (RS and the read-outs) are executed [guess]; every other one is dropped with a WARNING
  that says why. :meth:`DriveUnit.client_opened` can clear the latch when a new host
  program opens the port. Error mode I is a fault that can only be injected, and ``RS``
  does not clear it [guess].
* ``WH`` reports the forward kinematics of the unit's own joint count (its "encoders");
  the :class:`~sim_twin.backend.MotionBackend` only carries motions out, so a twin with a
  mechanical offset shows it in the cameras, not in ``WH``.
* Which commands exist is said once, by :data:`movemaster.protocol.COMMANDS`: the
  dispatch table is built from it when the class is created, and a mnemonic without a
  handler (or a :data:`NOT_EMULATED` entry) is an error at import. The handlers live in
  this module (read-outs, set-up, position memory), :mod:`sim_twin.unit_motion` (motions)
  and :mod:`sim_twin.unit_program` (program memory, counters, I/O).

Time: a motion takes ``RobotModel.move_duration`` at the SP level (a straight line
``movemaster.arm.straight_line_seconds``, the hand ``gripper_seconds``) and lets it pass
through the ``elapse(t0, seconds)`` callable the unit is given: on a simulated clock that
advances time, on a real one the executing thread waits.

Fidelity gaps: MC is carried out as joint-interpolated segments; joint limits are
checked at the targets and waypoints, not along joint-interpolated paths; the commands
of :data:`NOT_EMULATED` are accepted without effect.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from movemaster.arm import JointVector, quantize
from movemaster.clock import Clock, SimulatedClock
from movemaster.commands import COMMENT_PREFIX, DIRECT_ONLY_COMMANDS, READOUT_COMMANDS
from movemaster.errors import LimitError, ProtocolError
from movemaster.model import POWER_ON_SPEED_LEVEL, RobotModel, get_model
from movemaster.protocol import COMMANDS, CommandSpec, Limits, format_error_status, format_pose, parse_command

from .backend import KinematicBackend, MotionBackend
from .origin import OG_TARGET_DEFAULT, OG_TARGETS
from .pacing import Pacer
from .unit_motion import JOINT_DIGITS, MotionCommands, Pose, Rejected
from .unit_program import ProgramCommands, ProgramRun

log = logging.getLogger(__name__)

#: Commands executed while error mode II is latched, by default [guess]: RS and the read-outs.
ACCEPTED_WHILE_LATCHED: frozenset[str] = READOUT_COMMANDS | {"RS"}
#: Reply ends the unit can be switched to (SW1 bit 1).
REPLY_ENDS = ("\r", "\r\n")
#: ER codes.
STATUS_OK, STATUS_MODE_I, STATUS_MODE_II = 0, 1, 2
#: A numbered host line stores a program line [guess]: ``10 DJ 1,+5.0``.
_PROGRAM_LINE = re.compile(rb"\s*(\d+)\s+(\S.*)\Z", re.DOTALL)
#: Two letters at the start of a line that would be a mnemonic in upper case.
_LOWER_MNEMONIC = re.compile(rb"\s*([A-Za-z]{2})")

#: ``elapse(t0, seconds)``: a motion started at clock time ``t0`` takes ``seconds``.
Elapse = Callable[[float, float], None]
#: A command handler: ``handler(unit, *args)`` returns the reply text or None.
Handler = Callable[..., str | None]
_Rejected = Rejected  # the name earlier versions of this module used


@dataclass(frozen=True)
class ControllerSettings:
    """Behaviour nobody has confirmed on a real unit; each default is a [guess]
    (``docs/protocol.md`` lists them)."""

    #: While error mode II is latched, only the commands of ``accepted_while_latched``
    #: are executed; False: every command is executed and the latch only shows in ER.
    ignore_while_latched: bool = True
    #: What error mode II lets through [guess]: RS and the read-outs (WH ER PR LR CR DR).
    accepted_while_latched: frozenset[str] = ACCEPTED_WHILE_LATCHED
    #: Motions before the first NT are refused with error mode II [guess].
    motion_requires_nest: bool = True
    #: DJ (jogging one joint) needs NT too [guess; one third-party twin accepts it before NT].
    dj_requires_nest: bool = True
    #: PR of an empty slot replies with zeros [guess]; False: error mode II, no reply.
    empty_position_reads_zero: bool = True
    #: A host line ``<n> <command>`` stores program line n (read back by LR) [guess].
    program_entry: bool = True
    #: MO/MS with O|C set the hand before the move starts [guess]; False: after it.
    hand_before_move: bool = True
    #: SP level after power-on [guess].
    initial_speed_level: int = POWER_ON_SPEED_LEVEL
    #: Where OG goes (:mod:`sim_twin.origin`): ``"ho"`` the HO reference posture (the
    #: manual as cited [single], the default), ``"zeros"`` all joints 0 (another source
    #: [single]), ``"nest"`` the nest posture (the twin's earlier behaviour) [disputed].
    og_target: str = OG_TARGET_DEFAULT
    #: Posture of OG (``og_target="ho"``) until HO sets one; None: the nest posture [guess].
    origin_joints: tuple[float, ...] | None = None
    #: Joint angles at power-on (before NT); None: the nest posture [guess].
    power_on_joints: tuple[float, ...] | None = None
    #: An RN stops after this many executed lines (an endless GT loop) [emulator limit].
    program_step_limit: int = 100_000
    #: The input port's value (ID, IN, TB): no external hardware, all bits off [emulator].
    inputs: int = 0
    #: End of each reply line: CR LF (SW1 bit 1 up, as every driver saw [multi]) or CR
    #: (bit 1 down) [single] (:mod:`sim_twin.switches`).
    reply_end: str = "\r\n"
    #: HO is accepted (SW1 bit 4 up) [single]; the factory position is a [guess].
    ho_allowed: bool = True
    #: Commands refused as program lines: MJ MP PD DL, "direct only" per an RV-M1
    #: simulator's data file citing the manual [single]; refused with error mode II at entry
    #: (and under RN, for a line put in by :meth:`DriveUnit.load_program`) [guess]. An empty
    #: set stores any line that parses.
    direct_only: frozenset[str] = DIRECT_ONLY_COMMANDS

    def __post_init__(self) -> None:
        unknown = sorted(set(self.accepted_while_latched) - set(COMMANDS))
        if unknown:
            raise ValueError(f"accepted_while_latched names unknown commands: {', '.join(unknown)}")
        object.__setattr__(self, "accepted_while_latched", frozenset(self.accepted_while_latched))
        unknown = sorted(set(self.direct_only) - set(COMMANDS))
        if unknown:
            raise ValueError(f"direct_only names unknown commands: {', '.join(unknown)}")
        object.__setattr__(self, "direct_only", frozenset(self.direct_only))
        if self.og_target not in OG_TARGETS:
            raise ValueError(f"og_target must be one of {'|'.join(OG_TARGETS)}, got {self.og_target!r}")
        if self.reply_end not in REPLY_ENDS:
            raise ValueError(f"reply_end must be CR or CR LF (SW1 bit 1), got {self.reply_end!r}")


def direct_only_refusal(mnemonic: str, direct_only: frozenset[str]) -> str | None:
    """Why ``mnemonic`` cannot be a program line (it is direct-execution only), or None.

    The sources say only that MJ MP PD DL are "direct only" [single]; that the unit beeps
    and latches error mode II when one is entered as a program line is a [guess] (it is
    what every other bad line does, ``docs/protocol.md``)."""
    if mnemonic in direct_only:
        return (f"{mnemonic} is direct-execution only: it cannot be a program line "
                "(ControllerSettings.direct_only)")
    return None


@dataclass(frozen=True)
class NotEmulated:
    """A command the real unit knows and the emulator cannot carry out.

    It is accepted without effect (the real unit would not beep) and logged; a read-out
    answers ``reply``.
    """

    reason: str
    reply: str | None = None


#: Commands of :data:`~movemaster.protocol.COMMANDS` the emulator does not carry out.
NOT_EMULATED: dict[str, NotEmulated] = {
    "PA": NotEmulated("the pallet geometry (which positions span a pallet) could not be sourced"),
    "PT": NotEmulated("the pallet geometry (which positions span a pallet) could not be sourced; "
                      "no position is defined"),
    "EA": NotEmulated("the twin's input port never changes, so an interrupt could never fire"),
    "DA": NotEmulated("the twin's input port never changes, so no interrupt is armed"),
    "TR": NotEmulated("the twin has no EPROM; its memory lasts as long as the controller"),
    "WR": NotEmulated("the twin has no EPROM; its memory lasts as long as the controller"),
}


def _not_emulated_handler(mnemonic: str, entry: NotEmulated) -> Handler:
    def handler(unit: DriveUnit, *args: Any) -> str | None:
        log.warning("%s: %s cannot be emulated (%s): accepted without effect", unit.name, mnemonic, entry.reason)
        return entry.reply

    return handler


def build_dispatch(cls: type, commands: Mapping[str, CommandSpec] = COMMANDS,
                   not_emulated: Mapping[str, NotEmulated] = NOT_EMULATED) -> dict[str, Handler]:
    """Mnemonic -> handler for every command in ``commands``, from ``cls._cmd_<mnemonic>``.

    Raises ``TypeError`` if a command has neither a handler nor a ``not_emulated`` entry,
    if a read-out's entry has no reply, or if a handler names no command of the table.
    """
    table: dict[str, Handler] = {}
    missing = []
    for mnemonic, spec in commands.items():
        entry = not_emulated.get(mnemonic)
        method = getattr(cls, f"_cmd_{mnemonic.lower()}", None)
        if entry is not None:
            if spec.replies and entry.reply is None:
                raise TypeError(f"{cls.__name__}: read-out {mnemonic} is not emulated but has no reply")
            table[mnemonic] = _not_emulated_handler(mnemonic, entry)
        elif method is not None:
            table[mnemonic] = method
        else:
            missing.append(mnemonic)
    if missing:
        raise TypeError(f"{cls.__name__} has no handler for {', '.join(missing)}: add _cmd_<mnemonic> "
                        "or a NOT_EMULATED entry")
    stale = sorted(n[5:].upper() for n in dir(cls) if n.startswith("_cmd_") and n[5:].upper() not in commands)
    if stale:
        raise TypeError(f"{cls.__name__} handles {', '.join(stale)}, which the command table does not have")
    return table


class DriveUnit(MotionCommands, ProgramCommands):
    """The drive unit's state and command handlers; see the module docstring.

    ``model``: a :class:`RobotModel`, a model name or TOML path (default: the backend's
    model, else the RV-M2). ``backend``: what carries motions out (default a
    :class:`KinematicBackend`).
    ``clock``: time (default a fresh :class:`SimulatedClock`); ``elapse``: how a motion's
    time passes (default: advance a simulated clock, wait a real one).
    ``error_mode_1``: a hardware fault latched from power-on.
    """

    #: Mnemonic -> handler, built from :data:`~movemaster.protocol.COMMANDS`.
    DISPATCH: ClassVar[dict[str, Handler]]

    def __init__(self, model: RobotModel | str | None = None, *, backend: MotionBackend | None = None,
                 settings: ControllerSettings | None = None, clock: Clock | None = None,
                 elapse: Elapse | None = None, error_mode_1: bool = False, name: str = "rvm2sim") -> None:
        if model is None:
            model = backend.model if backend is not None else get_model()
        elif isinstance(model, str):
            model = get_model(model)
        self.name = name
        self.base_model: RobotModel = model
        #: The model with the tool length TL set (what WH and MP use).
        self.model: RobotModel = model
        self.backend: MotionBackend = backend if backend is not None else KinematicBackend(model)
        self.settings = settings or ControllerSettings()
        self.clock: Clock = clock if clock is not None else SimulatedClock()
        self._elapse: Elapse = elapse if elapse is not None else Pacer(self.clock).elapse
        self.limits = Limits.for_model(model)
        power_on = self.settings.power_on_joints or model.nest_joints_deg
        #: The joint count (degrees): what the encoders say.
        self.joints: JointVector = quantize(power_on)
        self.homed = False
        self.speed_level = self.settings.initial_speed_level
        self.high_accel = True
        self.gripper_open = True
        self.grip_force: tuple[int, int, int] | None = None
        self.grip_flag = 0
        self.positions: dict[int, Pose] = {}
        #: The grip flag (GF) stored with each position by PD/HE [guess]; not used by moves.
        self.position_flags: dict[int, int] = {}
        self.program: dict[int, str] = {}
        self.counters: dict[int, int] = {}
        #: The internal register (ID/IN input, CP counter; DR reads it).
        self.register = 0
        self.inputs = int(self.settings.inputs)
        self.outputs = 0
        #: The position last moved to (MO, MS, MA, MT, IP, DP), for IP/DP.
        self.current_position: int | None = None
        #: The posture OG drives to, once HO has set one.
        self.origin_joints: JointVector | None = None
        self.error_mode_1 = bool(error_mode_1)
        self.error_mode_2 = False
        self.last_error: str | None = None
        #: Command lines executed (empty lines never reach the unit).
        self.lines_received = 0
        #: Commands dropped because an error mode was latched.
        self.lines_dropped = 0
        #: Clock time the last motion started so far ends.
        self.busy_until = self.clock.now()
        #: Set by the controller when it closes: a running program stops.
        self.stopping = False
        self._run: ProgramRun | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.DISPATCH = build_dispatch(cls)

    # -- state --------------------------------------------------------------------------
    @property
    def tool_length_mm(self) -> float:
        return self.model.tool_length_mm

    @property
    def error_status(self) -> int:
        """What ER replies: 1 (mode I) before 2 (mode II) before 0."""
        if self.error_mode_1:
            return STATUS_MODE_I
        return STATUS_MODE_II if self.error_mode_2 else STATUS_OK

    def load_program(self, lines: Mapping[int, str]) -> None:
        """Put program lines into memory (as if they had been entered)."""
        self.program.update({int(k): str(v) for k, v in lines.items()})

    def inject_error_mode_1(self) -> None:
        """Latch error mode I (a hardware fault): ER says 1, motions stop, RS cannot clear it."""
        log.warning("%s: error mode I injected", self.name)
        self.error_mode_1 = True

    def clear_error_mode_1(self) -> None:
        """What power-cycling the unit would do to a hardware fault."""
        self.error_mode_1 = False

    def client_opened(self, *, reset_latch: bool = True) -> None:
        """A new host program opened the port: with ``reset_latch`` error mode II left by
        an earlier client is cleared (as if it had sent RS); error mode I stays."""
        if reset_latch and self.error_mode_2:
            log.warning("%s: a new client opened the port: error mode II (%s) left by the previous client "
                        "is cleared", self.name, self.last_error)
            self.error_mode_2 = False
            self.last_error = None

    # -- execution ----------------------------------------------------------------------
    def execute(self, line: bytes | str, overflow: bool = False) -> str | None:
        """Execute one command line (no line end); the reply text without CR LF, or None.

        ``overflow``: the line was longer than the unit accepts (its rest was lost).
        """
        self.lines_received += 1
        raw = line.encode("utf-8") if isinstance(line, str) else bytes(line)
        if overflow:
            self._reject(raw, f"line longer than {self.model.serial.max_line_length} characters")
            return None
        if self.settings.program_entry:
            m = _PROGRAM_LINE.match(raw)
            if m is not None:
                self._store_program_line(raw, int(m.group(1)), m.group(2))
                return None
        return self.run_line(raw)

    def run_line(self, raw: bytes, *, in_program: bool = False) -> str | None:
        """Parse one command and run it through the latch and its handler (a host line,
        or a program line under RN)."""
        if raw.lstrip().startswith(COMMENT_PREFIX.encode("ascii")):
            log.debug("%s: comment %r", self.name, raw)
            return None
        try:
            cmd = parse_command(raw, limits=self.limits)
        except ProtocolError as exc:
            self._reject(raw, self._why_not(raw, exc))
            return None
        mnemonic = cmd.mnemonic
        if in_program:
            refusal = direct_only_refusal(mnemonic, self.settings.direct_only)
            if refusal is not None:  # a line load_program put in without the entry check
                self._reject(raw, refusal)
                return None
        try:
            if self.error_mode_1 and mnemonic not in self.settings.accepted_while_latched:
                self._drop(raw, "error mode I (hardware) is latched: power-cycle the unit")
                return None
            if (self.error_mode_2 and self.settings.ignore_while_latched
                    and mnemonic not in self.settings.accepted_while_latched):
                self._drop(raw, f"error mode II is latched since {self.last_error!r}; only "
                                f"{' '.join(sorted(self.settings.accepted_while_latched))} are accepted until RS")
                return None
            log.debug("%s: runs %r%s", self.name, raw, " (program)" if in_program else "")
            reply = self.DISPATCH[mnemonic](self, *cmd.args)
            if reply is not None:
                reply.encode("ascii")  # a reply the 7-bit line cannot carry is a unit fault
            return reply
        except (Rejected, LimitError) as exc:
            self._reject(raw, str(exc))
        except Exception:
            log.exception("%s: backend failure on %r: error mode I", self.name, raw)
            self.error_mode_1 = True
        return None

    @staticmethod
    def _why_not(raw: bytes, exc: ProtocolError) -> str:
        m = _LOWER_MNEMONIC.match(raw)
        if m is not None and not m.group(1).isupper() and m.group(1).upper().decode() in COMMANDS:
            return (f"lower-case mnemonic {m.group(1).decode()!r}: the unit takes upper-case commands only "
                    f"(send {m.group(1).upper().decode()!r})")
        return str(exc)

    def _drop(self, raw: bytes, reason: str) -> None:
        self.lines_dropped += 1
        log.warning("%s: %r dropped: %s", self.name, raw, reason)

    def _reject(self, raw: bytes, reason: str) -> None:
        """A bad command: nothing on the line, no motion, error mode II latched."""
        level = logging.WARNING if "lower-case" in reason else logging.INFO
        log.log(level, "%s: error mode II (beep): %r: %s", self.name, raw, reason)
        self.error_mode_2 = True
        self.last_error = reason

    def _store_program_line(self, raw: bytes, n: int, text: bytes) -> None:
        if not 1 <= n <= self.limits.program_lines:
            self._reject(raw, f"program line {n} is outside 1..{self.limits.program_lines}")
            return
        if not text.lstrip().startswith(COMMENT_PREFIX.encode("ascii")):
            try:
                cmd = parse_command(text, limits=self.limits)
            except ProtocolError as exc:
                self._reject(raw, f"program line {n}: {self._why_not(text, exc)}")
                return
            refusal = direct_only_refusal(cmd.mnemonic, self.settings.direct_only)
            if refusal is not None:
                self._reject(raw, f"program line {n}: {refusal}")
                return
        self.program[n] = text.decode("ascii").rstrip(" ")

    # -- read-outs and reset --------------------------------------------------------------
    def _cmd_wh(self) -> str:
        return format_pose(self.pose)

    def _cmd_er(self) -> str:
        return format_error_status(self.error_status)

    def _cmd_pr(self, n: int) -> str:
        if int(n) not in self.positions and not self.settings.empty_position_reads_zero:
            raise Rejected(f"position {n} is not defined")
        return format_pose(self.positions.get(int(n), (0.0,) * 5))

    def _cmd_lr(self, n: int) -> str:
        return self.program.get(int(n), "")

    def _cmd_rs(self) -> None:
        if self.error_mode_2:
            log.info("%s: RS clears error mode II", self.name)
        self.error_mode_2 = False
        self.last_error = None

    # -- set-up -------------------------------------------------------------------------
    def _cmd_sp(self, level: int, accel: str | None = None) -> None:
        self.model.speed_fraction(int(level))  # LimitError outside 0..9
        self.speed_level = int(level)
        if accel is not None:
            self.high_accel = accel == "H"

    def _cmd_tl(self, mm: float) -> None:
        self.model = self.base_model.with_tool_length(float(mm))

    def _cmd_gp(self, start: int, retained: int, start_time: int) -> None:
        self.backend.grip_force(int(start), int(retained), int(start_time))
        self.grip_force = (int(start), int(retained), int(start_time))

    def _cmd_gf(self, flag: int) -> None:
        self.grip_flag = int(flag)

    # -- position memory ------------------------------------------------------------------
    def _define(self, n: int, pose: Pose) -> None:
        self.positions[int(n)] = pose
        self.position_flags[int(n)] = self.grip_flag

    def _cmd_pd(self, n: int, x: float, y: float, z: float, p: float, r: float) -> None:
        self._define(n, (x, y, z, p, r))

    def _cmd_he(self, n: int) -> None:
        self._define(n, quantize(self.pose))

    def _cmd_pc(self, a: int, b: int | None = None) -> None:
        lo, hi = sorted((int(a), int(a if b is None else b)))
        for n in range(lo, hi + 1):
            self.positions.pop(n, None)
            self.position_flags.pop(n, None)

    def _cmd_pl(self, a: int, b: int) -> None:
        self._define(a, self._stored(b))

    def _cmd_px(self, a: int, b: int) -> None:
        pa, pb = self.positions.pop(int(a), None), self.positions.pop(int(b), None)
        for n, pose in ((a, pb), (b, pa)):
            if pose is not None:
                self.positions[int(n)] = pose

    def _cmd_sf(self, a: int, b: int) -> None:
        base, offset = self._stored(a), self._stored(b)
        self._define(a, tuple(u + v for u, v in zip(base, offset)))  # type: ignore[arg-type]

    def __repr__(self) -> str:
        return f"DriveUnit({self.name!r}, {self.model.name}, status {self.error_status})"


DriveUnit.DISPATCH = build_dispatch(DriveUnit)


__all__ = [
    "ACCEPTED_WHILE_LATCHED", "ControllerSettings", "DriveUnit", "JOINT_DIGITS", "NOT_EMULATED", "NotEmulated",
    "READOUT_COMMANDS", "build_dispatch", "direct_only_refusal",
]
