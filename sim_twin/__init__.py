"""The virtual Movemaster: a drive-unit emulator and the PyBullet twin it can drive.

``import sim_twin`` registers the ``rvm2sim://`` URL scheme with pyserial, so
``serial.serial_for_url("rvm2sim://?clock=real")`` opens a virtual controller.
This module stays cheap to import (no PyBullet: the twin is imported only when asked for).

* :class:`VirtualController` (:mod:`sim_twin.controller`): bytes in, bytes out; it joins
  the drive unit's logic (:class:`~sim_twin.unit.DriveUnit`, one line in, the reply out)
  and the serial line (:class:`~sim_twin.line.SerialLine`: framing, wire rate, faults).
* :mod:`sim_twin.backend`: what the controller's motions are carried out on: a kinematic
  arm (:class:`KinematicBackend`) or the twin.
* :mod:`sim_twin.sessions`: named controllers for ``rvm2sim://?session=NAME``.
* :mod:`sim_twin.pty_port`: the controller on a pseudo-terminal (``rvm2 virtual-port``).
* :mod:`sim_twin.twin`: the PyBullet twin of arm, gripper, table, object and the two
  turret cameras: a physics world with a small public API (pose, read, render) that
  executes motions and scene events, with seeded object placement, ground truth for
  evaluation, observers behind the vision interfaces, and its backend for
  ``rvm2sim://?twin=1`` and ``rvm2 virtual-port --twin``. Scene files are in
  ``sim_twin/scenes``.
"""

from __future__ import annotations

import serial

from . import sessions
from .backend import KinematicBackend, MotionBackend
from .controller import ControllerSettings, FaultPlan, PortVanishedError, VirtualController

#: The package pyserial searches for ``protocol_rvm2sim``.
URL_HANDLER_PACKAGE = "sim_twin.urlhandler"

if URL_HANDLER_PACKAGE not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(URL_HANDLER_PACKAGE)

__all__ = [
    "ControllerSettings", "FaultPlan", "KinematicBackend", "MotionBackend", "PortVanishedError",
    "URL_HANDLER_PACKAGE", "VirtualController", "sessions",
]
