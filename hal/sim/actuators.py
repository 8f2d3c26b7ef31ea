"""Simulated series-elastic actuators: the 12 joint drives of the sim bank, vectorised.

:class:`ActuatorBank` sits between the decoded CAN frames and the MuJoCo physics. Each physics
step (the *actuator rate*, ``dt_s``, e.g. 0.5 ms) it runs, for all ``n`` actuators at once:

1. the actuator-side watchdog (no valid command for ``watchdog_timeout_s`` while enabled),
2. the encoder model (a stuck joint encoder freezes the reported position; optional
   plausibility check against the motor side, which latches an ENCODER fault),
3. the commanded impedance law on the *encoder* readings::

       PVT      tau_cmd = tau_ff + kp (q_ref - q_enc) + kd (dq_ref - dq_enc)
       DAMPING  tau_cmd = -kd dq_enc
       OFF      tau_cmd = 0

   replaced by the drive state: DISABLED -> 0; WATCHDOG_DAMPING -> ``-kd_safe dq_motor``,
   FAULT -> ``-kd_fault dq_motor`` (fixed gains of :class:`ActuatorBankOptions`, both
   2 N·m·s/rad by default; ``dq_motor`` is the physics velocity, which no joint-encoder fault
   can corrupt),
4. saturation of ``tau_cmd`` to ``±tau_max`` (status SATURATED while clipping),
5. a first-order torque loop of cut-off ``torque_bandwidth_Hz`` discretised exactly for a
   zero-order-hold input: ``tau[k+1] = a tau[k] + (1 - a) tau_cmd[k]``, ``a = exp(-2π f dt)``,
6. a winding-temperature estimate: ``I = tau / k_t``, ``P = I² R``, first order
   ``T' = (T_amb + P R_th - T) / tau_th`` discretised exactly (``P`` held over the step);
   above ``max_temperature_C`` an OVERTEMPERATURE fault latches.

The torque returned by :meth:`ActuatorBank.step` is the filtered, saturated joint torque [N·m]
to apply in the physics; the measured torque reported in the state frame is the same torque
plus optional white sensor noise.

Drive states (CANopen-like NMT state of each actuator, carried by the HEARTBEAT frame; the
torque column is the target before saturation and the torque filter):

=================  ===========================  ===================================================
state              torque                       leaves on
=================  ===========================  ===================================================
DISABLED           0                            ENABLE -> ENABLED; fault -> FAULT
ENABLED            commanded law                DISABLE -> DISABLED; no valid command for
                                                ``watchdog_timeout_s`` -> WATCHDOG_DAMPING;
                                                fault -> FAULT
WATCHDOG_DAMPING   ``-kd_safe dq``              valid command -> ENABLED (applied at once);
                                                DISABLE -> DISABLED; fault -> FAULT
FAULT              ``-kd_fault dq``             RESET_FAULT -> DISABLED (latched errors cleared;
                                                ENABLE needed again); ENABLE/DISABLE ignored
=================  ===========================  ===================================================

Faults are: OVERTEMPERATURE (thermal estimate), ENCODER (injected, or a stuck encoder whose
frozen reading is more than ``encoder_plausibility_rad``, default 0.02 rad, from the motor-side
position), OVERCURRENT and INTERNAL (injected). A fault whose cause persists after RESET_FAULT
(still too hot, encoder still implausible) latches again at the next step. Commands are
validated and stored in every state (and their counter echoed), but drive torque only in
ENABLED (and, by resuming, from WATCHDOG_DAMPING).

Error bits (:class:`hal.types.ErrorBits`): the fault bits latch until RESET_FAULT; WATCHDOG is
set while in WATCHDOG_DAMPING; COMMAND_INVALID is set by a rejected command or control frame
and cleared by the next accepted command (or RESET_FAULT).

Emergency events (:meth:`ActuatorBank.pending_emcy`) follow CANopen: one event when a fault
latches or the watchdog trips (code of :class:`hal.codec.EmcyCode`), and ``NO_ERROR`` (0x0000)
when the watchdog clears on resumed commands or RESET_FAULT clears a latched fault. A rejected
command raises no EMCY (the protocol has no code for it): it shows as COMMAND_INVALID in the
state frame and in :attr:`ActuatorBank.invalid_commands`.

:class:`hal.codec.ControlCode`, :class:`hal.codec.NmtState` and :class:`hal.codec.EmcyCode`
are the protocol's enumerations, used here as they are.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from hal.codec import CommandFields, ControlCode, EmcyCode, NmtState
from hal.description import RobotDescription
from hal.types import ErrorBits, JointMode, StatusBits

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

__all__ = [
    "COMMAND_FIELDS",
    "ActuatorBank",
    "ActuatorBankOptions",
    "ActuatorFaultKind",
    "ActuatorStateFrame",
    "EmcyEvent",
]


class ActuatorFaultKind(Enum):
    """Kinds of actuator fault that can be injected (value = the name used in configs)."""

    INTERNAL = "internal"
    OVERCURRENT = "overcurrent"
    ENCODER = "encoder"
    OVERTEMPERATURE = "overtemperature"

    @property
    def error_bit(self) -> ErrorBits:
        """The error bit this fault latches."""
        return ErrorBits[self.name]

    @property
    def emcy_code(self) -> EmcyCode:
        """The EMCY code reported when this fault latches."""
        return EmcyCode[self.name]


COMMAND_FIELDS = ("mode", "q_ref", "dq_ref", "tau_ff", "kp", "kd", "counter")
"""Fields of a decoded COMMAND, as keys of a mapping or attributes of an object.

Units: ``mode`` (:class:`hal.types.JointMode`), ``q_ref`` [rad], ``dq_ref`` [rad/s],
``tau_ff`` [N·m], ``kp`` [N·m/rad], ``kd`` [N·m·s/rad], ``counter`` (non-negative integer).
"""

_FAULT_BITS = int(ErrorBits.OVERTEMPERATURE | ErrorBits.OVERCURRENT | ErrorBits.ENCODER
                  | ErrorBits.INTERNAL)
# Plain ints of the enumerations, for the per-frame paths.
_DISABLED = int(NmtState.DISABLED)
_ENABLED = int(NmtState.ENABLED)
_FAULT = int(NmtState.FAULT)
_WATCHDOG = int(NmtState.WATCHDOG_DAMPING)
_OFF = int(JointMode.OFF)
_DAMPING = int(JointMode.DAMPING)
_PVT = int(JointMode.PVT)
_MODES = (_OFF, _DAMPING, _PVT)
_EB_INVALID = int(ErrorBits.COMMAND_INVALID)
_EB_WATCHDOG = int(ErrorBits.WATCHDOG)
_EB_ENCODER = int(ErrorBits.ENCODER)
_EB_OVERTEMP = int(ErrorBits.OVERTEMPERATURE)
_SB_ENABLED = int(StatusBits.ENABLED)
_SB_WATCHDOG = int(StatusBits.WATCHDOG)
_SB_FAULT = int(StatusBits.FAULT)
_SB_SATURATED = int(StatusBits.SATURATED)
_STATUS_OF_STATE = np.zeros(4, dtype=np.int64)
_STATUS_OF_STATE[_ENABLED] = _SB_ENABLED
_STATUS_OF_STATE[_WATCHDOG] = _SB_ENABLED | _SB_WATCHDOG
_STATUS_OF_STATE[_FAULT] = _SB_FAULT


@dataclass(frozen=True)
class EmcyEvent:
    """An emergency event to send.

    Attributes:
        node_index: Actuator index (joint order of the description); the bank maps it to a
            bus and node id.
        error_code: :class:`EmcyCode` value.
        error_bits: The actuator's :class:`hal.types.ErrorBits` after the event.
        t_s: Sim time of the event [s].

    """

    node_index: int
    error_code: int
    error_bits: int
    t_s: float


class ActuatorStateFrame(NamedTuple):
    """What one actuator reports in its STATE frame (and its HEARTBEAT's ``nmt_state``).

    The first seven fields are in the order of :func:`hal.codec.encode_state`'s arguments:
    ``encode_state(*frame[:7])`` (after clamping to the signal ranges, see the bank notes).

    Attributes:
        q: Joint position as the joint encoder reads it [rad].
        dq: Joint velocity as the joint encoder reads it [rad/s].
        tau: Measured joint torque [N·m] (filtered, saturated, plus sensor noise).
        temperature_C: Winding temperature estimate [°C].
        status: :class:`hal.types.StatusBits`.
        counter: Counter of the last accepted command (0 before the first one).
        error: :class:`hal.types.ErrorBits`.
        nmt_state: :class:`hal.codec.NmtState` value.

    """

    q: float
    dq: float
    tau: float
    temperature_C: float
    status: int
    counter: int
    error: int
    nmt_state: int


@dataclass(frozen=True)
class ActuatorBankOptions:
    """Behaviour of the simulated drives that the robot description does not fix.

    Attributes:
        safe_damping_Nms_rad: Damping gain of WATCHDOG_DAMPING [N·m·s/rad].
        fault_damping_Nms_rad: Damping gain in FAULT [N·m·s/rad] (0: freewheel).
        encoder_plausibility_rad: Largest joint-vs-motor encoder disagreement before an
            ENCODER fault latches [rad]; ``None`` disables the check (a stuck encoder is then
            only visible as a frozen position).
        torque_noise_std_Nm: Standard deviation of white noise on the measured torque [N·m].
        range_tolerance: Command values may exceed their range by this fraction of the
            range's width (fixed-point rounding of a value clamped to the limit).
        initial_temperature_C: Initial winding temperature [°C]; ``None`` = ambient.

    """

    safe_damping_Nms_rad: float = 2.0
    fault_damping_Nms_rad: float = 2.0
    encoder_plausibility_rad: float | None = 0.02
    torque_noise_std_Nm: float = 0.0
    range_tolerance: float = 1e-3
    initial_temperature_C: float | None = None

    def __post_init__(self) -> None:
        for name in ("safe_damping_Nms_rad", "fault_damping_Nms_rad", "torque_noise_std_Nm",
                     "range_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"ActuatorBankOptions.{name}: must be finite and >= 0, got {v!r}")
        p = self.encoder_plausibility_rad
        if p is not None and not (math.isfinite(p) and p > 0.0):
            raise ValueError(
                f"ActuatorBankOptions.encoder_plausibility_rad: must be > 0 rad or None, got {p!r}")
        t0 = self.initial_temperature_C
        if t0 is not None and not math.isfinite(t0):
            raise ValueError(
                f"ActuatorBankOptions.initial_temperature_C: must be finite, got {t0!r}")


def _field(fields: Mapping[str, Any] | object, name: str) -> Any:
    if isinstance(fields, Mapping):
        if name not in fields:
            raise KeyError(f"decoded command has no field {name!r} (expected {COMMAND_FIELDS})")
        return fields[name]
    if not hasattr(fields, name):
        raise KeyError(f"decoded command has no field {name!r} (expected {COMMAND_FIELDS})")
    return getattr(fields, name)


class ActuatorBank:
    """``n`` simulated joint drives, vectorised (see the module docstring for the model).

    Args:
        description: Robot description: torque, velocity and position limits per joint and the
            shared :class:`hal.description.ActuatorParams`.
        dt_s: Actuator-rate time step [s] (the physics step :meth:`step` is called with).
        options: Drive behaviour not in the description.
        rng: Random generator for the torque sensor noise (required if that noise is > 0).

    Arrays returned by :meth:`step` and the state properties are internal buffers: read or
    copy them before the next :meth:`step`.

    """

    def __init__(self, description: RobotDescription, dt_s: float,
                 options: ActuatorBankOptions | None = None,
                 rng: np.random.Generator | None = None) -> None:
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.1):
            raise ValueError(f"dt_s: expected a step in (0, 0.1] s, got {dt_s!r}")
        opts = options if options is not None else ActuatorBankOptions()
        if opts.torque_noise_std_Nm > 0.0 and rng is None:
            raise ValueError("rng: a numpy Generator is required when torque_noise_std_Nm > 0")
        p = description.actuator
        n = description.n_joints
        self.n = n
        self.dt_s = float(dt_s)
        self.options = opts
        self.joint_names = description.joint_names
        self._rng = rng

        self.tau_max_Nm = np.array(description.tau_max_Nm, dtype=float)
        self.dq_max_rad_s = np.array(description.dq_max_rad_s, dtype=float)
        self.q_min_rad = np.array(description.q_min_rad, dtype=float)
        self.q_max_rad = np.array(description.q_max_rad, dtype=float)
        self.kp_max = float(p.kp_max_Nm_rad)
        self.kd_max = float(p.kd_max_Nms_rad)
        self.watchdog_timeout_s = float(p.watchdog_timeout_s)
        self.torque_bandwidth_Hz = float(p.torque_bandwidth_Hz)
        self._a_torque = math.exp(-2.0 * math.pi * p.torque_bandwidth_Hz * self.dt_s)
        self._a_thermal = math.exp(-self.dt_s / p.thermal_time_constant_s)
        self._r_th = float(p.thermal_resistance_K_W)
        self._r_w = float(p.winding_resistance_Ohm)
        self._k_t = float(p.torque_constant_Nm_A)
        self.ambient_temperature_C = float(p.ambient_temperature_C)
        self.max_temperature_C = float(p.max_temperature_C)
        tol = opts.range_tolerance
        self._q_lo = self.q_min_rad - tol * (self.q_max_rad - self.q_min_rad)
        self._q_hi = self.q_max_rad + tol * (self.q_max_rad - self.q_min_rad)
        self._dq_lim = self.dq_max_rad_s * (1.0 + 2.0 * tol)
        self._tau_lim = self.tau_max_Nm * (1.0 + 2.0 * tol)
        self._kp_hi = self.kp_max * (1.0 + tol)
        self._kd_hi = self.kd_max * (1.0 + tol)
        self._bounds = [(float(lo), float(hi), float(dql), float(taul)) for lo, hi, dql, taul
                        in zip(self._q_lo, self._q_hi, self._dq_lim, self._tau_lim, strict=True)]

        # Drive state
        self._state = np.full(n, int(NmtState.DISABLED), dtype=np.int64)
        self._error = np.zeros(n, dtype=np.int64)
        self._saturated = np.zeros(n, dtype=bool)
        # Held command
        self._mode = np.full(n, int(JointMode.OFF), dtype=np.int64)
        self._q_ref = np.zeros(n)
        self._dq_ref = np.zeros(n)
        self._tau_ff = np.zeros(n)
        self._kp = np.zeros(n)
        self._kd = np.zeros(n)
        self._counter = np.zeros(n, dtype=np.int64)
        self._last_cmd_t = np.full(n, -np.inf)
        self._wd_ref_t = np.full(n, -np.inf)
        self.control_seq = np.zeros(n, dtype=np.int64)
        """Sequence number of the last control frame per actuator (0 before the first); the
        HEARTBEAT frame echoes it."""
        # Counters
        self.invalid_commands = np.zeros(n, dtype=np.int64)
        """Rejected command and control frames per actuator."""
        self.accepted_commands = np.zeros(n, dtype=np.int64)
        """Accepted command frames per actuator."""
        self.watchdog_trips = np.zeros(n, dtype=np.int64)
        """Times each actuator's watchdog expired."""
        # Encoder
        self._stuck = np.zeros(n, dtype=bool)
        self._q_stuck = np.zeros(n)
        # Outputs / physics-side state
        self._tau_filt = np.zeros(n)
        self._tau_cmd = np.zeros(n)
        t0 = opts.initial_temperature_C
        self._temperature = np.full(n, self.ambient_temperature_C if t0 is None else t0)
        self._q_enc = np.zeros(n)
        self._dq_enc = np.zeros(n)
        self._tau_meas = np.zeros(n)
        self._tmp = np.zeros(n)
        self._tmp2 = np.zeros(n)
        self._emcy: list[EmcyEvent] = []
        # Effective law, refreshed (vectorised) when a command, a control or a state changes:
        # tau = tau_ff_e + kp_e (q_ref - q_enc) + kd_e (dq_ref_e - dq_enc) - kds_e dq_motor
        self._tau_ff_e = np.zeros(n)
        self._kp_e = np.zeros(n)
        self._kd_e = np.zeros(n)
        self._dq_ref_e = np.zeros(n)
        self._kds_e = np.zeros(n)
        self._any_safe = False
        self._any_stuck = False
        self._wd_next_s = math.inf
        self._dirty = True
        self._thermal_gain = (1.0 - self._a_thermal) * self._r_w * self._r_th / self._k_t ** 2
        self._thermal_offset = (1.0 - self._a_thermal) * self.ambient_temperature_C

    # ----------------------------------------------------------------------------------------
    # Frames in

    def apply_command(self, i: int, fields: Mapping[str, Any] | object, t_s: float) -> bool:
        """Validate and hold a decoded COMMAND for actuator ``i``.

        Args:
            i: Actuator index (description joint order).
            fields: The decoded frame, a mapping or an object with the :data:`COMMAND_FIELDS`.
            t_s: Sim time of reception [s] (feeds the watchdog).

        Returns:
            True if accepted. A command with a non-finite value, a value outside its range
            (``|q_ref|`` within the joint's position limits, ``|dq_ref| <= dq_max``,
            ``|tau_ff| <= tau_max``, ``0 <= kp <= kp_max``, ``0 <= kd <= kd_max``, each with
            :attr:`ActuatorBankOptions.range_tolerance`), an unknown mode or a negative or
            non-integer counter is rejected: counted in :attr:`invalid_commands`, flagged
            COMMAND_INVALID, not applied and its counter not echoed.

        Raises:
            KeyError: ``fields`` lacks one of :data:`COMMAND_FIELDS` (a protocol mismatch,
                a programming error rather than a bad frame).

        """
        if isinstance(fields, CommandFields):
            mode, q_ref, dq_ref, tau_ff, kp, kd, counter = fields
        else:
            mode, q_ref, dq_ref, tau_ff, kp, kd, counter = (
                _field(fields, name) for name in COMMAND_FIELDS)
        if not self._valid(i, mode, q_ref, dq_ref, tau_ff, kp, kd, counter):
            self._reject(i)
            return False
        self._mode[i] = int(mode)
        self._q_ref[i] = float(q_ref)
        self._dq_ref[i] = float(dq_ref)
        self._tau_ff[i] = float(tau_ff)
        self._kp[i] = float(kp)
        self._kd[i] = float(kd)
        self._counter[i] = int(counter)
        self._last_cmd_t[i] = t_s
        if t_s > self._wd_ref_t[i]:
            self._wd_ref_t[i] = t_s
        self.accepted_commands[i] += 1
        err = int(self._error[i])
        if err & _EB_INVALID:
            self._error[i] = err & ~_EB_INVALID
        if self._state[i] == _WATCHDOG:
            self._state[i] = _ENABLED
            self._error[i] &= ~_EB_WATCHDOG
            self._emit(i, EmcyCode.NO_ERROR, t_s)
        self._dirty = True
        return True

    def _valid(self, i: int, mode: Any, q_ref: Any, dq_ref: Any, tau_ff: Any, kp: Any,
               kd: Any, counter: Any) -> bool:
        try:
            m = int(mode)
            c = float(counter)
            q, dq, tau, p, d = (float(q_ref), float(dq_ref), float(tau_ff), float(kp), float(kd))
        except (TypeError, ValueError, OverflowError):
            return False
        if m != mode or m not in _MODES:
            return False
        if not (c >= 0.0 and math.isfinite(c) and c == int(c)):
            return False
        # NaN fails every comparison below, inf fails the bounds
        q_lo, q_hi, dq_lim, tau_lim = self._bounds[i]
        return (q_lo <= q <= q_hi and -dq_lim <= dq <= dq_lim and -tau_lim <= tau <= tau_lim
                and 0.0 <= p <= self._kp_hi and 0.0 <= d <= self._kd_hi)

    def _reject(self, i: int) -> None:
        self.invalid_commands[i] += 1
        self._error[i] |= _EB_INVALID

    def control(self, code: int, seq: int, t_s: float,
                index: int | Sequence[int] | None = None) -> None:
        """Apply a control frame (:class:`ControlCode`) to one, several or all actuators.

        Args:
            code: ENABLE, DISABLE or RESET_FAULT; any other value is rejected like an invalid
                command (counted, COMMAND_INVALID).
            seq: Sequence number of the control frame (stored in :attr:`control_seq`).
            t_s: Sim time [s].
            index: Actuator index or indices; ``None`` = every actuator.

        ENABLE: DISABLED -> ENABLED; the held command is kept only if it is younger than the
        watchdog timeout (else the drive starts in OFF), and the watchdog counts from now.
        Ignored in FAULT (reset first) and when already enabled. DISABLE: ENABLED or
        WATCHDOG_DAMPING -> DISABLED; ignored in FAULT. RESET_FAULT: FAULT -> DISABLED with the
        latched errors cleared (EMCY 0x0000); in other states it clears COMMAND_INVALID.

        """
        idx: Sequence[int] = (range(self.n) if index is None
                              else [index] if isinstance(index, int | np.integer) else index)
        try:
            cc = ControlCode(int(code))
        except ValueError:
            for i in idx:
                self._reject(i)
            return
        self._dirty = True
        for i in idx:
            self.control_seq[i] = int(seq)
            st = self._state[i]
            if cc is ControlCode.ENABLE:
                if st == NmtState.DISABLED:
                    if not t_s - self._last_cmd_t[i] <= self.watchdog_timeout_s:
                        self._mode[i] = int(JointMode.OFF)
                    self._wd_ref_t[i] = t_s
                    self._state[i] = NmtState.ENABLED
            elif cc is ControlCode.DISABLE:
                if st in (NmtState.ENABLED, NmtState.WATCHDOG_DAMPING):
                    self._state[i] = NmtState.DISABLED
                    self._error[i] &= ~int(ErrorBits.WATCHDOG)
            else:  # RESET_FAULT
                self._error[i] &= ~int(ErrorBits.COMMAND_INVALID)
                if st == NmtState.FAULT:
                    self._error[i] &= ~(_FAULT_BITS | int(ErrorBits.WATCHDOG))
                    self._state[i] = NmtState.DISABLED
                    self._emit(i, EmcyCode.NO_ERROR, t_s)

    # ----------------------------------------------------------------------------------------
    # Fault hooks

    def inject_fault(self, i: int, kind: ActuatorFaultKind, t_s: float = math.nan) -> None:
        """Latch a fault of ``kind`` on actuator ``i`` (FAULT until RESET_FAULT).

        ``t_s`` only stamps the EMCY event [s].
        """
        self._latch(i, kind.error_bit, kind.emcy_code, t_s)

    def stick_encoder(self, i: int, on: bool) -> None:
        """Freeze (``on``) or release actuator ``i``'s joint encoder.

        While stuck the encoder reports the last position it read and zero velocity; the
        impedance law sees these values. If the plausibility check is on
        (:attr:`ActuatorBankOptions.encoder_plausibility_rad`), an ENCODER fault latches once
        the real joint has moved that far from the frozen reading. Idempotent.
        """
        if on and not self._stuck[i]:
            self._q_stuck[i] = self._q_enc[i]
        self._stuck[i] = bool(on)
        self._any_stuck = bool(self._stuck.any())

    def _latch(self, i: int, bit: int, code: EmcyCode, t_s: float) -> None:
        new = not self._error[i] & bit
        self._error[i] |= int(bit)
        self._error[i] &= ~int(ErrorBits.WATCHDOG)
        self._state[i] = _FAULT
        self._dirty = True
        if new:
            self._emit(i, code, t_s)

    def _emit(self, i: int, code: EmcyCode, t_s: float) -> None:
        self._emcy.append(EmcyEvent(int(i), int(code), int(self._error[i]), float(t_s)))

    # ----------------------------------------------------------------------------------------
    # Actuator-rate step

    def _refresh(self) -> None:
        """Recompute the effective law and the next watchdog deadline from the drive states."""
        st = self._state
        run = st == _ENABLED
        pvt = run & (self._mode == _PVT)
        damp = run & (self._mode == _DAMPING)
        np.multiply(self._tau_ff, pvt, out=self._tau_ff_e)
        np.multiply(self._kp, pvt, out=self._kp_e)
        np.multiply(self._dq_ref, pvt, out=self._dq_ref_e)
        np.multiply(self._kd, pvt | damp, out=self._kd_e)
        self._kds_e[:] = 0.0
        self._kds_e[st == _WATCHDOG] = self.options.safe_damping_Nms_rad
        self._kds_e[st == _FAULT] = self.options.fault_damping_Nms_rad
        self._any_safe = bool(self._kds_e.any())
        # prefilter of the watchdog check (a hair early; the exact test is in step)
        self._wd_next_s = (float(self._wd_ref_t[run].min()) + self.watchdog_timeout_s - 1e-9
                           if run.any() else math.inf)
        self._dirty = False

    def sense(self, q: FloatArray, dq: FloatArray) -> None:
        """Set what the encoders read to the physics' joint state, without a step.

        For a pose set from outside (the sim's start pose): drives report their encoders
        from power-on, before the first step. Stuck encoders keep their reading.
        """
        stuck = self._stuck if self._any_stuck else None
        if stuck is None:
            np.copyto(self._q_enc, q)
            np.copyto(self._dq_enc, dq)
        else:
            np.copyto(self._q_enc, q, where=~stuck)
            np.copyto(self._dq_enc, dq, where=~stuck)

    def step(self, q: FloatArray, dq: FloatArray, t_s: float) -> FloatArray:
        """Advance every drive by ``dt_s`` and return the joint torques to apply [N·m].

        Args:
            q: Joint positions from the physics [rad] (description joint order).
            dq: Joint velocities from the physics [rad/s].
            t_s: Sim time at the start of the step [s].

        Returns:
            The filtered, saturated torque per joint [N·m] (an internal buffer).

        """
        if self._dirty:
            self._refresh()
        st = self._state
        # 1. watchdog (Python only on the rare trip events)
        if t_s > self._wd_next_s:
            expired = (st == _ENABLED) & (t_s - self._wd_ref_t > self.watchdog_timeout_s)
            for i in np.flatnonzero(expired):
                st[i] = _WATCHDOG
                self._error[i] |= _EB_WATCHDOG
                self.watchdog_trips[i] += 1
                self._emit(int(i), EmcyCode.COMMAND_WATCHDOG, t_s)
            self._refresh()
        # 2. encoder
        q_enc = self._q_enc
        dq_enc = self._dq_enc
        np.copyto(q_enc, q)
        np.copyto(dq_enc, dq)
        if self._any_stuck:
            np.copyto(q_enc, self._q_stuck, where=self._stuck)
            dq_enc[self._stuck] = 0.0
            thr = self.options.encoder_plausibility_rad
            if thr is not None:
                bad = self._stuck & (np.abs(self._q_stuck - q) > thr)
                for i in np.flatnonzero(bad & ((self._error & _EB_ENCODER) == 0)):
                    self._latch(int(i), _EB_ENCODER, EmcyCode.ENCODER, t_s)
                if self._dirty:
                    self._refresh()
        # 3. commanded law (state overrides folded into the effective gains)
        tau = self._tau_cmd
        tmp = self._tmp
        np.subtract(self._q_ref, q_enc, out=tau)
        tau *= self._kp_e
        np.subtract(self._dq_ref_e, dq_enc, out=tmp)
        tmp *= self._kd_e
        tau += tmp
        tau += self._tau_ff_e
        if self._any_safe:
            np.multiply(self._kds_e, dq, out=tmp)
            tau -= tmp
        # 4. saturation
        tmax = self.tau_max_Nm
        np.abs(tau, out=tmp)
        np.greater(tmp, tmax, out=self._saturated)
        np.minimum(tau, tmax, out=tau)
        np.negative(tmax, out=tmp)
        np.maximum(tau, tmp, out=tau)
        # 5. torque bandwidth
        out = self._tau_filt
        out *= self._a_torque
        tau *= 1.0 - self._a_torque
        out += tau
        # 6. thermal: T <- a T + (1 - a) (T_amb + R_th R (tau / k_t)^2)
        temp = self._temperature
        np.square(out, out=tmp)
        tmp *= self._thermal_gain
        temp *= self._a_thermal
        temp += tmp
        temp += self._thermal_offset
        if temp.max() > self.max_temperature_C:
            # also catches a RESET_FAULT while still hot: the fault latches again
            hot = (temp > self.max_temperature_C) & ((self._error & _EB_OVERTEMP) == 0)
            for i in np.flatnonzero(hot):
                self._latch(int(i), _EB_OVERTEMP, EmcyCode.OVERTEMPERATURE, t_s)
        # measured torque
        np.copyto(self._tau_meas, out)
        if self.options.torque_noise_std_Nm > 0.0:
            assert self._rng is not None
            self._tau_meas += self._rng.normal(0.0, self.options.torque_noise_std_Nm, self.n)
        return out

    # ----------------------------------------------------------------------------------------
    # Frames out

    def state(self, i: int) -> ActuatorStateFrame:
        """Return the STATE frame content of actuator ``i`` after the last :meth:`step`."""
        return ActuatorStateFrame(
            float(self._q_enc[i]), float(self._dq_enc[i]), float(self._tau_meas[i]),
            float(self._temperature[i]), self._status_of(i), int(self._counter[i]),
            int(self._error[i]), int(self._state[i]))

    def states(self) -> list[ActuatorStateFrame]:
        """Return the STATE frame contents of every actuator (faster than n :meth:`state`)."""
        return [ActuatorStateFrame(*f) for f in zip(
            self._q_enc.tolist(), self._dq_enc.tolist(), self._tau_meas.tolist(),
            self._temperature.tolist(), self.status.tolist(), self._counter.tolist(),
            self._error.tolist(), self._state.tolist(), strict=True)]

    def _status_of(self, i: int) -> int:
        st = int(self._state[i])
        bits = _SB_SATURATED if self._saturated[i] else 0
        if st == _ENABLED:
            bits |= _SB_ENABLED
        elif st == _WATCHDOG:
            bits |= _SB_ENABLED | _SB_WATCHDOG
        elif st == _FAULT:
            bits |= _SB_FAULT
        return bits

    def nmt_state(self, i: int) -> NmtState:
        """Drive state of actuator ``i``."""
        return NmtState(int(self._state[i]))

    def pending_emcy(self) -> list[EmcyEvent]:
        """Return the EMCY events raised since the last call, oldest first, and clear them."""
        out, self._emcy = self._emcy, []
        return out

    @property
    def q(self) -> FloatArray:
        """Joint positions as the encoders read them [rad]."""
        return self._q_enc

    @property
    def dq(self) -> FloatArray:
        """Joint velocities as the encoders read them [rad/s]."""
        return self._dq_enc

    @property
    def tau_measured(self) -> FloatArray:
        """Measured joint torques [N·m]."""
        return self._tau_meas

    @property
    def tau_applied(self) -> FloatArray:
        """Torques applied to the physics by the last step (no sensor noise) [N·m]."""
        return self._tau_filt

    @property
    def temperature_C(self) -> FloatArray:
        """Winding temperature estimates [°C]."""
        return self._temperature

    @property
    def status(self) -> IntArray:
        """:class:`hal.types.StatusBits` per actuator (a new array)."""
        out = _STATUS_OF_STATE[self._state]
        out[self._saturated] |= _SB_SATURATED
        return out

    @property
    def error(self) -> IntArray:
        """:class:`hal.types.ErrorBits` per actuator."""
        return self._error

    @property
    def counter(self) -> IntArray:
        """Counter of the last accepted command per actuator (0 before the first)."""
        return self._counter

    @property
    def nmt_states(self) -> IntArray:
        """:class:`NmtState` per actuator."""
        return self._state

    @property
    def encoder_stuck(self) -> BoolArray:
        """Actuators whose joint encoder is stuck."""
        return self._stuck
