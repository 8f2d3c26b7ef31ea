"""Fast codec of the prong actuator CAN protocol (frames of ``hal/protocol/prong_actuator.dbc``).

The DBC file is the single source of truth of the protocol; this module is a hand-written,
pure-Python packer of the same frames (a 64-bit integer built with shifts and masks, then
``int.to_bytes``), about ten times faster than cantools. ``tests/hal/test_codec.py`` checks,
signal by signal, that :data:`LAYOUTS` equals the DBC and that cantools decoding the DBC agrees
with this codec on every frame kind. To change the protocol, edit the DBC first; the tests then
name every place here that must follow.

Conventions: classic CAN, 11-bit identifiers, Intel (little-endian) bit numbering, every frame
starts at bit 0 of byte 0. Actuators have node ids 1..15 per bus; a frame's id is its kind's
base plus the node id (``COMMAND`` 0x100, ``STATE`` 0x180, ``CONTROL`` 0x200, ``HEARTBEAT``
0x700, ``EMCY`` 0x080); the IMU node's frames have fixed ids 0x050..0x052.

Encoding rounds to the nearest LSB (Python's ``round``, as cantools). A value outside a
signal's ``[minimum, maximum]`` (as in the DBC, tolerance 1e-6 LSB as cantools' strict check),
NaN, inf, or a non-integer for an integer signal raises :class:`~hal.errors.EncodeRangeError`
naming the signal: nothing is ever wrapped or saturated. Decoding a payload of the wrong length
or with an invalid enumeration value raises :class:`~hal.errors.MalformedFrameError` naming the
frame and the reason. Decoders return plain Python ``float`` / ``int`` (the enumerations
``mode``, ``code`` and ``nmt_state`` as :class:`~enum.IntEnum` members, which are ``int``).

Units: [rad], [rad/s], [N·m], [N·m/rad], [N·m·s/rad] joint side; [°C]; IMU quantities in the
IMU frame (orientation IMU frame -> world, quaternion (x, y, z, w)).
"""

from __future__ import annotations

import timeit
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, IntEnum
from numbers import Real
from operator import index as _index
from pathlib import Path
from typing import Any, NamedTuple, NoReturn

from hal.errors import EncodeRangeError, MalformedFrameError, ProtocolError
from hal.types import JointMode

__all__ = [
    "DBC_PATH", "DECODERS", "ENCODERS", "FRAME_DLC", "IMU_ACCEL_ID", "IMU_GYRO_ID", "IMU_QUAT_ID",
    "LAYOUTS", "NODE_MAX", "NODE_MIN",
    "SIGNAL_RANGES", "CommandFields", "CommandMode", "ControlCode", "ControlFields", "EmcyCode",
    "EmcyFields", "FrameKind", "HeartbeatFields", "ImuAccelFields", "ImuGyroFields",
    "ImuQuatFields", "ImuStatusBits", "NmtState", "SignalSpec", "StateFields", "bench_codec",
    "classify", "command_id", "control_id", "dbc_message_name", "decode_command",
    "decode_control", "decode_emcy", "decode_heartbeat", "decode_imu_accel", "decode_imu_gyro",
    "decode_imu_quat", "decode_state", "emcy_id", "encode_command", "encode_control",
    "encode_emcy", "encode_heartbeat", "encode_imu_accel", "encode_imu_gyro", "encode_imu_quat",
    "encode_state", "frame_id", "heartbeat_id", "signal_range", "state_id",
]

DBC_PATH: Path = Path(__file__).resolve().parent / "protocol" / "prong_actuator.dbc"
"""Absolute path of the protocol's DBC file."""

Payload = bytes | bytearray | memoryview
"""A frame's data field (python-can's ``Message.data`` is a ``bytearray``)."""

# ---------------------------------------------------------------------------------------------
# Enumerations


CommandMode = JointMode
"""The COMMAND frame's ``mode`` values: OFF 0, DAMPING 1, PVT 2 (3..15 invalid)."""


class ControlCode(IntEnum):
    """The CONTROL frame's ``code``: a state request from the host to an actuator."""

    ENABLE = 1
    DISABLE = 2
    RESET_FAULT = 3


class NmtState(IntEnum):
    """The HEARTBEAT frame's ``nmt_state``: the actuator's state machine."""

    DISABLED = 0
    ENABLED = 1
    FAULT = 2
    """An error is latched; only RESET_FAULT (then ENABLE) leaves it."""
    WATCHDOG_DAMPING = 3
    """No valid COMMAND for the watchdog time: damping until valid commands resume."""


class EmcyCode(IntEnum):
    """Known EMCY ``error_code`` values (CANopen-like). Decoders return any u16 as ``int``."""

    NO_ERROR = 0x0000
    """Error cleared."""
    OVERCURRENT = 0x2310
    OVERTEMPERATURE = 0x4210
    INTERNAL = 0x6000
    ENCODER = 0x7305
    COMMAND_WATCHDOG = 0x8130


class ImuStatusBits(IntEnum):
    """Bits of the IMU frames' ``status`` byte (0 = sample valid)."""

    INVALID = 0x01
    """The sample is not valid (sensor not initialised or failed)."""
    SATURATED = 0x02
    """At least one sensor axis saturated."""


class FrameKind(Enum):
    """What a CAN identifier carries (see :func:`classify`)."""

    COMMAND = "COMMAND"
    STATE = "STATE"
    CONTROL = "CONTROL"
    HEARTBEAT = "HEARTBEAT"
    EMCY = "EMCY"
    IMU_QUAT = "IMU_QUAT"
    IMU_GYRO = "IMU_GYRO"
    IMU_ACCEL = "IMU_ACCEL"
    UNKNOWN = "UNKNOWN"


# ---------------------------------------------------------------------------------------------
# Identifiers

NODE_MIN = 1
"""Smallest actuator node id."""
NODE_MAX = 15
"""Largest actuator node id."""

_BASE_ID: dict[FrameKind, int] = {
    FrameKind.COMMAND: 0x100, FrameKind.STATE: 0x180, FrameKind.CONTROL: 0x200,
    FrameKind.HEARTBEAT: 0x700, FrameKind.EMCY: 0x080,
}
IMU_QUAT_ID = 0x050
IMU_GYRO_ID = 0x051
IMU_ACCEL_ID = 0x052
_IMU_ID: dict[FrameKind, int] = {
    FrameKind.IMU_QUAT: IMU_QUAT_ID, FrameKind.IMU_GYRO: IMU_GYRO_ID,
    FrameKind.IMU_ACCEL: IMU_ACCEL_ID,
}

FRAME_DLC: dict[FrameKind, int] = {
    FrameKind.COMMAND: 8, FrameKind.STATE: 8, FrameKind.CONTROL: 2, FrameKind.HEARTBEAT: 2,
    FrameKind.EMCY: 4, FrameKind.IMU_QUAT: 8, FrameKind.IMU_GYRO: 8, FrameKind.IMU_ACCEL: 8,
}
"""Data length [bytes] of every frame kind (a received frame of any other length is malformed)."""


def _check_node(node: int) -> int:
    try:
        n = _index(node)
    except TypeError:
        raise ProtocolError(f"node id {node!r}: expected an integer {NODE_MIN}..{NODE_MAX}") \
            from None
    if not NODE_MIN <= n <= NODE_MAX:
        raise ProtocolError(f"node id {node!r}: outside {NODE_MIN}..{NODE_MAX}")
    return n


def frame_id(kind: FrameKind, node: int = 0) -> int:
    """Return the 11-bit CAN id of frame ``kind`` for actuator ``node`` (1..15; IMU: ignored)."""
    if kind in _IMU_ID:
        return _IMU_ID[kind]
    if kind not in _BASE_ID:
        raise ProtocolError(f"frame kind {kind!r} has no CAN id")
    return _BASE_ID[kind] + _check_node(node)


def command_id(node: int) -> int:
    """CAN id of the COMMAND frame of actuator ``node``: 0x100 + node."""
    return 0x100 + _check_node(node)


def state_id(node: int) -> int:
    """CAN id of the STATE frame of actuator ``node``: 0x180 + node."""
    return 0x180 + _check_node(node)


def control_id(node: int) -> int:
    """CAN id of the CONTROL frame of actuator ``node``: 0x200 + node."""
    return 0x200 + _check_node(node)


def heartbeat_id(node: int) -> int:
    """CAN id of the HEARTBEAT frame of actuator ``node``: 0x700 + node."""
    return 0x700 + _check_node(node)


def emcy_id(node: int) -> int:
    """CAN id of the EMCY frame of actuator ``node``: 0x080 + node."""
    return 0x080 + _check_node(node)


_UNKNOWN = (FrameKind.UNKNOWN, 0)
_CLASSIFY: dict[int, tuple[FrameKind, int]] = {
    **{base + n: (k, n) for k, base in _BASE_ID.items() for n in range(NODE_MIN, NODE_MAX + 1)},
    **{i: (k, 0) for k, i in _IMU_ID.items()},
}


def classify(arbitration_id: int, is_extended_id: bool = False) -> tuple[FrameKind, int]:
    """Tell what an 11-bit CAN id carries: ``(kind, node)``; node 0 for the IMU and unknown ids.

    Extended (29-bit) identifiers are never part of the protocol: ``(UNKNOWN, 0)``.
    """
    if is_extended_id:
        return _UNKNOWN
    return _CLASSIFY.get(arbitration_id, _UNKNOWN)


def dbc_message_name(kind: FrameKind, node: int = 0) -> str:
    """Name of the DBC message of ``kind`` for ``node``, e.g. ``"COMMAND_03"`` or ``"IMU_GYRO"``."""
    if kind in _IMU_ID:
        return kind.value
    if kind not in _BASE_ID:
        raise ProtocolError(f"frame kind {kind!r} has no DBC message")
    return f"{kind.value}_{_check_node(node):02d}"


# ---------------------------------------------------------------------------------------------
# Layout (mirrors the DBC; the tests compare them signal by signal)


@dataclass(frozen=True)
class SignalSpec:
    """One signal of a frame, as declared in the DBC.

    Attributes:
        name: Signal name (DBC and codec field name).
        start: Start bit (Intel numbering, least significant bit of the field).
        length: Field width [bit].
        signed: Two's complement field.
        factor: Physical value per LSB (physical = raw * factor + offset).
        offset: Physical offset.
        minimum: Smallest encodable physical value.
        maximum: Largest encodable physical value.
        unit: Physical unit as in the DBC ("" for integers, enumerations and bit fields).

    """

    name: str
    start: int
    length: int
    signed: bool
    factor: float
    offset: float
    minimum: float
    maximum: float
    unit: str

    @property
    def integer(self) -> bool:
        """True for unscaled integer signals (counters, enumerations, bit fields)."""
        return self.factor == 1 and self.offset == 0


def _sig(name: str, start: int, length: int, signed: bool, factor: float = 1,
         offset: float = 0, unit: str = "", minimum: float | None = None,
         maximum: float | None = None) -> SignalSpec:
    lo, hi = ((-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed
              else (0, (1 << length) - 1))
    return SignalSpec(name, start, length, signed, factor, offset,
                      lo * factor + offset if minimum is None else minimum,
                      hi * factor + offset if maximum is None else maximum, unit)


_IMU_Q = 1 / 32767
LAYOUTS: dict[FrameKind, tuple[SignalSpec, ...]] = {
    FrameKind.COMMAND: (
        _sig("mode", 0, 4, False, minimum=0, maximum=2),
        _sig("q_ref", 8, 16, True, 2e-4, unit="rad"),
        _sig("dq_ref", 24, 12, True, 0.01, unit="rad/s"),
        _sig("tau_ff", 36, 12, True, 0.04, unit="N.m"),
        _sig("kp", 48, 8, False, 2.0, unit="N.m/rad"),
        _sig("kd", 56, 8, False, 0.05, unit="N.m.s/rad"),
        _sig("counter", 4, 4, False),
    ),
    FrameKind.STATE: (
        _sig("q", 0, 16, True, 2e-4, unit="rad"),
        _sig("dq", 16, 12, True, 0.01, unit="rad/s"),
        _sig("tau", 28, 12, True, 0.04, unit="N.m"),
        _sig("temperature_C", 40, 8, False, 0.5, -20, unit="degC"),
        _sig("status", 48, 4, False),
        _sig("counter", 52, 4, False),
        _sig("error", 56, 8, False),
    ),
    FrameKind.CONTROL: (
        _sig("code", 0, 8, False, minimum=1, maximum=3),
        _sig("seq", 8, 8, False),
    ),
    FrameKind.HEARTBEAT: (
        _sig("nmt_state", 0, 8, False, minimum=0, maximum=3),
        _sig("seq", 8, 8, False),
    ),
    FrameKind.EMCY: (
        _sig("error_code", 0, 16, False),
        _sig("error_bits", 16, 8, False),
        _sig("counter", 24, 8, False),
    ),
    FrameKind.IMU_QUAT: tuple(_sig(n, 16 * i, 16, True, _IMU_Q, minimum=-1.0, maximum=1.0)
                              for i, n in enumerate(("qx", "qy", "qz", "qw"))),
    FrameKind.IMU_GYRO: (
        *(_sig(n, 16 * i, 16, True, 1e-3, unit="rad/s") for i, n in enumerate(("wx", "wy", "wz"))),
        _sig("counter", 48, 8, False),
        _sig("status", 56, 8, False),
    ),
    FrameKind.IMU_ACCEL: (
        *(_sig(n, 16 * i, 16, True, 2e-3, unit="m/s^2") for i, n in enumerate(("ax", "ay", "az"))),
        _sig("counter", 48, 8, False),
        _sig("status", 56, 8, False),
    ),
}
"""Every frame kind's signals in encoder argument order (= decoded field order, not bit order)."""

SIGNAL_RANGES: dict[FrameKind, dict[str, tuple[float, float]]] = {
    kind: {s.name: (s.minimum, s.maximum) for s in sigs} for kind, sigs in LAYOUTS.items()
}
"""``SIGNAL_RANGES[kind][signal] = (minimum, maximum)`` in physical units: the encodable range.

A driver that clamps to these bounds before encoding never gets :class:`EncodeRangeError` for a
finite value, e.g. ``SIGNAL_RANGES[FrameKind.COMMAND]["tau_ff"] == (-81.92, 81.88)`` [N·m].
"""


def signal_range(kind: FrameKind, signal: str) -> tuple[float, float]:
    """Return the encodable ``(minimum, maximum)`` of ``signal`` in ``kind`` (physical units)."""
    try:
        return SIGNAL_RANGES[kind][signal]
    except KeyError:
        raise ProtocolError(f"frame {kind!r} has no signal {signal!r}") from None


def _bounds(kind: FrameKind, name: str) -> tuple[float, float]:
    """Range-check bounds with cantools' strict tolerance (1e-6 LSB)."""
    s = next(s for s in LAYOUTS[kind] if s.name == name)
    tol = abs(s.factor) * 1e-6
    return s.minimum - tol, s.maximum + tol


def _raise_encode(kind: FrameKind, values: tuple[Any, ...]) -> NoReturn:
    """Slow path of every encoder: find the first invalid signal and raise naming it."""
    for spec, v in zip(LAYOUTS[kind], values, strict=True):
        if spec.integer:
            try:
                i = _index(v)
            except TypeError:
                raise EncodeRangeError(spec.name, v, spec.minimum, spec.maximum) from None
            if not spec.minimum <= i <= spec.maximum:
                raise EncodeRangeError(spec.name, v, spec.minimum, spec.maximum)
        else:
            tol = abs(spec.factor) * 1e-6
            if not (isinstance(v, Real) and spec.minimum - tol <= float(v) <= spec.maximum + tol):
                raise EncodeRangeError(spec.name, v, spec.minimum, spec.maximum)
    raise ProtocolError(f"{kind.value}: cannot encode {values!r}")  # pragma: no cover


def _bad_length(kind: FrameKind, data: Payload) -> MalformedFrameError:
    return MalformedFrameError(
        f"{kind.value} frame: wrong length {len(data)} bytes (expected DLC {FRAME_DLC[kind]})")


# ---------------------------------------------------------------------------------------------
# Decoded frames


class CommandFields(NamedTuple):
    """A decoded COMMAND frame (joint side, physical units)."""

    mode: JointMode
    q_ref: float
    """Position reference [rad]."""
    dq_ref: float
    """Velocity reference [rad/s]."""
    tau_ff: float
    """Torque feed-forward [N·m]."""
    kp: float
    """Position gain [N·m/rad]."""
    kd: float
    """Velocity gain [N·m·s/rad]."""
    counter: int
    """Rolling sequence counter 0..15."""


class StateFields(NamedTuple):
    """A decoded STATE frame (joint side, physical units)."""

    q: float
    """Position [rad]."""
    dq: float
    """Velocity [rad/s]."""
    tau: float
    """Torque [N·m]."""
    temperature_C: float
    """Winding temperature [°C]."""
    status: int
    """:class:`~hal.types.StatusBits`."""
    counter: int
    """Echo of the last valid command's counter 0..15."""
    error: int
    """:class:`~hal.types.ErrorBits`."""


class ControlFields(NamedTuple):
    """A decoded CONTROL frame."""

    code: ControlCode
    seq: int
    """Request sequence number 0..255 (echoed by HEARTBEAT.seq)."""


class HeartbeatFields(NamedTuple):
    """A decoded HEARTBEAT frame."""

    nmt_state: NmtState
    seq: int
    """Echo of the last applied CONTROL seq 0..255."""


class EmcyFields(NamedTuple):
    """A decoded EMCY frame."""

    error_code: int
    """CANopen-like code (:class:`EmcyCode` values; unknown codes are kept as ``int``)."""
    error_bits: int
    """:class:`~hal.types.ErrorBits`."""
    counter: int
    """Rolling EMCY counter 0..255."""


class ImuQuatFields(NamedTuple):
    """A decoded IMU_QUAT frame: orientation of the IMU frame in the world (x, y, z, w)."""

    qx: float
    qy: float
    qz: float
    qw: float


class ImuGyroFields(NamedTuple):
    """A decoded IMU_GYRO frame: angular velocity in the IMU frame [rad/s]."""

    wx: float
    wy: float
    wz: float
    counter: int
    status: int
    """:class:`ImuStatusBits`."""


class ImuAccelFields(NamedTuple):
    """A decoded IMU_ACCEL frame: specific force in the IMU frame [m/s²]."""

    ax: float
    ay: float
    az: float
    counter: int
    status: int
    """:class:`ImuStatusBits`."""


_MODES: tuple[JointMode, ...] = tuple(JointMode(i) for i in range(3))
_CODES: dict[int, ControlCode] = {int(c): c for c in ControlCode}
_NMT: tuple[NmtState, ...] = tuple(NmtState(i) for i in range(4))
_tuple_new = tuple.__new__

# ---------------------------------------------------------------------------------------------
# COMMAND  (0x100 + node, DLC 8)

_K = FrameKind.COMMAND
_QREF_LO, _QREF_HI = _bounds(_K, "q_ref")
_DQREF_LO, _DQREF_HI = _bounds(_K, "dq_ref")
_TAUFF_LO, _TAUFF_HI = _bounds(_K, "tau_ff")
_KP_LO, _KP_HI = _bounds(_K, "kp")
_KD_LO, _KD_HI = _bounds(_K, "kd")


def encode_command(mode: int, q_ref: float, dq_ref: float, tau_ff: float, kp: float, kd: float,
                   counter: int) -> bytes:
    """Encode a COMMAND frame's 8 data bytes.

    Args:
        mode: :class:`~hal.types.JointMode` (0 OFF, 1 DAMPING, 2 PVT).
        q_ref: Position reference [rad], LSB 2e-4, range [-6.5536, 6.5534].
        dq_ref: Velocity reference [rad/s], LSB 0.01, range [-20.48, 20.47].
        tau_ff: Torque feed-forward [N·m], LSB 0.04, range [-81.92, 81.88].
        kp: Position gain [N·m/rad], LSB 2, range [0, 510].
        kd: Velocity gain [N·m·s/rad], LSB 0.05, range [0, 12.75].
        counter: Rolling sequence counter 0..15.

    Raises:
        EncodeRangeError: A value is outside its range, NaN, inf, or a non-integer mode/counter.

    """
    try:
        m = _index(mode)
        c = _index(counter)
        if (0 <= m <= 2 and 0 <= c <= 15 and _QREF_LO <= q_ref <= _QREF_HI
                and _DQREF_LO <= dq_ref <= _DQREF_HI and _TAUFF_LO <= tau_ff <= _TAUFF_HI
                and _KP_LO <= kp <= _KP_HI and _KD_LO <= kd <= _KD_HI):
            return (m | c << 4
                    | (round(float(q_ref) / 2e-4) & 0xFFFF) << 8
                    | (round(float(dq_ref) / 0.01) & 0xFFF) << 24
                    | (round(float(tau_ff) / 0.04) & 0xFFF) << 36
                    | round(float(kp) / 2.0) << 48
                    | round(float(kd) / 0.05) << 56).to_bytes(8, "little")
    except TypeError:
        pass
    _raise_encode(FrameKind.COMMAND, (mode, q_ref, dq_ref, tau_ff, kp, kd, counter))


def decode_command(data: Payload) -> CommandFields:
    """Decode a COMMAND frame's data bytes (see :func:`encode_command` for units).

    Raises:
        MalformedFrameError: Length is not 8, or ``mode`` is 3..15.

    """
    if len(data) != 8:
        raise _bad_length(FrameKind.COMMAND, data)
    x = int.from_bytes(data, "little")
    m = x & 0xF
    if m > 2:
        raise MalformedFrameError(
            f"COMMAND frame: invalid mode {m} (valid: 0 OFF, 1 DAMPING, 2 PVT)")
    return _tuple_new(CommandFields, (
        _MODES[m],
        ((((x >> 8) & 0xFFFF) ^ 0x8000) - 0x8000) * 2e-4,
        ((((x >> 24) & 0xFFF) ^ 0x800) - 0x800) * 0.01,
        ((((x >> 36) & 0xFFF) ^ 0x800) - 0x800) * 0.04,
        ((x >> 48) & 0xFF) * 2.0,
        (x >> 56) * 0.05,
        (x >> 4) & 0xF,
    ))


# ---------------------------------------------------------------------------------------------
# STATE  (0x180 + node, DLC 8)

_K = FrameKind.STATE
_Q_LO, _Q_HI = _bounds(_K, "q")
_DQ_LO, _DQ_HI = _bounds(_K, "dq")
_TAU_LO, _TAU_HI = _bounds(_K, "tau")
_TEMP_LO, _TEMP_HI = _bounds(_K, "temperature_C")


def encode_state(q: float, dq: float, tau: float, temperature_C: float, status: int,
                 counter: int, error: int) -> bytes:
    """Encode a STATE frame's 8 data bytes.

    Args:
        q: Position [rad], LSB 2e-4, range [-6.5536, 6.5534].
        dq: Velocity [rad/s], LSB 0.01, range [-20.48, 20.47].
        tau: Torque [N·m], LSB 0.04, range [-81.92, 81.88].
        temperature_C: Winding temperature [°C], LSB 0.5, range [-20, 107.5].
        status: :class:`~hal.types.StatusBits` 0..15.
        counter: Echo of the last valid command counter 0..15.
        error: :class:`~hal.types.ErrorBits` 0..255.

    Raises:
        EncodeRangeError: A value is outside its range, NaN, inf, or a non-integer bit field.

    """
    try:
        s = _index(status)
        c = _index(counter)
        e = _index(error)
        if (0 <= s <= 15 and 0 <= c <= 15 and 0 <= e <= 255 and _Q_LO <= q <= _Q_HI
                and _DQ_LO <= dq <= _DQ_HI and _TAU_LO <= tau <= _TAU_HI
                and _TEMP_LO <= temperature_C <= _TEMP_HI):
            return ((round(float(q) / 2e-4) & 0xFFFF)
                    | (round(float(dq) / 0.01) & 0xFFF) << 16
                    | (round(float(tau) / 0.04) & 0xFFF) << 28
                    | round((float(temperature_C) + 20.0) / 0.5) << 40
                    | s << 48 | c << 52 | e << 56).to_bytes(8, "little")
    except TypeError:
        pass
    _raise_encode(FrameKind.STATE, (q, dq, tau, temperature_C, status, counter, error))


def decode_state(data: Payload) -> StateFields:
    """Decode a STATE frame's data bytes (see :func:`encode_state` for units).

    Raises:
        MalformedFrameError: Length is not 8.

    """
    if len(data) != 8:
        raise _bad_length(FrameKind.STATE, data)
    x = int.from_bytes(data, "little")
    return _tuple_new(StateFields, (
        (((x & 0xFFFF) ^ 0x8000) - 0x8000) * 2e-4,
        ((((x >> 16) & 0xFFF) ^ 0x800) - 0x800) * 0.01,
        ((((x >> 28) & 0xFFF) ^ 0x800) - 0x800) * 0.04,
        ((x >> 40) & 0xFF) * 0.5 - 20.0,
        (x >> 48) & 0xF,
        (x >> 52) & 0xF,
        x >> 56,
    ))


# ---------------------------------------------------------------------------------------------
# CONTROL (0x200 + node, DLC 2), HEARTBEAT (0x700 + node, DLC 2), EMCY (0x080 + node, DLC 4)


def encode_control(code: int, seq: int) -> bytes:
    """Encode a CONTROL frame: ``code`` :class:`ControlCode` (1..3), ``seq`` 0..255.

    Raises:
        EncodeRangeError: Unknown code, or seq outside 0..255 / not an integer.

    """
    try:
        c = _index(code)
        s = _index(seq)
        if 1 <= c <= 3 and 0 <= s <= 255:
            return bytes((c, s))
    except TypeError:
        pass
    _raise_encode(FrameKind.CONTROL, (code, seq))


def decode_control(data: Payload) -> ControlFields:
    """Decode a CONTROL frame.

    Raises:
        MalformedFrameError: Length is not 2, or the code is not a :class:`ControlCode`.

    """
    if len(data) != 2:
        raise _bad_length(FrameKind.CONTROL, data)
    code = _CODES.get(data[0])
    if code is None:
        raise MalformedFrameError(
            f"CONTROL frame: invalid code {data[0]} (valid: 1 ENABLE, 2 DISABLE, 3 RESET_FAULT)")
    return _tuple_new(ControlFields, (code, data[1]))


def encode_heartbeat(nmt_state: int, seq: int) -> bytes:
    """Encode a HEARTBEAT frame: ``nmt_state`` :class:`NmtState` (0..3), ``seq`` 0..255.

    Raises:
        EncodeRangeError: Unknown state, or seq outside 0..255 / not an integer.

    """
    try:
        n = _index(nmt_state)
        s = _index(seq)
        if 0 <= n <= 3 and 0 <= s <= 255:
            return bytes((n, s))
    except TypeError:
        pass
    _raise_encode(FrameKind.HEARTBEAT, (nmt_state, seq))


def decode_heartbeat(data: Payload) -> HeartbeatFields:
    """Decode a HEARTBEAT frame.

    Raises:
        MalformedFrameError: Length is not 2, or the state is not an :class:`NmtState`.

    """
    if len(data) != 2:
        raise _bad_length(FrameKind.HEARTBEAT, data)
    n = data[0]
    if n > 3:
        raise MalformedFrameError(
            f"HEARTBEAT frame: invalid nmt_state {n} "
            "(valid: 0 DISABLED, 1 ENABLED, 2 FAULT, 3 WATCHDOG_DAMPING)")
    return _tuple_new(HeartbeatFields, (_NMT[n], data[1]))


def encode_emcy(error_code: int, error_bits: int, counter: int) -> bytes:
    """Encode an EMCY frame's 4 data bytes.

    ``error_code`` u16 (:class:`EmcyCode`), ``error_bits`` u8 (:class:`~hal.types.ErrorBits`),
    ``counter`` 0..255.

    Raises:
        EncodeRangeError: A value outside its field or not an integer.

    """
    try:
        ec = _index(error_code)
        eb = _index(error_bits)
        c = _index(counter)
        if 0 <= ec <= 0xFFFF and 0 <= eb <= 255 and 0 <= c <= 255:
            return (ec | eb << 16 | c << 24).to_bytes(4, "little")
    except TypeError:
        pass
    _raise_encode(FrameKind.EMCY, (error_code, error_bits, counter))


def decode_emcy(data: Payload) -> EmcyFields:
    """Decode an EMCY frame (unknown error codes are returned as plain ``int``).

    Raises:
        MalformedFrameError: Length is not 4.

    """
    if len(data) != 4:
        raise _bad_length(FrameKind.EMCY, data)
    return _tuple_new(EmcyFields, (data[0] | data[1] << 8, data[2], data[3]))


# ---------------------------------------------------------------------------------------------
# IMU node: IMU_QUAT 0x050, IMU_GYRO 0x051, IMU_ACCEL 0x052 (DLC 8 each)

_QC_LO, _QC_HI = _bounds(FrameKind.IMU_QUAT, "qx")
_W_LO, _W_HI = _bounds(FrameKind.IMU_GYRO, "wx")
_A_LO, _A_HI = _bounds(FrameKind.IMU_ACCEL, "ax")


def _s16(v: int) -> int:
    return ((v & 0xFFFF) ^ 0x8000) - 0x8000


def encode_imu_quat(qx: float, qy: float, qz: float, qw: float) -> bytes:
    """Encode an IMU_QUAT frame's 8 data bytes.

    Orientation of the IMU frame in the world, quaternion (x, y, z, w), each component in
    [-1, 1], LSB 1/32767. The codec does not normalise: send a unit quaternion.

    Raises:
        EncodeRangeError: A component outside [-1, 1], NaN or inf.

    """
    try:
        if (_QC_LO <= qx <= _QC_HI and _QC_LO <= qy <= _QC_HI and _QC_LO <= qz <= _QC_HI
                and _QC_LO <= qw <= _QC_HI):
            return ((round(float(qx) / _IMU_Q) & 0xFFFF)
                    | (round(float(qy) / _IMU_Q) & 0xFFFF) << 16
                    | (round(float(qz) / _IMU_Q) & 0xFFFF) << 32
                    | (round(float(qw) / _IMU_Q) & 0xFFFF) << 48).to_bytes(8, "little")
    except TypeError:
        pass
    _raise_encode(FrameKind.IMU_QUAT, (qx, qy, qz, qw))


def decode_imu_quat(data: Payload) -> ImuQuatFields:
    """Decode an IMU_QUAT frame (x, y, z, w; not renormalised).

    Raises:
        MalformedFrameError: Length is not 8.

    """
    if len(data) != 8:
        raise _bad_length(FrameKind.IMU_QUAT, data)
    x = int.from_bytes(data, "little")
    return _tuple_new(ImuQuatFields, (
        _s16(x) * _IMU_Q, _s16(x >> 16) * _IMU_Q, _s16(x >> 32) * _IMU_Q,
        _s16(x >> 48) * _IMU_Q))


def encode_imu_gyro(wx: float, wy: float, wz: float, counter: int, status: int) -> bytes:
    """Encode an IMU_GYRO frame's 8 data bytes.

    Angular velocity of the IMU frame in the IMU frame [rad/s] (LSB 1e-3, range
    [-32.768, 32.767]), sample ``counter`` 0..255, ``status`` :class:`ImuStatusBits` 0..255.

    Raises:
        EncodeRangeError: A value outside its range, NaN, inf, or a non-integer counter/status.

    """
    try:
        c = _index(counter)
        s = _index(status)
        if (0 <= c <= 255 and 0 <= s <= 255 and _W_LO <= wx <= _W_HI and _W_LO <= wy <= _W_HI
                and _W_LO <= wz <= _W_HI):
            return ((round(float(wx) / 1e-3) & 0xFFFF)
                    | (round(float(wy) / 1e-3) & 0xFFFF) << 16
                    | (round(float(wz) / 1e-3) & 0xFFFF) << 32
                    | c << 48 | s << 56).to_bytes(8, "little")
    except TypeError:
        pass
    _raise_encode(FrameKind.IMU_GYRO, (wx, wy, wz, counter, status))


def decode_imu_gyro(data: Payload) -> ImuGyroFields:
    """Decode an IMU_GYRO frame ([rad/s], IMU frame).

    Raises:
        MalformedFrameError: Length is not 8.

    """
    if len(data) != 8:
        raise _bad_length(FrameKind.IMU_GYRO, data)
    x = int.from_bytes(data, "little")
    return _tuple_new(ImuGyroFields, (
        _s16(x) * 1e-3, _s16(x >> 16) * 1e-3, _s16(x >> 32) * 1e-3, (x >> 48) & 0xFF, x >> 56))


def encode_imu_accel(ax: float, ay: float, az: float, counter: int, status: int) -> bytes:
    """Encode an IMU_ACCEL frame's 8 data bytes.

    Specific force in the IMU frame [m/s²] (LSB 2e-3, range [-65.536, 65.534]), sample
    ``counter`` 0..255, ``status`` :class:`ImuStatusBits` 0..255.

    Raises:
        EncodeRangeError: A value outside its range, NaN, inf, or a non-integer counter/status.

    """
    try:
        c = _index(counter)
        s = _index(status)
        if (0 <= c <= 255 and 0 <= s <= 255 and _A_LO <= ax <= _A_HI and _A_LO <= ay <= _A_HI
                and _A_LO <= az <= _A_HI):
            return ((round(float(ax) / 2e-3) & 0xFFFF)
                    | (round(float(ay) / 2e-3) & 0xFFFF) << 16
                    | (round(float(az) / 2e-3) & 0xFFFF) << 32
                    | c << 48 | s << 56).to_bytes(8, "little")
    except TypeError:
        pass
    _raise_encode(FrameKind.IMU_ACCEL, (ax, ay, az, counter, status))


def decode_imu_accel(data: Payload) -> ImuAccelFields:
    """Decode an IMU_ACCEL frame ([m/s²], IMU frame).

    Raises:
        MalformedFrameError: Length is not 8.

    """
    if len(data) != 8:
        raise _bad_length(FrameKind.IMU_ACCEL, data)
    x = int.from_bytes(data, "little")
    return _tuple_new(ImuAccelFields, (
        _s16(x) * 2e-3, _s16(x >> 16) * 2e-3, _s16(x >> 32) * 2e-3, (x >> 48) & 0xFF, x >> 56))


del _K

ENCODERS: dict[FrameKind, Callable[..., bytes]] = {
    FrameKind.COMMAND: encode_command, FrameKind.STATE: encode_state,
    FrameKind.CONTROL: encode_control, FrameKind.HEARTBEAT: encode_heartbeat,
    FrameKind.EMCY: encode_emcy, FrameKind.IMU_QUAT: encode_imu_quat,
    FrameKind.IMU_GYRO: encode_imu_gyro, FrameKind.IMU_ACCEL: encode_imu_accel,
}
"""Encoder of every frame kind (positional arguments in :data:`LAYOUTS` order)."""

DECODERS: dict[FrameKind, Callable[[Payload], tuple[Any, ...]]] = {
    FrameKind.COMMAND: decode_command, FrameKind.STATE: decode_state,
    FrameKind.CONTROL: decode_control, FrameKind.HEARTBEAT: decode_heartbeat,
    FrameKind.EMCY: decode_emcy, FrameKind.IMU_QUAT: decode_imu_quat,
    FrameKind.IMU_GYRO: decode_imu_gyro, FrameKind.IMU_ACCEL: decode_imu_accel,
}
"""Decoder of every frame kind (use with :func:`classify`)."""


# ---------------------------------------------------------------------------------------------
# Benchmark


def bench_codec(n: int = 20000) -> dict[str, float]:
    """Time this codec and cantools on the same COMMAND and STATE frames.

    Returns µs per frame (best of 3 runs of ``n`` calls each) under the keys
    ``{command,state}_{encode,decode}_us`` (this codec) and
    ``cantools_{command,state}_{encode,decode}_us`` (cantools 45 ``Message.encode`` /
    ``Message.decode`` with their defaults: strict range checks, scaling, choices).
    """
    import cantools  # deferred: only the benchmark and the tests need it

    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    db = cantools.database.load_file(str(DBC_PATH))
    if not isinstance(db, cantools.database.can.Database):  # pragma: no cover
        raise ProtocolError(f"{DBC_PATH} is not a CAN database")
    cmd_msg = db.get_message_by_name(dbc_message_name(FrameKind.COMMAND, 1))
    st_msg = db.get_message_by_name(dbc_message_name(FrameKind.STATE, 1))
    cmd = (2, 0.5123, -1.25, 12.3, 120.0, 2.5, 7)
    st = (0.5123, -1.25, 12.3, 45.5, 1, 7, 0)
    cmd_b = encode_command(*cmd)
    st_b = encode_state(*st)
    cmd_d = dict(zip(CommandFields._fields, cmd, strict=True))
    st_d = dict(zip(StateFields._fields, st, strict=True))

    def per_frame(fn: Any) -> float:
        return min(timeit.Timer(fn).repeat(repeat=3, number=n)) / n * 1e6

    return {
        "command_encode_us": per_frame(lambda: encode_command(*cmd)),
        "command_decode_us": per_frame(lambda: decode_command(cmd_b)),
        "state_encode_us": per_frame(lambda: encode_state(*st)),
        "state_decode_us": per_frame(lambda: decode_state(st_b)),
        "cantools_command_encode_us": per_frame(lambda: cmd_msg.encode(cmd_d)),
        "cantools_command_decode_us": per_frame(lambda: cmd_msg.decode(cmd_b)),
        "cantools_state_encode_us": per_frame(lambda: st_msg.encode(st_d)),
        "cantools_state_decode_us": per_frame(lambda: st_msg.decode(st_b)),
    }
