"""The drive unit's program memory, counters, internal register and I/O ports.

A mixin of :class:`~sim_twin.unit.DriveUnit` (split from it by responsibility). What the
RV-M1 manual's program commands are said to do ([guess] throughout, see
``docs/protocol.md``):

* numbered host lines (``10 DJ 1,+5.0``) are stored as program lines (the unit's
  ``execute``), except the direct-execution-only MJ MP PD DL (``10 MJ ...`` is refused
  with error mode II and nothing is stored: the list [single], the error [guess];
  :attr:`ControllerSettings.direct_only`); ``RN [a[,b]]`` runs lines a..b in order, each **through the same parse,
  latch and handlers as a command from the host** (:meth:`DriveUnit.run_line`); a read-out
  in a program sends its reply to the host like a direct one;
* ``ED`` ends the run; ``GT`` jumps; ``GS``/``RT`` call and return; ``RC n`` .. ``NX``
  repeats; ``EQ``/``NE``/``LG``/``SM`` jump on the internal register; ``TB`` jumps on an
  input bit. Jump commands outside a running program are refused (error mode II);
* a rejected line (error mode II) or error mode I stops the run; so does
  :attr:`ControllerSettings.program_step_limit` executed lines (an endless ``GT`` loop on a
  simulated clock would otherwise never return), with a warning;
* counters (SC, IC, DC, CP, CR) are signed 16-bit words; the internal register holds the
  last ID/IN input or CP counter (DR reads it); the input port is :attr:`inputs` (set by a
  test or a twin, 0 by default: no external hardware), the output port :attr:`outputs`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from movemaster.commands import WORD_RANGE
from movemaster.protocol import format_word

from .unit_motion import Rejected

log = logging.getLogger(__name__)

#: The output/input ports are 16 bits wide [guess].
PORT_MASK = 0xFFFF


@dataclass
class ProgramRun:
    """The state of one RN: where it is and where it goes next."""

    start: int
    end: int
    line: int = 0
    next_line: int | None = None
    calls: list[int | None] = field(default_factory=list)
    loops: list[tuple[int | None, int]] = field(default_factory=list)  # (first line of the body, runs left)
    ended: bool = False
    steps: int = 0


class ProgramCommands:
    """Program, counter, register and I/O handlers; the state is :class:`DriveUnit`'s."""

    program: dict[int, str]
    positions: dict[int, Any]
    counters: dict[int, int]
    register: int
    inputs: int
    outputs: int
    settings: Any
    name: str
    error_mode_1: bool
    error_mode_2: bool
    last_error: str | None
    stopping: bool
    _run: ProgramRun | None

    def run_line(self, raw: bytes, *, in_program: bool = False) -> str | None:  # pragma: no cover - DriveUnit's
        raise NotImplementedError

    # -- program memory ---------------------------------------------------------------
    def _after(self, n: int) -> int | None:
        later = [k for k in self.program if k > n]
        return min(later) if later else None

    def _cmd_rn(self, start: int | None = None, end: int | None = None) -> str | None:
        if self._run is not None:
            raise Rejected("RN inside a running program")
        if not self.program:
            raise Rejected("RN: no program is stored")
        first = min(self.program) if start is None else int(start)
        last = max(self.program) if end is None else int(end)
        if first not in self.program:
            raise Rejected(f"RN: program line {first} does not exist")
        run = self._run = ProgramRun(first, last)
        replies: list[str] = []
        log.info("%s: RN runs program lines %d..%d", self.name, first, last)
        try:
            n: int | None = first
            while n is not None and n <= last and not run.ended:
                if self.stopping:
                    log.warning("%s: program stopped at line %d: the controller is closing", self.name, n)
                    break
                run.steps += 1
                if run.steps > self.settings.program_step_limit:
                    log.warning("%s: program stopped at line %d after %d lines (ControllerSettings."
                                "program_step_limit)", self.name, n, self.settings.program_step_limit)
                    break
                run.line, run.next_line = n, self._after(n)
                reply = self.run_line(self.program[n].encode("ascii"), in_program=True)
                if reply is not None:
                    replies.append(reply)
                if self.error_mode_1 or self.error_mode_2:
                    log.warning("%s: program stopped at line %d (%r): error mode %s%s", self.name, n,
                                self.program[n], "I" if self.error_mode_1 else "II",
                                f": {self.last_error}" if self.error_mode_2 else "")
                    break
                n = run.next_line
        finally:
            self._run = None
        return self.settings.reply_end.join(replies) if replies else None

    def _running(self, mnemonic: str) -> ProgramRun:
        if self._run is None:
            raise Rejected(f"{mnemonic} works only in a program run by RN")
        return self._run

    def _jump(self, mnemonic: str, line: int) -> None:
        run = self._running(mnemonic)
        if int(line) not in self.program:
            raise Rejected(f"{mnemonic}: program line {line} does not exist")
        run.next_line = int(line)

    def _cmd_ed(self) -> None:
        self._running("ED").ended = True

    def _cmd_gt(self, line: int) -> None:
        self._jump("GT", line)

    def _cmd_gs(self, line: int) -> None:
        run = self._running("GS")
        back = run.next_line
        self._jump("GS", line)
        run.calls.append(back)

    def _cmd_rt(self) -> None:
        run = self._running("RT")
        if not run.calls:
            raise Rejected("RT without GS")
        run.next_line = run.calls.pop()

    def _cmd_rc(self, times: int) -> None:
        run = self._running("RC")
        run.loops.append((run.next_line, int(times)))

    def _cmd_nx(self) -> None:
        run = self._running("NX")
        if not run.loops:
            raise Rejected("NX without RC")
        body, left = run.loops[-1]
        if left > 1:
            run.loops[-1] = (body, left - 1)
            run.next_line = body
        else:
            run.loops.pop()

    def _compare(self, mnemonic: str, holds: bool, line: int) -> None:
        self._running(mnemonic)
        if holds:
            self._jump(mnemonic, line)

    def _cmd_eq(self, value: int, line: int) -> None:
        self._compare("EQ", self.register == value, line)

    def _cmd_ne(self, value: int, line: int) -> None:
        self._compare("NE", self.register != value, line)

    def _cmd_lg(self, value: int, line: int) -> None:
        self._compare("LG", self.register > value, line)

    def _cmd_sm(self, value: int, line: int) -> None:
        self._compare("SM", self.register < value, line)

    def _cmd_tb(self, bit: str, line: int) -> None:
        on = bool(self.inputs >> int(bit[1:]) & 1)
        self._compare("TB", on == (bit[0] == "+"), line)

    def _cmd_nw(self) -> None:
        self.program.clear()
        self.positions.clear()

    def _cmd_dl(self, a: int, b: int | None = None) -> None:
        lo, hi = sorted((int(a), int(a if b is None else b)))
        for n in [k for k in self.program if lo <= k <= hi]:
            del self.program[n]

    # -- counters and the internal register -------------------------------------------
    def _set_counter(self, n: int, value: int) -> None:
        lo, hi = WORD_RANGE
        if not lo <= value <= hi:
            raise Rejected(f"counter {n} would leave {lo}..{hi}")
        self.counters[int(n)] = int(value)

    def _cmd_sc(self, counter: int, value: int = 0) -> None:
        self._set_counter(counter, value)

    def _cmd_ic(self, counter: int) -> None:
        self._set_counter(counter, self.counters.get(int(counter), 0) + 1)

    def _cmd_dc(self, counter: int) -> None:
        self._set_counter(counter, self.counters.get(int(counter), 0) - 1)

    def _cmd_cp(self, counter: int) -> None:
        self.register = self.counters.get(int(counter), 0)

    def _cmd_cr(self, counter: int) -> str:
        return format_word(self.counters.get(int(counter), 0))

    def _cmd_dr(self) -> str:
        return format_word(self.register)

    # -- I/O ports --------------------------------------------------------------------
    def _input_word(self) -> int:
        value = int(self.inputs) & PORT_MASK
        return value - (1 << 16) if value > WORD_RANGE[1] else value

    def _cmd_id(self) -> None:
        self.register = self._input_word()

    def _cmd_in(self) -> None:
        self.register = self._input_word()  # no strobe line to wait for in the twin

    def _cmd_ob(self, bit: str) -> None:
        mask = 1 << int(bit[1:])
        self.outputs = (self.outputs | mask) if bit[0] == "+" else (self.outputs & ~mask & PORT_MASK)

    def _cmd_od(self, value: int) -> None:
        self.outputs = int(value) & PORT_MASK

    def _cmd_ot(self, value: int) -> None:
        self.outputs = int(value) & PORT_MASK  # no strobe line in the twin


__all__ = ["PORT_MASK", "ProgramCommands", "ProgramRun"]
