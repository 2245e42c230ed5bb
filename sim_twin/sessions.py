"""Named virtual controllers that ``rvm2sim://?session=NAME`` opens, and backend factories.

A URL cannot carry Python objects. A program that builds its own controller hands its
ports to the driver directly (``urlhandler.protocol_rvm2sim.port_opener``; the campaign
does so through ``tools.arms.open_arm``). For code that only takes a port name (a third
party's, a test of the URL path), the program registers the controller's parts under a
name first::

    ctl = sessions.register("lab", backend=twin, clock=clock)
    port = serial.serial_for_url("rvm2sim://?session=lab")

Closing the port leaves the session's controller running (the program owns it);
:func:`unregister` closes it.

``rvm2sim://?twin=1`` and ``rvm2 virtual-port --twin`` build their backend with the
factory registered for ``"twin"`` by :func:`register_backend_factory`; a factory is
called as ``factory(model, clock)`` and returns a :class:`~sim_twin.backend.MotionBackend`.
If no factory is registered yet, the module named in :data:`BACKEND_PROVIDERS` is
imported once (it may register one on import).
"""

from __future__ import annotations

import importlib
import logging
import threading
from collections.abc import Callable

from movemaster.clock import Clock
from movemaster.model import RobotModel

from .backend import MotionBackend
from .controller import ControllerSettings, FaultPlan, VirtualController

log = logging.getLogger(__name__)

BackendFactory = Callable[[RobotModel, Clock], MotionBackend]

#: Modules imported (once, if present) to find a factory that nobody registered yet.
BACKEND_PROVIDERS: dict[str, str] = {"twin": "sim_twin.twin"}

_lock = threading.RLock()
_sessions: dict[str, VirtualController] = {}
_factories: dict[str, BackendFactory] = {}
_tried_providers: set[str] = set()


def register(
    name: str,
    *,
    backend: MotionBackend | None = None,
    clock: Clock | None = None,
    model: RobotModel | str | None = None,
    faults: FaultPlan | None = None,
    settings: ControllerSettings | None = None,
    wire: bool = False,
    controller: VirtualController | None = None,
    replace: bool = False,
) -> VirtualController:
    """Create a controller under ``name`` (or attach ``controller``) and return it.

    Raises ``ValueError`` if the name is taken (unless ``replace``: the old controller is
    closed) or if ``controller`` is combined with construction arguments.
    """
    if not name:
        raise ValueError("a session needs a non-empty name")
    if controller is not None and any(v is not None for v in (backend, clock, model, faults, settings)):
        raise ValueError("pass either an existing controller or the arguments to build one, not both")
    with _lock:
        old = _sessions.get(name)
        if old is not None and not replace:
            raise ValueError(f"virtual controller session {name!r} is already registered")
        if controller is None:
            controller = VirtualController(
                model, backend=backend, clock=clock, faults=faults, settings=settings, wire=wire, name=name
            )
        _sessions[name] = controller
    if old is not None and old is not controller:
        old.close()
    log.debug("session %r registered: %r", name, controller)
    return controller


def get(name: str) -> VirtualController:
    """The controller registered as ``name``; ``ValueError`` naming the known ones if absent."""
    with _lock:
        try:
            return _sessions[name]
        except KeyError:
            known = ", ".join(sorted(_sessions)) or "none"
            raise ValueError(f"no virtual controller session {name!r} (registered: {known})") from None


def names() -> list[str]:
    """Names of the registered sessions."""
    with _lock:
        return sorted(_sessions)


def unregister(name: str, *, close: bool = True) -> VirtualController | None:
    """Remove session ``name`` (closing its controller unless ``close=False``); idempotent."""
    with _lock:
        controller = _sessions.pop(name, None)
    if controller is not None and close:
        controller.close()
    return controller


def register_backend_factory(kind: str, factory: BackendFactory) -> None:
    """Make ``factory(model, clock)`` the way to build backends of ``kind`` (``"twin"``)."""
    with _lock:
        _factories[kind] = factory


def unregister_backend_factory(kind: str) -> None:
    """Forget the factory of ``kind``; idempotent."""
    with _lock:
        _factories.pop(kind, None)


def backend_factory(kind: str) -> BackendFactory | None:
    """The factory registered for ``kind``, importing its provider module once if needed."""
    with _lock:
        factory = _factories.get(kind)
        if factory is not None or kind in _tried_providers:
            return factory
        _tried_providers.add(kind)
        module = BACKEND_PROVIDERS.get(kind)
    if module is not None:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            log.debug("backend provider %s is not installed", module)
    with _lock:
        return _factories.get(kind)


def make_backend(kind: str, model: RobotModel, clock: Clock) -> MotionBackend:
    """Build a backend of ``kind``; ``ValueError`` if no factory is registered for it."""
    factory = backend_factory(kind)
    if factory is None:
        raise ValueError(
            f"no {kind!r} backend is registered: call sim_twin.sessions.register_backend_factory"
            f"({kind!r}, factory) first (the PyBullet twin registers itself when its module is imported)"
        )
    return factory(model, clock)


__all__ = [
    "BACKEND_PROVIDERS", "BackendFactory", "backend_factory", "get", "make_backend", "names", "register",
    "register_backend_factory", "unregister", "unregister_backend_factory",
]
