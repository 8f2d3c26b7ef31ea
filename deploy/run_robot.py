"""Entry point of the robot process (``deploy/run_robot``): on the robot, or against the sim.

It picks the CAN interface once, opens the buses, builds the driver, the controller and the
loop, owns every thread and child process, and exits with a distinct code:

    0  done (duration reached, or SIGINT/SIGTERM: actuators left in damping)
    1  runtime fault (the safe path ran; see the summary's exit_reason)
    2  bad arguments or configuration
    3  hardware not available (SocketCAN interfaces missing or down, bus cannot open)
    4  the simulator did not come up

``--sim`` runs the simulated actuator bank: in this process on in-process virtual CAN
(``--interface virtual``, the default), or as its own process over ``udp_multicast`` inside a
private network namespace that this program creates and deletes (``--interface udp_multicast``,
needs root). Without ``--sim`` the robot's SocketCAN buses are used.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import can  # noqa: E402
import numpy as np  # noqa: E402

from hal.description import RobotDescription, load_description  # noqa: E402
from hal.driver import ActuatorDriver  # noqa: E402
from hal.errors import BusError, DescriptionError, HalError, HalTimeoutError  # noqa: E402
from hal.transport import TransportConfig, close_buses, open_buses  # noqa: E402
from hal.types import ImuSample, JointCommand, JointState  # noqa: E402
from wbc.loop import ControlLoop, StageTimer, setup_realtime  # noqa: E402

log = logging.getLogger("run_robot")

EXIT_OK, EXIT_FAULT, EXIT_CONFIG, EXIT_HARDWARE, EXIT_SIM = 0, 1, 2, 3, 4


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments."""
    p = argparse.ArgumentParser(prog="deploy/run_robot", description=__doc__.split("\n")[0])
    p.add_argument("--sim", action="store_true", help="run against the simulated bank")
    p.add_argument("--robot", default="anymal_b", help="description name or TOML path")
    p.add_argument("--interface", choices=("virtual", "udp_multicast", "socketcan"),
                   default=None, help="CAN interface (default: virtual with --sim, else "
                   "socketcan)")
    p.add_argument("--channel-prefix", default="", help="socketcan: 'v' for vcan0..")
    p.add_argument("--sim-mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--trial", choices=("full", "stand", "prongs"), default="full",
                   help="wbc script: the full prong trial, stand only, or lower and stay")
    p.add_argument("--rate", type=float, default=400.0, help="control rate [Hz]")
    p.add_argument("--duration", type=float, default=None, help="controller time [s]")
    p.add_argument("--controller", choices=("pd", "wbc"), default="wbc",
                   help="pd: joint PD stand; wbc: the whole-body controller and its trial")
    p.add_argument("--scenario", type=Path, default=None, help="sim scenario TOML")
    p.add_argument("--suf-rate", type=float, default=20.0,
                   help="SUF worker rate [Hz] for the supervisor (0: off)")
    p.add_argument("--summary", type=Path, default=None, help="write a JSON summary here")
    p.add_argument("--record", type=Path, default=None, help="candump log of every frame")
    p.add_argument("--rrd", type=Path, default=None,
                   help="record the telemetry (Zenoh -> viewer process -> Rerun) to this .rrd")
    p.add_argument("--telemetry", action="store_true",
                   help="publish telemetry and serve operator commands over Zenoh")
    p.add_argument("--zenoh-config", type=Path, default=None,
                   help="Zenoh JSON5 of the robot process (default deploy/zenoh/sim.json5)")
    p.add_argument("--listen", default=None,
                   help="Zenoh listen endpoint (default: a free tcp/127.0.0.1 port)")
    p.add_argument("--realtime-setup", action="store_true",
                   help="try SCHED_FIFO, mlockall, a 0 µs CPU-latency request and a short GIL "
                   "switch interval (reported; docs/realtime.md)")
    p.add_argument("--telemetry-rate-hz", type=float, default=None,
                   help="publish the per-tick topics (state, timing) at most this often [Hz] "
                   "(default: every tick)")
    p.add_argument("--gil-switch-us", type=float, default=200.0,
                   help="with --realtime-setup: the interpreter's switch interval [µs] "
                   "(0: keep Python's 5000)")
    p.add_argument("--telemetry-isolation", choices=("process", "thread"), default="process",
                   help="where the Zenoh session, the telemetry publisher and the command "
                   "queryable run: their own process fed by shared-memory rings (default: "
                   "no encoding and no Zenoh in this process), or threads of this process "
                   "(docs/telemetry.md)")
    p.add_argument("--telemetry-handover", choices=("thread", "direct"), default="thread",
                   help="with --telemetry-isolation process: the loop queues each snapshot "
                   "for a packing thread (default: a deque append in the loop) or packs it "
                   "into the shared-memory ring itself (no extra thread; 8 µs more per tick "
                   "warm, 20-30 µs in a running loop)")
    p.add_argument("--telemetry-priority", type=int, default=None,
                   help="SCHED_FIFO priority of the telemetry thread that takes the loop's "
                   "interpreter lock: the packing thread (process isolation) or the "
                   "publisher thread (thread isolation); default with --realtime-setup: 75, "
                   "between the loop's 80 and the sim bank's 70; 0: normal scheduling")
    p.add_argument("--loop-cpu", type=int, default=None, metavar="CPU",
                   help="pin the control loop thread to this CPU and everything else this "
                   "process starts (sim bank, SUF worker, telemetry process, viewer, other "
                   "threads) to the other CPUs, so that their kernel work never runs on the "
                   "loop's CPU (docs/realtime.md)")
    p.add_argument("--in-netns", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    if args.telemetry_rate_hz is not None and not args.telemetry_rate_hz > 0:
        p.error(f"--telemetry-rate-hz must be > 0 [Hz], got {args.telemetry_rate_hz}")
    if args.telemetry_priority is None:
        args.telemetry_priority = 75 if args.realtime_setup else 0
    if not 0 <= args.telemetry_priority <= 99:
        p.error(f"--telemetry-priority must be 0..99, got {args.telemetry_priority}")
    if args.loop_cpu is not None:
        # an isolated CPU (isolcpus=) is not in the default mask but may still be chosen
        allowed = os.sched_getaffinity(0)
        usable = bool(allowed - {args.loop_cpu})
        if usable:  # try it now (a cpuset may forbid it), not after the actuators are on
            try:
                os.sched_setaffinity(0, {args.loop_cpu})
            except (OSError, ValueError):
                usable = False
            finally:
                os.sched_setaffinity(0, allowed)
        if not usable:
            p.error(f"--loop-cpu {args.loop_cpu}: needs a CPU this process may be pinned to "
                    f"and another one for the rest (it may use {sorted(allowed)})")
    if args.interface is None:
        args.interface = "virtual" if args.sim else "socketcan"
    if args.interface == "virtual" and not args.sim:
        p.error("--interface virtual needs --sim (nothing answers on an in-process bus)")
    if args.duration is not None and args.duration <= 0:
        p.error("--duration must be > 0 s")
    return args


class SimProcess:
    """The sim bank as a child process (``python -m hal.sim``), stopped on :meth:`stop`."""

    def __init__(self, args: argparse.Namespace, workdir: Path) -> None:
        self.ready = workdir / f"sim-ready-{uuid.uuid4().hex[:6]}"
        self.summary_path = workdir / "sim-summary.json"
        cmd = [sys.executable, "-m", "hal.sim", "--robot", str(args.robot),
               "--interface", args.interface, "--channel-prefix", args.channel_prefix,
               "--mode", args.sim_mode, "--rate", str(args.rate),
               "--ready-file", str(self.ready), "--summary", str(self.summary_path),
               "--exit-with-parent"]
        if args.scenario is not None:
            cmd += ["--scenario", str(args.scenario)]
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


class SimThread:
    """The sim bank in a thread of this process, on virtual buses."""

    def __init__(self, desc: RobotDescription, args: argparse.Namespace,
                 buses: dict[str, can.BusABC]) -> None:
        from hal.sim.__main__ import bank_config_from, load_scenario
        from hal.sim.bank import SimBank

        scenario = load_scenario(args.scenario)
        ns = argparse.Namespace(mode=args.sim_mode, rate=args.rate, physics_dt=0.0005,
                                lockstep_timeout=0.5, seed=0)
        initial = None
        if args.controller == "pd":
            from wbc.model import build_model

            rm = build_model(desc)
            q = rm.stand_at_height(rm.standing_height_m())
            initial = (float(q[2]) + 0.002, tuple(float(x) for x in q[7:]))
        self.bank = SimBank(desc, buses, bank_config_from(ns, scenario, initial, desc))
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, name="sim-bank", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.bank.run()
        except BaseException as exc:
            self.errors.append(exc)
            log.exception("sim bank thread failed")

    def stop(self) -> dict[str, Any]:
        """Stop the bank thread and return its summary."""
        self.bank.stop_event.set()
        self.thread.join(10)
        return self.bank.summary()


class PdTrial:
    """The ``--controller pd`` job: stand with joint PD and gravity feed-forward."""

    def __init__(self, desc: RobotDescription) -> None:
        from wbc.joint_pd import JointPdStand
        from wbc.model import build_model

        rm = build_model(desc)
        q_ref = rm.stand_at_height(rm.standing_height_m())
        self.ctrl = JointPdStand(rm, q_ref, list(rm.foot_contact_frame_ids))
        self.phases: list[dict[str, Any]] = [{"phase": "STAND", "t_s": 0.0}]
        self.max_tau_ratio = 0.0
        self.tau_max = desc.tau_max_Nm

    def __call__(self, tick: int, t_s: float, state: JointState, imu: ImuSample,
                 timer: StageTimer) -> JointCommand:
        """Command of one tick."""
        t0 = time.perf_counter()
        cmd = self.ctrl.command(state)
        timer.record("control", time.perf_counter() - t0)
        self.max_tau_ratio = max(self.max_tau_ratio,
                                 float((abs(state.tau) / self.tau_max).max()))
        return cmd

    def summary(self) -> dict[str, Any]:
        """What the trial did."""
        return {"phases": self.phases, "max_abs_tau_ratio": self.max_tau_ratio}


class TelemetryTap:
    """Builds the tick's telemetry snapshot from the trial, driver and loop; publishes it.

    Runs in the loop thread as ``after_tick``: a few array copies and a non-blocking enqueue.
    """

    def __init__(self, link: Any, trial: Any, driver: ActuatorDriver, desc: RobotDescription,
                 loop_ref: list[Any]) -> None:
        from deploy.telemetry.robot_link import can_counters_from, snapshot_from_loop

        self.link, self.trial, self.driver, self.desc = link, trial, driver, desc
        self.loop_ref = loop_ref
        self._snap = snapshot_from_loop
        self._can = can_counters_from
        self._can_cache: dict[str, int] = {}
        self._load: dict[str, float] = {}
        self._n_phase_ev = 0
        self._n_safety_ev = 0
        self.errors = 0

    def _events(self) -> list[tuple[str, str, str]]:
        out: list[tuple[str, str, str]] = []
        ph = getattr(self.trial, "phases", None)
        if ph is not None and len(ph.events) != self._n_phase_ev:
            new = ph.events[self._n_phase_ev:] if len(ph.events) > self._n_phase_ev else []
            self._n_phase_ev = len(ph.events)
            out += [("error" if e.kind == "fault" else "info", e.message, "wbc.phases")
                    for e in new]
        sup = getattr(self.trial, "supervisor", None)
        if sup is not None and len(sup.events) != self._n_safety_ev:
            new = sup.events[self._n_safety_ev:] if len(sup.events) > self._n_safety_ev else []
            self._n_safety_ev = len(sup.events)
            sev = {0: "info", 1: "warning", 2: "critical"}
            out += [(sev[int(e.severity)], e.message, f"safety.{e.source}") for e in new]
        return out

    def __call__(self, tick: int, t_s: float, timer: StageTimer) -> None:
        """Publish this tick's snapshot (never raises)."""
        try:
            tr, st = self.trial, self.driver.state
            last = getattr(tr, "last", None)
            loop = self.loop_ref[0]
            if tick % 10 == 0:
                self._can_cache = self._can(self.driver.counters.as_dict())
                self._load = self.driver.bus_load()
            # a trial that collects it each tick has it (None until the first sample):
            # polling the worker's queue again costs a system call and a lock per tick
            if hasattr(tr, "last_suf"):
                suf = tr.last_suf
            else:
                worker = getattr(tr, "suf_worker", None)
                suf = worker.latest() if worker is not None else None
            sup = getattr(tr, "supervisor", None)
            snap = self._snap(
                tick=tick, time_s=t_s,
                phase=tr.phases.phase.value if hasattr(tr, "phases") else "STAND",
                q=getattr(tr, "last_q", np.zeros(7 + self.desc.n_joints)),
                v=getattr(tr, "last_v", np.zeros(6 + self.desc.n_joints)),
                tau_cmd_Nm=last.tau_Nm if last is not None else np.zeros(self.desc.n_joints),
                tau_meas_Nm=st.tau, temperature_C=st.temperature_C,
                contact_forces_N=last.forces_N if last is not None else None,
                task_errors=last.task_errors if last is not None else None,
                stage_times_s={s: timer.last(s) for s in timer.stages},
                deadline_misses=loop.stats.overruns if loop is not None else 0,
                can_counters=self._can_cache, bus_load=self._load,
                suf_N=None if suf is None else suf.suf_N,
                suf_age_s=np.inf if suf is None else suf.age_s(t_s),
                suf_direction=None if suf is None else suf.direction,
                suf_thresholds_N=None if sup is None else {
                    "warn": sup.cfg.suf_warn_N, "lower": sup.cfg.suf_lower_N},
                events=self._events())
            self.link.publish(snap)
        except Exception:  # telemetry must never stop the robot
            self.errors += 1
            if self.errors <= 3:
                log.exception("telemetry snapshot failed (the loop goes on)")


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def build_trial(desc: RobotDescription, args: argparse.Namespace,
                on_finish: Callable[[], None], suf_worker: Any = None) -> Any:
    """The controller and trial for ``--controller``."""
    if args.controller == "wbc":
        from wbc.phases import Phase
        from wbc.trial import ScriptStep, WbcTrial

        script = {"full": None, "stand": (),
                  "prongs": (ScriptStep(Phase.STAND, 2.0, "lower"),)}[args.trial]
        return WbcTrial(desc, rate_hz=args.rate, script=script, on_finish=on_finish,
                        suf_worker=suf_worker)
    return PdTrial(desc)


def run(args: argparse.Namespace) -> int:
    """Run the robot process; returns the exit code."""
    summary: dict[str, Any] = {"args": {k: str(v) for k, v in vars(args).items()},
                               "exit_reason": "unknown"}
    code = EXIT_OK
    try:
        desc = load_description(args.robot)
    except DescriptionError as exc:
        print(f"run_robot: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    log.info("robot %s from %s; %d joints; CAN %s", desc.name, desc.source, desc.n_joints,
             args.interface)
    stop = threading.Event()
    def on_signal(signum: int, _frame: Any) -> None:
        summary["exit_reason"] = f"signal {signal.Signals(signum).name}"
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    if args.loop_cpu is not None:  # what starts from here on inherits the other CPUs
        others = os.sched_getaffinity(0) - {args.loop_cpu}
        os.sched_setaffinity(0, others)
        summary["affinity"] = {"loop": [args.loop_cpu], "others": sorted(others)}
    workdir = Path(tempfile.mkdtemp(prefix="prong-run-"))
    sim_proc: SimProcess | None = None
    sim_thread: SimThread | None = None
    buses: dict[str, can.BusABC] = {}
    driver: ActuatorDriver | None = None
    suf_worker: Any = None
    link: Any = None
    try:
        cfg = TransportConfig(args.interface,
                              channel_prefix=(args.channel_prefix or
                                              (f"run{os.getpid()}-" if args.interface ==
                                               "virtual" else "")),
                              fd=desc.can.fd)
        try:
            if args.sim and args.interface == "virtual":
                sim_thread = SimThread(desc, args, open_buses(desc, cfg))
            elif args.sim:
                sim_proc = SimProcess(args, workdir)
                if args.realtime_setup:  # the sim stands in for the actuators: real time too
                    try:
                        os.sched_setscheduler(sim_proc.proc.pid, os.SCHED_FIFO,
                                              os.sched_param(70))
                        summary["sim_realtime"] = "SCHED_FIFO 70"
                    except OSError as exc:
                        summary["sim_realtime"] = f"not permitted: {exc}"
                sim_proc.wait_ready()
            buses = open_buses(desc, cfg)
        except BusError as exc:
            print(f"run_robot: {exc}", file=sys.stderr)
            summary["exit_reason"] = f"hardware: {exc}"
            return EXIT_HARDWARE
        except (HalError, ValueError) as exc:
            print(f"run_robot: simulator: {exc}", file=sys.stderr)
            summary["exit_reason"] = f"sim: {exc}"
            return EXIT_SIM
        logger = can.Logger(str(args.record)) if args.record else None
        driver = ActuatorDriver(desc, buses, frame_logger=logger)
        try:
            if args.controller == "wbc" and args.suf_rate > 0:
                from safety.suf_worker import SufProcessWorker

                # its own process: the SUF never holds the control loop's interpreter lock
                suf_worker = SufProcessWorker(str(args.robot), rate_hz=args.suf_rate)
            trial = build_trial(desc, args, on_finish=stop.set, suf_worker=suf_worker)
        except Exception as exc:  # a controller that cannot be built is a config problem
            log.exception("cannot build the controller")
            summary["exit_reason"] = f"config: {exc}"
            return EXIT_CONFIG
        if args.realtime_setup:
            summary["realtime"] = setup_realtime(
                gil_switch_interval_us=args.gil_switch_us if args.gil_switch_us > 0 else None)
        if args.rrd is not None or args.telemetry:
            from deploy.telemetry.robot_link import RobotLink

            listen = args.listen or f"tcp/127.0.0.1:{_free_port()}"
            handler = None
            if hasattr(trial, "request"):
                def handler(command: str, cargs: dict[str, Any], operator: str
                            ) -> tuple[bool, str]:
                    log.info("operator %s: %s %s", operator, command, cargs)
                    return trial.request(command, timeout_s=1.0)
            from deploy.telemetry.publisher import PublisherConfig
            from deploy.telemetry.schema import TOPICS, TopicPolicy

            topics = dict(TOPICS)
            if args.telemetry_rate_hz is not None:
                rate = TopicPolicy(rate_hz=float(args.telemetry_rate_hz))
                topics.update(state=rate, timing=rate)
            pub_cfg = PublisherConfig(topics=topics,
                                      thread_priority=args.telemetry_priority or None)
            link = RobotLink(desc.name, args.zenoh_config, [listen], handler, args.rrd,
                             description=desc, description_name=str(args.robot),
                             publisher_config=pub_cfg, isolation=args.telemetry_isolation,
                             handover=args.telemetry_handover)
            try:
                link.start()
            except Exception as exc:
                print(f"run_robot: telemetry: {exc}", file=sys.stderr)
                summary["exit_reason"] = f"config: telemetry: {exc}"
                return EXIT_CONFIG
            log.info("telemetry on %s%s", listen,
                     f", recording to {args.rrd}" if args.rrd else "")
        pacing = "bus" if args.sim and args.sim_mode == "lockstep" else "realtime"
        loop_ref: list[Any] = [None]
        tap = TelemetryTap(link, trial, driver, desc, loop_ref) if link is not None else None
        loop = ControlLoop(driver, trial, args.rate, pacing=pacing,  # type: ignore[arg-type]
                           receive_timeout_s=2.0 if pacing == "bus" else 0.0, after_tick=tap)
        loop_ref[0] = loop
        try:
            state, imu = driver.receive(timeout_s=0.5)
            if hasattr(trial, "warmup"):
                trial.warmup(state, imu)
            driver.enable(timeout_s=5.0)
            if suf_worker is not None:
                suf_worker.start()
            log.info("actuators enabled; running %s", "until stopped" if args.duration is None
                     else f"for {args.duration} s")
            finished = getattr(trial, "finished", None)
            gc.collect()
            gc.freeze()  # long-lived objects out of the collector's way: no 10 ms pauses
            if args.loop_cpu is not None:
                os.sched_setaffinity(0, {args.loop_cpu})  # this (the loop's) thread only
            loop.run(args.duration, stop)
            if summary["exit_reason"] == "unknown":
                summary["exit_reason"] = (
                    "trial finished" if finished is not None and finished.is_set()
                    else "duration reached" if args.duration is not None else "stopped")
            if getattr(trial, "fault", None):
                summary["exit_reason"] = f"fault: {trial.fault}"
                code = EXIT_FAULT
        except HalError as exc:
            log.error("runtime fault: %s", exc)
            summary["exit_reason"] = f"fault: {exc}"
            code = EXIT_FAULT
        except Exception as exc:
            log.exception("unexpected error in the control loop")
            summary["exit_reason"] = f"fault: {type(exc).__name__}: {exc}"
            code = EXIT_FAULT
        finally:
            driver.send_stop()
        summary.update(_loop_summary(loop, driver, trial))
    finally:
        if link is not None:
            summary["telemetry"] = link.stop()
        if suf_worker is not None:
            suf_worker.stop()
            summary["suf_worker"] = {
                "computed": suf_worker.stats.computed, "errors": suf_worker.stats.errors,
                "compute_ms_median": (float(np.median(suf_worker.stats.compute_ms))
                                      if suf_worker.stats.compute_ms else None)}
        if driver is not None:
            driver.close()
        sim_summary: dict[str, Any] = {}
        if sim_thread is not None:
            sim_summary = sim_thread.stop()
            close_buses(sim_thread.bank.buses)
        if sim_proc is not None:
            sim_summary = sim_proc.stop()
        close_buses(buses)
        if sim_summary:
            summary["sim"] = sim_summary
        if args.summary is not None:
            args.summary.parent.mkdir(parents=True, exist_ok=True)
            args.summary.write_text(json.dumps(summary, indent=2, default=str))
        log.info("exit: %s", summary["exit_reason"])
    return code


def _loop_summary(loop: ControlLoop, driver: ActuatorDriver, trial: Any) -> dict[str, Any]:
    stats = loop.timer.stats()
    out: dict[str, Any] = {
        "ticks": loop.stats.ticks,
        "controller_time_s": loop.t_s,
        "rate_hz": loop.rate_hz,
        "pacing": loop.pacing,
        "tick_time_ms": stats["tick"],
        "stage_time_ms": stats,
        "loop": loop.stats.as_dict(),
        "can": driver.counters.as_dict(),
        "bus_load": driver.bus_load(),
        "faulted_joints": driver.faulted_joints(),
    }
    if hasattr(trial, "summary"):
        out.update(trial.summary())
    return out


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, re-enter a private network namespace if needed, and run."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.sim and args.interface == "udp_multicast" and not args.in_netns:
        return _rerun_in_netns(argv if argv is not None else sys.argv[1:])
    return run(args)


def _rerun_in_netns(argv: list[str]) -> int:
    from hal.netns import NetNamespace, netns_unavailable_reason

    reason = netns_unavailable_reason()
    if reason:
        print(f"run_robot: udp_multicast runs only inside a private network namespace and "
              f"{reason}; use --interface virtual", file=sys.stderr)
        return EXIT_HARDWARE
    with NetNamespace() as ns:
        log.info("running inside network namespace %s", ns.name)
        proc = subprocess.Popen(ns.command([sys.executable, str(Path(__file__)), *argv,
                                            "--in-netns"]))
        forward: Callable[[int, Any], None] = lambda s, _f: proc.send_signal(s)  # noqa: E731
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, forward)
        return proc.wait()


if __name__ == "__main__":
    sys.exit(main())
