"""Benchmark the hardware layer: codec, driver CPU per tick, round trips, sim bank, bus load.

Run ``.venv/bin/python tools/bench_hal.py`` (a table) or ``... --json`` (the same figures as one
JSON object on the last line). Every figure is measured on this machine when the script runs:

1. codec µs per frame (encode, decode) of COMMAND and STATE frames vs cantools
   (:func:`hal.codec.bench_codec`) and the ratio;
2. driver CPU per tick: :meth:`ActuatorDriver.send` (12 COMMAND frames) plus
   :meth:`ActuatorDriver.receive` ``(0)`` of 12 STATE and 3 IMU frames over in-process virtual
   buses; the responder (a :class:`SimBank` on the peer buses: ``poll`` + ``send_states``,
   no physics) runs between the two calls and is not timed;
3. round-trip latency (driver send -> bank receives -> one lockstep period of physics -> bank
   replies -> the driver has all 12 states): over ``virtual`` with the bank in a thread, and
   over ``udp_multicast`` between two processes inside a private network namespace
   (:class:`hal.netns.NetNamespace`, deleted on exit; skipped with a reason when not root);
4. sim bank: lockstep physics steps per second and the real-time factor at 400 Hz
   (``advance`` + ``send_states``, no peer), and late periods in realtime mode at 1 kHz with a
   driver answering (cross-process over udp_multicast when possible, and in-process);
5. bus load at 400 Hz and 1 kHz: computed from frame bit times (:func:`hal.busload.bus_load`,
   classic 1 Mbit/s and CAN FD 1/5 Mbit/s) and measured by the driver's
   :class:`~hal.busload.BusLoadMeter`.

Times: wall [ms] from ``time.perf_counter``; CPU [ms] from ``time.process_time`` (single-thread
sections) or ``time.thread_time`` (the driver's thread when the bank runs in another thread of
the same process), and from psutil for the bank's thread or process. Loads are fractions of the
bus time (0..1). On a machine shared with other work read wall p99 figures as upper bounds.
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import io
import json
import logging
import os
import platform
import pstats
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import can  # noqa: E402
import numpy as np  # noqa: E402

from hal import codec  # noqa: E402
from hal.busload import bus_load  # noqa: E402
from hal.description import RobotDescription, load_description  # noqa: E402
from hal.driver import ActuatorDriver  # noqa: E402
from hal.sim.bank import BankConfig, SimBank  # noqa: E402
from hal.sim.inprocess import bank_thread  # noqa: E402
from hal.timing import sleep_until  # noqa: E402
from hal.transport import TransportConfig, close_buses, open_buses  # noqa: E402
from hal.types import JointCommand, JointMode  # noqa: E402
from tools.bench_common import (  # noqa: E402
    check_robot,
    process_cpu_s,
    stats_ms,
    thread_cpu_s,
    write_json_line,
)

MACHINE = f"{platform.machine()}, {os.cpu_count()} CPUs"
"""The machine the figures are taken on (printed and in the JSON beside the load average)."""
TARGET_CODEC_US = 5.0
TARGET_DRIVER_MS = 0.3
TARGET_LOCKSTEP_RTF = 5.0
FD_DATA_BITRATE = 5_000_000


# ---------------------------------------------------------------------------------------------
# Small helpers


def _virtual_cfg(tag: str) -> TransportConfig:
    return TransportConfig("virtual", channel_prefix=f"bench-{tag}-{uuid.uuid4().hex[:8]}-")


def stand_command(desc: RobotDescription) -> tuple[JointCommand, np.ndarray]:
    """The joint-PD standing command (constant) and its reference configuration (pinocchio).

    Uses :class:`wbc.joint_pd.JointPdStand` at the model's standing height, as
    ``deploy/run_robot --sim`` does.
    """
    from wbc.joint_pd import JointPdStand
    from wbc.model import build_model

    rm = build_model(desc)
    q_ref = rm.stand_at_height(rm.standing_height_m())
    ctrl = JointPdStand(rm, q_ref, list(rm.foot_contact_frame_ids))
    return ctrl.command(), q_ref


def _stand_bank_config(q_ref: np.ndarray, mode: str, rate_hz: float) -> BankConfig:
    return BankConfig(mode=mode, control_rate_hz=rate_hz,  # type: ignore[arg-type]
                      initial_base_height_m=float(q_ref[2]) + 0.002,
                      initial_q_joints_rad=tuple(float(x) for x in q_ref[7:]))


# ---------------------------------------------------------------------------------------------
# 1. codec


def bench_codec_section(n: int) -> dict[str, float]:
    """Codec µs per frame (this codec and cantools) and the cantools/codec ratios."""
    r = dict(codec.bench_codec(n))
    for frame in ("command", "state"):
        for op in ("encode", "decode"):
            r[f"ratio_{frame}_{op}"] = r[f"cantools_{frame}_{op}_us"] / r[f"{frame}_{op}_us"]
    return r


# ---------------------------------------------------------------------------------------------
# 2. driver CPU per tick (untimed responder)


@dataclass
class _Responder:
    """A sim bank on the peer buses answering every command set (not timed)."""

    bank: SimBank

    def answer(self) -> None:
        self.bank.poll()  # takes the 12 commands (echo counters)
        self.bank.send_states()  # 3 IMU + 12 STATE frames into the driver's queues


def _driver_rig(desc: RobotDescription, tag: str, clock: Callable[[], float] = time.monotonic
                ) -> tuple[ActuatorDriver, _Responder, list[dict[str, can.BusABC]]]:
    cfg = _virtual_cfg(tag)
    drv_buses = open_buses(desc, cfg)
    peer_buses = open_buses(desc, cfg)
    bank = SimBank(desc, peer_buses, BankConfig())
    return ActuatorDriver(desc, drv_buses, clock=clock), _Responder(bank), [drv_buses,
                                                                            peer_buses]


def _transport_only(desc: RobotDescription, buses: Mapping[str, can.BusABC], resp: _Responder,
                    cmd: JointCommand, ticks: int) -> dict[str, Any]:
    """python-can's share of a tick: 12 ``send`` + draining 15 frames with ``recv(0)``.

    The same frames as the driver's, sent and received on the driver's buses without the
    driver (no clamp, accounting or decoding); wall time [ms] per tick.
    """
    msgs = [(a.bus, can.Message(arbitration_id=codec.command_id(a.node_id), is_extended_id=False,
                                data=codec.encode_command(
                                    int(cmd.mode[a.joint_index]), float(cmd.q_ref[a.joint_index]),
                                    0.0, float(cmd.tau_ff[a.joint_index]),
                                    float(cmd.kp[a.joint_index]), float(cmd.kd[a.joint_index]),
                                    k & 0xF), is_fd=desc.can.fd))
            for k, a in enumerate(desc.can.actuators)]
    per = []
    for _ in range(ticks):
        t0 = time.perf_counter()
        for name, msg in msgs:
            buses[name].send(msg, timeout=0.001)
        t1 = time.perf_counter()
        resp.answer()
        t2 = time.perf_counter()
        for bus in buses.values():
            while bus.recv(0.0) is not None:
                pass
        t3 = time.perf_counter()
        per.append((t1 - t0) + (t3 - t2))
    return stats_ms(per, mean=True)


def bench_driver_tick(desc: RobotDescription, cmd: JointCommand, ticks: int,
                      warmup: int = 100, profile: bool = False) -> dict[str, Any]:
    """Driver CPU and wall time per tick: ``send`` (12 frames) + ``receive(0)`` (12 + 3 frames).

    Returns medians / p99 in [ms] of the sum of both calls, each call's median, the driver's
    frame counters (a valid run has no lost, late or malformed frame) and, with ``profile``,
    the cProfile listing of the timed calls only (``profile_text``).
    """
    drv, resp, buses = _driver_rig(desc, "tick")
    pr = cProfile.Profile() if profile else None
    try:
        wall_send, wall_recv, cpu = [], [], []
        for k in range(warmup + ticks):
            c0 = time.process_time()
            t0 = time.perf_counter()
            drv.send(cmd)
            t1 = time.perf_counter()
            c1 = time.process_time()
            resp.answer()
            c2 = time.process_time()
            t2 = time.perf_counter()
            drv.receive(0.0)
            t3 = time.perf_counter()
            c3 = time.process_time()
            if k >= warmup:
                wall_send.append(t1 - t0)
                wall_recv.append(t3 - t2)
                cpu.append((c1 - c0) + (c3 - c2))
        counters = drv.counters.as_dict()
        transport = _transport_only(desc, drv.buses, resp, cmd, ticks)
        prof_text = ""
        if pr is not None:
            for _ in range(min(ticks, 1000)):
                pr.enable()
                drv.send(cmd)
                pr.disable()
                resp.answer()
                pr.enable()
                drv.receive(0.0)
                pr.disable()
            s = io.StringIO()
            pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(20)
            prof_text = s.getvalue()
    finally:
        for b in buses:
            close_buses(b)
    wall = np.add(wall_send, wall_recv)
    total_ticks = warmup + ticks
    out: dict[str, Any] = {
        "ticks": ticks,
        "frames_per_tick": {"sent": 12, "received": 15},
        "wall": stats_ms(wall, mean=True),
        "cpu": stats_ms(cpu, mean=True),
        "send_wall_median_ms": float(np.median(wall_send) * 1e3),
        "receive_wall_median_ms": float(np.median(wall_recv) * 1e3),
        "transport_only": transport,
        "hal_share_median_ms": float(np.median(wall) * 1e3) - transport["median_ms"],
        "target_ms": TARGET_DRIVER_MS,
        "meets_target": bool(np.median(wall) * 1e3 <= TARGET_DRIVER_MS),
        "valid": bool(counters["lost"] == 0 and counters["late"] == 0
                      and counters["malformed"] == 0
                      and counters["state_frames"] == 12 * total_ticks
                      and counters["imu_frames"] == 3 * total_ticks),
        "counters": {k: counters[k] for k in ("tx_frames", "rx_frames", "state_frames",
                                               "imu_frames", "lost", "late", "malformed")},
    }
    if profile:
        out["profile_text"] = prof_text
    return out


def bench_measured_load(desc: RobotDescription, cmd: JointCommand, rate_hz: float,
                        duration_s: float = 1.5) -> dict[str, float]:
    """Bus loads the driver's meter reports after ``duration_s`` of ticks at ``rate_hz``.

    The driver's injected clock advances one control period per tick (the meter's 1 s window
    then holds exactly ``rate_hz`` ticks of frames, whatever the CPU speed).
    """
    now = [0.0]
    drv, resp, buses = _driver_rig(desc, f"load{int(rate_hz)}", clock=lambda: now[0])
    try:
        for _ in range(round(duration_s * rate_hz)):
            drv.send(cmd)
            resp.answer()
            drv.receive(0.0)
            now[0] += 1.0 / rate_hz
        return {b: float(v) for b, v in drv.bus_load().items()}
    finally:
        for b in buses:
            close_buses(b)


# ---------------------------------------------------------------------------------------------
# 3. round trips and realtime driving (shared by the in-process and cross-process cases)


def enable_driver(drv: ActuatorDriver, n: int) -> None:
    """Take the first states, send damping, enable every actuator (as ``run_robot`` does)."""
    drv.receive(timeout_s=0.5)
    drv.send(JointCommand.damping(n))
    drv.enable(timeout_s=5.0)


def drive_lockstep(drv: ActuatorDriver, cmd: JointCommand, ticks: int, warmup: int = 50
                   ) -> dict[str, Any]:
    """Round trips against a lockstep bank: send, then wait until all 12 states are back.

    Returns the round-trip wall time [ms] (median / p99 of ticks in which every actuator
    answered), the driver thread's CPU per tick [ms] over the same calls (waiting in
    ``receive`` polls the buses, so this is more than section 2's figure), and its counters.
    """
    rtt, cpu = [], []
    incomplete = 0
    for k in range(warmup + ticks):
        lost0 = int(drv.counters.lost.sum())
        c0 = time.thread_time()
        t0 = time.perf_counter()
        drv.send(cmd)
        drv.receive(timeout_s=1.0)
        t1 = time.perf_counter()
        c1 = time.thread_time()
        if k < warmup:
            continue
        if int(drv.counters.lost.sum()) != lost0:
            incomplete += 1
            continue
        rtt.append(t1 - t0)
        cpu.append(c1 - c0)
    drv.send_stop()
    c = drv.counters.as_dict()
    return {"ticks": ticks, "round_trip": stats_ms(rtt, mean=True),
            "driver_cpu": stats_ms(cpu, mean=True),
            "incomplete_ticks": incomplete,
            "counters": {k: c[k] for k in ("tx_frames", "rx_frames", "rx_own_echo",
                                           "state_frames", "lost", "late", "malformed")}}


def drive_realtime(drv: ActuatorDriver, cmd: JointCommand, rate_hz: float, duration_s: float
                   ) -> dict[str, Any]:
    """Drive at ``rate_hz`` on an absolute schedule for ``duration_s``: receive(0), send.

    Returns the driver's overruns (ticks that started more than a period late; the schedule
    is not reset, so a stall makes the following ticks run back to back until caught up), its
    thread's CPU per tick [ms], its counters and the bus loads its meter measured (wall-clock
    window, the last second).
    """
    period = 1.0 / rate_hz
    n = round(duration_s * rate_hz)
    overruns = 0
    c0 = time.thread_time()
    t0 = time.monotonic()
    for k in range(n):
        target = t0 + k * period
        if time.monotonic() - target > period:
            overruns += 1
        drv.receive(0.0)
        drv.send(cmd)
        sleep_until(target + period)
    wall = time.monotonic() - t0
    cpu = time.thread_time() - c0
    loads = {b: float(v) for b, v in drv.bus_load().items()}
    drv.send_stop()
    c = drv.counters.as_dict()
    return {"ticks": n, "driven_wall_s": wall, "driver_cpu_per_tick_ms": 1e3 * cpu / max(n, 1),
            "driver_overruns": overruns, "bus_load": loads,
            "counters": {k: c[k] for k in ("tx_frames", "rx_frames", "state_frames", "lost",
                                           "late", "malformed", "imu_lost")}}


def bench_roundtrip_virtual(desc: RobotDescription, cmd: JointCommand, q_ref: np.ndarray,
                            ticks: int) -> dict[str, Any]:
    """Round trip over ``virtual`` with a lockstep bank (400 Hz) in a thread of this process."""
    cfg = _virtual_cfg("rtt")
    bank_buses, drv_buses = open_buses(desc, cfg), open_buses(desc, cfg)
    try:
        bank = SimBank(desc, bank_buses, _stand_bank_config(q_ref, "lockstep", 400.0))
        with bank_thread(bank, name="bench-sim-bank") as th:
            drv = ActuatorDriver(desc, drv_buses)
            enable_driver(drv, desc.n_joints)
            p0, cpu0 = bank.counters.periods, thread_cpu_s(th)
            r = drive_lockstep(drv, cmd, ticks)
            cpu1, p1 = thread_cpu_s(th), bank.counters.periods
        r["lockstep_timeouts"] = bank.counters.lockstep_timeouts
        r["bank_cpu_per_period_ms"] = 1e3 * (cpu1 - cpu0) / max(p1 - p0, 1)
        return r
    finally:
        close_buses(drv_buses)
        close_buses(bank_buses)


def bench_realtime_virtual(desc: RobotDescription, cmd: JointCommand, q_ref: np.ndarray,
                           rate_hz: float, duration_s: float) -> dict[str, Any]:
    """Realtime bank at ``rate_hz`` in a thread, the driver at the same rate in this thread.

    Both share one interpreter (and its GIL), so this is a harder case than two processes.
    """
    cfg = _virtual_cfg("rt")
    bank_buses, drv_buses = open_buses(desc, cfg), open_buses(desc, cfg)
    try:
        bank = SimBank(desc, bank_buses, _stand_bank_config(q_ref, "realtime", rate_hz))
        with bank_thread(bank, name="bench-sim-bank") as th:
            drv = ActuatorDriver(desc, drv_buses)
            enable_driver(drv, desc.n_joints)
            p0, late0 = bank.counters.periods, bank.counters.late_periods
            bank.counters.max_lateness_s = 0.0  # count from the driven phase on
            cpu0 = thread_cpu_s(th)
            r = drive_realtime(drv, cmd, rate_hz, duration_s)
            cpu1 = thread_cpu_s(th)
            periods = bank.counters.periods - p0
            late = bank.counters.late_periods - late0
            max_late = bank.counters.max_lateness_s
        r.update({"rate_hz": rate_hz, "bank_periods": periods, "late_periods": late,
                  "late_fraction": late / max(periods, 1), "max_lateness_ms": 1e3 * max_late,
                  "bank_cpu_per_period_ms": 1e3 * (cpu1 - cpu0) / max(periods, 1),
                  "sim_over_wall": periods / rate_hz / r["driven_wall_s"]})
        return r
    finally:
        close_buses(drv_buses)
        close_buses(bank_buses)


# ---------------------------------------------------------------------------------------------
# udp_multicast across two processes in a private network namespace


def _udp_driver_main(args: argparse.Namespace) -> int:
    """Helper mode (inside the namespace): wait for the bank, drive it, write JSON to --out."""
    desc = load_description(args.robot)
    cmd, _ = stand_command(desc)
    buses = open_buses(desc, TransportConfig("udp_multicast", fd=desc.can.fd))
    try:
        if args.ready_file is not None:
            args.ready_file.write_text("ready\n")
        if args.wait_file is not None:
            deadline = time.monotonic() + 60.0
            while not args.wait_file.exists():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{args.wait_file} did not appear within 60 s")
                time.sleep(0.01)
        drv = ActuatorDriver(desc, buses)
        enable_driver(drv, desc.n_joints)
        if args.pace == "lockstep":
            r = drive_lockstep(drv, cmd, args.ticks)
        else:
            r = drive_realtime(drv, cmd, args.rate, args.rt_duration)
    finally:
        close_buses(buses)
    args.out.write_text(json.dumps(r))
    return 0


def _wait_file(path: Path, procs: Sequence[subprocess.Popen[bytes]], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{p.args!r} exited with code {p.returncode} early")
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path.name} did not appear within {timeout_s:.0f} s")
        time.sleep(0.02)


def _stop_proc(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def bench_udp(args: argparse.Namespace, pace: str) -> dict[str, Any]:
    """Driver and ``python -m hal.sim`` as two processes over udp_multicast in a namespace.

    ``pace="lockstep"``: round trips at 400 Hz lockstep; ``"realtime"``: the bank in realtime
    at ``--rt-rate`` for ``--rt-duration`` with the driver answering at the same rate. The
    namespace is deleted on every exit path. Returns ``{"skipped": reason}`` when namespaces
    cannot be made here.
    """
    from hal.netns import NetNamespace, netns_unavailable_reason

    reason = netns_unavailable_reason()
    if reason:
        return {"skipped": f"udp_multicast needs a private network namespace: {reason}"}
    rate = 400.0 if pace == "lockstep" else args.rt_rate
    work = Path(tempfile.mkdtemp(prefix="bench-hal-"))
    drv_ready, bank_ready = work / "driver-ready", work / "bank-ready"
    out, summary = work / "driver.json", work / "bank.json"
    bank_log = work / "bank.log"
    procs: list[subprocess.Popen[bytes]] = []
    ns = NetNamespace()
    try:
        # the driver process first: its imports must not compete with the realtime bank
        procs.append(subprocess.Popen(ns.command([
            sys.executable, str(Path(__file__).resolve()), "--_udp-driver", "--robot",
            args.robot, "--pace", pace, "--ticks", str(args.rtt_ticks), "--rate", str(rate),
            "--rt-duration", str(args.rt_duration), "--out", str(out), "--ready-file",
            str(drv_ready), "--wait-file", str(bank_ready)]), cwd=REPO))
        _wait_file(drv_ready, procs, 60.0)
        procs.append(subprocess.Popen(ns.command([
            sys.executable, "-m", "hal.sim", "--robot", args.robot, "--interface",
            "udp_multicast", "--mode", pace, "--rate", str(rate), "--ready-file",
            str(bank_ready), "--summary", str(summary)]), cwd=REPO,
            stderr=bank_log.open("wb")))
        _wait_file(bank_ready, procs, 60.0)
        t_ready = time.monotonic()
        cpu_ready = process_cpu_s(procs[1].pid)  # `ip netns exec` execs: same pid
        timeout = 60.0 + (args.rtt_ticks * 0.05 if pace == "lockstep" else args.rt_duration)
        code = procs[0].wait(timeout)
        cpu_end = process_cpu_s(procs[1].pid)
        t_end = time.monotonic()
        if code != 0:
            tail = bank_log.read_text(errors="replace")[-2000:]
            raise RuntimeError(f"udp driver process exited with code {code}; bank log:\n{tail}")
        _stop_proc(procs[1])
        r: dict[str, Any] = json.loads(out.read_text())
        bank = json.loads(summary.read_text())
        bc = bank["counters"]
        r["bank_periods"] = bc["periods"]
        r["lockstep_timeouts"] = bc["lockstep_timeouts"]
        r["bank_cpu_per_period_ms"] = 1e3 * (cpu_end - cpu_ready) / max(bc["periods"], 1)
        if pace == "realtime":  # counted from the bank's start (enable phase included)
            r.update({"rate_hz": rate, "late_periods": bc["late_periods"],
                      "late_fraction": bc["late_periods"] / max(bc["periods"], 1),
                      "max_lateness_ms": 1e3 * bc["max_lateness_s"],
                      "sim_over_wall": bc["periods"] / rate / (t_end - t_ready)})
        return r
    finally:
        for p in reversed(procs):
            _stop_proc(p)
        ns.delete()
        shutil.rmtree(work, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# 4. lockstep sim speed


def bench_lockstep(desc: RobotDescription, cmd: JointCommand, q_ref: np.ndarray,
                   periods: int, rate_hz: float = 400.0, warmup: int = 50) -> dict[str, Any]:
    """Lockstep speed: ``advance`` + ``send_states`` with no peer on the buses.

    The stand command is applied to the actuator models directly between periods (not timed),
    so the robot stands as in the closed loop. Returns physics steps per second, control
    periods per second and the real-time factor (sim time / wall time).
    """
    buses = open_buses(desc, _virtual_cfg("lockstep"))
    try:
        bank = SimBank(desc, buses, _stand_bank_config(q_ref, "lockstep", rate_hz))
        act = bank.actuators
        act.control(codec.ControlCode.ENABLE, 1, bank.t_s)
        per, cpu = [], []
        for k in range(warmup + periods):
            counter = (k + 1) & 0xF
            for j in range(desc.n_joints):
                act.apply_command(j, codec.CommandFields(
                    JointMode(int(cmd.mode[j])), float(cmd.q_ref[j]), float(cmd.dq_ref[j]),
                    float(cmd.tau_ff[j]), float(cmd.kp[j]), float(cmd.kd[j]), counter),
                    bank.t_s)
            c0 = time.process_time()
            t0 = time.perf_counter()
            bank.advance()
            bank.send_states()
            t1 = time.perf_counter()
            c1 = time.process_time()
            if k >= warmup:
                per.append(t1 - t0)
                cpu.append(c1 - c0)
        wall = float(np.sum(per))
        sub = bank.config.substeps
        sim_s = periods / rate_hz
        return {"rate_hz": rate_hz, "physics_dt_s": bank.config.physics_dt_s, "substeps": sub,
                "periods": periods, "period": stats_ms(per, mean=True),
                "period_cpu": stats_ms(cpu, mean=True),
                "physics_steps_per_s": periods * sub / wall,
                "periods_per_s": periods / wall,
                "real_time_factor": sim_s / wall,
                "real_time_factor_cpu": sim_s / float(np.sum(cpu)),
                "real_time_factor_median": 1.0 / (rate_hz * float(np.median(per))),
                "target_rtf": TARGET_LOCKSTEP_RTF,
                "meets_target": bool(sim_s / wall >= TARGET_LOCKSTEP_RTF),
                "base_height_range_mm": 1e3 * (bank.max_base_height_m - bank.min_base_height_m)
                if periods / rate_hz > bank.config.settle_s else None}
    finally:
        close_buses(buses)


# ---------------------------------------------------------------------------------------------
# 5. computed bus load


def computed_bus_load(desc: RobotDescription, rates_hz: Sequence[float]) -> dict[str, Any]:
    """Worst-case bus loads per tick rate: a leg bus and the IMU bus, classic and CAN FD.

    A leg bus carries 3 commands + 3 states per tick, the IMU bus 3 frames, all 8 bytes; classic
    at the description's bit rate (1 Mbit/s), CAN FD at 1 Mbit/s nominal and 5 Mbit/s data.
    """
    leg = max(len(b.actuators) for b in desc.can.buses) * 2
    out: dict[str, Any] = {"leg_frames_per_tick": leg, "imu_frames_per_tick": 3}
    nominal = float(desc.can.bitrate_bps)
    for rate in rates_hz:
        out[f"{rate:g}"] = {
            "classic_leg": bus_load(leg * rate, 8, nominal),
            "classic_imu": bus_load(3 * rate, 8, nominal),
            "fd_leg": bus_load(leg * rate, 8, nominal, fd=True, data_bitrate=FD_DATA_BITRATE),
            "fd_imu": bus_load(3 * rate, 8, nominal, fd=True, data_bitrate=FD_DATA_BITRATE),
        }
    return out


# ---------------------------------------------------------------------------------------------
# the whole benchmark


def run_benchmark(args: argparse.Namespace) -> dict[str, Any]:
    """Run every section; return the figures (JSON-able)."""
    desc = load_description(args.robot)
    cmd, q_ref = stand_command(desc)
    t_start = time.perf_counter()
    res: dict[str, Any] = {
        "date": datetime.date.today().isoformat(),
        "machine": MACHINE,
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_start": os.getloadavg()[0],
        "python": platform.python_version(),
        "can.__version__": can.__version__,
        "params": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                   if k not in ("out", "ready_file", "wait_file", "udp_driver", "pace", "rate")},
    }
    res["codec"] = bench_codec_section(args.codec_n)
    res["driver_tick"] = bench_driver_tick(desc, cmd, args.ticks, profile=args.profile)
    res["round_trip"] = {"virtual": bench_roundtrip_virtual(desc, cmd, q_ref, args.rtt_ticks)}
    res["round_trip"]["udp_multicast"] = (
        {"skipped": "--quick / --no-udp"} if args.no_udp else bench_udp(args, "lockstep"))
    res["sim_lockstep"] = bench_lockstep(desc, cmd, q_ref, args.lockstep_periods)
    res["sim_realtime"] = {
        "virtual_in_process": bench_realtime_virtual(desc, cmd, q_ref, args.rt_rate,
                                                     args.rt_duration),
        "udp_multicast": ({"skipped": "--quick / --no-udp"} if args.no_udp
                          else bench_udp(args, "realtime")),
    }
    res["bus_load"] = {
        "computed": computed_bus_load(desc, (400.0, 1000.0)),
        "measured": {f"{r:g}": bench_measured_load(desc, cmd, r) for r in (400.0, 1000.0)},
    }
    res["elapsed_s"] = time.perf_counter() - t_start
    return res


# ---------------------------------------------------------------------------------------------
# output


def _f(x: Any, fmt: str = ".3f") -> str:
    return format(x, fmt) if isinstance(x, int | float) else str(x)


def format_table(r: Mapping[str, Any]) -> str:
    """Human-readable report of :func:`run_benchmark`'s figures."""
    lines = [f"hal benchmark, {r['date']}, {r['machine']} (python {r['python']}, "
             f"python-can {r['can.__version__']}; load average at start "
             f"{r['load_average_1min_at_start']:.1f})", ""]
    c = r["codec"]
    lines += ["1. codec [µs per frame]        prong   cantools   ratio",
              *(f"   {fr:7s} {op:6s}           {c[f'{fr}_{op}_us']:6.2f}   "
                f"{c[f'cantools_{fr}_{op}_us']:8.2f}   {c[f'ratio_{fr}_{op}']:5.1f}x"
                for fr in ("command", "state") for op in ("encode", "decode")),
              f"   target <= {TARGET_CODEC_US} µs each way", ""]
    d = r["driver_tick"]
    lines += [f"2. driver per tick (12 sent + 12 states + 3 IMU received, {d['ticks']} ticks, "
              f"virtual buses)",
              f"   wall: median {d['wall']['median_ms']:.3f} ms, p99 {d['wall']['p99_ms']:.3f}"
              f" ms   (send {d['send_wall_median_ms']:.3f}, receive "
              f"{d['receive_wall_median_ms']:.3f})",
              f"   of which python-can's virtual bus alone (12 send + 15 recv): median "
              f"{d['transport_only']['median_ms']:.3f} ms, so hal's own code "
              f"{d['hal_share_median_ms']:.3f} ms",
              f"   CPU:  median {d['cpu']['median_ms']:.3f} ms, p99 {d['cpu']['p99_ms']:.3f} ms"
              f"   target <= {TARGET_DRIVER_MS} ms: {'met' if d['meets_target'] else 'MISSED'};"
              f" frames valid: {d['valid']}", ""]
    lines.append("3. round trip send -> all 12 states back (lockstep 400 Hz, includes one "
                 "period of physics)")
    for name, rt in r["round_trip"].items():
        if "skipped" in rt:
            lines.append(f"   {name:14s} skipped: {rt['skipped']}")
            continue
        s = rt["round_trip"]
        lines.append(f"   {name:14s} p50 {s['median_ms']:.3f} ms, p99 {s['p99_ms']:.3f} ms, "
                     f"max {s['max_ms']:.2f} ms ({s['n']} ticks, incomplete "
                     f"{rt['incomplete_ticks']})")
        lines.append(f"      driver thread CPU median {rt['driver_cpu']['median_ms']:.3f} ms/tick"
                     f" (waiting polls included), bank CPU "
                     f"{rt.get('bank_cpu_per_period_ms', float('nan')):.3f} ms/period")
    s = r["sim_lockstep"]
    lines += ["", f"4. sim bank lockstep at {s['rate_hz']:g} Hz ({s['substeps']} x "
                  f"{s['physics_dt_s'] * 1e3:g} ms steps, no peer): "
                  f"{s['physics_steps_per_s']:.0f} physics steps/s, "
                  f"{s['periods_per_s']:.0f} periods/s, real-time factor "
                  f"{s['real_time_factor']:.1f}x (target >= {TARGET_LOCKSTEP_RTF:g}x: "
                  f"{'met' if s['meets_target'] else 'MISSED'}; from CPU time "
                  f"{s['real_time_factor_cpu']:.1f}x, at the median period "
                  f"{s['real_time_factor_median']:.1f}x)",
              f"   period median {s['period']['median_ms']:.3f} ms, p99 "
              f"{s['period']['p99_ms']:.3f} ms (CPU median {s['period_cpu']['median_ms']:.3f}"
              f" ms)"]
    for name, rt in r["sim_realtime"].items():
        if "skipped" in rt:
            lines.append(f"   realtime {name}: skipped: {rt['skipped']}")
            continue
        lines.append(f"   realtime {rt['rate_hz']:g} Hz, {name}: {rt['late_periods']} late "
                     f"periods of {rt['bank_periods']} ({100 * rt['late_fraction']:.2f} %), max "
                     f"lateness {rt['max_lateness_ms']:.2f} ms, sim/wall "
                     f"{rt['sim_over_wall']:.2f}")
        lines.append(f"      bank CPU {rt['bank_cpu_per_period_ms']:.3f} ms/period, driver CPU "
                     f"{rt['driver_cpu_per_tick_ms']:.3f} ms/tick, driver overruns "
                     f"{rt['driver_overruns']} of {rt['ticks']}; states lost "
                     f"{rt['counters']['lost']}, late {rt['counters']['late']} (free-running "
                     f"bank: phase-dependent)")
    bl = r["bus_load"]
    lines += ["", "5. bus load [% of bus time]   classic leg  classic IMU   FD leg   FD IMU   "
                  "measured (driver meter)"]
    for rate in ("400", "1000"):
        cb = bl["computed"][rate]
        m = bl["measured"][rate]
        meas = ", ".join(f"{b} {100 * v:.1f}" for b, v in m.items())
        lines.append(f"   {rate:>4s} Hz computed          {100 * cb['classic_leg']:6.1f}"
                     f"       {100 * cb['classic_imu']:6.1f}   {100 * cb['fd_leg']:6.1f}"
                     f"   {100 * cb['fd_imu']:6.1f}   {meas}")
    for name, rt in r["sim_realtime"].items():
        if "bus_load" in rt:
            meas = ", ".join(f"{b} {100 * v:.1f}" for b, v in rt["bus_load"].items())
            lines.append(f"   realtime {rt['rate_hz']:g} Hz {name} (wall clock, meter): {meas}")
    lines += ["", f"elapsed {r['elapsed_s']:.1f} s"]
    if "profile_text" in d:
        lines += ["", "driver tick profile (timed calls only):", d["profile_text"]]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# command line


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line arguments (``--quick`` shrinks every size and skips udp_multicast)."""
    p = argparse.ArgumentParser(prog="tools/bench_hal.py", description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="anymal_b", help="description name or TOML path")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--ticks", type=int, default=3000, help="driver ticks timed (section 2)")
    p.add_argument("--codec-n", type=int, default=20000, help="calls per codec timing")
    p.add_argument("--rtt-ticks", type=int, default=2000, help="round trips per transport")
    p.add_argument("--lockstep-periods", type=int, default=2000, help="lockstep periods timed")
    p.add_argument("--rt-rate", type=float, default=1000.0, help="realtime bank rate [Hz]")
    p.add_argument("--rt-duration", type=float, default=5.0, help="realtime run [s]")
    p.add_argument("--no-udp", action="store_true", help="skip the udp_multicast cases")
    p.add_argument("--quick", action="store_true",
                   help="tiny sizes for tests (implies --no-udp; figures not meaningful)")
    p.add_argument("--profile", action="store_true", help="print a cProfile of the driver tick")
    # helper mode: the driver process inside the network namespace
    p.add_argument("--_udp-driver", dest="udp_driver", action="store_true",
                   help=argparse.SUPPRESS)
    p.add_argument("--pace", choices=("lockstep", "realtime"), default="lockstep",
                   help=argparse.SUPPRESS)
    p.add_argument("--rate", type=float, default=400.0, help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--wait-file", type=Path, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.quick:
        args.no_udp = True
        args.codec_n = min(args.codec_n, 200)
        args.rtt_ticks = min(args.rtt_ticks, args.ticks)
        args.lockstep_periods = min(args.lockstep_periods, args.ticks)
        args.rt_duration = min(args.rt_duration, 0.2)
    for name in ("ticks", "codec_n", "rtt_ticks", "lockstep_periods"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if not (args.rt_rate > 0 and args.rt_duration > 0):
        p.error("--rt-rate and --rt-duration must be > 0")
    if args.udp_driver and args.out is None:
        p.error("--_udp-driver needs --out")
    check_robot(p, args.robot)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (or the udp helper mode) and print the figures."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.udp_driver:
        return _udp_driver_main(args)
    res = run_benchmark(args)
    if args.json:
        res["driver_tick"].pop("profile_text", None)
        write_json_line(res)
    else:
        print(format_table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
