"""The Movemaster command table: which commands exist, their fields, replies and timing.

The one place that says which commands exist. :mod:`movemaster.protocol` encodes and
parses lines with it; the virtual drive unit (``sim_twin.unit``) builds its dispatch from
it and refuses to import if a command has no handler. Every row carries the confidence
tag of ``docs/protocol.md`` (the repo's command reference):

* **[multi]** at least two independent RV-M1 drivers that ran on real arms agree;
* **[single]** one such driver shows it;
* **[guess]** recollection of the RV-M1 manual's command list or an inference.

Ranges that are [guess] live in :class:`Limits` (a user with a manual corrects them
there, e.g. ``Limits(counter_range=(1, 50))``) or in the module constants below.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from .model import GRIP_FORCE_RANGE, GRIP_TIME_RANGE, RV_M2, SPEED_LEVELS, TOOL_LENGTH_RANGE_MM, RobotModel

# -- numbers that matter ---------------------------------------------------------------
#: Largest magnitude of a coordinate on the wire, mm [guess]: 4 integer digits.
WIRE_NUMBER_LIMIT = 9999.9
#: Largest magnitude of an angle field (MJ/DJ increments, P and R), degrees [guess]: no
#: joint travels more than a full turn.
ANGLE_LIMIT = 360.0
#: Tool length range of TL, mm (named in the model).
TOOL_LENGTH_RANGE = TOOL_LENGTH_RANGE_MM
#: Intermediate points of MS [guess, from memory of the RV-M1 manual].
MS_POINTS_RANGE = (1, 99)
#: Speed levels of SP (named in the model).
SPEED_RANGE = SPEED_LEVELS
#: Program lines readable by LR [single].
PROGRAM_LINES = 2048
#: Error status codes of ER: 0 ok, 1 error mode I (hardware), 2 error mode II [multi].
ERROR_CODES = (0, 1, 2)
#: Joints that DJ turns: 1 waist .. 5 roll [single].
JOINT_NUMBERS = (1, 5)
#: Counters of SC/IC/DC/CP/CR [guess].
COUNTER_RANGE = (1, 99)
#: Values of a counter, of the internal register and of a compare (EQ/NE/LG/SM) [guess]:
#: a signed 16-bit word. Hexadecimal ``&7FFF`` is accepted where a word is [guess].
WORD_RANGE = (-32768, 32767)
#: Bits of the external I/O ports (OB, TB, EA) [guess].
IO_BITS = (0, 15)
#: TI: tenths of a second [guess].
TIMER_RANGE = (0, 32767)
#: RC: repetitions of a loop [guess].
REPEAT_RANGE = (1, 32767)
#: Pallets of PA/PT and their grid sizes [guess].
PALLET_RANGE = (1, 9)
PALLET_GRID_RANGE = (1, 255)
#: GF: the grip flag (0 open, 1 closed) [guess].
FLAG_RANGE = (0, 1)
#: A comment line starts with this character (program lines and direct input) [guess].
COMMENT_PREFIX = "'"

FieldKind = Literal["num", "int", "pos", "line", "letter", "word", "bit"]
ReplyKind = Literal["pose", "status", "text", "number"]


@dataclass(frozen=True)
class Limits:
    """Bounds used in validation. The model gives the line length and position memory;
    the [guess] ranges default to the module constants and can be corrected here by a
    user with a manual (``MovemasterArm(..., limits=Limits.for_model(m, ms_points_range=(1, 50)))``).
    """

    max_line_length: int = RV_M2.serial.max_line_length
    position_slots: int = RV_M2.position_slots
    program_lines: int = PROGRAM_LINES
    number_limit: float = WIRE_NUMBER_LIMIT
    angle_limit: float = ANGLE_LIMIT
    tool_length_range: tuple[float, float] = TOOL_LENGTH_RANGE
    ms_points_range: tuple[int, int] = MS_POINTS_RANGE
    counter_range: tuple[int, int] = COUNTER_RANGE
    word_range: tuple[int, int] = WORD_RANGE
    io_bits_range: tuple[int, int] = IO_BITS

    @classmethod
    def for_model(cls, model: RobotModel, **overrides: Any) -> Limits:
        """The limits of ``model`` (its line length and position memory), plus overrides."""
        return cls(max_line_length=model.serial.max_line_length, position_slots=model.position_slots, **overrides)


DEFAULT_LIMITS = Limits()


@dataclass(frozen=True)
class FieldSpec:
    """One field of a command.

    ``kind``: ``num`` (decimal, 0.1 resolution, signed), ``int`` (plain integer),
    ``pos`` (stored position number 1..slots), ``line`` (program line 1..lines),
    ``letter`` (one of ``choices``), ``word`` (signed integer, or ``&`` and hex digits),
    ``bit`` (an I/O bit with an optional sign: ``+3`` on, ``-3`` off; parsed as the text
    ``"+3"``/``"-3"``). The range is ``lo..hi``, or taken from :class:`Limits` when
    ``bound`` names one: ``number``, ``angle`` (symmetric), or a ``<bound>_range`` pair.
    """

    name: str
    kind: FieldKind
    lo: float = 0
    hi: float = 0
    choices: str = ""
    bound: str = ""

    def bounds(self, limits: Limits) -> tuple[float, float]:
        if self.kind == "pos":
            return 1, limits.position_slots
        if self.kind == "line":
            return 1, limits.program_lines
        if self.kind == "word" and not self.bound:
            return limits.word_range
        if self.kind == "bit":
            return limits.io_bits_range
        if self.bound == "number":
            return -limits.number_limit, limits.number_limit
        if self.bound == "angle":
            return -limits.angle_limit, limits.angle_limit
        if self.bound:
            lo, hi = getattr(limits, self.bound + "_range")
            return lo, hi
        return self.lo, self.hi


@dataclass(frozen=True)
class CommandSpec:
    """One row of the command table."""

    mnemonic: str
    fields: tuple[FieldSpec, ...] = ()
    #: How many trailing fields may be left out (``MO n[,O|C]``: 1).
    optional: int = 0
    #: What the single reply line holds, or None for a command without reply [multi].
    reply: ReplyKind | None = None
    #: True if the controller takes time to execute it (motion, gripper, timer).
    motion: bool = False
    description: str = ""
    tag: str = "[multi]"
    #: The family of ``docs/protocol.md``: motion, position, program, hand, io, readout, other.
    family: str = "motion"

    @property
    def replies(self) -> bool:
        return self.reply is not None

    @property
    def min_fields(self) -> int:
        return len(self.fields) - self.optional

    @property
    def max_fields(self) -> int:
        return len(self.fields)


def _num(name: str, bound: str = "number") -> FieldSpec:
    return FieldSpec(name, "num", bound=bound)


def _ang(name: str) -> FieldSpec:
    return FieldSpec(name, "num", bound="angle")


def _int(name: str, lo: int, hi: int) -> FieldSpec:
    return FieldSpec(name, "int", lo, hi)


def _pos(name: str) -> FieldSpec:
    return FieldSpec(name, "pos")


def _line(name: str) -> FieldSpec:
    return FieldSpec(name, "line")


def _counter(name: str = "counter") -> FieldSpec:
    return FieldSpec(name, "int", bound="counter")


def _word(name: str) -> FieldSpec:
    return FieldSpec(name, "word")


def _bit(name: str = "bit") -> FieldSpec:
    return FieldSpec(name, "bit")


_POSE = (_num("x"), _num("y"), _num("z"), _ang("p"), _ang("r"))
_XYZ = (_num("dx"), _num("dy"), _num("dz"))
_HAND = FieldSpec("hand", "letter", choices="OC")


def _spec(mnemonic: str, fields: tuple[FieldSpec, ...] = (), description: str = "", tag: str = "[guess]",
          family: str = "motion", **kw: Any) -> CommandSpec:
    return CommandSpec(mnemonic, fields, description=description, tag=tag, family=family, **kw)


_MOTION = (
    _spec("MJ", tuple(_ang(n) for n in ("w", "s", "e", "p", "r")), "relative joint move (waist, shoulder, elbow, "
          "pitch, roll)", "[multi]", motion=True),
    _spec("DJ", (FieldSpec("joint", "int", *JOINT_NUMBERS), _ang("deg")), "turn one joint (1 waist .. 5 roll) "
          "by an angle", "[single]", motion=True),
    _spec("MP", _POSE, "move the tool point to an absolute pose, joint-interpolated", "[multi]", motion=True),
    _spec("DW", _XYZ, "move the tool point by increments, joint-interpolated", "[single]", motion=True),
    _spec("DS", _XYZ, "move the tool point by increments in a straight line", "[single]", motion=True),
    _spec("MO", (_pos("n"), _HAND), "move to stored position n, hand open/closed", "[single]", optional=1,
          motion=True),
    _spec("MS", (_pos("n"), FieldSpec("k", "int", bound="ms_points"), _HAND), "straight-line move to position n "
          "through k intermediate points", "[multi]", optional=1, motion=True),
    _spec("MC", (_pos("a"), _pos("b")), "continuous move through positions a..b", "[multi]", motion=True),
    _spec("MA", (_pos("a"), _pos("b"), _HAND), "move to position a plus the increments held in position b",
          optional=1, motion=True),
    _spec("MT", (_pos("a"), _num("mm"), _HAND), "move to position a displaced by mm along the tool axis",
          optional=1, motion=True),
    _spec("IP", (), "move to the next defined position above the current one", motion=True),
    _spec("DP", (), "move to the next defined position below the current one", motion=True),
    _spec("NT", (), "nest: drive to the mechanical origin", "[multi]", motion=True),
    _spec("OG", (), "move to the reference (origin) posture", "[multi]", motion=True),
    _spec("HO", (), "make the current posture the reference posture of OG"),
    _spec("TI", (_int("tenths", *TIMER_RANGE),), "wait tenths of a second", motion=True),
    _spec("SP", (_int("level", *SPEED_RANGE), FieldSpec("accel", "letter", choices="HL")), "speed level 0..9, "
          "H/L acceleration", "[multi]", optional=1),
    _spec("TL", (_num("mm", "tool_length"),), "tool length, flange to tool point", "[multi]"),
)

_POSITIONS = (
    _spec("PD", (_pos("n"),) + _POSE, "define position n", "[multi]", "position"),
    _spec("HE", (_pos("n"),), "store the current pose as position n", "[single]", "position"),
    _spec("PC", (_pos("a"), _pos("b")), "clear position a (or a..b)", "[multi]", "position", optional=1),
    _spec("PL", (_pos("a"), _pos("b")), "copy position b into position a", family="position"),
    _spec("PX", (_pos("a"), _pos("b")), "exchange positions a and b", family="position"),
    _spec("SF", (_pos("a"), _pos("b")), "shift position a by the coordinates of position b", family="position"),
    _spec("PA", (_int("pallet", *PALLET_RANGE), _int("columns", *PALLET_GRID_RANGE),
                 _int("rows", *PALLET_GRID_RANGE)), "assign a pallet's grid size", family="position"),
    _spec("PT", (_int("pallet", *PALLET_RANGE),), "compute a pallet grid point into a position", family="position"),
)

_PROGRAM = tuple(
    _spec(m, f, d, family="program", optional=o)
    for m, f, d, o in (
        ("RN", (_line("start"), _line("end")), "run the stored program from line start (to line end)", 2),
        ("ED", (), "end of the program", 0),
        ("GT", (_line("line"),), "go to program line", 0),
        ("GS", (_line("line"),), "call the subroutine at program line", 0),
        ("RT", (), "return from a subroutine", 0),
        ("RC", (_int("times", *REPEAT_RANGE),), "repeat the lines up to NX", 0),
        ("NX", (), "end of an RC loop", 0),
        ("SC", (_counter(), _word("value")), "set a counter (default 0)", 1),
        ("IC", (_counter(),), "increment a counter", 0),
        ("DC", (_counter(),), "decrement a counter", 0),
        ("CP", (_counter(),), "load a counter into the internal register", 0),
        ("EQ", (_word("value"), _line("line")), "jump if the internal register equals value", 0),
        ("NE", (_word("value"), _line("line")), "jump if the internal register differs from value", 0),
        ("LG", (_word("value"), _line("line")), "jump if the internal register is larger than value", 0),
        ("SM", (_word("value"), _line("line")), "jump if the internal register is smaller than value", 0),
        ("TB", (_bit(), _line("line")), "jump if input bit is on (+) / off (-)", 0),
        ("EA", (_bit(), _line("line")), "enable an interrupt by an input bit", 0),
        ("DA", (FieldSpec("bit", "int", *IO_BITS),), "disable an input bit's interrupt", 0),
        ("NW", (), "delete every program line and position", 0),
        ("DL", (_line("a"), _line("b")), "delete program line a (or a..b)", 1),
    )
)

_HAND_IO = (
    _spec("GO", (), "open the gripper", "[multi]", "hand", motion=True),
    _spec("GC", (), "close the gripper", "[multi]", "hand", motion=True),
    _spec("GP", (_int("start", *GRIP_FORCE_RANGE), _int("retained", *GRIP_FORCE_RANGE),
                 _int("time", *GRIP_TIME_RANGE)), "grip force", "[multi]", "hand"),
    _spec("GF", (_int("flag", *FLAG_RANGE),), "grip flag stored with later PD/HE", family="hand"),
    _spec("ID", (), "read the input port into the internal register", family="io"),
    _spec("IN", (), "read the input port with strobe into the internal register", family="io"),
    _spec("OB", (_bit(),), "set (+) or reset (-) one output bit", family="io"),
    _spec("OD", (_word("value"),), "write the output port", family="io"),
    _spec("OT", (_word("value"),), "write the output port with strobe", family="io"),
)

_READOUTS = (
    _spec("WH", (), "where: current tool-point pose", "[multi]", "readout", reply="pose"),
    _spec("ER", (), "error status 0/1/2", "[multi]", "readout", reply="status"),
    _spec("PR", (_pos("n"),), "read stored position n", "[multi]", "readout", reply="pose"),
    _spec("LR", (_line("n"),), "read program line n", "[single]", "readout", reply="text"),
    _spec("CR", (_counter(),), "read a counter", "[guess]", "readout", reply="number"),
    _spec("DR", (), "read the internal register (last input or compare value)", "[guess]", "readout",
          reply="number"),
)

_OTHER = (
    _spec("RS", (), "reset: clear error mode II", "[multi]", "other"),
    _spec("TR", (), "load program and positions from the EPROM", family="other"),
    _spec("WR", (), "write program and positions to the EPROM", family="other"),
)

_SPECS = _MOTION + _POSITIONS + _PROGRAM + _HAND_IO + _READOUTS + _OTHER

#: The command table, keyed by mnemonic (``docs/protocol.md`` documents each row).
COMMANDS: dict[str, CommandSpec] = {s.mnemonic: s for s in _SPECS}
if len(COMMANDS) != len(_SPECS):  # pragma: no cover - a table edit that repeats a mnemonic
    raise RuntimeError("the command table names a mnemonic twice")

#: The commands that answer with one line (WH, ER, PR, LR, CR, DR).
READOUT_COMMANDS: frozenset[str] = frozenset(m for m, s in COMMANDS.items() if s.replies)
#: Commands the unit executes only when sent directly, never as a stored program line:
#: listed "direct only" in the data file of an RV-M1 simulator that cites the manual
#: [single] (``shared/docs/rvm2-protocol.md`` section 6). What the unit does with such a
#: line is not described: refusing it with error mode II, like any bad line, is a [guess].
DIRECT_ONLY_COMMANDS: frozenset[str] = frozenset({"MJ", "MP", "PD", "DL"})
if not DIRECT_ONLY_COMMANDS <= set(COMMANDS):  # pragma: no cover - a table edit that drops one
    raise RuntimeError("DIRECT_ONLY_COMMANDS names a command the table does not have")

__all__ = [
    "ANGLE_LIMIT", "COMMANDS", "COMMENT_PREFIX", "COUNTER_RANGE", "CommandSpec", "DEFAULT_LIMITS",
    "DIRECT_ONLY_COMMANDS", "ERROR_CODES", "FieldKind", "FieldSpec", "JOINT_NUMBERS", "Limits", "MS_POINTS_RANGE", "PROGRAM_LINES", "READOUT_COMMANDS",
    "ReplyKind", "SPEED_RANGE", "TOOL_LENGTH_RANGE", "WIRE_NUMBER_LIMIT", "WORD_RANGE",
]
