"""``rvm2sim://``: the virtual controller as a pyserial port, in-process.

``serial.serial_for_url("rvm2sim://?model=RV-M1&clock=real&scale=10")`` (after
``import sim_twin``) gives a port that behaves like the drive unit's: writes return at
once, reads honour ``timeout`` (what arrived within it), ``in_waiting``,
``reset_input_buffer`` and ``cts`` (the unit's readiness) work. With ``rtscts=True`` a
write is held back by the unit's CTS, as on a real line: it hands over one line at a time,
each once the unit is no longer busy, so it returns when its last line has been taken
(``write_timeout`` raises ``SerialTimeoutException``); without, every line is taken at
once and queued (:meth:`VirtualController.feed_paced`). On a simulated clock the unit is
never seen busy: no wall time passes either way.

Query options (unknown ones raise ``ValueError`` naming them):

========================  =============================================================
``model=NAME|PATH``       robot model name (``RV-M2``, ``RV-M1``) or TOML file
``clock=sim|real``        simulated (instant, default) or real time
``scale=S``               real clock speed-up factor (``clock=real`` only), default 1
``wire=0|1``              emulate the character rate of the model's baud and framing
``session=NAME``          open the controller registered in :mod:`sim_twin.sessions`
                          (no other option may be combined with it)
``twin=1``                drive the backend built by the factory registered for
                          ``"twin"`` (the PyBullet twin); ``ValueError`` if none is
``drop=P``, ``garble=P``  probability that a reply byte is lost / has a bit flipped
``delay=S``               clock seconds added before every reply
``seed=N``                seed of the fault RNG
``vanish_after=N``        the port disappears after N command lines
``errmode1=1``            error mode I latched from power-on (RS cannot clear it)
``sw1=BITS``              DIP switch SW1 (:mod:`sim_twin.switches`), e.g. ``1=down,4=up``:
                          bit 1 down ends replies with CR, bit 4 down refuses HO
``og=ho|zeros|nest``      where OG goes (:mod:`sim_twin.origin`), default ``ho``
========================  =============================================================

Controller settings have no file form (the model TOML, ``model=PATH``, holds the robot's
geometry, limits and line settings only), so ``sw1`` and ``og`` are query options.

Closing the port closes a controller the URL created; a session's controller stays.

A program that builds its own controller reaches it without a URL: :func:`port_opener`
gives ports onto that controller (what ``tools.arms.open_arm`` hands the driver).
"""

from __future__ import annotations

import logging
import numbers
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from serial.serialutil import LF, PortNotOpenError, SerialBase, SerialException, SerialTimeoutException, to_bytes

from movemaster.clock import Clock, RealClock, SimulatedClock
from movemaster.model import get_model

from .. import sessions
from ..controller import ControllerSettings, FaultPlan, PortVanishedError, VirtualController, WriteTimeout
from ..line import FAULT_OPTIONS, option_flag, option_number
from ..origin import OG_TARGETS
from ..switches import apply_sw1

log = logging.getLogger(__name__)

SCHEME = "rvm2sim"
CLOCK_KINDS = ("sim", "real")

#: Every query option and what it means (the error for an unknown one lists them).
URL_OPTIONS: dict[str, str] = {
    "model": "robot model name or TOML path",
    "clock": "sim|real",
    "scale": "real clock speed-up factor",
    "wire": "0|1: emulate the wire's character rate",
    "session": "name registered in sim_twin.sessions",
    "twin": "1: use the registered 'twin' backend factory",
    **FAULT_OPTIONS,
    "sw1": "DIP switch SW1, e.g. 1=down,4=up (bit 1: reply end, bit 4: HO allowed)",
    "og": f"{'|'.join(OG_TARGETS)}: where OG goes",
}


@dataclass(frozen=True)
class SimOptions:
    """How to build a virtual controller (from a URL query or the command line)."""

    model: str | None = None
    clock: str = "sim"
    scale: float = 1.0
    wire: bool = False
    session: str | None = None
    twin: bool = False
    faults: FaultPlan = field(default_factory=FaultPlan)
    #: The unit's [guess]/[single] behaviour, SW1 and OG among it.
    settings: ControllerSettings = field(default_factory=ControllerSettings)

    def __post_init__(self) -> None:
        if self.clock not in CLOCK_KINDS:
            raise ValueError(f"clock must be one of {'|'.join(CLOCK_KINDS)}, got {self.clock!r}")
        if not self.scale > 0:
            raise ValueError(f"scale must be positive, got {self.scale!r}")
        if self.scale != 1.0 and self.clock != "real":
            raise ValueError("scale= applies to clock=real only")


def settings_from_options(sw1: str | None = None, og: str | None = None,
                          base: ControllerSettings | None = None) -> ControllerSettings:
    """``base`` (default: the defaults) with the SW1 switch positions ``sw1`` and the OG
    target ``og`` applied; ``ValueError`` names the option and what is wrong."""
    settings = base if base is not None else ControllerSettings()
    if sw1 is not None:
        try:
            settings = apply_sw1(settings, sw1)
        except ValueError as exc:
            raise ValueError(f"sw1={sw1!r}: {exc}") from None
    if og is not None:
        if og not in OG_TARGETS:
            raise ValueError(f"og={og!r}: must be one of {'|'.join(OG_TARGETS)}")
        settings = replace(settings, og_target=og)
    return settings


def parse_url(url: str) -> SimOptions:
    """The options of an ``rvm2sim://`` URL; ``ValueError`` for anything it does not know."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != SCHEME:
        raise ValueError(f"expected an {SCHEME}:// URL, got {url!r}")
    if parts.netloc or parts.path.strip("/"):
        raise ValueError(f"{SCHEME}:// takes options in the query only ({SCHEME}://?session=NAME), got {url!r}")
    pairs = urllib.parse.parse_qsl(parts.query, keep_blank_values=True)
    query: dict[str, str] = {}
    for key, value in pairs:
        if key in query:
            raise ValueError(f"option {key!r} given twice in {url!r}")
        query[key] = value
    unknown = sorted(set(query) - set(URL_OPTIONS))
    if unknown:
        raise ValueError(
            f"unknown {SCHEME}:// option(s): {', '.join(unknown)}; known: {', '.join(URL_OPTIONS)}"
        )
    if "session" in query and len(query) > 1:
        others = ", ".join(sorted(k for k in query if k != "session"))
        raise ValueError(f"session= cannot be combined with other options ({others}): the session fixes them")
    return SimOptions(
        model=query.get("model") or None,
        clock=query.get("clock", "sim"),
        scale=option_number("scale", query.get("scale", "1")),
        wire=option_flag("wire", query.get("wire", "0")),
        session=query.get("session") or None,
        twin=option_flag("twin", query.get("twin", "0")),
        faults=FaultPlan.from_options({k: v for k, v in query.items() if k in FAULT_OPTIONS}),
        settings=settings_from_options(query.get("sw1"), query.get("og")),
    )


def make_clock(kind: str, scale: float = 1.0) -> Clock:
    """A fresh clock: ``sim`` (simulated) or ``real`` (scaled wall time)."""
    if kind == "sim":
        return SimulatedClock()
    if kind == "real":
        return RealClock(scale)
    raise ValueError(f"clock must be one of {'|'.join(CLOCK_KINDS)}, got {kind!r}")


def build_controller(opts: SimOptions, *, name: str = SCHEME) -> VirtualController:
    """A new controller as ``opts`` describe (a session is looked up, not built)."""
    if opts.session:
        raise ValueError("a session is opened with sim_twin.sessions.get, not built")
    model = get_model(opts.model)
    clock = make_clock(opts.clock, opts.scale)
    backend = sessions.make_backend("twin", model, clock) if opts.twin else None
    return VirtualController(
        model, backend=backend, clock=clock, faults=opts.faults, settings=opts.settings, wire=opts.wire,
        name=name, own_backend=True,
    )


class Serial(SerialBase):
    """A pyserial port onto a :class:`~sim_twin.controller.VirtualController`."""

    BAUDRATES = (300, 600, 1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)

    def __init__(self, *args: object, controller: VirtualController | None = None, **kwargs: object) -> None:
        self.controller: VirtualController | None = None
        self._owns_controller = False
        self._given = controller  # a controller the program built (port_opener), instead of the URL's
        super().__init__(*args, **kwargs)

    # -- life cycle ---------------------------------------------------------------------
    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self._given is not None:
            self.controller, self._owns_controller = self._given, True
        else:
            opts = parse_url(self._port)
            if opts.session:
                self.controller, self._owns_controller = sessions.get(opts.session), False
            else:
                self.controller, self._owns_controller = build_controller(opts), True
        if self.controller.closed:
            raise SerialException(f"{self._port}: the virtual controller is closed")
        self._reconfigure_port()
        self.is_open = True
        self.reset_input_buffer()
        log.debug("opened %s -> %r", self._port, self.controller)

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            if self.controller is not None:
                self.controller.cancel_read()
                if self._owns_controller:
                    self.controller.close()
        super().close()

    def _reconfigure_port(self) -> None:
        if not isinstance(self._baudrate, numbers.Integral) or not 0 < self._baudrate < 2**32:
            raise ValueError(f"invalid baudrate: {self._baudrate!r}")

    def _ctl(self) -> VirtualController:
        if not self.is_open or self.controller is None:
            raise PortNotOpenError()
        return self.controller

    # -- data ---------------------------------------------------------------------------
    @property
    def in_waiting(self) -> int:
        try:
            return self._ctl().in_waiting
        except PortVanishedError as exc:
            raise SerialException(str(exc)) from exc

    @property
    def out_waiting(self) -> int:
        self._ctl()
        return 0

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes: all of them, or what arrived within ``timeout``."""
        ctl = self._ctl()
        if size <= 0:
            return b""
        try:
            return ctl.read_output(size, self._timeout)
        except PortVanishedError as exc:
            raise SerialException(str(exc)) from exc

    def read_until(self, expected: bytes = LF, size: int | None = None) -> bytes:
        """Read up to and including ``expected`` (or ``size`` bytes, or until timeout)."""
        ctl = self._ctl()
        try:
            return ctl.read_output(size, self._timeout, until=to_bytes(expected))
        except PortVanishedError as exc:
            raise SerialException(str(exc)) from exc

    def readline(self, size: int | None = -1) -> bytes:  # type: ignore[override]
        return self.read_until(LF, None if size is None or size < 0 else size)

    def write(self, data: bytes) -> int:
        """Hand ``data`` to the unit; with ``rtscts`` line by line as its CTS allows."""
        ctl = self._ctl()
        try:
            if self._rtscts:
                return ctl.feed_paced(to_bytes(data), self._write_timeout)
            return ctl.feed(to_bytes(data))
        except WriteTimeout as exc:
            raise SerialTimeoutException(str(exc)) from exc
        except PortVanishedError as exc:
            raise SerialException(str(exc)) from exc

    def flush(self) -> None:
        """Wait until what was written has crossed the (emulated) wire."""
        if self.is_open and self.controller is not None:  # io's close() flushes after closing
            self.controller.flush_input(self._write_timeout)

    def reset_input_buffer(self) -> None:
        try:
            self._ctl().discard_output()
        except PortVanishedError as exc:
            raise SerialException(str(exc)) from exc

    def reset_output_buffer(self) -> None:
        self._ctl()

    def cancel_read(self) -> None:
        if self.controller is not None:
            self.controller.cancel_read()

    def cancel_write(self) -> None:
        """Not supported: a write held back by CTS ends with ``write_timeout``."""

    # -- modem lines --------------------------------------------------------------------
    def _update_break_state(self) -> None:
        """No break condition on a virtual line."""

    def _update_rts_state(self) -> None:
        """Host RTS is accepted and not honoured (see the controller's fidelity gaps)."""

    def _update_dtr_state(self) -> None:
        """DTR is accepted; the unit does not look at it."""

    @property
    def cts(self) -> bool:
        """The unit's handshake output: True when it is ready for the next command."""
        return self._ctl().ready

    @property
    def dsr(self) -> bool:
        return not self._ctl().vanished

    @property
    def ri(self) -> bool:
        self._ctl()
        return False

    @property
    def cd(self) -> bool:
        return not self._ctl().vanished


def port_opener(controller: VirtualController) -> Callable[..., Serial]:
    """An opener (``serial.serial_for_url``'s signature, as ``LineTransport(opener=...)``
    takes it) of ports onto ``controller``, whatever the port is called. The port owns the
    controller as a URL's port owns the one it built: closing the port closes it."""

    def open_port(port: str, *args: object, do_not_open: bool = False, **kwargs: object) -> Serial:
        ser = Serial(None, *args, controller=controller, **kwargs)
        ser.port = port
        if not do_not_open:
            ser.open()
        return ser

    return open_port


__all__ = ["SCHEME", "URL_OPTIONS", "Serial", "SimOptions", "build_controller", "make_clock", "parse_url", "port_opener",
           "settings_from_options"]
