"""The virtual drive unit as a whole: bytes in, bytes out, on a simulated or real clock.

:class:`VirtualController` is what the transports talk to (the ``rvm2sim://`` URL handler
and the pseudo-terminal server in :mod:`sim_twin.pty_port` both sit on
:meth:`~VirtualController.feed` and :meth:`~VirtualController.read_output`). It is split
the way the driver is, and the way pymodbus's server side is:

* :class:`~sim_twin.unit.DriveUnit` (:mod:`sim_twin.unit`): the unit's state and command
  handlers; one line in, the reply text out. Behaviour and fidelity gaps are there.
* :class:`~sim_twin.line.SerialLine` (:mod:`sim_twin.line`): framing, wire rate, faults.
* this module: it passes each line the line layer completes to the unit and the unit's
  reply back to the line, and owns the execution thread.

Time. On a :class:`~movemaster.clock.SimulatedClock` everything is instant: lines are
executed as they are fed, each motion advances simulated time by its duration and the
controller is never seen busy. On a :class:`~movemaster.clock.RealClock` (optionally
scaled) a worker thread executes the lines in order, each once it has arrived, and waits
out each motion, so a read-out's reply is released only after every earlier motion has
finished (the ``ER`` barrier works), and :attr:`~VirtualController.busy` /
:attr:`~VirtualController.ready` behave like the unit's handshake line (CTS). Host RTS
is not honoured.

Back-pressure. :meth:`~VirtualController.feed` takes every line at once (a host without
flow control: the unit queues them). :meth:`~VirtualController.feed_paced` is a host
with RTS/CTS: it hands the unit one line at a time, each once the unit is ready again
(CTS up), so it returns when the last line has been taken, one motion before the end of
a stream of motions. On a simulated clock the unit is never busy: both are the same and
no wall time passes.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

from movemaster.arm import JointVector
from movemaster.clock import Clock, SimulatedClock
from movemaster.model import RobotModel

from .backend import MotionBackend
from .line import REPLY_END, FaultPlan, HostLine, PortVanishedError, SerialLine, line_chunks
from .pacing import WAIT_SLICE_S, Pacer
from .unit import READOUT_COMMANDS, ControllerSettings, DriveUnit, Pose

log = logging.getLogger(__name__)


class WriteTimeout(TimeoutError):
    """:meth:`VirtualController.feed_paced` ran out of time with the unit busy; ``written``:
    the bytes it had handed over by then."""

    def __init__(self, written: int) -> None:
        super().__init__(written)
        self.written = written

    def __str__(self) -> str:
        return f"write timeout: the unit stayed busy (CTS low); {self.written} bytes written"


class _Delegated:
    """An attribute of the controller that lives in one of its layers (``_unit``, ``_line``).

    Read-only unless ``writable`` (then setting it sets the layer's attribute).
    """

    def __init__(self, layer: str, doc: str = "", *, writable: bool = False) -> None:
        self.layer, self.writable, self.__doc__ = layer, writable, doc
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        return self if obj is None else getattr(getattr(obj, self.layer), self.name)

    def __set__(self, obj: Any, value: Any) -> None:
        if not self.writable:
            raise AttributeError(f"{type(obj).__name__}.{self.name} is read-only")
        setattr(getattr(obj, self.layer), self.name, value)


class VirtualController:
    """A Movemaster drive unit in software. Thread-safe; see the module docstring.

    ``model``: a :class:`RobotModel`, a model name or TOML path (default: the backend's
    model, else the RV-M2). ``backend``: what carries motions out (default a
    :class:`~sim_twin.backend.KinematicBackend`). ``clock``: shared time (default a fresh
    :class:`SimulatedClock`). ``wire``: emulate the line's character rate.
    ``own_backend``: close the backend in :meth:`close` (default: only one it created).
    """

    # -- the unit's state (changed only by the executing thread) --
    model: RobotModel = _Delegated("_unit", "The model with the tool length TL set (what WH and MP use).",
                                   writable=True)
    base_model: RobotModel = _Delegated("_unit", "The model as given, before any TL.", writable=True)
    backend: MotionBackend = _Delegated("_unit", "What carries the motions out.", writable=True)
    settings: ControllerSettings = _Delegated("_unit", "The [guess] behaviour of the unit.", writable=True)
    last_error: str | None = _Delegated("_unit", "Why error mode II was last latched.", writable=True)
    joints: JointVector = _Delegated("_unit", "The unit's joint count (degrees): what its encoders say.")
    homed: bool = _Delegated("_unit", "True once NT has run.")
    pose: Pose = _Delegated("_unit", "Forward kinematics of :attr:`joints` at the current tool length (WH).")
    speed_level: int = _Delegated("_unit", "The SP level.")
    high_accel: bool = _Delegated("_unit", "SP's H (True) or L acceleration.")
    gripper_open: bool = _Delegated("_unit", "The hand's state (GO/GC).")
    grip_force: tuple[int, int, int] | None = _Delegated("_unit", "The last GP, or None.")
    tool_length_mm: float = _Delegated("_unit", "The tool length TL set.")
    error_status: int = _Delegated("_unit", "What ER would reply: 1 (mode I) before 2 (mode II) before 0.")
    busy_until: float = _Delegated("_unit", "Clock time the last motion started so far ends.")
    lines_received: int = _Delegated("_unit", "Command lines received so far (empty lines not counted).")
    lines_dropped: int = _Delegated("_unit", "Commands dropped because an error mode was latched.")
    counters: dict[int, int] = _Delegated("_unit", "The counters (SC, IC, DC; CR reads them).")
    register: int = _Delegated("_unit", "The internal register (ID/IN, CP; DR reads it).")
    inputs: int = _Delegated("_unit", "The input port (ID, IN, TB).", writable=True)
    outputs: int = _Delegated("_unit", "The output port (OB, OD, OT).")
    # -- the line's --
    faults: FaultPlan = _Delegated("_line", "The faults injected on the line.", writable=True)
    wire: bool = _Delegated("_line", "True if the line's character rate is emulated.", writable=True)
    vanished: bool = _Delegated("_line", "True once the port has disappeared.")
    closed: bool = _Delegated("_line", "True once :meth:`close` has run.")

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
        self.name = name
        self.clock: Clock = clock if clock is not None else SimulatedClock()
        self._owns_backend = backend is None if own_backend is None else bool(own_backend)
        self._stop = threading.Event()
        self._pacer = Pacer(self.clock, self._stop)
        faults = faults or FaultPlan()
        self._unit = DriveUnit(model, backend=backend, settings=settings, clock=self.clock,
                               elapse=self._pacer.elapse, error_mode_1=faults.errmode1, name=name)
        self._line = SerialLine(self._unit.base_model.serial, self._pacer, faults=faults, wire=wire, name=name)
        # -- execution: lines waiting for the worker (real clock) --
        self._exec_lock = threading.RLock()
        self._in_cond = threading.Condition(threading.Lock())
        self._pending: deque[HostLine] = deque()
        self._executing = False
        self._worker: threading.Thread | None = None
        log.debug("virtual controller %s: %s, %s clock, wire=%s", name, self.model.name,
                  "simulated" if self._pacer.simulated else f"real x{self._pacer.scale:g}", self.wire)

    # =====================================================================================
    # state, for transports and tests
    # =====================================================================================
    @property
    def positions(self) -> dict[int, Pose]:
        """A copy of the position memory."""
        return dict(self._unit.positions)

    @property
    def program(self) -> dict[int, str]:
        """A copy of the program memory (LR reads it)."""
        return dict(self._unit.program)

    def load_program(self, lines: dict[int, str]) -> None:
        """Put program lines into memory (as if they had been entered)."""
        self._unit.load_program(lines)

    @property
    def busy(self) -> bool:
        """True while commands are queued or a motion is in progress (CTS low)."""
        return self._executing or bool(self._pending)

    @property
    def ready(self) -> bool:
        """The handshake output (the host's CTS): ready for the next command."""
        return not self.busy and not self._line.vanished

    # =====================================================================================
    # faults on demand
    # =====================================================================================
    def inject_error_mode_1(self) -> None:
        """Latch error mode I (a hardware fault): ER says 1, motions stop, RS cannot clear it."""
        self._unit.inject_error_mode_1()

    def clear_error_mode_1(self) -> None:
        """What power-cycling the unit would do to a hardware fault."""
        self._unit.clear_error_mode_1()

    def vanish(self) -> None:
        """Make the port disappear now: queued output is lost, reads and writes fail."""
        self._line.vanish()
        with self._in_cond:
            self._pending.clear()
            self._in_cond.notify_all()

    # =====================================================================================
    # bytes in: lines to the unit, its replies to the line
    # =====================================================================================
    def feed(self, data: bytes) -> int:
        """Bytes from the host. Complete lines are executed in order (at once on a
        simulated clock, by the worker thread on a real one). Returns ``len(data)``.

        Raises :class:`PortVanishedError` once the port has vanished.
        """
        self._line.check_writable()
        data = bytes(data)
        if not data:
            return 0
        if self._pacer.simulated:
            with self._exec_lock:
                for line in self._line.receive(data):
                    self._arrived(line)
                    self._execute(line)
            return len(data)
        with self._in_cond:
            lines = self._line.receive(data)
            for line in lines:
                self._arrived(line)
            if lines:
                self._pending.extend(lines)
                self._in_cond.notify_all()
            self._ensure_worker()
        return len(data)

    def feed_paced(self, data: bytes, timeout: float | None = None) -> int:
        """Bytes from a host that honours CTS (RTS/CTS flow control): line by line
        (:func:`~sim_twin.line.line_chunks`), each once the unit is no longer busy, so a
        streaming host is held back as a real unit's CTS holds it. Returns ``len(data)``;
        :class:`WriteTimeout` when ``timeout`` wall seconds pass with the unit still busy.
        """
        data = bytes(data)
        deadline = None if timeout is None else time.monotonic() + timeout
        written = 0
        for chunk in line_chunks(data):
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self.wait_idle(left):
                raise WriteTimeout(written)
            self.feed(chunk)
            written += len(chunk)
        return written

    def _arrived(self, line: HostLine) -> None:
        log.debug("%s: line %r arrived (clock %.3f s)%s", self.name, line.data, line.arrival,
                  ", too long" if line.overflow else "")

    def client_opened(self, *, reset_latch: bool = True) -> None:
        """A new host program opened the port (the pty server sees it): with
        ``reset_latch``, error mode II left by the previous client is cleared."""
        with self._exec_lock:
            self._unit.client_opened(reset_latch=reset_latch)

    def _execute(self, line: HostLine) -> None:
        """One line through the unit; its reply onto the line; then the line-count faults."""
        if self._line.vanishing:
            return
        unit = self._unit
        try:
            reply = unit.execute(line.data, line.overflow)
            if reply is not None:
                self._line.emit(reply, unit.settings.reply_end.encode("ascii"))
        finally:
            after = self._line.faults.errmode1_after
            if after is not None and unit.lines_received >= after and not unit.error_mode_1:
                unit.inject_error_mode_1()
            self._line.served(unit.lines_received)

    # =====================================================================================
    # the worker (real clock)
    # =====================================================================================
    def _ensure_worker(self) -> None:
        if self._worker is None and not self.closed:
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
                self._pacer.wait_until(line.arrival)
                if self._stop.is_set():
                    return
                with self._exec_lock:
                    self._execute(line)
            except Exception:  # keep the unit alive; a bug here is a hardware fault
                log.exception("%s: internal error executing %r", self.name, line.data)
                self._unit.error_mode_1 = True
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
            while self.busy and not self.vanished and not self.closed:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._in_cond.wait(WAIT_SLICE_S if left is None else min(left, WAIT_SLICE_S))
        return True

    # =====================================================================================
    # bytes out (the line's)
    # =====================================================================================
    @property
    def in_waiting(self) -> int:
        """Reply bytes that have arrived at the host and not been read."""
        return self._line.in_waiting

    def read_output(self, size: int | None = None, timeout: float | None = 0.0, *, until: bytes | None = None) -> bytes:
        """Reply bytes for the host, as a serial port's ``read`` delivers them
        (:meth:`SerialLine.read_output <sim_twin.line.SerialLine.read_output>`)."""
        return self._line.read_output(size, timeout, until=until)

    def read_line(self, timeout: float | None = 0.0) -> bytes:
        """Read up to and including the next CR LF (or what arrives within ``timeout``)."""
        return self._line.read_line(timeout)

    def wait_output(self, timeout: float | None = None) -> bool:
        """Block until reply bytes have arrived (True), or ``timeout`` wall seconds pass;
        True at once when the port has vanished, so the caller's next read raises."""
        return self._line.wait_output(timeout)

    def discard_output(self) -> int:
        """Drop reply bytes that have arrived (the host's reset_input_buffer); count dropped."""
        return self._line.discard_output()

    def cancel_read(self) -> None:
        """Wake up every blocked :meth:`read_output` (it returns what it has)."""
        self._line.cancel_read()

    def flush_input(self, timeout: float | None = None) -> bool:
        """Wait until every byte fed so far has crossed the (emulated) wire."""
        return self._line.flush_input(timeout)

    # =====================================================================================
    # life cycle
    # =====================================================================================
    def close(self) -> None:
        """Stop the worker and release a backend the controller created. Idempotent."""
        if self.closed:
            return
        self._line.close()
        self._unit.stopping = True
        self._stop.set()
        with self._in_cond:
            self._in_cond.notify_all()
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
                f"{'sim' if self._pacer.simulated else 'real'} clock, status {self.error_status})")


__all__ = [
    "ControllerSettings", "FaultPlan", "PortVanishedError", "READOUT_COMMANDS", "REPLY_END",
    "VirtualController", "WriteTimeout",
]
