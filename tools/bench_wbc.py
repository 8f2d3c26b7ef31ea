"""Benchmark the whole-body controller: tick time per trial phase, split by stage, and memory.

Run ``.venv/bin/python tools/bench_wbc.py`` (tables) or ``... --json`` (the same figures as one
JSON object on the last line); ``--quick`` runs every part short (seconds, not minutes);
``--out FILE`` also appends the JSON object as one line to ``FILE``. Every figure is measured
when the script runs:

1. ``closed_loop``: the paper's prong trial (the default script) run by the robot process's
   composition root, :class:`deploy.runtime.RobotRuntime`, over in-process python-can virtual
   buses with the MuJoCo sim bank in a thread, in lockstep (the bus paces the loop), once per
   HQP backend. The figures come from the tick records (:class:`deploy.tick.TickRecord`): each
   tick is attributed to the phase its targets were built for (STAND, LOWER_TO_PRONGS,
   ON_PRONGS, FREE_FRONT_LEGS, PLACE_FEET, LEAN_FREE_LEFT_LEGS, RISE) and split into the
   tick's stages ``estimate``, ``supervise`` (pre- and post-check), ``control`` (phase targets,
   controller, command), ``send`` and ``receive`` (bus drain, which in lockstep includes waiting
   for the sim's physics) (``TickRecord.stage_s``), the controller's ``model`` (pinocchio
   terms), ``build`` (tasks and levels) and ``solve`` (HQP) (``WbcOutput.times_s``),
   ``controller`` = model + build + solve, ``tick`` (the whole tick without the bus wait) and
   ``loop_cpu`` (the loop thread's CPU time per tick: the tick and the receive's polling, not
   its waiting). Per run: controller time, wall time and CPU time of this process (and of each
   of its threads), and the real-time factor against both. The sim thread competes for the
   GIL, so the per-tick figures are upper bounds.
2. ``replay``: the recorded ``(q, v, targets)`` of the first closed-loop run replayed through a
   fresh :meth:`wbc.controller.WholeBodyController.compute` per backend, in order (warm starts
   as in the loop), with no sim thread: the controller figures to compare with the targets
   (``TARGETS_MS``), plus the thread's CPU time per call (``compute_cpu``, which preemption
   by other work on the machine does not inflate). The recordings are frozen out of the garbage
   collector's scans (``gc.freeze``) during the replays.
3. ``replay_tick``: the recorded bus readings (joint states, IMU) replayed through a fresh
   :class:`RobotRuntime` whose actuators are a :class:`hal.actuator_bus.ReplayActuatorBus`
   (estimate -> supervise -> phases -> controller -> command, ticks back to back), no sim
   thread: the whole tick without the bus I/O.
4. ``tsid``: TSID on the same model and standing task, or a skip message when ``tsid`` is not
   importable (pip builds it from source in about 15 minutes; this bench never installs it).
5. ``memory``: resident set size [MB] (psutil) at the bench's start, at the start and end of a
   long closed-loop run repeating the trial (``--minutes``), its maximum, and its growth
   [MB/min] (least-squares slope of samples taken every few seconds, first 20 % dropped).
6. ``yardstick``: a fixed pure-Python loop timed at the start and at the end
   (:func:`tools.bench_common.yardstick`): divide a figure by its ``min_ms`` to compare runs of
   different days.

Times are wall [ms] from ``time.perf_counter``, as median / p99 / max. The load average is
recorded with the figures; on a machine shared with other work read p99 and max as upper
bounds.
"""

from __future__ import annotations

import argparse
import datetime
import gc
import json
import logging
import math
import os
import platform
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import psutil  # noqa: E402

from deploy.runtime import RobotRuntime, RuntimeConfig  # noqa: E402
from deploy.tick import TickRecord  # noqa: E402
from hal.actuator_bus import ReplayActuatorBus  # noqa: E402
from hal.description import RobotDescription, load_description  # noqa: E402
from hal.types import ImuSample, JointState  # noqa: E402
from tools.bench_common import (  # noqa: E402
    by_group,
    check_out_dir,
    cpu_by_thread,
    cpu_delta,
    fmt_stats,
    fmt_yardstick,
    format_table,
    loadavg,
    process_cpu_s,
    stats_ms,
    write_json_line,
    yardstick,
)
from wbc.controller import PhaseTargets, WholeBodyController  # noqa: E402
from wbc.model import build_model  # noqa: E402
from wbc.phases import Phase, PhaseConfig  # noqa: E402
from wbc.script import ScriptStep, default_script  # noqa: E402

PHASES = tuple(p.value for p in (Phase.STAND, Phase.LOWER_TO_PRONGS, Phase.ON_PRONGS,
                                 Phase.FREE_FRONT_LEGS, Phase.PLACE_FEET,
                                 Phase.LEAN_FREE_LEFT_LEGS, Phase.RISE))
BACKENDS = ("daqp", "proxsuite")
RATE_HZ = 400.0
TARGETS_MS = {"controller": {"median_ms": 0.5, "p99_ms": 1.0},
              "tick": {"median_ms": 1.0, "p99_ms": 2.0}}
"""Targets, every phase: controller (model + build + solve) and tick."""
MACHINE = f"{platform.machine()}, {os.cpu_count()} CPUs"
"""The machine the figures are taken on (printed and in the JSON beside the load average)."""
TRIAL_S = 45.0
"""Controller time bound of each closed-loop run [s] (the default trial ends before it)."""
QUICK = {"seconds": 3.0, "minutes": 0.1, "tsid_ticks": 100}
"""Sizes of ``--quick``: every part runs, in seconds rather than minutes."""

_perf = time.perf_counter
log = logging.getLogger("bench_wbc")


# --------------------------------------------------------------------------------------------
# Statistics


def by_phase(phases: Sequence[str], columns: dict[str, Sequence[float] | np.ndarray]
             ) -> dict[str, dict[str, Any]]:
    """Group per-tick durations [s] by phase: ``{phase: {column: stats_ms, "ticks": n}}``."""
    return by_group(phases, columns, PHASES)


# --------------------------------------------------------------------------------------------
# Recording the closed loop

COLUMNS = ("estimate", "supervise", "control", "send", "receive", "model", "build", "solve",
           "tick", "loop_cpu")
"""Per-tick figures [s] kept from each tick record (see the module docstring)."""


@dataclass
class Record:
    """What one run of the runtime recorded, per tick with a controller output."""

    backend: str
    script: tuple[ScriptStep, ...] | None = None
    """The script run (None: the default trial)."""
    phase: list[str] = field(default_factory=list)
    columns: dict[str, list[float]] = field(
        default_factory=lambda: {c: [] for c in COLUMNS})
    compute_inputs: list[tuple[np.ndarray, np.ndarray, PhaseTargets]] = field(
        default_factory=list)
    readings: list[tuple[JointState, ImuSample]] = field(default_factory=list)
    """Every tick's bus reading (copies), in order: the whole-tick replay's input."""
    summary: dict[str, Any] = field(default_factory=dict)
    ticks: int = 0
    """Ticks with a controller output (counted also when nothing per tick is kept)."""
    wall_s: float = 0.0
    sim_s: float = 0.0
    cpu_s: float = 0.0
    """CPU time of this process during the run [s] (every thread: loop, sim bank, ...)."""
    loop_cpu_s: float = 0.0
    """CPU time of the loop thread during the run [s]."""
    cpu_by_thread_s: dict[str, float] = field(default_factory=dict)


class _Collector:
    """``on_record`` of :meth:`RobotRuntime.run`: per-tick figures from each tick record.

    Args:
        rt: The runtime (its stage timer has committed the tick when the record arrives).
        rec: Where to keep the figures.
        keep: Keep per-tick figures (False: count ticks only; the memory run's RSS must be the
            robot's, not the bench's).
        keep_inputs: Also keep the readings and the controller's inputs (replay inputs).
        stop: Set when ``wall_limit_s`` [s] of wall time have passed since :meth:`begin`.
        on_tick: Called as ``on_tick(tick)`` after each record (memory sampling).
    """

    def __init__(self, rt: RobotRuntime, rec: Record, *, keep: bool, keep_inputs: bool,
                 stop: threading.Event | None = None, wall_limit_s: float | None = None,
                 on_tick: Callable[[int], None] | None = None) -> None:
        self.rt, self.rec = rt, rec
        self.keep, self.keep_inputs = keep, keep_inputs
        self.stop, self.wall_limit_s, self.on_tick = stop, wall_limit_s, on_tick
        self._cols = rec.columns
        self._t0 = _perf()
        self._cpu = time.thread_time()

    def begin(self) -> None:
        """The run starts now (wall limit and the first tick's CPU count from here)."""
        self._t0 = _perf()
        self._cpu = time.thread_time()

    def __call__(self, r: TickRecord) -> None:
        cpu = time.thread_time()
        loop_cpu, self._cpu = cpu - self._cpu, cpu
        rec = self.rec
        if self.keep_inputs:  # state and imu are the driver's buffers: copies
            rec.readings.append((r.state.copy(), r.imu.copy()))
        out, tg = r.wbc, r.targets
        if out is not None and tg is not None and not r.safe_path:
            rec.ticks += 1
            if self.keep:
                st, ts, c = r.stage_s, out.times_s, self._cols
                rec.phase.append(tg.phase)
                for s in ("estimate", "supervise", "control", "send", "receive"):
                    c[s].append(st.get(s, 0.0))
                c["model"].append(ts["model"])
                c["build"].append(ts["build"])
                c["solve"].append(ts["solve"])
                c["tick"].append(self.rt.timer.last("tick") - st.get("receive", 0.0))
                c["loop_cpu"].append(loop_cpu)
                if self.keep_inputs:
                    rec.compute_inputs.append((r.q, r.v, tg))  # q, v: the record's copies
        if self.on_tick is not None:
            self.on_tick(r.tick)
        if (self.stop is not None and self.wall_limit_s is not None
                and _perf() - self._t0 > self.wall_limit_s):
            self.stop.set()


def _config(backend: str, script: tuple[ScriptStep, ...] | None, desc: RobotDescription,
            **kw: Any) -> RuntimeConfig:
    """The runtime configuration of the bench (no SUF worker in the loop)."""
    return RuntimeConfig(robot=str(desc.source), script=script, backend=backend,
                         rate_hz=RATE_HZ, suf_rate_hz=0.0, silence_timeout_s=1.0, **kw)


def _trial_summary(s: dict[str, Any]) -> dict[str, Any]:
    """What the bench reports of a runtime summary."""
    return {"phases": [p["phase"] for p in s["phases"]],
            "trial_finished": s["trial_finished"], "exit_reason": s["exit_reason"],
            "controller_fault": s["controller_fault"], "safety_latched": s["safety_latched"],
            "faults": [e for e in s["events"] if e["kind"] == "fault"],
            "fallback_solves": s.get("fallback_solves"),
            "degraded_ticks": s.get("degraded_ticks"),
            "caps_lifted_ticks": s.get("caps_lifted_ticks"),
            "warnings": [e for e in s["events"] if e["kind"] == "warning"],
            "max_abs_tau_ratio": s["max_abs_tau_ratio"],
            "level_status_counts": s["level_status_counts"],
            "safe_path_ticks": s.get("safe_path_ticks")}


def run_closed_loop(desc: RobotDescription, backend: str, seconds: float, *,
                    script: tuple[ScriptStep, ...] | None = None, record: bool = True,
                    wall_limit_s: float | None = None,
                    on_tick: Callable[[int], None] | None = None) -> Record:
    """Run the trial with the robot runtime over the sim bank (lockstep); record every tick.

    Args:
        desc: Robot description.
        backend: HQP backend.
        seconds: Controller time bound [s] (the run also ends with the script).
        script: Trial script (None: the default trial).
        record: Keep the per-tick figures and the replay inputs (memory grows with the run);
            False keeps only counts (the memory run: its RSS must show the robot's, not the
            bench's).
        wall_limit_s: Stop after this wall time [s] (None: no limit).
        on_tick: Called as ``on_tick(tick)`` after each tick (memory sampling).
    """
    rt = RobotRuntime(_config(backend, script, desc), desc)
    rec = Record(backend, script)
    stop = threading.Event()
    col = _Collector(rt, rec, keep=record, keep_inputs=record, stop=stop,
                     wall_limit_s=wall_limit_s, on_tick=on_tick)
    try:
        rt.start()
        threads0, cpu0, loop0 = cpu_by_thread(), process_cpu_s(), time.thread_time()
        col.begin()
        t0 = _perf()
        rt.run(seconds, stop=stop, on_record=col)
        rec.wall_s = _perf() - t0
        rec.loop_cpu_s = time.thread_time() - loop0
        rec.cpu_s = process_cpu_s() - cpu0
        rec.cpu_by_thread_s = cpu_delta(threads0, cpu_by_thread())  # the sim thread still runs
    finally:
        s = rt.stop()
    rec.sim_s = float(s["controller_time_s"])
    rec.summary = _trial_summary(s)
    return rec


def closed_loop_figures(rec: Record) -> dict[str, Any]:
    """Per-phase figures of a closed-loop run, its CPU time and real-time factors."""
    c = rec.columns
    ctrl = np.add(np.add(c["model"], c["build"]), c["solve"])
    return {
        "sim_s": rec.sim_s, "wall_s": rec.wall_s, "cpu_s": rec.cpu_s,
        "loop_thread_cpu_s": rec.loop_cpu_s, "cpu_by_thread_s": rec.cpu_by_thread_s,
        "real_time_factor": rec.sim_s / rec.wall_s if rec.wall_s > 0 else None,
        "real_time_factor_cpu": rec.sim_s / rec.cpu_s if rec.cpu_s > 0 else None,
        "cpu_per_wall": rec.cpu_s / rec.wall_s if rec.wall_s > 0 else None,
        "trial": rec.summary,
        "phases": by_phase(rec.phase, {**{k: c[k] for k in COLUMNS}, "controller": ctrl}),
    }


# --------------------------------------------------------------------------------------------
# Offline replays


def replay_controller(desc: RobotDescription, rec: Record, backend: str) -> dict[str, Any]:
    """Replay the recorded (q, v, targets) through a fresh controller (no sim thread)."""
    rm = build_model(desc)
    ctrl = WholeBodyController(rm, RATE_HZ, backend=backend)
    warm = WholeBodyController(rm, RATE_HZ, backend=backend)
    for q, v, tg in rec.compute_inputs[:50]:  # first-call costs (imports, allocations)
        warm.compute(q, v, tg)
    n = len(rec.compute_inputs)
    model, build, solve, wall, cpu = (np.empty(n) for _ in range(5))
    status: dict[str, int] = {}
    cpu_clock = time.thread_time
    for i, (q, v, tg) in enumerate(rec.compute_inputs):
        c0 = cpu_clock()
        t0 = _perf()
        out = ctrl.compute(q, v, tg)
        wall[i] = _perf() - t0
        cpu[i] = cpu_clock() - c0
        ts = out.times_s
        model[i], build[i], solve[i] = ts["model"], ts["build"], ts["solve"]
        for s in out.level_status:
            status[s] = status.get(s, 0) + 1
    phases = [tg.phase for _, _, tg in rec.compute_inputs]
    figs = by_phase(phases, {"model": model, "build": build, "solve": solve,
                             "controller": model + build + solve, "compute": wall,
                             "compute_cpu": cpu})
    return {"recorded_with": rec.backend, "ticks": n, "fallback_solves": ctrl.fallback_solves,
            "level_status_counts": status, "phases": figs}


def replay_tick(desc: RobotDescription, rec: Record, backend: str) -> dict[str, Any]:
    """Replay the recorded bus readings through a fresh robot runtime, no sim thread.

    The runtime's actuators are a :class:`ReplayActuatorBus`: estimator, supervisor, phases,
    controller and command run as in the closed loop, without bus I/O, ticks back to back.
    """
    if not rec.readings:
        return {"recorded_with": rec.backend, "ticks": 0, "skipped": "no readings recorded"}
    # start() takes one reading before the first tick (warm-up): give it the first tick's, so
    # that tick k sees reading k as in the recording
    bus = ReplayActuatorBus([rec.readings[0], *rec.readings])
    # pace "bus": the readings are all there, nothing to wait for between ticks
    cfg = _config(backend, rec.script, desc, sim=False, interface="socketcan", pace="bus")
    rt = RobotRuntime(cfg, desc, bus=bus)
    out = Record(backend, rec.script)
    col = _Collector(rt, out, keep=True, keep_inputs=False)
    try:
        rt.start()
        col.begin()
        rt.run(len(rec.readings) / RATE_HZ, on_record=col)
    finally:
        s = rt.stop()
    c = out.columns
    ctrl = np.add(np.add(c["model"], c["build"]), c["solve"])
    return {"recorded_with": rec.backend, "ticks": len(out.phase),
            "same_phases_as_recording": [p["phase"] for p in s["phases"]]
            == rec.summary.get("phases"),
            "controller_fault": s["controller_fault"], "safety_latched": s["safety_latched"],
            "phases": by_phase(out.phase, {
                "estimate": c["estimate"], "supervise": c["supervise"], "model": c["model"],
                "build": c["build"], "solve": c["solve"], "controller": ctrl,
                "control": c["control"], "tick": c["tick"]})}


# --------------------------------------------------------------------------------------------
# TSID


def bench_tsid(desc: RobotDescription, n_ticks: int) -> dict[str, Any]:
    """TSID's weighted QP on the same model and standing task, or a skip message."""
    try:
        import tsid  # noqa: F401
    except ImportError as exc:
        return {"skipped": f"tsid is not importable ({exc}); pip builds it from source in about "
                           "15 minutes on 2 cores (the PyPI 1.10.0 wheel crashes with "
                           "pinocchio 4.1), so this bench does not install it. Build it from "
                           "source to compare."}
    try:
        return _bench_tsid_standing(desc, n_ticks)
    except Exception as exc:  # a TSID build this bench was never run against: report, go on
        return {"failed": f"{type(exc).__name__}: {exc}"}


def _bench_tsid_standing(desc: RobotDescription, n_ticks: int) -> dict[str, Any]:
    """TSID standing on 4 point contacts: CoM and posture tasks in one weighted QP.

    Written against the TSID 1.x Python API (demo_quadruped); not run here (tsid absent).
    """
    import tsid

    from wbc.model import build_model

    rm = build_model(desc)
    model = rm.model
    robot = tsid.RobotWrapper(model, False)
    q = rm.q_stand()
    v = np.zeros(model.nv)
    form = tsid.InverseDynamicsFormulationAccForce("tsid", robot, False)
    form.computeProblemData(0.0, q, v)
    data = form.data()
    contact_normal = np.array([0.0, 0.0, 1.0])
    for foot, fid in rm.foot_contact_frame_ids.items():
        c = tsid.ContactPoint(foot, robot, model.frames[fid].name, contact_normal,
                              desc.friction, 1.0, 1000.0)
        c.setKp(30.0 * np.ones(3))
        c.setKd(2.0 * np.sqrt(30.0) * np.ones(3))
        c.useLocalFrame(False)
        c.setReference(robot.framePosition(data, fid))
        form.addRigidContact(c, 1e-5)
    com = tsid.TaskComEquality("com", robot)
    com.setKp(400.0 * np.ones(3))
    com.setKd(40.0 * np.ones(3))
    form.addMotionTask(com, 1.0, 1, 0.0)
    posture = tsid.TaskJointPosture("posture", robot)
    posture.setKp(10.0 * np.ones(model.nv - 6))
    posture.setKd(2.0 * np.sqrt(10.0) * np.ones(model.nv - 6))
    form.addMotionTask(posture, 1e-3, 1, 0.0)
    com_ref = tsid.TrajectoryEuclidianConstant("com_ref", robot.com(data))
    com.setReference(com_ref.computeNext())
    post_ref = tsid.TrajectoryEuclidianConstant("post_ref", q[7:])
    posture.setReference(post_ref.computeNext())
    solver = tsid.SolverHQuadProgFast("qp")
    solver.resize(form.nVar, form.nEq, form.nIn)
    rng = np.random.default_rng(0)
    v_dir = rng.normal(size=model.nv)
    times, status = [], []
    for i in range(n_ticks + 100):
        vi = 0.05 * math.sin(0.01 * i) * v_dir
        t0 = _perf()
        hqp = form.computeProblemData(0.0, q, vi)
        sol = solver.solve(hqp)
        _tau = form.getActuatorForces(sol)
        dt = _perf() - t0
        if i >= 100:
            times.append(dt)
            status.append(int(sol.status))
    return {"task": "standing, 4 point contacts, CoM + posture, one weighted QP "
                    "(EiQuadProg fast)", "ticks": n_ticks,
            "failed_solves": int(sum(s != 0 for s in status)), "tick": stats_ms(times)}


# --------------------------------------------------------------------------------------------
# Memory


def rss_mb() -> float:
    """Resident set size of this process [MB]."""
    return psutil.Process().memory_info().rss / 1e6


def memory_run(desc: RobotDescription, backend: str, minutes: float) -> dict[str, Any]:
    """Run the trial repeatedly with the robot runtime over the sim bank, ``minutes`` of wall.

    The resident set size is sampled every 2 s; nothing per tick is kept.
    """
    steps = tuple(s for s in default_script(PhaseConfig()) if s.request is not None)
    script = steps * 1000  # no end step: the trial repeats until the wall limit
    samples: list[tuple[float, float]] = []
    t0 = _perf()
    last = [t0 - 10.0]

    def on_tick(_tick: int) -> None:
        now = _perf()
        if now - last[0] >= 2.0:
            last[0] = now
            samples.append((now - t0, rss_mb()))

    start = rss_mb()
    rec = run_closed_loop(desc, backend, 1e9, script=script, record=False,
                          wall_limit_s=60.0 * minutes, on_tick=on_tick)
    gc.collect()
    end = rss_mb()
    samples.append((_perf() - t0, end))
    ts = np.array([s[0] for s in samples])
    mb = np.array([s[1] for s in samples])
    keep = ts >= 0.2 * ts[-1]
    slope = (float(np.polyfit(ts[keep] / 60.0, mb[keep], 1)[0])
             if int(keep.sum()) >= 3 else None)
    return {"backend": backend, "minutes": minutes, "wall_s": rec.wall_s, "sim_s": rec.sim_s,
            "cpu_s": rec.cpu_s, "ticks": rec.ticks,
            "phases_visited": sorted(set(rec.summary.get("phases", []))),
            "controller_fault": rec.summary.get("controller_fault"),
            "faults": rec.summary.get("faults"),
            "rss_start_MB": start, "rss_end_MB": end, "rss_max_MB": float(mb.max()),
            "growth_MB": end - start, "growth_MB_per_min": slope, "samples": len(samples),
            "target": "< 400 MB resident, no growth over 10 minutes"}


# --------------------------------------------------------------------------------------------
# Verdicts and output


def verdicts(replay: dict[str, Any], replay_tick_: dict[str, Any]) -> dict[str, Any]:
    """Per backend and phase: does the controller (replay) and the whole tick meet the targets."""
    out: dict[str, Any] = {}
    for backend, r in replay.items():
        per: dict[str, Any] = {}
        for p in PHASES:
            c = r["phases"][p]["controller"]
            tk = replay_tick_.get(backend, {}).get("phases", {}).get(p, {}).get("tick")
            per[p] = {
                "controller": _meets(c, TARGETS_MS["controller"]),
                "tick": _meets(tk, TARGETS_MS["tick"]) if tk else None,
            }
        out[backend] = per
    return out


def _meets(s: dict[str, Any] | None, target: dict[str, float]) -> bool | None:
    if not s or s.get("median_ms") is None:
        return None
    return bool(s["median_ms"] <= target["median_ms"] and s["p99_ms"] <= target["p99_ms"])


def _num(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def phase_table(title: str, figs: dict[str, Any], cols: Sequence[str]) -> str:
    """One per-phase table (median/p99/max ms) under ``title``."""
    rows = [[p, figs[p]["ticks"], *(fmt_stats(figs[p][c]) for c in cols)] for p in PHASES]
    return f"\n{title}\n" + format_table(["phase", "ticks", *cols], rows)


def closed_loop_line(f: dict[str, Any]) -> str:
    """Controller time, wall and CPU time and the real-time factors of a closed-loop run."""
    threads = ", ".join(f"{k} {v:.1f} s" for k, v in
                        sorted(f["cpu_by_thread_s"].items(), key=lambda kv: -kv[1])
                        if v >= 0.05)
    return (f"sim {f['sim_s']:.2f} s in {f['wall_s']:.2f} s wall and {f['cpu_s']:.2f} s CPU of "
            f"this process ({threads}); real-time factor "
            f"{_num(f['real_time_factor'], '.2f')} (wall), "
            f"{_num(f['real_time_factor_cpu'], '.2f')} (CPU); CPU/wall "
            f"{_num(f['cpu_per_wall'], '.2f')}; "
            f"exit {f['trial']['exit_reason']!r}, fault {f['trial']['controller_fault']}, "
            f"max |τ|/τ̄ {f['trial']['max_abs_tau_ratio']:.3f}")


def report(res: dict[str, Any]) -> str:
    """The human-readable tables of :func:`run`'s figures."""
    y0, y1 = res["yardstick"]["start"], res["yardstick"]["end"]
    lines = [f"bench_wbc {res['date']}, {res['machine']}, python {res['python']}, load "
             f"{res['loadavg_start']} -> {res['loadavg_end']}",
             f"{fmt_yardstick(y0)} [start]", f"{fmt_yardstick(y1)} [end]"]
    for b, f in res["closed_loop"].items():
        lines.append(phase_table(f"closed loop, {b} (median/p99/max ms; sim thread competing)",
                                 f["phases"], ("estimate", "model", "build", "solve",
                                               "controller", "tick", "loop_cpu")))
        lines.append(closed_loop_line(f))
    for b, f in res["replay"].items():
        lines.append(phase_table(f"controller replay, {b} (recorded with {f['recorded_with']})",
                                 f["phases"], ("model", "build", "solve", "controller",
                                               "compute", "compute_cpu")))
    for b, f in res["replay_tick"].items():
        if "phases" not in f:
            lines.append(f"\nwhole-tick replay, {b}: {f.get('skipped')}")
            continue
        lines.append(phase_table(f"whole-tick replay, {b} (same phases as the recording: "
                                 f"{f['same_phases_as_recording']})", f["phases"],
                                 ("estimate", "controller", "control", "tick")))
    lines.append(f"\nTSID: {json.dumps(res['tsid'])}")
    m = res["memory"]
    lines.append(f"memory ({m['minutes']} min, {m['backend']}): start {m['rss_start_MB']:.0f} "
                 f"MB, end {m['rss_end_MB']:.0f} MB, max {m['rss_max_MB']:.0f} MB, growth "
                 f"{_num(m['growth_MB_per_min'], '+.3f')} MB/min ({m['ticks']} ticks, "
                 f"{m['sim_s']:.1f} s sim in {m['wall_s']:.1f} s wall, fault "
                 f"{m['controller_fault']})")
    lines.append(f"verdict: {json.dumps(res['verdict'])}")
    lines.append(f"times in yardstick units: divide by {y0['min_ms']:.2f} ms (start) / "
                 f"{y1['min_ms']:.2f} ms (end)")
    return "\n".join(lines)


def run(seconds: float, backends: Sequence[str], minutes: float, tsid_ticks: int,
        memory_backend: str) -> dict[str, Any]:
    """Run every part; returns the JSON-able figures."""
    rss_start = rss_mb()
    desc = load_description("anymal_b")
    res: dict[str, Any] = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": MACHINE, "cpus": os.cpu_count(), "python": platform.python_version(),
        "loadavg_start": loadavg(), "rate_hz": RATE_HZ, "trial_seconds": seconds,
        "targets_ms": TARGETS_MS, "default_backend": _default_backend(),
        "yardstick": {"start": yardstick()},
    }
    recs: dict[str, Record] = {}
    res["closed_loop"] = {}
    for b in backends:
        recs[b] = run_closed_loop(desc, b, seconds)
        res["closed_loop"][b] = closed_loop_figures(recs[b])
    base = recs[backends[0]]
    # The recordings are a large heap of this bench's own making: freeze them so that the
    # garbage collector's full passes do not scan them during the timed replays.
    gc.collect()
    gc.freeze()
    res["replay"] = {b: replay_controller(desc, base, b) for b in backends}
    res["replay_tick"] = {b: replay_tick(desc, base, b) for b in backends}
    gc.unfreeze()
    for r in recs.values():
        r.compute_inputs.clear()
        r.readings.clear()
    res["verdict"] = verdicts(res["replay"], res["replay_tick"])
    res["tsid"] = bench_tsid(desc, tsid_ticks)
    gc.collect()
    res["memory"] = {"rss_bench_start_MB": rss_start,
                     **memory_run(desc, memory_backend, minutes)}
    res["yardstick"]["end"] = yardstick()
    res["loadavg_end"] = loadavg()
    return res


def _default_backend() -> str:
    import inspect

    return str(inspect.signature(WholeBodyController.__init__).parameters["backend"].default)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seconds", type=float, default=None,
                    help=f"controller time of each closed-loop trial run [s] (default "
                         f"{TRIAL_S:g}: the whole trial; --quick: {QUICK['seconds']:g})")
    ap.add_argument("--backends", default=",".join(BACKENDS),
                    help="comma-separated HQP backends (the first one's recording is replayed)")
    ap.add_argument("--minutes", type=float, default=None,
                    help=f"wall time of the memory run [min] (default 0.5; --quick: "
                         f"{QUICK['minutes']:g}; the target is stated for 10)")
    ap.add_argument("--memory-backend", default="daqp", help="HQP backend of the memory run")
    ap.add_argument("--tsid-ticks", type=int, default=None,
                    help=f"TSID ticks timed (default 2000; --quick: {QUICK['tsid_ticks']})")
    ap.add_argument("--quick", action="store_true",
                    help="every part short (a few seconds of trial, a few seconds of memory "
                         "run): a smoke run whose figures are not the reference")
    ap.add_argument("--json", action="store_true", help="figures as one JSON object, last line")
    ap.add_argument("--out", type=Path, default=None,
                    help="also append the figures as one JSON line to this file (e.g. "
                         "out/bench_wbc.jsonl: one line per run, runs of different days "
                         "side by side)")
    args = ap.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (
        QUICK["seconds"] if args.quick else TRIAL_S)
    minutes = args.minutes if args.minutes is not None else (
        QUICK["minutes"] if args.quick else 0.5)
    tsid_ticks = args.tsid_ticks if args.tsid_ticks is not None else int(
        QUICK["tsid_ticks"] if args.quick else 2000)
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    for b in backends:
        if b not in BACKENDS:
            ap.error(f"--backends: unknown backend {b!r} (one of {', '.join(BACKENDS)})")
    if not backends:
        ap.error("--backends: at least one")
    if args.memory_backend not in BACKENDS:
        ap.error(f"--memory-backend: unknown backend {args.memory_backend!r}")
    if not seconds > 0 or not minutes >= 0 or tsid_ticks < 1:
        ap.error("--seconds must be > 0, --minutes ≥ 0 and --tsid-ticks ≥ 1")
    if args.out is not None:
        check_out_dir(ap, args.out.parent, "--out")
    logging.basicConfig(level=logging.WARNING)
    res = run(seconds, backends, minutes, tsid_ticks, args.memory_backend)
    if not args.json or sys.stdout.isatty():
        sys.stdout.write(report(res) + "\n")
    if args.out is not None:
        write_json_line(res, args.out)
    if args.json:
        write_json_line(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
