"""The actuator bus driver: one batched exchange per control tick over the injected CAN buses.

Per tick the control loop calls :meth:`ActuatorDriver.receive` (drain every bus; optionally wait,
up to a deadline, until every actuator has answered the last command) and then
:meth:`ActuatorDriver.send` (clamp, encode and send one COMMAND per actuator). The same code runs
on the robot (socketcan), in one process (virtual) and across processes (udp_multicast); in the
simulator's lockstep mode the wait makes the closed loop deterministic.

The driver keeps, per actuator, the last valid state and its age, and counts lost, late,
duplicated and malformed frames, bus errors, bus-off/silent buses and their recoveries. Every
command passes a final clamp to the description's limits, independent of the controller; a
non-finite value never reaches a frame (that joint is sent a damping command instead).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum

import can
import numpy as np

from hal import codec
from hal.busload import BusLoadMeter
from hal.description import RobotDescription
from hal.errors import BusError, HalTimeoutError, MalformedFrameError
from hal.types import ImuSample, JointCommand, JointMode, JointState, StatusBits

log = logging.getLogger(__name__)

Clock = Callable[[], float]

#: Damping gain of the stop command [N·m·s/rad].
STOP_KD_NMS_RAD = 2.0


class BusHealth(Enum):
    """Health of one bus as seen by the driver."""

    OK = "ok"
    ERROR = "error"
    """Error frames or failed sends seen recently."""
    SILENT = "silent"
    """Nothing received for longer than the silence timeout while expecting replies (bus-off,
    cable, powered-down actuators)."""


@dataclass
class DriverCounters:
    """Frame accounting (cumulative since the driver started).

    Per-actuator arrays follow the joint order. ``lost``: an actuator did not answer a command by
    the receive deadline; ``late``: a state echoing an older command arrived; ``duplicated``: the
    same echoed counter twice; ``malformed``: per bus, frames that failed to decode or have an
    unknown id (never used).
    """

    n: int
    buses: tuple[str, ...]
    ticks: int = 0
    tx_frames: int = 0
    tx_errors: int = 0
    rx_frames: int = 0
    rx_own_echo: int = 0
    state_frames: np.ndarray = field(init=False)
    lost: np.ndarray = field(init=False)
    late: np.ndarray = field(init=False)
    duplicated: np.ndarray = field(init=False)
    malformed: dict[str, int] = field(init=False)
    unknown_node: dict[str, int] = field(init=False)
    bus_errors: dict[str, int] = field(init=False)
    bus_silent_events: dict[str, int] = field(init=False)
    bus_recoveries: dict[str, int] = field(init=False)
    emcy: np.ndarray = field(init=False)
    clamped: int = 0
    nonfinite_commands: int = 0
    imu_frames: int = 0
    imu_lost: int = 0
    """Receives (ticks) in which no IMU frame arrived."""

    def __post_init__(self) -> None:
        self.state_frames = np.zeros(self.n, dtype=np.int64)
        self.lost = np.zeros(self.n, dtype=np.int64)
        self.late = np.zeros(self.n, dtype=np.int64)
        self.duplicated = np.zeros(self.n, dtype=np.int64)
        self.emcy = np.zeros(self.n, dtype=np.int64)
        self.malformed = dict.fromkeys(self.buses, 0)
        self.unknown_node = dict.fromkeys(self.buses, 0)
        self.bus_errors = dict.fromkeys(self.buses, 0)
        self.bus_silent_events = dict.fromkeys(self.buses, 0)
        self.bus_recoveries = dict.fromkeys(self.buses, 0)

    def as_dict(self) -> dict[str, object]:
        """Plain JSON-able summary."""
        return {
            "ticks": self.ticks, "tx_frames": self.tx_frames, "tx_errors": self.tx_errors,
            "rx_frames": self.rx_frames, "rx_own_echo": self.rx_own_echo,
            "state_frames": int(self.state_frames.sum()), "lost": int(self.lost.sum()),
            "late": int(self.late.sum()), "duplicated": int(self.duplicated.sum()),
            "malformed": int(sum(self.malformed.values())),
            "unknown_node": int(sum(self.unknown_node.values())),
            "bus_errors": int(sum(self.bus_errors.values())),
            "bus_silent_events": dict(self.bus_silent_events),
            "bus_recoveries": dict(self.bus_recoveries), "emcy": int(self.emcy.sum()),
            "clamped": self.clamped, "nonfinite_commands": self.nonfinite_commands,
            "imu_frames": self.imu_frames, "imu_lost": self.imu_lost,
        }


@dataclass(frozen=True)
class EmcyEvent:
    """An emergency frame from an actuator."""

    joint: str
    error_code: int
    error_bits: int
    stamp_s: float


class ActuatorDriver:
    """Drives the robot's actuators over the injected buses.

    Args:
        desc: Robot description (joint order, limits, CAN mapping).
        buses: ``{bus name: python-can bus}``, opened by the entry point (see
            :func:`hal.transport.open_buses`); the driver does not close them.
        clock: Monotonic clock [s] (injected for tests and the sim's lockstep time).
        frame_logger: Optional python-can listener (e.g. ``can.Logger("run.log")``) that gets
            every frame sent and received, for candump-format replay.
        silence_timeout_s: A bus with expected replies but no frame for this long is SILENT.
    """

    def __init__(self, desc: RobotDescription, buses: Mapping[str, can.BusABC], *,
                 clock: Clock = time.monotonic, frame_logger: can.Listener | None = None,
                 silence_timeout_s: float = 0.02) -> None:
        missing = [b.name for b in desc.can.buses if b.name not in buses]
        if missing:
            raise BusError(f"no bus object for {missing} (open them with hal.transport)")
        self.desc = desc
        self.buses = dict(buses)
        self.clock = clock
        self.frame_logger = frame_logger
        self.silence_timeout_s = silence_timeout_s
        n = desc.n_joints
        self.n = n
        self.state = JointState.empty(n)
        self.imu = ImuSample()
        self.counters = DriverCounters(n, tuple(self.buses))
        self.health = dict.fromkeys(self.buses, BusHealth.OK)
        self.emcy_events: list[EmcyEvent] = []
        self.load = BusLoadMeter(bitrate=desc.can.bitrate_bps,
                                 data_bitrate=desc.can.data_bitrate_bps if desc.can.fd else None,
                                 clock=clock)
        # lookup tables
        self._node_to_joint: dict[tuple[str, int], int] = {
            (a.bus, a.node_id): a.joint_index for a in desc.can.actuators}
        self._joint_bus = [""] * n
        self._joint_node = [0] * n
        for a in desc.can.actuators:
            self._joint_bus[a.joint_index] = a.bus
            self._joint_node[a.joint_index] = a.node_id
        self._joint_names = desc.joint_names
        self._imu_bus = desc.can.imu_bus
        self._cmd_ids = [codec.command_id(node) for node in self._joint_node]
        self._msgs = [can.Message(arbitration_id=self._cmd_ids[i], is_extended_id=False,
                                  data=bytes(8), is_fd=desc.can.fd,
                                  bitrate_switch=desc.can.fd) for i in range(n)]
        self._counter = 0
        self._sent_once = False
        self._answered = np.zeros(n, dtype=bool)
        self._last_rx = dict.fromkeys(self.buses, -np.inf)
        # per bus: time of the oldest send not followed by any received frame (inf: none)
        self._waiting_since = dict.fromkeys(self.buses, np.inf)
        self._imu_fresh: set[codec.FrameKind] = set()
        """IMU frame kinds (quaternion, rate, acceleration) received since the last receive."""
        self._imu_complete = False
        """The last period's IMU sample came whole: this period's is waited for (a silent
        IMU is not: it would cost the whole timeout every period)."""
        self._control_seq = 0
        self._imu_frames_seen = 0
        self._heartbeat: dict[int, tuple[int, int, float]] = {}  # joint -> (nmt, seq, t)
        # limits of the final clamp: the description's, narrowed to what the frame can carry
        rng = codec.SIGNAL_RANGES[codec.FrameKind.COMMAND]
        self._q_lo = np.maximum(desc.q_min_rad, rng["q_ref"][0])
        self._q_hi = np.minimum(desc.q_max_rad, rng["q_ref"][1])
        self._dq_hi = np.minimum(desc.dq_max_rad_s, rng["dq_ref"][1])
        self._tau_hi = np.minimum(desc.tau_max_Nm, rng["tau_ff"][1])
        self._kp_hi = min(desc.actuator.kp_max_Nm_rad, rng["kp"][1])
        self._kd_hi = min(desc.actuator.kd_max_Nms_rad, rng["kd"][1])
        self._lim_lo = np.vstack([self._q_lo, -self._dq_hi, -self._tau_hi, np.zeros(n),
                                  np.zeros(n)])
        self._lim_hi = np.vstack([self._q_hi, self._dq_hi, self._tau_hi, np.full(n, self._kp_hi),
                                  np.full(n, self._kd_hi)])
        self._clamp_raw = np.zeros((5, n))
        self._clamp_out = np.zeros((5, n))
        self._clamp_mode = np.zeros(n, dtype=np.int64)

    # ------------------------------------------------------------------ commands
    def clamp(self, cmd: JointCommand) -> JointCommand:
        """Return a copy of ``cmd`` within the description's limits (the final clamp).

        Joints with any non-finite field or an unknown mode get a damping command.
        """
        mode, vals = self._clamp(cmd)
        return JointCommand(mode.copy(), *(vals[k].copy() for k in range(5)))

    def _clamp(self, cmd: JointCommand) -> tuple[np.ndarray, np.ndarray]:
        """Clamp into preallocated buffers: (mode, 5 × n rows q_ref, dq_ref, tau_ff, kp, kd)."""
        if cmd.n != self.n:
            raise ValueError(f"command has {cmd.n} joints, the robot {self.n}")
        raw, out, mode = self._clamp_raw, self._clamp_out, self._clamp_mode
        raw[0] = cmd.q_ref
        raw[1] = cmd.dq_ref
        raw[2] = cmd.tau_ff
        raw[3] = cmd.kp
        raw[4] = cmd.kd
        mode[:] = cmd.mode
        bad = ~np.isfinite(raw).all(axis=0)
        bad |= (mode < JointMode.OFF) | (mode > JointMode.PVT)
        if bad.any():
            self.counters.nonfinite_commands += int(bad.sum())
            mode[bad] = JointMode.DAMPING
            raw[:, bad] = 0.0
            raw[4, bad] = STOP_KD_NMS_RAD
        np.clip(raw, self._lim_lo, self._lim_hi, out=out)
        self.counters.clamped += int(np.count_nonzero(raw != out))
        return mode, out

    def send(self, cmd: JointCommand) -> None:
        """Clamp, encode and send one COMMAND frame per actuator (the tick's only send)."""
        mode, vals = self._clamp(cmd)
        self._counter = (self._counter + 1) & 0xF
        self._answered[:] = False
        self._sent_once = True
        now = self.clock()
        for b, t in self._waiting_since.items():
            if t == np.inf:
                self._waiting_since[b] = now
        modes = mode.tolist()
        q, dq, tau, kp, kd = vals.tolist()
        counter = self._counter
        encode = codec.encode_command
        for i in range(self.n):
            msg = self._msgs[i]
            msg.data = bytearray(encode(modes[i], q[i], dq[i], tau[i], kp[i], kd[i], counter))
            msg.timestamp = now
            self._send_msg(self._joint_bus[i], msg)
        self.counters.ticks += 1

    def send_stop(self, cycles: int = 5, kd_Nms_rad: float = STOP_KD_NMS_RAD) -> None:
        """Send ``cycles`` damping commands (the stop burst). Never raises."""
        for _ in range(cycles):
            try:
                self.send(JointCommand.damping(self.n, kd_Nms_rad))
            except Exception:  # the stop path must not throw
                log.exception("stop burst: send failed")

    def _send_msg(self, bus_name: str, msg: can.Message) -> None:
        msg.channel = bus_name
        try:
            self.buses[bus_name].send(msg, timeout=0.001)
        except (can.CanError, OSError) as exc:
            self.counters.tx_errors += 1
            self.counters.bus_errors[bus_name] += 1
            if self.health[bus_name] is BusHealth.OK:
                log.warning("send on %s failed: %s", bus_name, exc)
            self.health[bus_name] = BusHealth.ERROR
            return
        self.counters.tx_frames += 1
        self.load.record(bus_name, len(msg.data), bool(msg.is_fd))
        if self.frame_logger is not None:
            self.frame_logger.on_message_received(_copy_msg(msg))

    # ------------------------------------------------------------------ receive
    def receive(self, timeout_s: float = 0.0) -> tuple[JointState, ImuSample]:
        """Drain every bus; wait up to ``timeout_s`` [s] until all actuators answered.

        Also waits for the IMU's three frames of the period when the last period's came whole
        (a tick on a half-received IMU sample would depend on the machine's timing).

        Returns the latest :class:`JointState` (with per-actuator ages at return time) and
        :class:`ImuSample`. Actuators that did not answer the last command by the deadline are
        counted as lost (their previous state stays, with its age).
        """
        deadline = self.clock() + timeout_s
        self._drain_all()
        while self._sent_once and not (self._answered.all() and self._imu_done()):
            remaining = deadline - self.clock()
            if remaining <= 0.0:
                break
            waiting = {self._joint_bus[i] for i in np.flatnonzero(~self._answered)}
            if not self._imu_done() and self._imu_bus in self.buses:
                waiting.add(self._imu_bus)
            per_bus = min(remaining / max(len(waiting), 1), 0.0005)
            for b in waiting:
                msg = self._recv(b, per_bus)
                if msg is not None:
                    self._handle(b, msg)
                    self._drain_bus(b)
            if self._answered.all() and self._imu_done():
                self._drain_all()  # what came meanwhile on the other buses
        now = self.clock()
        if self._sent_once:
            if self.counters.imu_frames == self._imu_frames_seen:
                self.counters.imu_lost += 1
            self._imu_frames_seen = self.counters.imu_frames
            missed = ~self._answered
            if missed.any():
                self.counters.lost[missed] += 1
            self.state.missed[missed] += 1
            self.state.missed[self._answered] = 0
            self._answered[:] = True  # count each command's loss once
            self._imu_complete = len(self._imu_fresh) == 3
            self._imu_fresh.clear()
        self._update_health(now)
        np.subtract(now, self.state.stamp_s, out=self.state.age_s)
        return self.state, self.imu

    def _recv(self, bus_name: str, timeout: float) -> can.Message | None:
        try:
            return self.buses[bus_name].recv(timeout=timeout)
        except (can.CanError, OSError) as exc:
            self.counters.bus_errors[bus_name] += 1
            self.health[bus_name] = BusHealth.ERROR
            log.warning("receive on %s failed: %s", bus_name, exc)
            return None

    def _drain_all(self) -> None:
        for b in self.buses:
            self._drain_bus(b)

    def _drain_bus(self, bus_name: str) -> None:
        while True:
            msg = self._recv(bus_name, 0.0)
            if msg is None:
                return
            self._handle(bus_name, msg)

    def _handle(self, bus_name: str, msg: can.Message) -> None:
        now = self.clock()
        self.counters.rx_frames += 1
        if msg.is_error_frame:
            self.counters.bus_errors[bus_name] += 1
            self.health[bus_name] = BusHealth.ERROR
            return
        kind, node = codec.classify(msg.arbitration_id)
        if kind in (codec.FrameKind.COMMAND, codec.FrameKind.CONTROL):
            self.counters.rx_own_echo += 1  # udp_multicast delivers our own frames
            return
        self._last_rx[bus_name] = now
        self._waiting_since[bus_name] = np.inf
        self.load.record(bus_name, len(msg.data), bool(msg.is_fd))
        if self.frame_logger is not None:
            lm = _copy_msg(msg)
            lm.channel = bus_name
            self.frame_logger.on_message_received(lm)
        try:
            if kind is codec.FrameKind.STATE:
                self._on_state(bus_name, node, bytes(msg.data), now)
            elif kind in (codec.FrameKind.IMU_QUAT, codec.FrameKind.IMU_GYRO,
                          codec.FrameKind.IMU_ACCEL):
                self._on_imu(bus_name, kind, bytes(msg.data), now)
            elif kind is codec.FrameKind.HEARTBEAT:
                j = self._joint_of(bus_name, node)
                if j is not None:
                    hb = codec.decode_heartbeat(bytes(msg.data))
                    self._heartbeat[j] = (int(hb.nmt_state), int(hb.seq), now)
            elif kind is codec.FrameKind.EMCY:
                j = self._joint_of(bus_name, node)
                if j is not None:
                    e = codec.decode_emcy(bytes(msg.data))
                    self.counters.emcy[j] += 1
                    self.emcy_events.append(EmcyEvent(self._joint_names[j], int(e.error_code),
                                                      int(e.error_bits), now))
                    del self.emcy_events[:-64]
            else:
                raise MalformedFrameError(f"unknown CAN id 0x{msg.arbitration_id:03x}")
        except MalformedFrameError as exc:
            self.counters.malformed[bus_name] += 1
            if self.counters.malformed[bus_name] <= 10:
                log.warning("malformed frame on %s ignored: %s", bus_name, exc)

    def _joint_of(self, bus_name: str, node: int) -> int | None:
        j = self._node_to_joint.get((bus_name, node))
        if j is None:
            self.counters.unknown_node[bus_name] += 1
        return j

    def _on_state(self, bus_name: str, node: int, data: bytes, now: float) -> None:
        j = self._joint_of(bus_name, node)
        if j is None:
            return
        f = codec.decode_state(data)
        st = self.state
        c = int(f.counter)
        if c == st.counter[j] and self._answered[j]:
            self.counters.duplicated[j] += 1
            return
        if self._sent_once and c != self._counter:
            self.counters.late[j] += 1
        else:
            self._answered[j] = True
        st.q[j] = f.q
        st.dq[j] = f.dq
        st.tau[j] = f.tau
        st.temperature_C[j] = f.temperature_C
        st.status[j] = f.status
        st.error[j] = f.error
        st.counter[j] = c
        st.stamp_s[j] = now
        self.counters.state_frames[j] += 1

    def _on_imu(self, bus_name: str, kind: codec.FrameKind, data: bytes, now: float) -> None:
        if bus_name != self._imu_bus:
            raise MalformedFrameError(f"IMU frame on {bus_name}, expected {self._imu_bus}")
        imu = self.imu
        if kind is codec.FrameKind.IMU_QUAT:
            qf = codec.decode_imu_quat(data)
            quat = np.array([qf.qx, qf.qy, qf.qz, qf.qw])
            norm = float(np.linalg.norm(quat))
            if not 0.98 < norm < 1.02:
                raise MalformedFrameError(f"IMU quaternion norm {norm:.3f} is not 1")
            imu.quat_xyzw = quat / norm
        elif kind is codec.FrameKind.IMU_GYRO:
            g = codec.decode_imu_gyro(data)
            imu.gyro_rad_s = np.array([g.wx, g.wy, g.wz])
            imu.counter = int(g.counter)
        else:
            a = codec.decode_imu_accel(data)
            imu.accel_m_s2 = np.array([a.ax, a.ay, a.az])
        imu.stamp_s = now
        self.counters.imu_frames += 1
        self._imu_fresh.add(kind)

    def _imu_done(self) -> bool:
        """Whether the period's IMU sample is in (or none is expected: the last was not)."""
        return not self._imu_complete or len(self._imu_fresh) == 3

    def _update_health(self, now: float) -> None:
        for b, since in self._waiting_since.items():
            silent = now - since > self.silence_timeout_s
            h = self.health[b]
            if silent and h is not BusHealth.SILENT:
                self.health[b] = BusHealth.SILENT
                self.counters.bus_silent_events[b] += 1
                log.warning("bus %s silent for > %.0f ms (bus-off? cable? actuators off?)",
                            b, 1e3 * self.silence_timeout_s)
            elif not silent and h is not BusHealth.OK and since == np.inf:
                if h is BusHealth.SILENT:
                    self.counters.bus_recoveries[b] += 1
                    log.info("bus %s recovered", b)
                self.health[b] = BusHealth.OK

    # ------------------------------------------------------------------ enable / disable
    def _control_all(self, code: int, want: set[int], timeout_s: float, what: str) -> None:
        self._control_seq = (self._control_seq + 1) & 0xFF
        seq = self._control_seq
        for i in range(self.n):
            msg = can.Message(arbitration_id=codec.control_id(self._joint_node[i]),
                              is_extended_id=False, data=codec.encode_control(code, seq),
                              is_fd=self.desc.can.fd, timestamp=self.clock())
            self._send_msg(self._joint_bus[i], msg)
        deadline = self.clock() + timeout_s
        while True:
            self._drain_all()
            pending = [j for j in range(self.n)
                       if self._heartbeat.get(j, (-1, -1, 0.0))[1] != seq
                       or self._heartbeat[j][0] not in want]
            if not pending:
                return
            if self.clock() > deadline:
                names = [self._joint_names[j] for j in pending]
                states = {self._joint_names[j]: self._heartbeat.get(j, (None,))[0]
                          for j in pending}
                raise HalTimeoutError(
                    f"{what}: no acknowledgement within {timeout_s:.2f} s from {names} "
                    f"(last NMT states {states}); is the sim bank running / are the "
                    f"actuators powered and the buses {sorted(set(self._joint_bus))} up?")
            for b in self.buses:
                reply = self._recv(b, 0.001)
                if reply is not None:
                    self._handle(b, reply)

    def enable(self, timeout_s: float = 1.0) -> None:
        """Enable every actuator; wait for each heartbeat to acknowledge (ENABLED).

        Raises:
            HalTimeoutError: naming the actuators that did not acknowledge.
        """
        self._control_all(codec.ControlCode.ENABLE, {codec.NmtState.ENABLED}, timeout_s,
                          "enable")

    def disable(self, timeout_s: float = 1.0) -> None:
        """Disable every actuator; wait for each heartbeat to acknowledge (DISABLED)."""
        self._control_all(codec.ControlCode.DISABLE, {codec.NmtState.DISABLED}, timeout_s,
                          "disable")

    def reset_faults(self, timeout_s: float = 1.0) -> None:
        """Clear latched actuator faults (they come back DISABLED: enable again)."""
        self._control_all(codec.ControlCode.RESET_FAULT, {codec.NmtState.DISABLED}, timeout_s,
                          "reset")

    # ------------------------------------------------------------------ reporting
    def faulted_joints(self) -> list[str]:
        """Joints whose last state reports a latched fault or an expired actuator watchdog."""
        bits = int(StatusBits.FAULT) | int(StatusBits.WATCHDOG)
        return [self._joint_names[j] for j in np.flatnonzero(self.state.status & bits)]

    def bus_load(self) -> dict[str, float]:
        """Measured load per bus (fraction of the bit rate) over the meter's window."""
        return self.load.loads()

    def close(self) -> None:
        """Flush the frame logger (idempotent). The buses belong to the entry point."""
        if self.frame_logger is not None:
            with contextlib.suppress(Exception):
                self.frame_logger.stop()
            self.frame_logger = None

    def __enter__(self) -> ActuatorDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _copy_msg(msg: can.Message) -> can.Message:
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, data=bytes(msg.data),
                       is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, channel=msg.channel,
                       is_rx=msg.is_rx)
