"""Benchmark the whole-body controller: tick time per trial phase, split by stage, and memory.

Run ``.venv/bin/python tools/bench_wbc.py`` (tables) or ``... --json`` (the same figures as one
JSON object on the last line). Every figure is measured when the script runs:

1. ``closed_loop``: the paper's prong trial (:class:`wbc.trial.WbcTrial`, default script) closed
   over in-process python-can virtual buses with the MuJoCo sim bank in a thread, in lockstep
   (the bus paces the loop), once per HQP backend. Each tick is attributed to the phase its
   targets were built for (STAND, LOWER_TO_PRONGS, ON_PRONGS, FREE_FRONT_LEGS, PLACE_FEET,
   LEAN_FREE_LEFT_LEGS, RISE) and split into ``estimate`` (the trial's StageTimer), ``model``
   (pinocchio terms), ``build`` (tasks and levels), ``solve`` (HQP) (``WbcOutput.times_s``),
   ``controller`` = model + build + solve, ``control`` (the trial's StageTimer: phase targets,
   controller, command), ``tick`` (the whole tick without the bus wait: handler + send) and
   ``receive`` (bus drain, which in lockstep includes waiting for the sim's physics). The sim
   thread competes for the GIL here, so these are upper bounds.
2. ``replay``: the recorded ``(q, v, targets)`` of the first closed-loop run replayed through a
   fresh :meth:`wbc.controller.WholeBodyController.compute` per backend, in order (warm starts
   as in the loop), with no sim thread: the controller figures to compare with the targets
   (``compute_cpu``: the thread's CPU time of the call, which preemption by other processes
   of this shared machine does not inflate). The recordings are frozen out of the garbage
   collector's scans (``gc.freeze``) during the replays.
3. ``replay_tick``: the recorded bus readings (joint states, IMU) replayed through a fresh
   :class:`WbcTrial` (estimator -> phases -> controller -> command), no sim thread: the whole
   tick without the bus I/O.
4. ``tsid``: TSID on the same model and standing task, or a skip message when ``tsid`` is not
   importable (pip builds it from source in about 15 minutes; this bench never installs it).
5. ``memory``: resident set size [MB] (psutil) at the bench's start, at the start and end of a
   long closed-loop run repeating the trial (``--minutes``), its maximum, and its growth
   [MB/min] (least-squares slope of samples taken every few seconds, first 20 % dropped).

Times are wall [ms] from ``time.perf_counter``, as median / p99 / max. The machine has 2 cores
shared with other work: the load average is recorded with the figures; read p99 and max as
upper bounds.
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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import psutil  # noqa: E402

from hal.description import RobotDescription, load_description  # noqa: E402
from hal.driver import ActuatorDriver  # noqa: E402
from hal.sim.inprocess import sim_bank_thread  # noqa: E402
from hal.types import ImuSample, JointCommand, JointState  # noqa: E402
from wbc.controller import PhaseTargets, WbcOutput, WholeBodyController  # noqa: E402
from wbc.loop import ControlLoop, StageTimer  # noqa: E402
from wbc.phases import Phase, PhaseConfig  # noqa: E402
from wbc.trial import ScriptStep, WbcTrial, default_script  # noqa: E402


def make_trial(desc: RobotDescription, backend: str,
               script: tuple[ScriptStep, ...] | None) -> WbcTrial:
    """The trial as run_robot builds it (its default supervisor, estimator and phases)."""
    return WbcTrial(desc, RATE_HZ, script=script, backend=backend)

PHASES = tuple(p.value for p in (Phase.STAND, Phase.LOWER_TO_PRONGS, Phase.ON_PRONGS,
                                 Phase.FREE_FRONT_LEGS, Phase.PLACE_FEET,
                                 Phase.LEAN_FREE_LEFT_LEGS, Phase.RISE))
BACKENDS = ("daqp", "proxsuite")
RATE_HZ = 400.0
TARGETS_MS = {"controller": {"median_ms": 0.5, "p99_ms": 1.0},
              "tick": {"median_ms": 1.0, "p99_ms": 2.0}}
"""Targets on this 2-core machine, every phase (issue 4)."""
MACHINE = "2-core machine, shared with other work"
TRIAL_S = 45.0
"""Controller time of the default trial [s] (it finishes at about 41 s)."""

_perf = time.perf_counter
log = logging.getLogger("bench_wbc")


# --------------------------------------------------------------------------------------------
# Statistics


def stats_ms(samples_s: Sequence[float] | np.ndarray) -> dict[str, float | int | None]:
    """Median, p99 and max [ms] of durations [s] (None when there are no samples)."""
    a = np.asarray(samples_s, dtype=float) * 1e3
    if a.size == 0:
        return {"n": 0, "median_ms": None, "p99_ms": None, "max_ms": None}
    return {"n": int(a.size), "median_ms": float(np.median(a)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def by_phase(phases: Sequence[str], columns: dict[str, Sequence[float] | np.ndarray]
             ) -> dict[str, dict[str, Any]]:
    """Group per-tick durations [s] by phase: ``{phase: {column: stats_ms, "ticks": n}}``."""
    ph = np.asarray(phases)
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    out: dict[str, dict[str, Any]] = {}
    for p in PHASES:
        sel = ph == p
        entry: dict[str, Any] = {"ticks": int(sel.sum())}
        for k, a in cols.items():
            entry[k] = stats_ms(a[sel])
        out[p] = entry
    return out


# --------------------------------------------------------------------------------------------
# Recording the closed loop


@dataclass
class Record:
    """What one closed-loop run recorded, per tick."""

    backend: str
    phase: list[str] = field(default_factory=list)
    estimate_s: list[float] = field(default_factory=list)
    control_s: list[float] = field(default_factory=list)
    model_s: list[float] = field(default_factory=list)
    build_s: list[float] = field(default_factory=list)
    solve_s: list[float] = field(default_factory=list)
    tick_s: list[float] = field(default_factory=list)
    receive_s: list[float] = field(default_factory=list)
    compute_inputs: list[tuple[np.ndarray, np.ndarray, PhaseTargets]] = field(
        default_factory=list)
    readings: list[tuple[int, float, JointState, ImuSample]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    ticks: int = 0
    """Ticks with a controller output (counted also when nothing per tick is kept)."""
    wall_s: float = 0.0
    sim_s: float = 0.0


class _RecordingController:
    """Forward to a :class:`WholeBodyController`, keeping each compute's inputs and output."""

    def __init__(self, inner: WholeBodyController, keep_inputs: bool) -> None:
        self.inner = inner
        self.keep_inputs = keep_inputs
        self.inputs: tuple[np.ndarray, np.ndarray, PhaseTargets] | None = None
        self.out: WbcOutput | None = None

    def compute(self, q: np.ndarray, v: np.ndarray, targets: PhaseTargets) -> WbcOutput:
        if self.keep_inputs:
            self.inputs = (q.copy(), v.copy(), targets)
        self.inputs_phase = targets.phase
        self.out = self.inner.compute(q, v, targets)
        return self.out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class _TimerTap:
    """A StageTimer stand-in for the handler: forwards every record and keeps this tick's."""

    def __init__(self, timer: StageTimer) -> None:
        self.timer = timer
        self.current: dict[str, float] = {}

    def record(self, stage: str, seconds: float) -> None:
        self.current[stage] = self.current.get(stage, 0.0) + seconds
        self.timer.record(stage, seconds)


class _TimedBus:
    """Forward to the driver, timing ``receive`` and ``send`` [s]."""

    def __init__(self, drv: ActuatorDriver) -> None:
        self.drv = drv
        self.receive_s = 0.0
        self.send_s = 0.0

    def receive(self, timeout_s: float = 0.0) -> tuple[JointState, ImuSample]:
        t0 = _perf()
        out = self.drv.receive(timeout_s)
        self.receive_s = _perf() - t0
        return out

    def send(self, cmd: JointCommand) -> None:
        t0 = _perf()
        self.drv.send(cmd)
        self.send_s = _perf() - t0


def run_closed_loop(desc: RobotDescription, backend: str, seconds: float, *,
                    script: tuple[ScriptStep, ...] | None = None, record: bool = True,
                    wall_limit_s: float | None = None,
                    on_tick: Any = None) -> Record:
    """Run the trial closed over the sim bank (lockstep) and record every tick.

    Args:
        desc: Robot description.
        backend: HQP backend.
        seconds: Controller time bound [s] (the default trial finishes at about 41 s).
        script: Trial script (None: the default trial).
        record: Keep the per-tick figures and inputs (memory grows with the run); False keeps
            only counts (the memory run: its RSS must show the robot's, not the bench's).
        wall_limit_s: Stop after this wall time [s] (None: no limit).
        on_tick: Called as ``on_tick(tick)`` after each tick (memory sampling).
    """
    trial = make_trial(desc, backend, script)
    rec_ctrl = _RecordingController(trial.controller, keep_inputs=record)
    trial.controller = rec_ctrl  # type: ignore[assignment]
    rec = Record(backend)
    stop = threading.Event()
    with sim_bank_thread(desc) as sim:
        buses = sim.driver_buses
        drv = ActuatorDriver(desc, buses, silence_timeout_s=1.0)
        bus = _TimedBus(drv)

        def handler(tick: int, t_s: float, state: JointState, imu: ImuSample,
                    timer: StageTimer) -> JointCommand:
            tap = _TimerTap(timer)
            if record:
                rec.readings.append((tick, t_s, state.copy(), imu.copy()))
            rec_ctrl.out = None
            t0 = _perf()
            cmd = trial(tick, t_s, state, imu, tap)  # type: ignore[arg-type]
            dt = _perf() - t0
            out = rec_ctrl.out
            if out is not None and trial.fault is None:
                rec.ticks += 1
                if not record:
                    return cmd  # the memory run keeps nothing per tick
                rec.phase.append(rec_ctrl.inputs_phase)
                rec.estimate_s.append(tap.current.get("estimate", 0.0))
                rec.control_s.append(tap.current.get("control", 0.0))
                rec.model_s.append(out.times_s["model"])
                rec.build_s.append(out.times_s["build"])
                rec.solve_s.append(out.times_s["solve"])
                rec.tick_s.append(dt)  # + send, added after the send below
                rec.receive_s.append(bus.receive_s)
                if record and rec_ctrl.inputs is not None:
                    rec.compute_inputs.append(rec_ctrl.inputs)
            return cmd

        def after_tick(tick: int, t: float, timer: StageTimer) -> None:
            if rec.tick_s and len(rec.tick_s) == len(rec.phase):
                rec.tick_s[-1] += bus.send_s
            if on_tick is not None:
                on_tick(tick)
            if wall_limit_s is not None and _perf() - t_start > wall_limit_s:
                stop.set()
            if trial.finished.is_set():
                stop.set()

        loop = ControlLoop(bus, handler, RATE_HZ, pacing="bus", receive_timeout_s=2.0,
                           after_tick=after_tick)
        st, imu = drv.receive(timeout_s=1.0)
        drv.send(JointCommand.damping(desc.n_joints))
        drv.enable(timeout_s=2.0)
        st, imu = drv.receive(timeout_s=1.0)
        trial.warmup(st.copy(), imu.copy())
        t_start = _perf()
        loop.run(seconds, stop)
        rec.wall_s = _perf() - t_start
        rec.sim_s = loop.t_s
        drv.send_stop()
    s = trial.summary()
    rec.summary = {"phases": [p["phase"] for p in s["phases"]],
                   "trial_finished": s["trial_finished"], "controller_fault": s["controller_fault"],
                   "faults": [e for e in s["events"] if e["kind"] == "fault"],
                   "fallback_solves": s["fallback_solves"],
                   "degraded_ticks": s["degraded_ticks"],
                   "caps_lifted_ticks": s["caps_lifted_ticks"],
                   "warnings": [e for e in s["events"] if e["kind"] == "warning"],
                   "max_abs_tau_ratio": s["max_abs_tau_ratio"],
                   "level_status_counts": s["level_status_counts"]}
    return rec


def closed_loop_figures(rec: Record) -> dict[str, Any]:
    """Per-phase figures of a closed-loop run."""
    ctrl = np.add(np.add(rec.model_s, rec.build_s), rec.solve_s)
    return {
        "sim_s": rec.sim_s, "wall_s": rec.wall_s,
        "real_time_factor": rec.sim_s / rec.wall_s if rec.wall_s > 0 else None,
        "trial": rec.summary,
        "phases": by_phase(rec.phase, {
            "estimate": rec.estimate_s, "model": rec.model_s, "build": rec.build_s,
            "solve": rec.solve_s, "controller": ctrl, "control": rec.control_s,
            "tick": rec.tick_s, "receive": rec.receive_s}),
    }


# --------------------------------------------------------------------------------------------
# Offline replays


def replay_controller(desc: RobotDescription, rec: Record, backend: str) -> dict[str, Any]:
    """Replay the recorded (q, v, targets) through a fresh controller (no sim thread)."""
    trial = make_trial(desc, backend, ())
    ctrl = trial.controller
    warm = WholeBodyController(trial.rm, RATE_HZ, backend=backend)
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


class _NullTimer:
    def __init__(self) -> None:
        self.current: dict[str, float] = {}

    def record(self, stage: str, seconds: float) -> None:
        self.current[stage] = self.current.get(stage, 0.0) + seconds


def replay_tick(desc: RobotDescription, rec: Record, backend: str) -> dict[str, Any]:
    """Replay the recorded bus readings through a fresh WbcTrial, no sim thread.

    Estimator, phases, controller, command and supervisor: the whole tick without bus I/O.
    """
    trial = make_trial(desc, backend, None)
    rec_ctrl = _RecordingController(trial.controller, keep_inputs=False)
    trial.controller = rec_ctrl  # type: ignore[assignment]
    if rec.readings:
        _, _, st0, imu0 = rec.readings[0]
        trial.warmup(st0, imu0)
    phase: list[str] = []
    est: list[float] = []
    ctl: list[float] = []
    tick: list[float] = []
    mdl: list[float] = []
    bld: list[float] = []
    slv: list[float] = []
    for k, t, st, imu in rec.readings:
        tm = _NullTimer()
        rec_ctrl.out = None
        t0 = _perf()
        trial(k, t, st, imu, tm)  # type: ignore[arg-type]
        dt = _perf() - t0
        out = rec_ctrl.out
        if out is None or trial.fault is not None:
            continue
        phase.append(rec_ctrl.inputs_phase)
        est.append(tm.current.get("estimate", 0.0))
        ctl.append(tm.current.get("control", 0.0))
        tick.append(dt)
        mdl.append(out.times_s["model"])
        bld.append(out.times_s["build"])
        slv.append(out.times_s["solve"])
    ctrl = np.add(np.add(mdl, bld), slv)
    s = trial.summary()
    return {"recorded_with": rec.backend, "ticks": len(tick),
            "same_phases_as_recording": [p["phase"] for p in s["phases"]]
            == rec.summary.get("phases"),
            "controller_fault": s["controller_fault"],
            "phases": by_phase(phase, {"estimate": est, "model": mdl, "build": bld,
                                       "solve": slv, "controller": ctrl, "control": ctl,
                                       "tick": tick})}


# --------------------------------------------------------------------------------------------
# TSID


def bench_tsid(desc: RobotDescription, n_ticks: int) -> dict[str, Any]:
    """TSID's weighted QP on the same model and standing task, or a skip message."""
    try:
        import tsid  # noqa: F401
    except ImportError as exc:
        return {"skipped": f"tsid is not importable ({exc}); pip builds it from source in about "
                           "15 minutes here (PITFALLS: the PyPI 1.10.0 wheel crashes with pin "
                           "4.1), so this bench does not install it. Build it from source to "
                           "compare."}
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
    """Run the trial repeatedly, closed over the sim bank, for ``minutes`` of wall time.

    The resident set size is sampled every 2 s; nothing per tick is kept.
    """
    cfg_script = tuple(s for s in default_script(PhaseConfig()) if s.request != "done")
    script = cfg_script * 1000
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
            "ticks": rec.ticks, "phases_visited": sorted(set(rec.summary.get("phases", []))),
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


def _fmt(s: dict[str, Any]) -> str:
    if s.get("median_ms") is None:
        return "      -      "
    return f"{s['median_ms']:.3f}/{s['p99_ms']:.3f}/{s['max_ms']:.2f}"


def print_table(title: str, figs: dict[str, Any], cols: Sequence[str]) -> None:
    """Print one per-phase table (median/p99/max ms)."""
    sys.stdout.write(f"\n{title}\n{'phase':22s} {'ticks':>6s} "
                     + " ".join(f"{c:>20s}" for c in cols) + "\n")
    for p in PHASES:
        e = figs[p]
        sys.stdout.write(f"{p:22s} {e['ticks']:6d} "
                         + " ".join(f"{_fmt(e[c]):>20s}" for c in cols) + "\n")


def run(seconds: float, backends: Sequence[str], minutes: float, tsid_ticks: int,
        memory_backend: str) -> dict[str, Any]:
    """Run every part; returns the JSON-able figures."""
    rss_start = rss_mb()
    desc = load_description("anymal_b")
    res: dict[str, Any] = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": MACHINE, "cpus": os.cpu_count(), "python": platform.python_version(),
        "loadavg_start": list(os.getloadavg()), "rate_hz": RATE_HZ, "trial_seconds": seconds,
        "targets_ms": TARGETS_MS, "default_backend": _default_backend(),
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
    res["loadavg_end"] = list(os.getloadavg())
    return res


def _default_backend() -> str:
    import inspect

    return str(inspect.signature(WholeBodyController.__init__).parameters["backend"].default)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=TRIAL_S,
                    help="controller time of each closed-loop trial run [s] (default: the "
                         "whole trial)")
    ap.add_argument("--backends", default=",".join(BACKENDS),
                    help="comma-separated HQP backends (the first one's recording is replayed)")
    ap.add_argument("--minutes", type=float, default=0.5,
                    help="wall time of the memory run [min] (the target is stated for 10)")
    ap.add_argument("--memory-backend", default="daqp")
    ap.add_argument("--tsid-ticks", type=int, default=2000)
    ap.add_argument("--json", action="store_true", help="figures as one JSON object, last line")
    args = ap.parse_args(argv)
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    for b in backends:
        if b not in BACKENDS:
            ap.error(f"--backends: unknown backend {b!r} (one of {', '.join(BACKENDS)})")
    if args.seconds <= 0 or args.minutes < 0:
        ap.error("--seconds must be > 0 and --minutes ≥ 0")
    logging.basicConfig(level=logging.WARNING)
    res = run(args.seconds, backends, args.minutes, args.tsid_ticks, args.memory_backend)
    if not args.json or sys.stdout.isatty():
        for b, f in res["closed_loop"].items():
            print_table(f"closed loop, {b} (median/p99/max ms; sim thread competing)",
                        f["phases"], ("estimate", "model", "build", "solve", "controller",
                                      "tick"))
        for b, f in res["replay"].items():
            print_table(f"controller replay, {b} (recorded with {f['recorded_with']})",
                        f["phases"], ("model", "build", "solve", "controller", "compute",
                                      "compute_cpu"))
        for b, f in res["replay_tick"].items():
            print_table(f"whole-tick replay, {b}", f["phases"],
                        ("estimate", "controller", "control", "tick"))
        sys.stdout.write(f"\nTSID: {json.dumps(res['tsid'])}\n")
        m = res["memory"]
        sys.stdout.write(f"memory ({m['minutes']} min, {m['backend']}): start "
                         f"{m['rss_start_MB']:.0f} MB, end {m['rss_end_MB']:.0f} MB, "
                         f"max {m['rss_max_MB']:.0f} MB, "
                         f"growth {m['growth_MB_per_min']} MB/min\n")
        sys.stdout.write(f"verdict: {json.dumps(res['verdict'])}\n")
    if args.json:
        sys.stdout.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
