"""Exception tree of the hardware layer.

::

    HalError (Exception)
     +-- DescriptionError (HalError, ValueError)   bad robot description file
     +-- SimConfigError (HalError, ValueError)     bad sim bank scenario or initial pose
     +-- ProtocolError (HalError, ValueError)      a value or frame outside the protocol
     |    +-- EncodeRangeError                     a signal value outside its encodable range
     |    +-- MalformedFrameError                  a received frame that cannot be decoded
     +-- BusError (HalError, OSError)              a CAN interface failed or is missing
     +-- HalTimeoutError (HalError, TimeoutError)  an actuator or the sim did not answer in time
     +-- ActuatorFault (HalError)                  an actuator reported an error state

Foreign exceptions (python-can, OSError) are re-raised ``from`` the original.
"""

from __future__ import annotations


class HalError(Exception):
    """Base class of every error raised by :mod:`hal`."""


class DescriptionError(HalError, ValueError):
    """A robot description file is missing, malformed, or inconsistent with its URDF.

    The message names the file, the offending key (dotted path) and the expected unit.
    """


class SimConfigError(HalError, ValueError):
    """A sim bank configuration (scenario file, initial pose) is invalid.

    The message names the option or file and the offending key (dotted path) with its unit.
    """


class ProtocolError(HalError, ValueError):
    """A value or a frame does not fit the CAN protocol."""


class EncodeRangeError(ProtocolError):
    """A signal value is outside the range its fixed-point field can represent.

    Attributes:
        signal: Name of the signal (as in the DBC file).
        value: The rejected value (physical units).
    """

    def __init__(self, signal: str, value: float, lo: float, hi: float) -> None:
        super().__init__(f"signal {signal!r}: value {value!r} outside encodable range [{lo}, {hi}]")
        self.signal = signal
        self.value = value
        self.lo = lo
        self.hi = hi


class MalformedFrameError(ProtocolError):
    """A received frame has an unknown id, a wrong length, or invalid content."""


class BusError(HalError, OSError):
    """A CAN interface could not be opened, went bus-off, or failed to send."""


class HalTimeoutError(HalError, TimeoutError):
    """A wait at the hardware boundary ran out; the message says what to check."""


class ActuatorFault(HalError):
    """An actuator reported an error state that needs an explicit reset."""
