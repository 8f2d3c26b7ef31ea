"""Plain data exchanged between the HAL and the layers above (numpy arrays, SI units).

Joint arrays follow the robot description's joint order (pinocchio's). Quaternions are
``(x, y, z, w)`` everywhere in this project (pinocchio's convention); only :mod:`hal.sim`
converts to MuJoCo's ``(w, x, y, z)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


class JointMode(IntEnum):
    """Actuator control mode, as carried in the command frame's ``mode`` field."""

    OFF = 0
    """No torque; the actuator freewheels."""
    DAMPING = 1
    """Pure damping ``tau = -kd * dq`` (the safe mode)."""
    PVT = 2
    """Impedance law ``tau = tau_ff + kp (q_ref - q) + kd (dq_ref - dq)``."""


@dataclass
class JointCommand:
    """One command per actuated joint.

    Attributes:
        mode: :class:`JointMode` per joint.
        q_ref: Position reference [rad].
        dq_ref: Velocity reference [rad/s].
        tau_ff: Torque feed-forward [N·m].
        kp: Position gain [N·m/rad].
        kd: Velocity gain [N·m·s/rad].
    """

    mode: IntArray
    q_ref: FloatArray
    dq_ref: FloatArray
    tau_ff: FloatArray
    kp: FloatArray
    kd: FloatArray

    @classmethod
    def zeros(cls, n: int, mode: JointMode = JointMode.OFF) -> JointCommand:
        """A command of ``n`` joints, all references and gains zero."""
        return cls(np.full(n, int(mode), dtype=np.int64), np.zeros(n), np.zeros(n), np.zeros(n),
                   np.zeros(n), np.zeros(n))

    @classmethod
    def damping(cls, n: int, kd_Nms_rad: float = 2.0) -> JointCommand:
        """The safe command: damping on every joint with gain ``kd_Nms_rad`` [N·m·s/rad]."""
        cmd = cls.zeros(n, JointMode.DAMPING)
        cmd.kd[:] = kd_Nms_rad
        return cmd

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.q_ref.shape[0])

    def copy(self) -> JointCommand:
        """Deep copy."""
        return JointCommand(self.mode.copy(), self.q_ref.copy(), self.dq_ref.copy(),
                            self.tau_ff.copy(), self.kp.copy(), self.kd.copy())


class StatusBits(IntEnum):
    """Bits of the actuator status field (state frame)."""

    ENABLED = 0x1
    WATCHDOG = 0x2
    """The actuator's command watchdog expired: it went to damping."""
    FAULT = 0x4
    """An error is latched; only an explicit reset clears it."""
    SATURATED = 0x8
    """The commanded torque was clipped to the actuator's limit."""


class ErrorBits(IntEnum):
    """Bits of the actuator error field (state and emergency frames)."""

    OVERTEMPERATURE = 0x01
    OVERCURRENT = 0x02
    ENCODER = 0x04
    """Encoder fault (e.g. stuck or implausible position)."""
    COMMAND_INVALID = 0x08
    """A command frame failed validation and was ignored."""
    WATCHDOG = 0x10
    INTERNAL = 0x80


@dataclass
class JointState:
    """Latest actuator state per joint, as decoded from the state frames.

    Attributes:
        q: Joint position [rad].
        dq: Joint velocity [rad/s].
        tau: Measured joint torque [N·m].
        temperature_C: Winding temperature [°C].
        status: :class:`StatusBits` per joint.
        error: :class:`ErrorBits` per joint.
        stamp_s: Receive time of the last valid frame per joint [s] (driver clock).
        age_s: Age of the last valid frame at the time of the read [s]; ``inf`` if none yet.
        counter: Echoed command sequence counter of the last frame.
        missed: Consecutive commands this actuator has not answered (0: answered the last
            one). Independent of wall-clock pacing, unlike ``age_s``.
    """

    q: FloatArray
    dq: FloatArray
    tau: FloatArray
    temperature_C: FloatArray
    status: IntArray
    error: IntArray
    stamp_s: FloatArray
    age_s: FloatArray
    counter: IntArray
    missed: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        if self.missed.shape != self.q.shape:
            self.missed = np.zeros(self.q.shape[0], dtype=np.int64)

    @classmethod
    def empty(cls, n: int) -> JointState:
        """A state of ``n`` joints that has received nothing yet."""
        return cls(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                   np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
                   np.full(n, -np.inf), np.full(n, np.inf), np.full(n, -1, dtype=np.int64))

    def fresh(self, max_age_s: float) -> BoolArray:
        """Joints whose last valid frame is at most ``max_age_s`` old [s]."""
        return np.asarray(self.age_s <= max_age_s)

    def copy(self) -> JointState:
        """Deep copy."""
        return JointState(self.q.copy(), self.dq.copy(), self.tau.copy(),
                          self.temperature_C.copy(), self.status.copy(), self.error.copy(),
                          self.stamp_s.copy(), self.age_s.copy(), self.counter.copy(),
                          self.missed.copy())


@dataclass
class ImuSample:
    """One IMU reading.

    Attributes:
        quat_xyzw: Orientation of the IMU frame in the world, quaternion (x, y, z, w).
        gyro_rad_s: Angular velocity of the IMU frame, expressed in the IMU frame [rad/s].
        accel_m_s2: Proper acceleration (specific force, gravity reaction included) in the IMU
            frame [m/s²]; about (0, 0, +9.81) at rest, level.
        stamp_s: Receive time [s] (driver clock); ``-inf`` if none yet.
        counter: Rolling counter of the IMU node.
    """

    quat_xyzw: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    gyro_rad_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    accel_m_s2: FloatArray = field(default_factory=lambda: np.zeros(3))
    stamp_s: float = -np.inf
    counter: int = -1

    def copy(self) -> ImuSample:
        """Deep copy."""
        return ImuSample(self.quat_xyzw.copy(), self.gyro_rad_s.copy(), self.accel_m_s2.copy(),
                         self.stamp_s, self.counter)
