"""Driver for the Mitsubishi Movemaster RV-M2 (and RV-M1) robot arm.

* :class:`Arm` -- the interface the grasp controller programs against; :class:`Pose`.
* :class:`MovemasterArm` -- its implementation over a serial port (``serial_for_url``:
  a device path, ``rvm2sim://`` for the virtual controller, ``socket://``...).
* :mod:`movemaster.protocol` -- the command language as pure functions;
  :class:`LineTransport` -- the serial line.
* Robot models: :data:`RV_M2` (default), :data:`RV_M1`, :func:`get_model`.
* Errors: :class:`MovemasterError` and its subclasses (see :mod:`movemaster.errors`).
* :func:`check_arm` -- the contract any :class:`Arm` backend must pass.
"""

from . import protocol
from .arm import Arm, JointVector, Pose, quantize
from .contract import check_arm
from .driver import MovemasterArm
from .errors import (
    CommunicationTimeout,
    ControllerError,
    LimitError,
    MovemasterError,
    NotConnectedError,
    NotHomedError,
    ProtocolError,
    SyncError,
)
from .model import JOINT_NAMES, MODELS, RV_M1, RV_M2, RobotModel, SerialSettings, get_model, load_model
from .transport import LineTransport

__all__ = [
    "Arm",
    "CommunicationTimeout",
    "ControllerError",
    "JOINT_NAMES",
    "JointVector",
    "LimitError",
    "LineTransport",
    "MODELS",
    "MovemasterArm",
    "MovemasterError",
    "NotConnectedError",
    "NotHomedError",
    "Pose",
    "ProtocolError",
    "RV_M1",
    "RV_M2",
    "RobotModel",
    "SerialSettings",
    "SyncError",
    "check_arm",
    "get_model",
    "load_model",
    "protocol",
    "quantize",
]
