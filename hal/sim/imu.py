"""Simulated IMU node: MuJoCo's ideal IMU-site readings plus noise, bias, saturation and loss.

Inputs (per sample) are MuJoCo's sensors of the IMU site: the orientation quaternion
``(w, x, y, z)`` of the site frame in the world (``framequat``), the angular velocity of the
site frame expressed in the site frame [rad/s] (``gyro``) and the specific force in the site
frame [m/s²] (``accelerometer``; about ``(0, 0, +9.81)`` at rest, level). Outputs follow the
project convention (:mod:`hal.types`): quaternion ``(x, y, z, w)``.

Error model, per axis of the IMU frame, all optional (zero by default):

* white noise: ``gyro + b_g + n_g``, ``accel + b_a + n_a``, ``n ~ N(0, std²)`` per sample;
* bias: constant initial value ``b(0)`` plus a random walk ``b(t+dt) = b(t) + σ_w √dt ξ``,
  ``ξ ~ N(0, 1)``, ``σ_w`` in [unit/√s], ``dt`` the time since the previous sample;
* orientation noise: the reported orientation is ``q ⊗ exp(δ/2)`` with ``δ ~ N(0, std²)`` a
  small rotation vector in the IMU frame [rad];
* saturation: each axis clipped to ``±range``; the sample's status then has
  :attr:`hal.codec.ImuStatusBits.SATURATED`.

IMU loss (:meth:`ImuModel.set_lost`): no samples at all (the node goes silent), as a dead
sensor or a cut cable would. The random generator is injected (seeded by the caller).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from hal.codec import ImuStatusBits
from hal.errors import HalError
from hal.types import ImuSample

FloatArray = npt.NDArray[np.float64]

__all__ = ["ImuConfigError", "ImuModel", "ImuNoiseConfig", "ImuReading"]

COUNTER_MODULO = 256
"""The IMU sample counter rolls over at this value (8-bit field of the IMU frames)."""


class ImuConfigError(HalError, ValueError):
    """An IMU configuration value is unknown or invalid; the message names the key."""


def _vec3(value: Any, key: str, *, positive: bool = False) -> FloatArray:
    if isinstance(value, bool):
        raise ImuConfigError(f"{key}: expected a number or 3 numbers, got {value!r}")
    if isinstance(value, int | float):
        arr = np.full(3, float(value))
    else:
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ImuConfigError(f"{key}: expected a number or 3 numbers, got {value!r}") from None
        if arr.shape != (3,):
            raise ImuConfigError(f"{key}: expected a number or 3 numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ImuConfigError(f"{key}: must be finite, got {value!r}")
    if positive and not np.all(arr > 0.0):
        raise ImuConfigError(f"{key}: must be > 0, got {value!r}")
    if not positive and key.endswith(("std_rad_s", "std_m_s2", "std_rad", "sqrt_s")) \
            and not np.all(arr >= 0.0):
        raise ImuConfigError(f"{key}: a standard deviation must be >= 0, got {value!r}")
    arr.setflags(write=False)
    return arr


def _zeros3() -> FloatArray:
    return np.zeros(3)


@dataclass(frozen=True)
class ImuNoiseConfig:
    """Error model of the simulated IMU; each entry is 3 values (x, y, z of the IMU frame).

    Attributes:
        gyro_noise_std_rad_s: White noise std of the gyroscope [rad/s].
        accel_noise_std_m_s2: White noise std of the accelerometer [m/s²].
        orientation_noise_std_rad: Std of the small rotation applied to the orientation [rad].
        gyro_bias_rad_s: Initial gyroscope bias [rad/s].
        accel_bias_m_s2: Initial accelerometer bias [m/s²].
        gyro_bias_walk_std_rad_s_sqrt_s: Gyroscope bias random-walk density [rad/s/√s].
        accel_bias_walk_std_m_s2_sqrt_s: Accelerometer bias random-walk density [m/s²/√s].
        gyro_range_rad_s: Gyroscope saturation per axis [rad/s].
        accel_range_m_s2: Accelerometer saturation per axis [m/s²].
    """

    gyro_noise_std_rad_s: FloatArray = field(default_factory=_zeros3)
    accel_noise_std_m_s2: FloatArray = field(default_factory=_zeros3)
    orientation_noise_std_rad: FloatArray = field(default_factory=_zeros3)
    gyro_bias_rad_s: FloatArray = field(default_factory=_zeros3)
    accel_bias_m_s2: FloatArray = field(default_factory=_zeros3)
    gyro_bias_walk_std_rad_s_sqrt_s: FloatArray = field(default_factory=_zeros3)
    accel_bias_walk_std_m_s2_sqrt_s: FloatArray = field(default_factory=_zeros3)
    gyro_range_rad_s: FloatArray = field(default_factory=lambda: np.full(3, 32.0))
    accel_range_m_s2: FloatArray = field(default_factory=lambda: np.full(3, 64.0))

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _vec3(getattr(self, f.name), f.name,
                                                   positive=f.name.endswith("range_rad_s")
                                                   or f.name.endswith("range_m_s2")))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "imu") -> ImuNoiseConfig:
        """Build from a dict / TOML table; unknown keys and bad values name ``where.key``.

        Each value is a number (same on the three axes) or a list of 3 numbers.
        """
        if not isinstance(data, Mapping):
            raise ImuConfigError(f"{where}: expected a table, got {type(data).__name__}")
        allowed = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ImuConfigError(f"{where}.{unknown[0]}: unknown key "
                                 f"(allowed: {', '.join(sorted(allowed))})")
        kwargs = {k: _vec3(v, f"{where}.{k}", positive="range" in k) for k, v in data.items()}
        return cls(**kwargs)


@dataclass(frozen=True)
class ImuReading:
    """One IMU node output (what the three IMU frames carry).

    Attributes:
        quat_xyzw: Orientation of the IMU frame in the world, unit quaternion (x, y, z, w).
        gyro_rad_s: Angular velocity, IMU frame [rad/s].
        accel_m_s2: Specific force, IMU frame [m/s²].
        counter: Sample counter, rolls over at 256.
        status: :class:`hal.codec.ImuStatusBits` (0 = valid).
        t_s: Sim time of the sample [s].
    """

    quat_xyzw: FloatArray
    gyro_rad_s: FloatArray
    accel_m_s2: FloatArray
    counter: int
    status: int
    t_s: float

    def as_sample(self) -> ImuSample:
        """Return the reading as the :class:`hal.types.ImuSample` the driver would decode."""
        return ImuSample(self.quat_xyzw.copy(), self.gyro_rad_s.copy(), self.accel_m_s2.copy(),
                         stamp_s=self.t_s, counter=self.counter)


def _quat_mul_wxyz(a: FloatArray, b: FloatArray) -> FloatArray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def _quat_exp_wxyz(rotvec: FloatArray) -> FloatArray:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * rotvec[0], 0.5 * rotvec[1], 0.5 * rotvec[2]])
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), s * rotvec[0], s * rotvec[1], s * rotvec[2]])


class ImuModel:
    """The simulated IMU node.

    Args:
        config: Error model.
        rng: Seeded random generator (noise and bias walk draw from it, in a fixed order).
    """

    def __init__(self, config: ImuNoiseConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._gyro_bias = np.array(config.gyro_bias_rad_s, dtype=float)
        self._accel_bias = np.array(config.accel_bias_m_s2, dtype=float)
        self._last_t: float | None = None
        self._counter = 0
        self._lost = False
        self.samples = 0
        """Samples produced so far."""
        self.suppressed = 0
        """Samples not produced because the IMU was lost."""
        c = config
        self._walk = bool(np.any(c.gyro_bias_walk_std_rad_s_sqrt_s > 0)
                          or np.any(c.accel_bias_walk_std_m_s2_sqrt_s > 0))
        self._orient_noise = bool(np.any(c.orientation_noise_std_rad > 0))

    @property
    def lost(self) -> bool:
        """Whether the IMU is lost (produces nothing)."""
        return self._lost

    def set_lost(self, on: bool) -> None:
        """Lose (``on``) or recover the IMU."""
        self._lost = bool(on)

    @property
    def gyro_bias_rad_s(self) -> FloatArray:
        """Current gyroscope bias, IMU frame [rad/s] (a copy)."""
        return self._gyro_bias.copy()

    @property
    def accel_bias_m_s2(self) -> FloatArray:
        """Current accelerometer bias, IMU frame [m/s²] (a copy)."""
        return self._accel_bias.copy()

    def sample(self, quat_wxyz: npt.ArrayLike, gyro_rad_s: npt.ArrayLike,
               accel_m_s2: npt.ArrayLike, t_s: float) -> ImuReading | None:
        """Turn one set of ideal MuJoCo readings into an IMU output, or ``None`` if lost.

        Args:
            quat_wxyz: Orientation of the IMU site in the world, MuJoCo order (w, x, y, z).
            gyro_rad_s: Angular velocity of the site, site frame [rad/s].
            accel_m_s2: Specific force at the site, site frame [m/s²].
            t_s: Sim time [s]; the bias random walk advances by the time since the previous
                call (lost periods included).
        """
        c = self.config
        rng = self._rng
        if self._walk and self._last_t is not None:
            dt = t_s - self._last_t
            if dt > 0.0:
                sq = math.sqrt(dt)
                self._gyro_bias += c.gyro_bias_walk_std_rad_s_sqrt_s * sq * rng.standard_normal(3)
                self._accel_bias += (c.accel_bias_walk_std_m_s2_sqrt_s * sq
                                     * rng.standard_normal(3))
        self._last_t = t_s
        if self._lost:
            self.suppressed += 1
            return None
        q = np.asarray(quat_wxyz, dtype=float)
        gyro = np.asarray(gyro_rad_s, dtype=float) + self._gyro_bias
        gyro += c.gyro_noise_std_rad_s * rng.standard_normal(3)
        accel = np.asarray(accel_m_s2, dtype=float) + self._accel_bias
        accel += c.accel_noise_std_m_s2 * rng.standard_normal(3)
        if self._orient_noise:
            q = _quat_mul_wxyz(q, _quat_exp_wxyz(c.orientation_noise_std_rad
                                                 * rng.standard_normal(3)))
        q = q / np.linalg.norm(q)
        status = 0
        if np.any(np.abs(gyro) > c.gyro_range_rad_s) or np.any(np.abs(accel) > c.accel_range_m_s2):
            status |= int(ImuStatusBits.SATURATED)
            np.clip(gyro, -c.gyro_range_rad_s, c.gyro_range_rad_s, out=gyro)
            np.clip(accel, -c.accel_range_m_s2, c.accel_range_m_s2, out=accel)
        reading = ImuReading(quat_xyzw=q[[1, 2, 3, 0]], gyro_rad_s=gyro, accel_m_s2=accel,
                             counter=self._counter, status=status, t_s=float(t_s))
        self._counter = (self._counter + 1) % COUNTER_MODULO
        self.samples += 1
        return reading
