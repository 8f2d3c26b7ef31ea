"""Entry point of the robot process (``deploy/run_robot``): on the robot, or against the sim.

It turns the command line into a :class:`deploy.runtime.RuntimeConfig`, runs a
:class:`deploy.runtime.RobotRuntime`, prints a progress line about once a second and a one-line
result, and exits with a distinct code (docs/exit_codes.md):

    0  done (duration reached, trial finished, or SIGINT/SIGTERM: actuators left in damping)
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
import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from deploy.runtime import (  # noqa: E402
    RobotRuntime,
    RuntimeConfig,
    StartError,
    TelemetryConfig,
)
from deploy.telemetry.zenoh_config import DEFAULT_ROBOT_ENDPOINT  # noqa: E402
from deploy.tick import TickRecord  # noqa: E402
from hal.exit_codes import (  # noqa: E402
    EXIT_NO_HARDWARE,
    EXIT_OK,
    EXIT_RUNTIME_FAULT,
    EXIT_SIM_DOWN,
    EXIT_USAGE,
)
from hal.help_format import DefaultsHelpFormatter  # noqa: E402
from wbc.script import TRIALS  # noqa: E402

log = logging.getLogger("run_robot")

EXIT_FAULT, EXIT_CONFIG, EXIT_HARDWARE, EXIT_SIM = (EXIT_RUNTIME_FAULT, EXIT_USAGE,
                                                    EXIT_NO_HARDWARE, EXIT_SIM_DOWN)
EXIT_OF_START_ERROR = {"config": EXIT_CONFIG, "hardware": EXIT_HARDWARE, "sim": EXIT_SIM}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments."""
    p = argparse.ArgumentParser(prog="deploy/run_robot", description=__doc__.split("\n")[0],
                                formatter_class=DefaultsHelpFormatter)
    p.add_argument("--sim", action="store_true", help="run against the simulated bank")
    p.add_argument("--robot", default="anymal_b", help="description name or TOML path")
    p.add_argument("--interface", choices=("virtual", "udp_multicast", "socketcan"),
                   default=None, help="CAN interface (None: virtual with --sim, else "
                   "socketcan)")
    p.add_argument("--channel-prefix", default="", help="socketcan: 'v' for vcan0..")
    p.add_argument("--sim-mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: the bank advances when every command arrived "
                   "(deterministic); realtime: wall-clock paced (needs the sim in its own "
                   "process: --interface udp_multicast)")
    p.add_argument("--start", choices=("default", "stand", "prongs"), default="default",
                   help="sim start pose (default: the bank's; pd: stand)")
    p.add_argument("--trial", choices=TRIALS, default="full",
                   help="wbc script: the full prong trial, stand only, or lower and stay")
    p.add_argument("--rate", type=float, default=400.0, help="control rate [Hz]")
    p.add_argument("--duration", type=float, default=None,
                   help="controller time [s] (None: until the trial ends or a signal)")
    p.add_argument("--controller", choices=("pd", "wbc"), default="wbc",
                   help="pd: joint PD stand; wbc: the whole-body controller and its trial")
    p.add_argument("--backend", choices=("daqp", "proxsuite"), default="daqp",
                   help="HQP solver")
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
                   help="Zenoh JSON5 of the robot process (None: deploy/zenoh/sim.json5)")
    p.add_argument("--listen", default=None,
                   help=f"Zenoh listen endpoint (None: {DEFAULT_ROBOT_ENDPOINT} with "
                   "--telemetry, the viewer's default; a free tcp/127.0.0.1 port when only "
                   "recording with --rrd)")
    p.add_argument("--realtime-setup", action="store_true",
                   help="try SCHED_FIFO, mlockall, a 0 µs CPU-latency request and a short GIL "
                   "switch interval (reported; docs/realtime.md)")
    p.add_argument("--telemetry-rate-hz", type=float, default=None,
                   help="publish the per-tick topics (state, timing) at most this often [Hz] "
                   "(None: every tick)")
    p.add_argument("--gil-switch-us", type=float, default=200.0,
                   help="with --realtime-setup: the interpreter's switch interval [µs] "
                   "(0: keep Python's 5000)")
    p.add_argument("--telemetry-priority", type=int, default=None,
                   help="SCHED_FIFO priority of the telemetry packing thread, which takes the "
                   "loop's interpreter lock (None: 75 with --realtime-setup, between the "
                   "loop's 80 and the sim bank's 70, else 0; 0: normal scheduling)")
    p.add_argument("--loop-cpu", type=int, default=None, metavar="CPU",
                   help="pin the control loop thread to this CPU and everything else this "
                   "process starts (sim bank, SUF worker, telemetry process, viewer, other "
                   "threads) to the other CPUs (docs/realtime.md)")
    p.add_argument("--progress", type=float, default=1.0,
                   help="print a progress line every this many seconds of wall time (0: off)")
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
    if args.sim and args.sim_mode == "realtime" and args.interface == "virtual":
        p.error("--sim-mode realtime needs the sim bank in its own process: add "
                "--interface udp_multicast (in-process, the bank and the loop share one "
                "interpreter and the bank falls behind)")
    if args.duration is not None and args.duration <= 0:
        p.error("--duration must be > 0 s")
    if args.rate <= 0:
        p.error("--rate must be > 0 Hz")
    return args


def config_from_args(args: argparse.Namespace) -> RuntimeConfig:
    """The runtime configuration of a command line."""
    telemetry = None
    if args.rrd is not None or args.telemetry:
        listen = args.listen or (DEFAULT_ROBOT_ENDPOINT if args.telemetry else None)
        telemetry = TelemetryConfig(listen=listen, zenoh_config=args.zenoh_config,
                                    rrd=args.rrd, rate_hz=args.telemetry_rate_hz,
                                    priority=args.telemetry_priority)
    return RuntimeConfig(
        robot=str(args.robot), sim=args.sim, interface=args.interface,
        channel_prefix=args.channel_prefix, sim_mode=args.sim_mode, scenario=args.scenario,
        start_pose=args.start, controller=args.controller, trial=args.trial,
        backend=args.backend, rate_hz=args.rate, suf_rate_hz=args.suf_rate,
        record_can=args.record, telemetry=telemetry, realtime_setup=args.realtime_setup,
        gil_switch_us=args.gil_switch_us, loop_cpu=args.loop_cpu)


class Progress:
    """Prints ``t = 12.0 / 45 s  ON_PRONGS  0.45x real time`` every ``every_s`` of wall time."""

    def __init__(self, duration_s: float | None, every_s: float) -> None:
        self.duration_s = duration_s
        self.every_s = every_s
        self.t0 = time.perf_counter()
        self.next = self.t0 + every_s

    def __call__(self, rec: TickRecord) -> None:
        """Called with each tick's record."""
        now = time.perf_counter()
        if self.every_s <= 0 or now < self.next:
            return
        self.next = now + self.every_s
        total = "" if self.duration_s is None else f" / {self.duration_s:g}"
        rtf = rec.t_s / (now - self.t0) if now > self.t0 else 0.0
        flag = "  SAFE PATH" if rec.safe_path else ""
        print(f"run_robot: t = {rec.t_s:6.1f}{total} s  {rec.phase:<20s} "
              f"{rtf:5.2f}x real time{flag}", file=sys.stderr, flush=True)


def result_line(summary: dict[str, Any], files: list[Path]) -> str:
    """One line: phases reached, exit reason, min SUF, max |τ|/τ̄, deadline misses, files."""
    phases = [p["phase"] for p in summary.get("phases", [])]
    suf = summary.get("suf_min_N")
    rtf = summary.get("real_time_factor")
    parts = [f"exit: {summary.get('exit_reason')}",
             f"phases: {' > '.join(phases) if phases else '-'}",
             f"min SUF {suf:.1f} N" if isinstance(suf, float) else "min SUF -",
             f"max |tau|/tau_max {summary.get('max_abs_tau_ratio', 0.0):.2f}",
             f"deadline misses {summary.get('loop', {}).get('overruns', 0)}",
             f"{rtf:.2f}x real time" if isinstance(rtf, float) else "",
             _lockstep_note(summary),
             ("files: " + ", ".join(str(f) for f in files)) if files else ""]
    return "run_robot: " + "; ".join(p for p in parts if p)


def _lockstep_note(summary: dict[str, Any]) -> str:
    """Say so when the lockstep sim advanced without commands (the run is not reproducible)."""
    sim = summary.get("sim") or {}
    n = (sim.get("counters") or {}).get("lockstep_timeouts", 0) if isinstance(sim, dict) else 0
    return f"LOCKSTEP TIMEOUTS {n} (not reproducible)" if n else ""


def run(args: argparse.Namespace) -> int:
    """Run the robot process; returns the exit code."""
    try:
        rt = RobotRuntime(config_from_args(args))
    except StartError as exc:
        print(f"run_robot: {exc}", file=sys.stderr)
        return EXIT_OF_START_ERROR[exc.kind]
    reason: list[str] = []

    def on_signal(signum: int, _frame: Any) -> None:
        reason.append(f"signal {signal.Signals(signum).name}")
        rt.request_stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    log.info("robot %s from %s; %d joints; CAN %s", rt.desc.name, rt.desc.source,
             rt.desc.n_joints, args.interface)
    code = EXIT_OK
    try:
        rt.start()
        if rt.listen is not None:
            print(f"run_robot: telemetry and operator commands on {rt.listen} "
                  f"(python -m tools.viewer --connect {rt.listen})", file=sys.stderr)
        log.info("running %s", "until stopped" if args.duration is None
                 else f"for {args.duration} s")
        rt.run(args.duration, on_record=Progress(args.duration, args.progress))
        if reason and not rt.faulted:
            rt.exit_reason = reason[0]
        if rt.faulted:
            code = EXIT_FAULT
    except StartError as exc:
        print(f"run_robot: {exc}", file=sys.stderr)
        rt.exit_reason = f"{exc.kind}: {exc}"
        code = EXIT_OF_START_ERROR[exc.kind]
    except Exception as exc:
        log.exception("unexpected error in the robot process")
        rt.exit_reason = f"fault: {type(exc).__name__}: {exc}"
        code = EXIT_FAULT
    finally:
        summary = rt.stop()
    files = [f for f in (args.summary, args.rrd, args.record) if f is not None]
    if args.summary is not None:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        args.summary.write_text(json.dumps(summary, indent=2, allow_nan=False))
    print(result_line(summary, files), file=sys.stderr, flush=True)
    return code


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
