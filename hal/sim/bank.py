"""The simulated actuator bank: MuJoCo physics behind the robot's CAN protocol.

It answers the same frames as the real actuators and IMU, on the injected python-can buses, so
the driver and everything above it cannot tell it from hardware. Per control period it

1. drains its buses: COMMAND and CONTROL frames go to the :class:`~hal.sim.actuators.ActuatorBank`
   (malformed frames are counted and dropped, like a real drive would),
2. runs ``n_sub`` physics steps; at each one the actuator models turn the held commands into
   joint torques (the impedance law at the actuator rate) and MuJoCo integrates,
3. sends one STATE frame per actuator (echoing the last command counter), the three IMU frames,
   heartbeats (on every CONTROL frame, and at 10 Hz) and any EMCY frame.

Modes: ``lockstep`` advances one period once every enabled actuator has a command newer than the
last period (or after ``lockstep_timeout_s``; nothing advances before the first command), which
makes closed loops deterministic; ``realtime`` advances on an absolute wall-clock schedule (from
the first command on: until then the robot hangs in its initial pose) and counts late periods.

An external push (ramp, hold, release) acts on the base; scene objects and fault injection come
from :class:`BankConfig`. Ground truth (pinocchio q, v, contact forces) is available to
in-process tests and is summarised in :meth:`SimBank.summary`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import can
import mujoco
import numpy as np
import numpy.typing as npt

from hal import codec
from hal.description import RobotDescription
from hal.errors import MalformedFrameError, ProtocolError
from hal.sim import conventions as conv
from hal.sim.actuators import ActuatorBank, ActuatorBankOptions
from hal.sim.faults import FaultConfig, FrameFaultInjector, ScheduledFaults, total_counts
from hal.sim.imu import ImuModel, ImuNoiseConfig
from hal.sim.model import (
    SceneConfig,
    build_mujoco_model,
    contact_forces,
    friction_cone_violation,
    other_robot_contacts,
)
from hal.timing import sleep_until
from hal.types import StatusBits

log = logging.getLogger(__name__)

#: Wall time between two "waiting for COMMAND frames" messages [s].
WAIT_LOG_PERIOD_S = 1.0

FloatArray = npt.NDArray[np.float64]
Mode = Literal["lockstep", "realtime"]


@dataclass(frozen=True)
class PushProfile:
    """An external force on the base: ramp up, hold, ramp down (the paper's push trial).

    Attributes:
        force_N: Peak force, world frame [N].
        start_s: Sim time the ramp starts [s].
        ramp_s: Duration of the ramp up (and down) [s].
        hold_s: Duration at the peak [s].
        point_base_m: Application point in the base frame [m] (default: base origin).
    """

    force_N: tuple[float, float, float] = (30.0, 0.0, 0.0)
    start_s: float = 1.0
    ramp_s: float = 1.0
    hold_s: float = 5.0
    point_base_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for k in ("start_s", "ramp_s", "hold_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"push.{k}: must be a finite time >= 0 s, got {v!r}")
        if not all(math.isfinite(x) for x in (*self.force_N, *self.point_base_m)):
            raise ValueError("push.force_N / point_base_m: must be finite [N], [m]")

    def scale(self, t_s: float) -> float:
        """Fraction of the peak force at sim time ``t_s`` [s] (0..1)."""
        t = t_s - self.start_s
        r = max(self.ramp_s, 1e-9)
        if t <= 0.0:
            return 0.0
        if t < self.ramp_s:
            return t / r
        t -= self.ramp_s
        if t <= self.hold_s:
            return 1.0
        t -= self.hold_s
        return max(0.0, 1.0 - t / r)

    @property
    def end_s(self) -> float:
        """Sim time when the force is back to zero [s]."""
        return self.start_s + 2 * self.ramp_s + self.hold_s


@dataclass(frozen=True)
class BankConfig:
    """Configuration of the simulated bank.

    Attributes:
        mode: ``lockstep`` or ``realtime``.
        control_rate_hz: Period of the bank's frame exchange [Hz] (the controller's rate).
        physics_dt_s: MuJoCo / actuator-rate step [s]; the period must be a whole number of
            steps.
        lockstep_timeout_s: In lockstep, advance anyway after this long without a full set of
            commands [s] (then the actuator watchdogs see the silence). A liveness guard only:
            a controller tick that takes longer (first-call costs, a loaded machine) makes the
            physics advance on stale commands and the run is no longer reproducible, so it is
            long (2 s) and counted (``lockstep_timeouts``).
        initial_base_height_m: Base height at start [m]; ``None`` = standing height + 5 mm.
        initial_q_joints_rad: Joint positions at start; ``None`` = the standing pose.
        push: Optional push on the base.
        scene: Optional box / obstacle.
        imu_noise: IMU error model.
        actuator_options: Drive options (watchdog damping...).
        heartbeat_period_s: Period of unsolicited heartbeats [s].
        settle_s: The summary's base-height range counts from this sim time on [s].
        check_contacts: After every period, check every robot contact against its friction
            cone and count contacts of links other than the feet and prongs.
        faults: Fault injection (frame drops/delays/corruption, bus-off, device faults).
        seed: Seed of every random generator of the bank.
    """

    mode: Mode = "lockstep"
    control_rate_hz: float = 400.0
    physics_dt_s: float = 0.0005
    lockstep_timeout_s: float = 2.0
    initial_base_height_m: float | None = None
    initial_q_joints_rad: tuple[float, ...] | None = None
    push: PushProfile | None = None
    scene: SceneConfig | None = None
    imu_noise: ImuNoiseConfig = field(default_factory=ImuNoiseConfig)
    actuator_options: ActuatorBankOptions = field(default_factory=ActuatorBankOptions)
    heartbeat_period_s: float = 0.1
    settle_s: float = 1.0
    check_contacts: bool = True
    faults: FaultConfig | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode: 'lockstep' or 'realtime', got {self.mode!r}")
        if not (math.isfinite(self.control_rate_hz) and 1.0 <= self.control_rate_hz <= 10_000):
            raise ValueError(f"control_rate_hz: must be in [1, 10000] Hz, got "
                             f"{self.control_rate_hz!r}")
        n = self.substeps
        if abs(n * self.physics_dt_s * self.control_rate_hz - 1.0) > 1e-9:
            raise ValueError(f"the control period 1/{self.control_rate_hz} s is not a whole "
                             f"number of physics steps of {self.physics_dt_s} s")

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return max(1, round(1.0 / (self.control_rate_hz * self.physics_dt_s)))


@dataclass
class BankCounters:
    """What the bank saw and did (cumulative)."""

    periods: int = 0
    rx_frames: int = 0
    rx_commands: int = 0
    rx_controls: int = 0
    rx_malformed: int = 0
    rx_unknown: int = 0
    tx_frames: int = 0
    tx_errors: int = 0
    lockstep_timeouts: int = 0
    late_periods: int = 0
    """Realtime: periods that started more than one period after their deadline."""
    skipped_periods: int = 0
    """Realtime: periods skipped to resynchronise after a stall (sim time then lags)."""
    max_lateness_s: float = 0.0
    cone_violations: int = 0
    other_contacts: int = 0
    saturated_periods: int = 0

    def as_dict(self) -> dict[str, float]:
        """JSON-able copy."""
        return dict(self.__dict__)


class SimBank:
    """The simulated robot on the CAN buses.

    Args:
        desc: Robot description (the same file the controller uses).
        buses: ``{bus name: python-can bus}``, opened by the entry point.
        config: Bank behaviour.
        clock: Wall clock for realtime mode and lockstep timeouts [s].
        bus_label: How the buses are named in log messages (interface and channels, e.g.
            ``"virtual channels can0, can1"``); default: the bus names.
        wait_hint: Appended to the "waiting for COMMAND frames" message (e.g. who can reach
            these buses), or ``None``.

    Until the first COMMAND frame arrives the bank logs at INFO, once per
    :data:`WAIT_LOG_PERIOD_S` of wall time, that it is waiting and on which buses.
    """

    def __init__(self, desc: RobotDescription, buses: Mapping[str, can.BusABC],
                 config: BankConfig | None = None, *,
                 clock: Callable[[], float] = time.monotonic,
                 bus_label: str | None = None, wait_hint: str | None = None) -> None:
        self.desc = desc
        self.bus_label = bus_label or "buses " + ", ".join(buses)
        self.wait_hint = wait_hint
        self.config = cfg = config or BankConfig()
        missing = [b.name for b in desc.can.buses if b.name not in buses]
        if missing:
            raise ValueError(f"no bus object for {missing}")
        self.buses = dict(buses)
        self.clock = clock
        self.model, self.index = build_mujoco_model(desc, timestep_s=cfg.physics_dt_s,
                                                    scene=cfg.scene)
        self.data = mujoco.MjData(self.model)
        rng = np.random.default_rng(cfg.seed)
        self.actuators = ActuatorBank(desc, cfg.physics_dt_s, cfg.actuator_options, rng=rng)
        self.imu = ImuModel(cfg.imu_noise, np.random.default_rng(cfg.seed + 1))
        self.counters = BankCounters()
        self.injectors: dict[str, FrameFaultInjector] = {}
        self.scheduled: ScheduledFaults | None = None
        if cfg.faults is not None:
            rngs = np.random.default_rng(cfg.seed + 2).spawn(len(self.buses))
            if cfg.faults.frame_faults:
                self.injectors = {b: FrameFaultInjector(cfg.faults, b, r)
                                  for b, r in zip(self.buses, rngs, strict=True)}
            self.scheduled = ScheduledFaults(cfg.faults, desc.joint_names)
        self.fault_log: list[str] = []
        self.other_contact_names: set[str] = set()
        self.n = desc.n_joints
        self._by_node = {(a.bus, a.node_id): a.joint_index for a in desc.can.actuators}
        self._bus_of = [""] * self.n
        self._node_of = [0] * self.n
        for a in desc.can.actuators:
            self._bus_of[a.joint_index] = a.bus
            self._node_of[a.joint_index] = a.node_id
        self._imu_bus = desc.can.imu_bus
        self._fresh = np.zeros(self.n, dtype=bool)
        self._any_command = False
        self._next_wait_log = -math.inf
        self._next_heartbeat = 0.0
        self._imu_counter = 0
        self._imu_cache: tuple[float, Any] | None = None
        self._emcy_counter = 0
        self.t_s = 0.0
        self._tau = np.zeros(self.n)
        self._push_vec = np.zeros(3)
        self.min_base_height_m = math.inf
        self.max_base_height_m = -math.inf
        self.max_abs_tau_ratio = 0.0
        self.max_abs_tau_Nm = np.zeros(self.n)
        self.stop_event = threading.Event()
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Put the robot at its initial pose (feet just above the ground), at rest, time 0."""
        cfg = self.config
        mujoco.mj_resetData(self.model, self.data)
        q = self.desc.q_stand_pinocchio.copy()
        if cfg.initial_q_joints_rad is not None:
            if len(cfg.initial_q_joints_rad) != self.n:
                raise ValueError(f"initial_q_joints_rad: expected {self.n} values")
            q[7:] = cfg.initial_q_joints_rad
        self.set_state(q, np.zeros(6 + self.n))
        if cfg.initial_base_height_m is not None:
            q[2] = cfg.initial_base_height_m
        else:  # the lowest foot sphere 2 mm above the floor
            q[2] += 0.002 - self._lowest_foot_m()
        self.set_state(q, np.zeros(6 + self.n))
        self.t_s = 0.0
        self.data.time = 0.0
        self._next_heartbeat = 0.0

    def set_state(self, q_pin: npt.ArrayLike, v_pin: npt.ArrayLike) -> None:
        """Set the robot's configuration and velocity (pinocchio conventions)."""
        q = np.asarray(q_pin, dtype=float)
        self.data.qpos[self.index.qpos_slice] = conv.q_pin_to_mj(q)
        self.data.qvel[self.index.qvel_slice] = conv.v_pin_to_mj(q, v_pin)
        mujoco.mj_forward(self.model, self.data)
        # the encoders read the new pose at once (the STATE frames sent before the first
        # physics step report it, not zeros)
        self.actuators.sense(self._joint_q(), self._joint_dq())

    def _lowest_foot_m(self) -> float:
        """Height of the lowest point of the foot spheres above the floor [m]."""
        m, d = self.model, self.data
        return min(float(d.geom_xpos[g][2] - m.geom_size[g][0])
                   for g in self.index.foot_geom_ids.values())

    def q_pin(self) -> FloatArray:
        """Ground-truth configuration, pinocchio convention."""
        return conv.q_mj_to_pin(self.data.qpos[self.index.qpos_slice])

    def v_pin(self) -> FloatArray:
        """Ground-truth velocity, pinocchio convention (base linear/angular in base frame)."""
        q = self.q_pin()
        return conv.v_mj_to_pin(q, self.data.qvel[self.index.qvel_slice])

    def contact_forces(self) -> dict[str, FloatArray]:
        """Ground reaction on each foot and prong, world frame [N]."""
        return contact_forces(self.model, self.data, self.index)

    def _joint_q(self) -> FloatArray:
        return self.data.qpos[self.index.joint_qpos_adr]

    def _joint_dq(self) -> FloatArray:
        return self.data.qvel[self.index.joint_dof_adr]

    # ------------------------------------------------------------------ frames in
    def poll(self) -> None:
        """Drain every bus and apply what arrived (never blocks)."""
        for name, bus in self.buses.items():
            while True:
                try:
                    msg = bus.recv(timeout=0.0)
                except (can.CanError, OSError) as exc:
                    log.warning("sim bank: receive on %s failed: %s", name, exc)
                    break
                if msg is None:
                    break
                inj = self.injectors.get(name)
                msgs = [msg] if inj is None else inj.filter_incoming(msg, self.t_s)
                for m in msgs:
                    self._on_frame(name, m)

    def _on_frame(self, bus_name: str, msg: can.Message) -> None:
        self.counters.rx_frames += 1
        if msg.is_error_frame:
            return
        kind, node = codec.classify(msg.arbitration_id, msg.is_extended_id)
        if kind not in (codec.FrameKind.COMMAND, codec.FrameKind.CONTROL):
            return  # our own frames echoed by udp_multicast, or another node's traffic
        j = self._by_node.get((bus_name, node))
        if j is None:
            self.counters.rx_unknown += 1
            return
        try:
            if kind is codec.FrameKind.COMMAND:
                f = codec.decode_command(bytes(msg.data))
                self.counters.rx_commands += 1
                if self.actuators.apply_command(j, f, self.t_s):
                    self._fresh[j] = True
                    self._any_command = True
            else:
                c = codec.decode_control(bytes(msg.data))
                self.counters.rx_controls += 1
                self.actuators.control(int(c.code), int(c.seq), self.t_s, index=j)
                self._send_heartbeat(j)
        except (MalformedFrameError, ProtocolError) as exc:
            self.counters.rx_malformed += 1
            if isinstance(exc, MalformedFrameError) and kind is codec.FrameKind.CONTROL:
                self.actuators.control(-1, 0, self.t_s, index=j)  # counted as invalid
            if self.counters.rx_malformed <= 10:
                log.warning("sim bank: malformed frame on %s dropped: %s", bus_name, exc)

    # ------------------------------------------------------------------ frames out
    def _send(self, bus_name: str, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=data,
                          timestamp=self.t_s, is_fd=self.desc.can.fd,
                          bitrate_switch=self.desc.can.fd)
        inj = self.injectors.get(bus_name)
        msgs = [msg] if inj is None else inj.filter_outgoing(msg, self.t_s)
        self._transmit(bus_name, msgs)

    def _transmit(self, bus_name: str, msgs: list[can.Message]) -> None:
        for m in msgs:
            try:
                self.buses[bus_name].send(m, timeout=0.001)
                self.counters.tx_frames += 1
            except (can.CanError, OSError) as exc:
                self.counters.tx_errors += 1
                if self.counters.tx_errors <= 10:
                    log.warning("sim bank: send on %s failed: %s", bus_name, exc)

    def _send_heartbeat(self, j: int) -> None:
        self._send(self._bus_of[j], codec.heartbeat_id(self._node_of[j]),
                   codec.encode_heartbeat(int(self.actuators.nmt_state(j)),
                                          int(self.actuators.control_seq[j]) & 0xFF))

    def send_states(self) -> None:
        """Send STATE frames, the IMU frames, due heartbeats and pending EMCY frames."""
        act = self.actuators
        self._send_imu()  # first: a driver that waits for the states then has the IMU too
        q, dq, tau, temp = act.q, act.dq, act.tau_measured, act.temperature_C
        status, error, counter = act.status, act.error, act.counter
        for j in range(self.n):
            data = codec.encode_state(
                _clip(float(q[j]), _Q), _clip(float(dq[j]), _DQ), _clip(float(tau[j]), _TAU),
                _clip(float(temp[j]), _TEMP), int(status[j]) & 0xF, int(counter[j]) & 0xF,
                int(error[j]) & 0xFF)
            self._send(self._bus_of[j], codec.state_id(self._node_of[j]), data)
        for ev in act.pending_emcy():
            j = ev.node_index
            self._send(self._bus_of[j], codec.emcy_id(self._node_of[j]),
                       codec.encode_emcy(int(ev.error_code), int(ev.error_bits) & 0xFF,
                                         self._next_emcy_counter()))
        if self.t_s >= self._next_heartbeat:
            self._next_heartbeat = self.t_s + self.config.heartbeat_period_s
            for j in range(self.n):
                self._send_heartbeat(j)

    def _next_emcy_counter(self) -> int:
        self._emcy_counter = (self._emcy_counter + 1) & 0xFF
        return self._emcy_counter

    def _send_imu(self) -> None:
        d, ix = self.data, self.index
        quat = d.sensordata[ix.imu_quat_adr:ix.imu_quat_adr + 4]
        gyro = d.sensordata[ix.imu_gyro_adr:ix.imu_gyro_adr + 3]
        acc = d.sensordata[ix.imu_accel_adr:ix.imu_accel_adr + 3]
        # one IMU sample per physics instant: re-sending the state (idle reporting, realtime
        # answers) repeats it instead of drawing new noise, so lockstep runs stay deterministic
        if self._imu_cache is not None and self._imu_cache[0] == self.t_s:
            reading = self._imu_cache[1]
        else:
            reading = self.imu.sample(quat, gyro, acc, self.t_s)
            self._imu_cache = (self.t_s, reading)
        if reading is None:
            return
        self._imu_counter = reading.counter & 0xFF
        qx, qy, qz, qw = (float(x) for x in reading.quat_xyzw)
        self._send(self._imu_bus, codec.IMU_QUAT_ID, codec.encode_imu_quat(qx, qy, qz, qw))
        g = np.clip(reading.gyro_rad_s, _GYRO[0], _GYRO[1])
        a = np.clip(reading.accel_m_s2, _ACC[0], _ACC[1])
        self._send(self._imu_bus, codec.IMU_GYRO_ID, codec.encode_imu_gyro(
            float(g[0]), float(g[1]), float(g[2]), self._imu_counter, reading.status))
        self._send(self._imu_bus, codec.IMU_ACCEL_ID, codec.encode_imu_accel(
            float(a[0]), float(a[1]), float(a[2]), self._imu_counter, reading.status))

    # ------------------------------------------------------------------ physics
    def advance(self) -> None:
        """Run one control period of physics (``substeps`` MuJoCo steps with the actuators)."""
        m, d, ix, act = self.model, self.data, self.index, self.actuators
        push = self.config.push
        dt = self.config.physics_dt_s
        for name, inj in self.injectors.items():
            rel = inj.release_due(self.t_s)
            self._transmit(name, rel.outgoing)
            for msg in rel.incoming:
                self._on_frame(name, msg)
        if self.scheduled is not None:
            changes = self.scheduled.apply(self.t_s, act, self.imu)
            for c in changes:
                log.info("sim bank fault: %s", c)
            self.fault_log.extend(changes)
        for _ in range(self.config.substeps):
            tau = act.step(self._joint_q(), self._joint_dq(), self.t_s)
            d.ctrl[ix.actuator_ids] = tau
            d.xfrc_applied[ix.base_body_id, :] = 0.0
            if push is not None:
                s = push.scale(self.t_s)
                if s > 0.0:
                    self._apply_push(s, push)
            mujoco.mj_step(m, d)
            self.t_s += dt
        self.counters.periods += 1
        if self.t_s >= self.config.settle_s:
            z = float(d.qpos[ix.qpos_slice.start + 2])
            self.min_base_height_m = min(self.min_base_height_m, z)
            self.max_base_height_m = max(self.max_base_height_m, z)
        if self.config.check_contacts:
            viol = friction_cone_violation(m, d, ix)
            if viol:
                self.counters.cone_violations += len(viol)
                if self.counters.cone_violations <= 5:
                    log.warning("sim bank: friction cone violated at t = %.3f s: %s", self.t_s,
                                viol)
            others = other_robot_contacts(m, d, ix)
            if others:
                self.counters.other_contacts += 1
                self.other_contact_names.update(others)
        if np.any(act.status & int(StatusBits.SATURATED)):
            self.counters.saturated_periods += 1
        applied = np.abs(act.tau_applied)
        np.maximum(self.max_abs_tau_Nm, applied, out=self.max_abs_tau_Nm)
        self.max_abs_tau_ratio = max(self.max_abs_tau_ratio,
                                     float(np.max(applied / self.desc.tau_max_Nm)))

    def _apply_push(self, s: float, push: PushProfile) -> None:
        d, ix = self.data, self.index
        f = s * np.asarray(push.force_N, dtype=float)
        bid = ix.base_body_id
        # torque of the force about the body's centre of mass (xfrc_applied acts at the CoM)
        rot = d.xmat[bid].reshape(3, 3)
        point = d.xpos[bid] + rot @ np.asarray(push.point_base_m, dtype=float)
        r = point - d.xipos[bid]
        d.xfrc_applied[bid, :3] = f
        d.xfrc_applied[bid, 3:] = np.cross(r, f)

    def push_force_N(self) -> FloatArray:
        """Push force currently applied to the base, world frame [N]."""
        p = self.config.push
        return np.zeros(3) if p is None else p.scale(self.t_s) * np.asarray(p.force_N)

    # ------------------------------------------------------------------ loops
    def _commands_complete(self) -> bool:
        enabled = self.actuators.nmt_states == codec.NmtState.ENABLED
        return bool(self._any_command and np.all(self._fresh | ~enabled)
                    and np.any(self._fresh))

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        """Run until ``duration_s`` of sim time has passed or ``stop`` is set."""
        stop = stop or self.stop_event
        self.poll()
        self.send_states()
        if self.config.mode == "lockstep":
            self._run_lockstep(duration_s, stop)
        else:
            self._run_realtime(duration_s, stop)

    def _done(self, duration_s: float | None, stop: threading.Event) -> bool:
        return stop.is_set() or (duration_s is not None and self.t_s >= duration_s - 1e-12)

    def _log_waiting(self, why: str) -> None:
        """Say once per WAIT_LOG_PERIOD_S that no COMMAND frame has arrived yet (and why)."""
        now = self.clock()
        if now >= self._next_wait_log:
            self._next_wait_log = now + WAIT_LOG_PERIOD_S
            log.info("waiting for COMMAND frames on %s (%s)%s", self.bus_label, why,
                     f"; {self.wait_hint}" if self.wait_hint else "")

    def _run_lockstep(self, duration_s: float | None, stop: threading.Event) -> None:
        cfg = self.config
        waited_since = self.clock()
        while not self._done(duration_s, stop):
            self.poll()
            if not self._any_command:
                self._log_waiting("lockstep: the physics advances when every actuator got "
                                  "its command")
            if self._commands_complete():
                self._fresh[:] = False
                self.advance()
                self.send_states()
                waited_since = self.clock()
                continue
            now = self.clock()
            if self._any_command and now - waited_since > cfg.lockstep_timeout_s:
                self.counters.lockstep_timeouts += 1
                self._fresh[:] = False
                self.advance()
                self.send_states()
                waited_since = now
                continue
            if not self._any_command and now - waited_since > 0.05:
                self.send_states()  # nobody commands yet: keep reporting, like idle drives
                waited_since = now
            time.sleep(2e-5)

    def _run_realtime(self, duration_s: float | None, stop: threading.Event) -> None:
        period = 1.0 / self.config.control_rate_hz
        # The robot hangs in its initial pose (as on a crane) until the first command arrives.
        while not self._any_command and not stop.is_set():
            self.poll()
            if not self._any_command:
                self._log_waiting("realtime: the physics starts with the first command")
                self.send_states()
                sleep_until(self.clock() + 0.01, self.clock)
        # Like the drives, answer each complete command set at once (with the state of the
        # last physics step); physics advances on the wall-clock schedule meanwhile.
        t0 = self.clock()
        k = 0
        last_sent = t0
        next_period = t0 + period
        while not self._done(duration_s, stop):
            self.poll()
            now = self.clock()
            if self._commands_complete():
                self._fresh[:] = False
                self.send_states()
                last_sent = now
            elif now - last_sent > 0.02:  # nobody commands: keep reporting
                self.send_states()
                last_sent = now
            if now >= next_period:
                lateness = now - next_period
                if lateness > period:
                    self.counters.late_periods += 1
                self.counters.max_lateness_s = max(self.counters.max_lateness_s, lateness)
                self.advance()
                k += 1
                next_period = t0 + k * period
                behind = int((self.clock() - next_period) // period)
                if behind > 4:  # a stall: resynchronise instead of running periods back to back
                    self.counters.skipped_periods += behind
                    k += behind
                    next_period = t0 + k * period
                continue
            time.sleep(min(max(next_period - now, 0.0), 2e-4))

    # ------------------------------------------------------------------ report
    def summary(self) -> dict[str, Any]:
        """What happened, for ``--summary`` files and tests."""
        q = self.q_pin()
        return {
            "sim_time_s": self.t_s,
            "mode": self.config.mode,
            "base_position_m": q[:3].tolist(),
            "base_height_min_m": self.min_base_height_m,
            "base_height_max_m": self.max_base_height_m,
            "max_abs_tau_ratio": self.max_abs_tau_ratio,
            "max_abs_tau_Nm": self.max_abs_tau_Nm.tolist(),
            "counters": self.counters.as_dict(),
            "actuators": {
                "invalid_commands": self.actuators.invalid_commands.tolist(),
                "watchdog_trips": self.actuators.watchdog_trips.tolist(),
                "nmt_states": self.actuators.nmt_states.tolist(),
            },
            "imu_suppressed": int(self.imu.suppressed),
            "faults": self.fault_log,
            "other_contact_geoms": sorted(self.other_contact_names),
            "injected": (dataclasses.asdict(total_counts(list(self.injectors.values())))
                         if self.injectors else {}),
        }


def _range(kind: codec.FrameKind, sig: str) -> tuple[float, float]:
    return codec.signal_range(kind, sig)


_Q = _range(codec.FrameKind.STATE, "q")
_DQ = _range(codec.FrameKind.STATE, "dq")
_TAU = _range(codec.FrameKind.STATE, "tau")
_TEMP = _range(codec.FrameKind.STATE, "temperature_C")
_GYRO = _range(codec.FrameKind.IMU_GYRO, "wx")
_ACC = _range(codec.FrameKind.IMU_ACCEL, "ax")


def _clip(v: float, rng: tuple[float, float]) -> float:
    """A sensor saturates at its range (a real encoder/ADC does not wrap)."""
    if v != v:  # NaN from a diverged simulation is a bug: let the codec raise
        return v
    return rng[0] if v < rng[0] else rng[1] if v > rng[1] else v
