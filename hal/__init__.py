"""prong hardware layer: robot description, CAN protocol and codec, actuator driver, sim bank."""

from hal.description import RobotDescription, load_description
from hal.errors import (
    ActuatorFault,
    BusError,
    DescriptionError,
    EncodeRangeError,
    HalError,
    HalTimeoutError,
    MalformedFrameError,
    ProtocolError,
)

__all__ = [
    "ActuatorFault",
    "BusError",
    "DescriptionError",
    "EncodeRangeError",
    "HalError",
    "HalTimeoutError",
    "MalformedFrameError",
    "ProtocolError",
    "RobotDescription",
    "load_description",
]
