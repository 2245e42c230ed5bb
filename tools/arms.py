"""One way to get an arm from a name: the tools never choose an ``Arm`` class themselves.

``open_arm(PORT, model)`` returns a :class:`~movemaster.arm.Arm`, not yet connected:

* ``inprocess`` (alias ``twin``): the PyBullet twin in this process (:class:`TwinArm`),
  on a twin the caller passes (a campaign shares its twin with its cameras) or a new one
  of ``model`` in the default scene;
* ``rvm2sim://`` with a ``twin``: the real driver (:class:`~movemaster.driver.MovemasterArm`)
  through the virtual controller on that twin, built here for this program (its clock
  is the twin's; ``faults`` and ``wire`` are the line's): no URL carries it and no
  registry holds it, and closing the arm closes it;
* anything else is a serial port for :class:`~movemaster.driver.MovemasterArm`, as
  ``serial.serial_for_url`` opens it: ``/dev/ttyUSB0``, ``COM3``, ``socket://host:port``,
  ``rvm2sim://...`` (the virtual controller as people and other programs name it;
  ``sim_twin`` is imported to register the scheme).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from movemaster.arm import Arm
from movemaster.model import RobotModel

if TYPE_CHECKING:  # pragma: no cover - annotations only; sim_twin is imported when an arm needs it
    from serial import SerialBase

    from sim_twin.line import FaultPlan
    from sim_twin.twin import Twin

#: Port names that mean the in-process twin rather than a serial line.
INPROCESS_NAMES = ("inprocess", "twin")
#: The port that, with a twin, means the virtual controller built in this program.
VIRTUAL_PORT = "rvm2sim://"


def enable_virtual_ports(port: str) -> None:
    """``rvm2sim://`` needs ``import sim_twin`` (it registers the URL scheme with pyserial)."""
    if not port.lower().startswith("rvm2sim:"):
        return
    try:
        import sim_twin  # noqa: F401  (tools may import sim_twin; movemaster may not)
    except ImportError as exc:
        raise ValueError(f"{port}: the virtual controller (sim_twin) cannot be imported: {exc}") from exc


def is_inprocess(port: str) -> bool:
    """True if ``port`` names the in-process twin."""
    return port.strip().lower() in INPROCESS_NAMES


def open_arm(port: str, model: RobotModel, *, twin: Twin | None = None, faults: FaultPlan | None = None, wire: bool = False,
             name: str = "rvm2sim", **driver_options: Any) -> Arm:
    """The arm ``port`` names (see the module docstring); connect it with ``connect()``
    or ``with``. ``driver_options`` go to :class:`MovemasterArm` (``verify``, framing,
    ``reply_timeout``, ``log`` ...); the in-process twin takes none. ``faults`` (a
    :class:`sim_twin.FaultPlan`), ``wire`` and ``name`` (of the controller, in its port's
    label) are for the virtual controller built on ``twin``."""
    if not isinstance(port, str) or not port.strip():
        raise ValueError(f"an arm needs a port name, got {port!r}")
    if is_inprocess(port):
        if driver_options or faults is not None or wire:
            given = sorted({*driver_options, *(["faults"] if faults is not None else []), *(["wire"] if wire else [])})
            raise ValueError(f"the in-process twin takes no serial options: {', '.join(given)}")
        from sim_twin.twin.arm import TwinArm

        return TwinArm(twin) if twin is not None else TwinArm(model=model)
    from movemaster.driver import MovemasterArm

    if twin is not None:
        if port.strip() != VIRTUAL_PORT:
            raise ValueError(f"a twin is driven in-process or through {VIRTUAL_PORT} (its virtual controller, "
                             f"built here); {port!r} is another port")
        return MovemasterArm(f"{VIRTUAL_PORT}#{name}", model, opener=_virtual_controller(twin, faults, wire, name),
                             **driver_options)
    if faults is not None or wire:
        raise ValueError(f"line faults and wire time are the virtual controller's: give a twin, or name them in "
                         f"the URL ({VIRTUAL_PORT}?wire=1&drop=...)")
    enable_virtual_ports(port)
    return MovemasterArm(port, model, **driver_options)


def _virtual_controller(twin: Twin, faults: FaultPlan | None, wire: bool, name: str) -> Callable[..., SerialBase]:
    """The opener of ports onto a new virtual controller driving ``twin`` on its clock."""
    from sim_twin.controller import VirtualController
    from sim_twin.twin.arm import TwinBackend
    from sim_twin.urlhandler.protocol_rvm2sim import port_opener

    controller = VirtualController(twin.model, backend=TwinBackend(twin), clock=twin.clock, faults=faults, wire=wire,
                                   name=name)
    return port_opener(controller)


__all__ = ["INPROCESS_NAMES", "VIRTUAL_PORT", "enable_virtual_ports", "is_inprocess", "open_arm"]
