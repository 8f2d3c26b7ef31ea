"""The robot process, composed once: :class:`RobotRuntime`.

``RobotRuntime(config)`` builds the parts (description, buses, driver, sim host, estimator,
phases, controller, supervisor, SUF worker, telemetry) and owns every thread and child process
it starts::

    rt = RobotRuntime(RuntimeConfig(trial="prongs"))
    try:
        rt.start()          # sim up, buses open, first reading, warm-up, enable, SUF, telemetry
        rt.run(10.0)        # the staged tick (deploy/tick.py) at the control rate
    finally:
        summary = rt.stop() # never raises: damping sent, everything stopped and closed

``deploy/run_robot``, the benchmarks, ``tools/trial_plots.py`` and the integration tests all
start the robot this way, so the start-up sequence exists once (:meth:`RobotRuntime.start`).
Hardware and simulation differ only in the configuration: ``sim=True`` adds a sim host (the
MuJoCo actuator bank in a thread on in-process ``virtual`` CAN, or in its own process over
``udp_multicast``); the rest is the same code over the same CAN protocol.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import can
import numpy as np

from deploy.mailbox import Mailbox
from deploy.report import RunStats, json_ready
from deploy.suf_host import suf_monitor
from deploy.telemetry.publisher import PublisherConfig
from deploy.telemetry.robot_link import RobotLink
from deploy.telemetry.schema import TOPICS, TopicPolicy
from deploy.telemetry.tap import TelemetryTap
from deploy.tick import Controller, PdController, RobotTick, TickRecord, WbcController
from hal.actuator_bus import ActuatorBus
from hal.description import RobotDescription, load_description
from hal.driver import ActuatorDriver
from hal.errors import BusError, DescriptionError, HalError, HalTimeoutError
from hal.sim.__main__ import bank_config_from, load_scenario
from hal.sim.bank import BankConfig, SimBank
from hal.sim.inprocess import bank_thread
from hal.transport import TransportConfig, close_buses, open_buses
from hal.types import ImuSample, JointState
from safety.suf_worker import SufProcessWorker
from safety.supervisor import SafetyConfig, Supervisor
from wbc.controller import WholeBodyController
from wbc.estimator import StateEstimator
from wbc.external_wrench import ExternalWrenchObserver, ObserverConfig
from wbc.joint_pd import JointPdStand
from wbc.loop import FixedRateLoop, LoopStats, StageTimer, setup_realtime
from wbc.model import RobotModel, build_model
from wbc.phases import PhaseConfig, PhaseManager
from wbc.script import ScriptRunner, ScriptStep, named_script

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parent.parent

Interface = Literal["virtual", "udp_multicast", "socketcan"]


class StartError(RuntimeError):
    """The robot process could not start.

    ``kind`` says why: ``config``, ``hardware`` or ``sim`` (the exit codes of ``run_robot``).
    """

    def __init__(self, kind: Literal["config", "hardware", "sim"], message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class TelemetryConfig:
    """Zenoh telemetry and operator commands of the robot process.

    Attributes:
        listen: Zenoh listen endpoint (None: a free tcp/127.0.0.1 port).
        zenoh_config: Zenoh JSON5 of the robot process (None: deploy/zenoh/sim.json5).
        rrd: Record the telemetry to this .rrd with a viewer child process (None: no viewer).
        rate_hz: Publish the per-tick topics (state, timing) at most this often [Hz]
            (None: every tick).
        priority: SCHED_FIFO priority of the packing thread (0: normal scheduling).
    """

    listen: str | None = None
    zenoh_config: Path | None = None
    rrd: Path | None = None
    rate_hz: float | None = None
    priority: int = 0


@dataclass(frozen=True)
class RuntimeConfig:
    """Everything that decides what the robot process builds (SI units).

    Attributes:
        robot: Description name or TOML path (``deploy/robots/``).
        sim: Run against the simulated actuator bank.
        interface: CAN interface: ``virtual`` (in-process, sim only), ``udp_multicast`` (sim in
            its own process; inside a private network namespace) or ``socketcan``.
        channel_prefix: socketcan: e.g. ``v`` for vcan0..; virtual: made unique if empty.
        sim_mode: ``lockstep`` (the bank advances when every command arrived: deterministic)
            or ``realtime`` (wall-clock paced, like hardware).
        sim_host: ``thread`` (the bank in this process; virtual CAN) or ``process``
            (``python -m hal.sim``); None: thread for virtual, process otherwise.
        scenario: Sim scenario TOML (push, objects, IMU noise, faults).
        bank: Sim bank configuration used instead of one built from ``scenario`` (thread host).
        start_pose: Sim start: ``default`` (the bank's), ``stand`` (standing height) or
            ``prongs`` (resting on the prongs).
        controller: ``wbc`` (phases + five-level HQP) or ``pd`` (joint PD stand).
        trial: Named script (``full``, ``stand``, ``prongs``: :func:`wbc.script.named_script`).
        script: A script used instead of ``trial`` (None: ``trial``'s).
        backend: HQP backend (``daqp`` or ``proxsuite``).
        rate_hz: Control rate [Hz].
        suf_rate_hz: SUF worker rate [Hz] (0: no SUF in the loop).
        phase: Phase timing and geometry.
        safety: Supervisor thresholds.
        record_can: candump log of every CAN frame.
        telemetry: Zenoh telemetry (None: off).
        realtime_setup: SCHED_FIFO, mlockall, 0 µs CPU latency, short GIL switch interval.
        gil_switch_us: With ``realtime_setup``: the interpreter's switch interval [µs]
            (0: keep Python's).
        loop_cpu: Pin the loop thread to this CPU and everything else to the others.
        silence_timeout_s: Driver: an actuator silent this long is stale [s] (None: default).
        warmup_ticks: Controller calls before enabling (first-call costs paid early).
        pace: Loop pacing override: ``bus`` runs ticks back to back (a replay), ``realtime``
            on the deadline schedule (None: from ``sim`` and ``sim_mode``).
        observer: External-wrench observer tuning (None: no observer, no feed-forward, no
            push check).
        feedforward: The controller resists the estimated external wrench.
    """

    robot: str = "anymal_b"
    sim: bool = True
    interface: Interface = "virtual"
    channel_prefix: str = ""
    sim_mode: Literal["lockstep", "realtime"] = "lockstep"
    sim_host: Literal["thread", "process"] | None = None
    scenario: Path | None = None
    bank: BankConfig | None = None
    start_pose: Literal["default", "stand", "prongs"] = "default"
    controller: Literal["wbc", "pd"] = "wbc"
    trial: str = "full"
    script: tuple[ScriptStep, ...] | None = None
    backend: str = "daqp"
    rate_hz: float = 400.0
    suf_rate_hz: float = 20.0
    phase: PhaseConfig = field(default_factory=PhaseConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    record_can: Path | None = None
    telemetry: TelemetryConfig | None = None
    realtime_setup: bool = False
    gil_switch_us: float = 200.0
    loop_cpu: int | None = None
    silence_timeout_s: float | None = None
    warmup_ticks: int = 20
    pace: Literal["bus", "realtime"] | None = None
    observer: ObserverConfig | None = field(default_factory=ObserverConfig)
    feedforward: bool = True

    @property
    def pacing(self) -> Literal["bus", "realtime"]:
        """The loop's pacing.

        ``pace`` if set; else ``bus`` when the lockstep sim paces the loop, else ``realtime``.
        """
        if self.pace is not None:
            return self.pace
        return "bus" if self.sim and self.sim_mode == "lockstep" else "realtime"

    @property
    def host(self) -> Literal["thread", "process"] | None:
        """Where the sim bank runs (None: no sim)."""
        if not self.sim:
            return None
        if self.sim_host is not None:
            return self.sim_host
        return "thread" if self.interface == "virtual" else "process"


def start_pose(rm: RobotModel, which: str) -> tuple[float, tuple[float, ...]] | None:
    """Sim start pose (base height [m], joint angles [rad]) for ``which`` (None: default).

    The base starts 2 mm above the contact height so nothing starts interpenetrating.
    """
    if which == "default":
        return None
    if which == "stand":
        q = rm.stand_at_height(rm.standing_height_m())
    elif which == "prongs":
        q = rm.q_on_prongs()
    else:
        raise ValueError(f"start pose {which!r}: one of default, stand, prongs")
    return float(q[2]) + 0.002, tuple(float(x) for x in q[7:])


class SimProcess:
    """The sim bank as a child process (``python -m hal.sim``), stopped on :meth:`stop`."""

    def __init__(self, cfg: RuntimeConfig, pose: tuple[float, tuple[float, ...]] | None,
                 workdir: Path) -> None:
        self.ready = workdir / f"sim-ready-{uuid.uuid4().hex[:6]}"
        self.summary_path = workdir / "sim-summary.json"
        cmd = [sys.executable, "-m", "hal.sim", "--robot", str(cfg.robot),
               "--interface", cfg.interface, "--channel-prefix", cfg.channel_prefix,
               "--mode", cfg.sim_mode, "--rate", str(cfg.rate_hz),
               "--ready-file", str(self.ready), "--summary", str(self.summary_path),
               "--exit-with-parent"]
        if cfg.scenario is not None:
            cmd += ["--scenario", str(cfg.scenario)]
        if pose is not None:
            cmd += ["--initial-pose", json.dumps({"base_height_m": pose[0],
                                                  "q_joints_rad": list(pose[1])})]
        self.proc = subprocess.Popen(cmd, cwd=REPO)

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Wait for the bank's ready file [s]; raise if it exits or times out."""
        deadline = time.monotonic() + timeout_s
        while not self.ready.exists():
            if self.proc.poll() is not None:
                raise HalError(f"the sim bank exited with code {self.proc.returncode} before "
                               "it was ready (see its log above)")
            if time.monotonic() > deadline:
                raise HalTimeoutError(f"the sim bank was not ready within {timeout_s:.0f} s")
            time.sleep(0.02)

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any]:
        """SIGTERM the bank, wait [s], and return its summary."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        try:
            return dict(json.loads(self.summary_path.read_text()))
        except (OSError, ValueError):
            return {}


def free_tcp_endpoint() -> str:
    """A free ``tcp/127.0.0.1:PORT`` endpoint."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{int(s.getsockname()[1])}"


class RobotRuntime:
    """The robot process: builds its parts once, starts them in order, runs, stops.

    Args:
        config: What to build.
        desc: The robot description (default: loaded from ``config.robot``).
        bus: Actuators to use instead of CAN (e.g. :class:`hal.actuator_bus.ReplayActuatorBus`
            to replay a recording through the tick): no buses are opened and no sim host
            starts.

    Raises:
        StartError: ``config`` cannot be built (kind ``config``).
    """

    def __init__(self, config: RuntimeConfig, desc: RobotDescription | None = None, *,
                 bus: ActuatorBus | None = None) -> None:
        self.config = cfg = config
        self._injected_bus = bus
        try:
            self.desc = desc if desc is not None else load_description(cfg.robot)
        except DescriptionError as exc:
            raise StartError("config", str(exc)) from exc
        if cfg.interface == "virtual" and not cfg.sim:
            raise StartError("config", "interface virtual needs sim (nothing answers on an "
                             "in-process bus)")
        try:
            self.rm = build_model(self.desc)
            which = cfg.start_pose
            if which == "default" and cfg.controller == "pd":
                which = "stand"  # joint PD holds a pose; it does not stand up from the floor
            self.pose = start_pose(self.rm, which)
            self.mailbox = Mailbox()
            self.supervisor = Supervisor(self.desc.joint_names, self.desc.tau_max_Nm,
                                         self.desc.actuator.max_temperature_C, cfg.safety)
            self.estimator = StateEstimator(self.rm, cfg.rate_hz)
            self.observer = (ExternalWrenchObserver(self.rm, cfg.observer)
                             if cfg.observer is not None else None)
            self.phases: PhaseManager | None = None
            self.script: ScriptRunner | None = None
            self.wbc: WholeBodyController | None = None
            controller: Controller
            if cfg.controller == "wbc":
                self.phases = PhaseManager(self.rm, cfg.phase)
                steps = cfg.script if cfg.script is not None else named_script(cfg.trial,
                                                                               cfg.phase)
                self.script = ScriptRunner(steps)
                self.wbc = WholeBodyController(self.rm, cfg.rate_hz, backend=cfg.backend)
                controller = WbcController(self.wbc)
            else:
                q_ref = self.rm.stand_at_height(self.rm.standing_height_m())
                controller = PdController(JointPdStand(self.rm, q_ref,
                                                       list(self.rm.foot_contact_frame_ids)))
            self.controller = controller
            self.loop_stats = LoopStats()
            self.timer = StageTimer()
            self.loop = FixedRateLoop(self._step, cfg.rate_hz, pacing=cfg.pacing,
                                      stats=self.loop_stats)
        except StartError:
            raise
        except Exception as exc:  # a controller that cannot be built is a config problem
            raise StartError("config", f"{type(exc).__name__}: {exc}") from exc
        self.stats = RunStats(self.desc.tau_max_Nm)
        self.tick: RobotTick | None = None
        self.driver: ActuatorDriver | None = None
        self.sim_bank: SimBank | None = None
        """The bank when it runs in this process (ground truth for tests and plots)."""
        self.suf_worker: SufProcessWorker | None = None
        self.link: RobotLink | None = None
        self.tap: TelemetryTap | None = None
        self.listen: str | None = None
        self.exit_reason = "not started"
        self.wall_s = 0.0
        self.cpu_s = 0.0
        self._buses: dict[str, can.BusABC] = {}
        self._sim_proc: SimProcess | None = None
        self._stack = contextlib.ExitStack()
        self._stop = threading.Event()
        self._on_record: Callable[[TickRecord], None] | None = None
        self._report: dict[str, Any] = {}
        self._stopped = False
        self._workdir: Path | None = None
        """Scratch folder of the sim process (ready file, summary); removed by stop()."""

    # ------------------------------------------------------------------ start-up
    def start(self) -> None:
        """Bring the robot up: the one start-up sequence of the project.

        Sim host, buses, driver, real-time setup, telemetry, the tick, first reading, warm-up,
        enable, SUF worker. Raises :class:`StartError` (call :meth:`stop` anyway).
        """
        cfg = self.config
        if cfg.loop_cpu is not None:  # what starts from here on inherits the other CPUs
            others = os.sched_getaffinity(0) - {cfg.loop_cpu}
            os.sched_setaffinity(0, others)
            self._report["affinity"] = {"loop": [cfg.loop_cpu], "others": sorted(others)}
        bus: ActuatorBus
        if self._injected_bus is not None:
            bus = self._injected_bus
        else:
            self._open_buses()
            logger = can.Logger(str(cfg.record_can)) if cfg.record_can else None
            if cfg.silence_timeout_s is None:
                self.driver = ActuatorDriver(self.desc, self._buses, frame_logger=logger)
            else:
                self.driver = ActuatorDriver(self.desc, self._buses, frame_logger=logger,
                                             silence_timeout_s=cfg.silence_timeout_s)
            bus = self.driver
        if cfg.suf_rate_hz > 0 and cfg.controller == "wbc":
            # its own process: the SUF never holds the control loop's interpreter lock
            self.suf_worker = SufProcessWorker(str(cfg.robot), suf_monitor,
                                               rate_hz=cfg.suf_rate_hz)
        if cfg.realtime_setup:
            self._report["realtime"] = setup_realtime(
                gil_switch_interval_us=cfg.gil_switch_us if cfg.gil_switch_us > 0 else None)
        if cfg.telemetry is not None:
            self._start_telemetry(cfg.telemetry)
        self.tick = RobotTick(
            bus, self.estimator, self.supervisor, self.controller, self.phases,
            self.script, self.mailbox, suf=self.suf_worker,
            suf_every=max(1, round(cfg.rate_hz / 50.0)), n_joints=self.desc.n_joints,
            receive_timeout_s=2.0 if cfg.pacing == "bus" else 0.0, timer=self.timer,
            loop_stats=self.loop_stats, publish=self.tap, observer=self.observer,
            feedforward=cfg.feedforward)
        try:
            state, imu = self._first_reading(bus, timeout_s=5.0)
            self._warm_up(state, imu)
            bus.enable(timeout_s=5.0)
        except HalError as exc:
            raise StartError("hardware" if not cfg.sim else "sim",
                             f"actuators did not come up: {exc}") from exc
        if self.suf_worker is not None:
            self.suf_worker.start()
        self.exit_reason = "started"
        log.info("actuators enabled")

    def _open_buses(self) -> None:
        cfg = self.config
        prefix = cfg.channel_prefix or (f"run{os.getpid()}-{uuid.uuid4().hex[:4]}-"
                                        if cfg.interface == "virtual" else "")
        tcfg = TransportConfig(cfg.interface, channel_prefix=prefix, fd=self.desc.can.fd)
        try:
            if cfg.host == "thread":
                bank_cfg = cfg.bank if cfg.bank is not None else self._bank_config()
                bank_buses = open_buses(self.desc, tcfg)
                self._stack.callback(close_buses, bank_buses)
                self.sim_bank = SimBank(self.desc, bank_buses, bank_cfg)
                self._stack.enter_context(bank_thread(self.sim_bank))
            elif cfg.host == "process":
                self._workdir = Path(tempfile.mkdtemp(prefix="prong-run-"))
                self._sim_proc = SimProcess(replace(cfg, channel_prefix=prefix), self.pose,
                                            self._workdir)
                if cfg.realtime_setup:  # the sim stands in for the actuators: real time too
                    try:
                        os.sched_setscheduler(self._sim_proc.proc.pid, os.SCHED_FIFO,
                                              os.sched_param(70))
                        self._report["sim_realtime"] = "SCHED_FIFO 70"
                    except OSError as exc:
                        self._report["sim_realtime"] = f"not permitted: {exc}"
                self._sim_proc.wait_ready()
            self._buses = open_buses(self.desc, tcfg)
        except BusError as exc:
            raise StartError("hardware", str(exc)) from exc
        except (HalError, ValueError, OSError) as exc:
            raise StartError("sim", f"simulator: {exc}") from exc

    def _bank_config(self) -> BankConfig:
        cfg = self.config
        try:
            scenario = load_scenario(cfg.scenario)
            return bank_config_from(scenario, self.pose, self.desc, mode=cfg.sim_mode,
                                    rate_hz=cfg.rate_hz)
        except (ValueError, KeyError, TypeError, OSError) as exc:
            raise StartError("config", f"scenario {cfg.scenario}: {exc}") from exc

    def _start_telemetry(self, tcfg: TelemetryConfig) -> None:
        if self.driver is None:
            raise StartError("config", "telemetry needs the CAN driver (not an injected bus)")
        self.listen = tcfg.listen or free_tcp_endpoint()
        topics = dict(TOPICS)
        if tcfg.rate_hz is not None:
            rate = TopicPolicy(rate_hz=float(tcfg.rate_hz))
            topics.update(state=rate, timing=rate)
        pub_cfg = PublisherConfig(topics=topics, thread_priority=tcfg.priority or None)

        def handler(command: str, cargs: dict[str, Any], operator: str) -> tuple[bool, str]:
            log.info("operator %s: %s %s", operator, command, cargs)
            return self.mailbox.request(command, timeout_s=1.0)

        self.link = RobotLink(self.desc.name, tcfg.zenoh_config, [self.listen], handler,
                              tcfg.rrd, description=self.desc,
                              description_name=str(self.config.robot),
                              publisher_config=pub_cfg)
        try:
            self.link.start()
        except Exception as exc:
            raise StartError("config", f"telemetry: {exc}") from exc
        sup = self.supervisor.cfg
        self.tap = TelemetryTap(self.link, self.driver.counters.as_dict, self.driver.bus_load,
                                self.timer, self.loop_stats,
                                {"warn": sup.suf_warn_N, "lower": sup.suf_lower_N})
        log.info("telemetry on %s%s", self.listen,
                 f", recording to {tcfg.rrd}" if tcfg.rrd else "")

    def _first_reading(self, bus: ActuatorBus, timeout_s: float) -> tuple[JointState, ImuSample]:
        """Receive until every actuator and the IMU have reported once (or raise HalError).

        The first tick must not start from joints that have not reported yet (their
        positions would read 0: straight legs, a base estimated 10 cm too high).
        """
        deadline = time.monotonic() + timeout_s
        while True:
            state, imu = bus.receive(timeout_s=0.05)
            joints_in = bool(np.isfinite(state.stamp_s).all())
            imu_in = math.isfinite(imu.stamp_s)
            if joints_in and imu_in:
                return state, imu
            if time.monotonic() > deadline:
                silent = [self.desc.joint_names[j]
                          for j in np.flatnonzero(~np.isfinite(state.stamp_s))]
                raise HalError(f"no state within {timeout_s:.1f} s from "
                               f"{silent + ([] if imu_in else ['the IMU'])}")
            time.sleep(0.005)

    def _warm_up(self, state: JointState, imu: ImuSample) -> None:
        """Run scratch copies of the estimator, phases and controller on the first reading.

        The first-call costs of the solvers and pinocchio are paid before the loop.
        """
        cfg = self.config
        if cfg.controller != "wbc" or cfg.warmup_ticks <= 0:
            return
        scratch = WholeBodyController(self.rm, cfg.rate_hz, backend=cfg.backend)
        est = StateEstimator(self.rm, cfg.rate_hz)
        ph = PhaseManager(self.rm, cfg.phase)
        dt = 1.0 / cfg.rate_hz
        for k in range(cfg.warmup_ticks):
            try:
                e = est.update(state, imu, list(ph.contacts), k * dt)
                scratch.compute(e.q, e.v, ph.targets(k * dt, e.q, e.v))
            except Exception:  # warm-up only: the real ticks report errors
                return

    # ------------------------------------------------------------------ running
    def run(self, duration_s: float | None = None, stop: threading.Event | None = None,
            on_record: Callable[[TickRecord], None] | None = None,
            truth: Callable[[int, float], object] | None = None) -> str:
        """Run the tick; returns the exit reason.

        Until ``duration_s`` [s] of controller time, ``stop``, the end of the script or a bus
        fault. ``on_record`` sees every record (in the loop thread: keep it short);
        ``truth(tick, t_s)`` reads the sim's ground truth into each record (see
        :attr:`deploy.tick.RobotTick.truth_probe`).
        """
        if self.tick is None:
            raise RuntimeError("start() first")
        self.tick.truth_probe = truth
        if stop is not None:
            self._stop = stop
        self._on_record = on_record
        gc.collect()
        gc.freeze()  # long-lived objects out of the collector's way: no 10 ms pauses
        if self.config.loop_cpu is not None:
            os.sched_setaffinity(0, {self.config.loop_cpu})  # this (the loop's) thread only
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            self.loop.run(duration_s, self._stop)
        finally:
            self.wall_s += time.perf_counter() - w0
            self.cpu_s += time.process_time() - c0
        if self.tick.fatal is not None:
            self.exit_reason = f"fault: {self.tick.fatal}"
        elif self.supervisor.latched is not None:
            self.exit_reason = f"fault: {self.supervisor.latched}"
        elif self.script is not None and self.script.finished:
            self.exit_reason = "trial finished"
        elif self._stop.is_set():
            self.exit_reason = "stopped"
        else:
            self.exit_reason = "duration reached"
        return self.exit_reason

    def _step(self, k: int, t_s: float) -> None:
        assert self.tick is not None
        rec = self.tick.step(k, t_s)
        self.stats.add(rec)
        if self._on_record is not None:
            self._on_record(rec)
        if self.tick.fatal is not None or (self.script is not None and self.script.finished):
            self._stop.set()

    def request_stop(self) -> None:
        """Ask the loop to end after the current tick (signal handlers, other threads)."""
        self._stop.set()

    @property
    def faulted(self) -> bool:
        """A fault is latched or the bus failed."""
        return self.supervisor.latched is not None or (
            self.tick is not None and self.tick.fatal is not None)

    # ------------------------------------------------------------------ shut-down
    def stop(self) -> dict[str, Any]:
        """Damping, then stop and close everything this runtime started; returns the summary.

        Never raises: each part's failure is logged and the rest still stop.
        """
        if self._stopped:
            return self.summary()
        self._stopped = True
        if self.tick is not None:
            self._guard("damping", self.tick.bus.send_stop)
        if self.link is not None:
            self._report["telemetry"] = self._guard("telemetry", self.link.stop)
        if self.suf_worker is not None:
            w = self.suf_worker
            self._guard("SUF worker", w.stop)
            self._report["suf_worker"] = {
                "computed": w.stats.computed, "errors": w.stats.errors,
                "compute_ms_median": (float(np.median(w.stats.compute_ms))
                                      if w.stats.compute_ms else None)}
        if self.driver is not None:
            self._report["can"] = self.driver.counters.as_dict()
            self._report["bus_load"] = self.driver.bus_load()
            self._report["faulted_joints"] = self.driver.faulted_joints()
            self._guard("driver", self.driver.close)
        if self.sim_bank is not None:
            self._guard("sim bank", self._stack.close)
            self._report["sim"] = self.sim_bank.summary()
        if self._sim_proc is not None:
            self._report["sim"] = self._guard("sim process", self._sim_proc.stop) or {}
        self._guard("buses", close_buses, self._buses)
        self._guard("cleanup", self._stack.close)
        if self._workdir is not None:
            shutil.rmtree(self._workdir, ignore_errors=True)
        return self.summary()

    def _guard(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception:
            log.exception("stopping the %s failed (the rest still stops)", what)
            return None

    def __enter__(self) -> RobotRuntime:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ report
    def summary(self) -> dict[str, Any]:
        """What the run did, as plain JSON types."""
        cfg, sup = self.config, self.supervisor
        latched = sup.latched
        control_fault = (latched if latched is not None and latched.split(":", 1)[0] in
                         ("controller", "bus") else None)
        ph = self.phases
        out: dict[str, Any] = {
            "config": {k: v for k, v in json_ready(cfg).items()
                       if k not in ("bank", "phase", "safety")},
            "exit_reason": self.exit_reason,
            "ticks": self.loop.tick,
            "controller_time_s": self.loop.t_s,
            "rate_hz": cfg.rate_hz,
            "pacing": cfg.pacing,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "real_time_factor": self.loop.t_s / self.wall_s if self.wall_s > 0 else None,
            "tick_time_ms": self.timer.stats()["tick"],
            "stage_time_ms": self.timer.stats(),
            "loop": self.loop_stats.as_dict(),
            "phases": ([{"phase": p, "t_s": round(t, 4)} for p, t in ph.history]
                       if ph is not None else [{"phase": "STAND", "t_s": 0.0}]),
            "phase": ph.phase.value if ph is not None else "STAND",
            "trial_finished": self.script is not None and self.script.finished,
            "events": ([{"t_s": round(e.t_s, 4), "kind": e.kind, "message": e.message}
                        for e in ph.events] if ph is not None else []),
            "controller_fault": control_fault,
            "safety_latched": latched,
            "safety_events": [{"t_s": round(e.t_s, 4), "severity": e.severity.name,
                               "source": e.source, "message": e.message}
                              for e in sup.events],
            "suf_last_N": (None if self.suf_worker is None or self.suf_worker.latest() is None
                           else self.suf_worker.latest().suf_N),  # type: ignore[union-attr]
            "solver_failures": sum(1 for e in sup.events if e.source == "controller"),
        }
        if self.wbc is not None:
            out.update({"fallback_solves": self.wbc.fallback_solves,
                        "degraded_ticks": self.wbc.degraded_ticks,
                        "caps_lifted_ticks": self.wbc.caps_lifted_ticks,
                        "last_degraded_error": self.wbc.last_degraded_error,
                        "last_relaxed_cause": self.wbc.last_relaxed})
        out["push_ratio_max"] = sup.max_push_ratio
        out.update(self.stats.as_dict())
        if self.listen is not None:
            out["telemetry_endpoint"] = self.listen
        out.update(self._report)
        return dict(json_ready(out))
