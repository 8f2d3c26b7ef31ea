"""Benchmark the telemetry path: loop cost, latency, viewer throughput, loop deadline misses.

The loop's deadline misses are compared with the viewer attached, detached and stalled.

Run ``.venv/bin/python tools/bench_telemetry.py`` (a table) or ``... --json`` (the same figures
as one JSON object on the last line). Every figure is measured when the script runs, on
loopback, with real Zenoh sessions, a real viewer process and real Rerun recordings:

1. ``loop``: a 400 Hz :class:`wbc.loop.ControlLoop` (absolute deadlines, overrun counting) over
   a fake bus that returns a fixed state at once (allowed for this benchmark: it measures
   telemetry's impact on the loop, not the HAL), a handler that spins ``--work-us`` of CPU
   (stand-in for the whole-body controller), and ``after_tick`` that builds the snapshot with
   :func:`~deploy.telemetry.robot_link.snapshot_from_loop` and calls
   :meth:`~deploy.telemetry.robot_link.RobotLink.publish`. Scenarios, each ``--duration`` s:

   - ``no_telemetry``: ``after_tick`` does nothing (baseline);
   - ``detached``: publisher running, nobody subscribed;
   - ``viewer``: the real viewer child (``python -m tools.viewer --rrd``) started by
     :class:`RobotLink`, recording everything;
   - ``stalled``: a subscriber process that subscribed and was then frozen (SIGSTOP), so its
     socket stops reading (TCP back-pressure; the publisher's ``CongestionControl.DROP``);
   - ``probe``: the latency probe below, attached.

   Per scenario: overruns (ticks ending after their deadline), skipped periods, tick and
   ``publish`` stage p50/p99/max, the loop thread's cost of building the snapshot and of the
   enqueue alone (p50/p99/max [µs]), and the publisher's counters (dropped, published).
2. ``latency``: in the ``probe`` scenario a subscriber process runs the viewer's own pipeline
   (:class:`~tools.viewer.receiver.TelemetryReceiver` ring channel polled like the viewer,
   :class:`~tools.viewer.rerun_log.RerunTelemetryLogger` writing an .rrd) and stamps each
   ``state`` message when decoded and when logged. CLOCK_MONOTONIC is shared by processes, so
   latency = stamp − enqueue time of that tick; p50/p99/max [ms], first vs second half (a
   viewer that falls behind shows a growing lag).
3. ``throughput``: ``--flood-n`` snapshots enqueued at ``--flood-rate`` per second (publisher
   queue large enough not to drop) into the probe; snapshots logged into Rerun per second of
   the probe's backlog, and whether any was missed.

The machine is shared (2 cores, other jobs): read p99/max and miss counts as upper bounds; the
scenarios run back to back, so load from other jobs hits them unevenly.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import gc
import json
import logging
import math
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

# The project's modules are imported inside the functions that use them: this file also runs
# as the probe child (``--_probe``), which should start quickly, needs none of the loop side,
# and must import rerun only after prepare_rerun_environment.

MACHINE = f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu"
TARGET_ENQUEUE_P99_US = 50.0
TARGET_VIEWER_PER_S = 400.0
SCENARIOS = ("no_telemetry", "detached", "viewer", "stalled", "probe")

log = logging.getLogger("bench_telemetry")


# ---------------------------------------------------------------------------------------------
# statistics


def pct(a: Sequence[float] | np.ndarray, scale: float = 1.0) -> dict[str, float]:
    """p50, p99 and max of ``a`` times ``scale`` (empty -> NaN)."""
    x = np.asarray(a, dtype=float) * scale
    if x.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max()), "n": int(x.size)}


def within_noise(a: int, b: int) -> bool:
    """Two miss counts agree within noise: |a − b| ≤ 2·sqrt(a + b) + 2 (Poisson, 2 σ)."""
    return abs(a - b) <= 2.0 * math.sqrt(a + b) + 2.0


def miss_verdicts(loop: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """Each scenario's overruns against ``detached``: equal, fewer, different, inconclusive.

    ``equal``: within Poisson noise (:func:`within_noise`); ``fewer``: below it. When more,
    and the baselines disagree with themselves from one round to the next (``no_telemetry``
    or ``detached`` rounds not within Poisson noise of each other: the machine's own load
    varies more than counting noise), the verdict is ``inconclusive``, else ``different``.
    """
    base = loop["detached"]["overruns"]
    noisy = False
    for b in ("no_telemetry", "detached"):
        rounds = loop.get(b, {}).get("overruns_per_round", [])
        noisy = noisy or any(not within_noise(x, y) for x in rounds for y in rounds)
    out = {}
    for name, s in loop.items():
        if name == "detached":
            continue
        if within_noise(s["overruns"], base):
            out[name] = "equal"
        elif s["overruns"] < base:
            out[name] = "fewer"
        else:
            out[name] = "inconclusive (baseline rounds disagree)" if noisy else "different"
    return out


# ---------------------------------------------------------------------------------------------
# the loop under test


class FakeBus:
    """Returns a fixed joint state and IMU sample at once; ``send`` drops the command."""

    def __init__(self, n_joints: int) -> None:
        from hal.types import ImuSample, JointState

        self.state = JointState.empty(n_joints)
        self.imu = ImuSample()
        self.sent = 0

    def receive(self, timeout_s: float = 0.0) -> tuple[Any, Any]:
        """The fixed state (never waits)."""
        return self.state, self.imu

    def send(self, cmd: Any) -> None:
        """Count the command."""
        self.sent += 1


class SpinHandler:
    """Spins ``work_s`` [s] of CPU per tick (the controller's stand-in), returns damping."""

    def __init__(self, n_joints: int, work_s: float) -> None:
        from hal.types import JointCommand

        self.cmd = JointCommand.damping(n_joints)
        self.work_s = work_s

    def __call__(self, tick: int, t_s: float, state: Any, imu: Any, timer: Any) -> Any:
        """Busy-wait, record it as the control stage."""
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < self.work_s:
            pass
        timer.record("control", time.perf_counter() - t0)
        return self.cmd


class SnapshotPool:
    """Synthetic snapshots of one trial cycle, re-stamped by tick (built outside the loop)."""

    def __init__(self, desc: Any, rate_hz: float, n: int = 800) -> None:
        from tools.synthetic_telemetry import SyntheticTelemetry

        gen = SyntheticTelemetry(desc, rate_hz=rate_hz)
        self.snaps = [gen.snapshot(k) for k in range(n)]

    def build(self, tick: int, t_s: float, stage_times_s: Mapping[str, float],
              misses: int) -> Any:
        """Build tick ``tick``'s snapshot via :func:`snapshot_from_loop` (as the runtime does)."""
        from deploy.telemetry.robot_link import snapshot_from_loop

        s = self.snaps[tick % len(self.snaps)]
        return snapshot_from_loop(
            tick=tick, time_s=t_s, phase=s.phase, q=s.q, v=s.v, tau_cmd_Nm=s.tau_cmd_Nm,
            tau_meas_Nm=s.tau_meas_Nm, temperature_C=s.temperature_C,
            contact_forces_N=s.contact_forces_N, task_errors=s.task_errors,
            stage_times_s=stage_times_s, deadline_misses=misses, can_counters=s.can_counters,
            bus_load=s.bus_load, suf_N=s.suf_N, suf_age_s=s.suf_age_s,
            suf_direction=s.suf_direction, suf_thresholds_N=s.suf_thresholds_N, rfp=s.rfp,
            events=s.events)


@contextlib.contextmanager
def fifo_scheduling(priority: int) -> Iterator[None]:
    """Run the calling thread under SCHED_FIFO ``priority`` (0: unchanged), then restore it.

    Only this thread: the publisher and Zenoh threads were created before and keep
    SCHED_OTHER (a thread inherits its creator's policy at creation).
    """
    if priority <= 0:
        yield
        return
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        raise RuntimeError(f"--fifo {priority}: SCHED_FIFO not permitted ({exc})") from exc
    try:
        yield
    finally:
        os.sched_setscheduler(0, before[0], before[1])


def run_loop(desc: Any, pool: SnapshotPool, link: Any | None, rate_hz: float,
             duration_s: float, work_s: float, fifo_priority: int = 0) -> dict[str, Any]:
    """Run the loop once (``link=None``: no telemetry at all); raw per-tick figures."""
    from deploy.telemetry.robot_link import stage_times_from
    from wbc.loop import ControlLoop

    n_ticks = round(duration_s * rate_hz)
    raw = {k: np.zeros(n_ticks) for k in ("build_s", "enq_s", "build_cpu_s", "enq_cpu_s",
                                          "enq_at")}
    build, enq, build_cpu, enq_cpu, enq_at = (raw[k] for k in ("build_s", "enq_s",
                                                               "build_cpu_s", "enq_cpu_s",
                                                               "enq_at"))
    holder: dict[str, Any] = {}
    perf, thread_ns, mono = time.perf_counter, time.thread_time_ns, time.monotonic

    def after_tick(tick: int, t_s: float, timer: Any) -> None:
        if link is None:
            return
        c0, t0 = thread_ns(), perf()
        snap = pool.build(tick, t_s, stage_times_from(timer), holder["loop"].stats.overruns)
        c1, t1 = thread_ns(), perf()
        enq_at[tick] = mono()
        link.publish(snap)
        t2, c2 = perf(), thread_ns()
        build[tick], enq[tick] = t1 - t0, t2 - t1
        build_cpu[tick], enq_cpu[tick] = 1e-9 * (c1 - c0), 1e-9 * (c2 - c1)

    loop = ControlLoop(FakeBus(desc.n_joints), SpinHandler(desc.n_joints, work_s), rate_hz,
                       pacing="realtime", after_tick=after_tick)
    holder["loop"] = loop
    cpu0 = time.process_time()
    gc_pauses: list[float] = []
    gc_start: list[float] = [0.0]

    def on_gc(phase: str, info: Mapping[str, Any]) -> None:
        if phase == "start":
            gc_start[0] = time.perf_counter()
        else:
            gc_pauses.append(time.perf_counter() - gc_start[0])

    gc.callbacks.append(on_gc)
    try:
        with fifo_scheduling(fifo_priority):
            loop.run(duration_s)
    finally:
        gc.callbacks.remove(on_gc)
    n = loop.stats.ticks
    timer = loop.timer  # its ring buffers hold every tick (n < capacity)
    out: dict[str, Any] = {k: v[:n] for k, v in raw.items()}
    out.update(ticks=n, overruns=loop.stats.overruns, skipped=loop.stats.skipped,
               min_slack_s=loop.stats.min_slack_s, cpu_s=time.process_time() - cpu0,
               gc_s=np.asarray(gc_pauses),
               tick_s=timer._buf["tick"][:n].copy(), publish_s=timer._buf["publish"][:n].copy())
    return out


def summarise(runs: Sequence[Mapping[str, Any]], telemetry: bool) -> dict[str, Any]:
    """Merge the rounds of one scenario: counts summed, percentiles over every tick."""
    cat = {k: np.concatenate([r[k] for r in runs]) for k in
           ("tick_s", "publish_s", "build_s", "enq_s", "build_cpu_s", "enq_cpu_s")}
    out: dict[str, Any] = {
        "ticks": sum(r["ticks"] for r in runs),
        "overruns": sum(r["overruns"] for r in runs),
        "overruns_per_round": [r["overruns"] for r in runs],
        "skipped": sum(r["skipped"] for r in runs),
        "min_slack_ms": 1e3 * min(r["min_slack_s"] for r in runs),
        "tick_ms": pct(cat["tick_s"], 1e3), "publish_stage_ms": pct(cat["publish_s"], 1e3),
        "process_cpu_s": sum(r["cpu_s"] for r in runs),
        "gc_pauses_ms": pct(np.concatenate([r["gc_s"] for r in runs]), 1e3),
    }
    if telemetry:
        out["build_us"] = pct(cat["build_s"], 1e6)
        out["build_cpu_us"] = pct(cat["build_cpu_s"], 1e6)
        out["enqueue_us"] = pct(cat["enq_s"], 1e6)
        out["enqueue_cpu_us"] = pct(cat["enq_cpu_s"], 1e6)
        pubs = [r["publisher"] for r in runs if "publisher" in r]
        out["publisher"] = {k: sum(p[k] for p in pubs) for k in pubs[0]} if pubs else {}
    viewers = [r["viewer"] for r in runs if "viewer" in r]
    if viewers:
        out["viewer"] = {"exit_codes": [v["exit_code"] for v in viewers],
                         "state_received": sum(v["state_received"] or 0 for v in viewers),
                         "state_missed": sum(v["state_missed"] or 0 for v in viewers),
                         "rrd_bytes": sum(v["rrd_bytes"] for v in viewers)}
    lat = [r["latency"] for r in runs if "latency" in r]
    if lat:
        out["latency"] = latency_summary(lat)
    return out


# ---------------------------------------------------------------------------------------------
# the probe: the viewer's pipeline, stamped (a child process)


def probe_main(args: argparse.Namespace) -> int:
    """Subscribe, log into Rerun like the viewer, stamp each state message; write JSON."""
    from tools.viewer.rerun_env import prepare_rerun_environment

    def _on_term(signum: int, _frame: Any) -> None:
        raise SystemExit(128 + signum)  # unwinds: the state directory is removed

    signal.signal(signal.SIGTERM, _on_term)
    with tempfile.TemporaryDirectory(prefix="prong-bench-rerun-") as state_dir:
        prepare_rerun_environment(state_dir)
        return _probe(args)


def _probe(args: argparse.Namespace) -> int:
    import rerun as rr
    import zenoh

    from deploy.telemetry.schema import META_TOPIC
    from deploy.telemetry.zenoh_config import load_config
    from hal.description import load_description
    from tools.viewer.receiver import TelemetryReceiver
    from tools.viewer.rerun_log import RerunTelemetryLogger

    desc = load_description(args.robot)
    rec = rr.RecordingStream("prong_bench")
    rec.save(str(args.rrd))
    logger = RerunTelemetryLogger(rec, desc)
    logger.log_static()
    ticks: list[int] = []
    recv_at: list[float] = []
    logged_at: list[float] = []
    final = False
    conf = load_config(mode="client", connect=[args.connect], listen=[])
    with zenoh.open(conf) as session:
        receiver = TelemetryReceiver(session, args.robot, capacity=args.ring)
        args.ready_file.write_text("ready")
        last = time.monotonic()
        while not final and time.monotonic() - last < args.idle_timeout:
            msgs = receiver.poll(timeout_s=0.05)
            t_recv = time.monotonic()
            if msgs:
                last = t_recv
            for m in msgs:
                logger.log(m, receiver.tracker)
                if m.topic == "state":
                    ticks.append(m.tick)
                    recv_at.append(t_recv)
                    logged_at.append(time.monotonic())
                elif m.topic == META_TOPIC and m.fields.get("final"):
                    final = True
        receiver.close()
    rec.flush()
    rec.disconnect()
    args.out.write_text(json.dumps({"ticks": ticks, "recv_at": recv_at, "logged_at": logged_at,
                                    "final": final, "summary": receiver.tracker.summary(),
                                    "logged": logger.logged}))
    return 0


class Probe:
    """The probe process (own process group), ready when it has subscribed."""

    def __init__(self, endpoint: str, work: Path, robot: str, ring: int,
                 idle_timeout_s: float = 20.0, nice: int = 10) -> None:
        self.out = work / f"probe-{time.monotonic_ns()}.json"
        ready = self.out.with_suffix(".ready")
        self.proc = subprocess.Popen(
            [*(["nice", "-n", str(nice)] if nice else []),
             sys.executable, str(Path(__file__).resolve()), "--_probe", "--connect", endpoint,
             "--robot", robot, "--out", str(self.out), "--rrd", str(self.out.with_suffix(".rrd")),
             "--ready-file", str(ready), "--ring", str(ring),
             "--idle-timeout", str(idle_timeout_s)],
            cwd=REPO, start_new_session=True, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + 90.0
        while not ready.exists():
            if self.proc.poll() is not None:
                raise RuntimeError(f"probe exited with code {self.proc.returncode}")
            if time.monotonic() > deadline:
                self.kill()
                raise TimeoutError("probe did not subscribe within 90 s")
            time.sleep(0.02)

    def wait(self, timeout_s: float = 60.0) -> dict[str, Any]:
        """Wait for the probe to finish and return its stamps."""
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        return dict(json.loads(self.out.read_text()))

    def kill(self) -> None:
        """SIGCONT + SIGTERM the probe's process group, SIGKILL after 10 s; reap."""
        for sig in (signal.SIGCONT, signal.SIGTERM):
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                return
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                log.error("probe %d did not die", self.proc.pid)


def scenario(name: str, desc: Any, pool: SnapshotPool, args: argparse.Namespace,
             work: Path) -> dict[str, Any]:
    """Run one loop scenario (see the module docstring)."""
    from deploy.telemetry.robot_link import RobotLink
    from deploy.telemetry.zenoh_config import free_tcp_port, tcp_endpoint

    work_s = args.work_us * 1e-6
    if name == "no_telemetry":
        return run_loop(desc, pool, None, args.rate, args.duration, work_s, args.fifo)
    endpoint = tcp_endpoint(free_tcp_port())
    rrd = work / f"{name}.rrd" if name == "viewer" else None
    link = RobotLink(args.robot, None, [endpoint], None, rrd, description=desc,
                     viewer_nice=args.viewer_nice)
    probe: Probe | None = None
    try:
        link.start()
        if name in ("stalled", "probe"):
            probe = Probe(endpoint, work, args.robot, args.ring, nice=args.viewer_nice)
            if not link.wait_matching(30.0):
                raise RuntimeError("probe never matched")
            if name == "stalled":
                os.killpg(probe.proc.pid, signal.SIGSTOP)
        r = run_loop(desc, pool, link, args.rate, args.duration, work_s, args.fifo)
        if name == "stalled" and probe is not None:
            probe.kill()  # first: closing a session with a frozen peer waits for its lease
            probe = None
        stats = link.stop()
        r["publisher"] = {k: stats["publisher"][k] for k in
                          ("enqueued", "processed", "queue_dropped", "put_errors")}
        r["publisher"]["published_state"] = stats["publisher"]["published"]["state"]
        if name == "viewer":
            v = stats["viewer"]
            s = v["summary"] or {}
            st = s.get("topics", {}).get("state", {})
            r["viewer"] = {"exit_code": v["exit_code"], "state_received": st.get("received"),
                           "state_missed": st.get("missed"),
                           "rrd_bytes": rrd.stat().st_size if rrd and rrd.exists() else 0}
        if name == "probe" and probe is not None:
            data = probe.wait(60.0)
            probe = None
            r["latency"] = latency(r["enq_at"], data)
    finally:
        link.stop()
        if probe is not None:
            probe.kill()
    return r


def latency(enq_at: np.ndarray, data: Mapping[str, Any]) -> dict[str, Any]:
    """Enqueue → decoded and enqueue → logged latencies [s] of the probe's state messages."""
    ticks = np.asarray(data["ticks"], dtype=int)
    ok = ticks < len(enq_at)
    ticks = ticks[ok]
    st = data["summary"]["topics"].get("state", {})
    return {"decoded_s": np.asarray(data["recv_at"])[ok] - enq_at[ticks],
            "logged_s": np.asarray(data["logged_at"])[ok] - enq_at[ticks],
            "received": int(st.get("received", 0)), "missed": int(st.get("missed", 0)),
            "final": bool(data["final"])}


def latency_summary(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """p50/p99/max [ms] over every round; first vs second half of each round (lag growth)."""
    first = np.concatenate([r["logged_s"][: len(r["logged_s"]) // 2] for r in runs])
    second = np.concatenate([r["logged_s"][len(r["logged_s"]) // 2:] for r in runs])
    return {"decoded_ms": pct(np.concatenate([r["decoded_s"] for r in runs]), 1e3),
            "logged_ms": pct(np.concatenate([r["logged_s"] for r in runs]), 1e3),
            "logged_first_half_ms": pct(first, 1e3), "logged_second_half_ms": pct(second, 1e3),
            "state_received": sum(r["received"] for r in runs),
            "state_missed": sum(r["missed"] for r in runs),
            "final_received": all(r["final"] for r in runs)}


def throughput(desc: Any, pool: SnapshotPool, args: argparse.Namespace, work: Path,
               rate_per_s: float) -> dict[str, Any]:
    """Offer the probe ``--flood-n`` snapshots at ``rate_per_s``; what it logged, how fast."""
    from deploy.telemetry.packing import RingSizes
    from deploy.telemetry.publisher import PublisherConfig
    from deploy.telemetry.robot_link import RobotLink
    from deploy.telemetry.zenoh_config import free_tcp_port, tcp_endpoint

    n, nj = args.flood_n, desc.n_joints
    snaps = [pool.build(k, k / args.rate, {}, 0) for k in range(n)]
    endpoint = tcp_endpoint(free_tcp_port())
    link = RobotLink(args.robot, None, [endpoint], None, None, description=desc,
                     publisher_config=PublisherConfig(queue_length=n + 1,
                                                      dims=(7 + nj, 6 + nj, nj)),
                     ring_sizes=RingSizes(state_slots=n + 1))
    probe: Probe | None = None
    try:
        link.start()
        probe = Probe(endpoint, work, args.robot, ring=max(args.ring, 8 * n),
                      nice=args.viewer_nice)
        if not link.wait_matching(30.0):
            raise RuntimeError("probe never matched")
        period = 1.0 / rate_per_s
        t0 = time.monotonic()
        for k, s in enumerate(snaps):
            link.publish(s)
            delay = t0 + (k + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        offered_s = time.monotonic() - t0
        stats = link.stop()
        data = probe.wait(120.0)
        probe = None
    finally:
        link.stop()
        if probe is not None:
            probe.kill()
    recv = np.asarray(data["recv_at"])
    logged = np.asarray(data["logged_at"])
    st = data["summary"]["topics"].get("state", {})
    span = float(logged[-1] - recv[0]) if len(logged) > 1 else math.nan
    # Steady state: snapshots logged per second while the probe had a backlog or kept pace.
    rate = (len(logged) - 1) / span if span and span > 0 else math.nan
    return {"offered": n, "offered_per_s": n / offered_s, "publisher_dropped":
            stats["publisher"]["queue_dropped"], "state_logged": len(logged),
            "state_missed": st.get("missed"), "logged_per_s": rate,
            "lag_at_end_ms": 1e3 * float(logged[-1] - (t0 + offered_s)) if len(logged) else
            math.nan, "meets_target": bool(rate >= TARGET_VIEWER_PER_S and
                                           st.get("missed", 1) == 0)}


def run_benchmark(args: argparse.Namespace) -> dict[str, Any]:
    """Every section; returns the figures (JSON-able)."""
    from hal.description import load_description

    desc = load_description(args.robot)
    t_start = time.perf_counter()
    res: dict[str, Any] = {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": MACHINE, "cpu_count": os.cpu_count(),
        "load_average_1min_at_start": os.getloadavg()[0],
        "python": platform.python_version(),
        "params": {k: v for k, v in vars(args).items()
                   if k in ("rate", "duration", "work_us", "flood_n", "flood_rates", "ring",
                             "rounds", "viewer_nice", "fifo", "gc_freeze",
                             "switch_interval_us")},
    }
    from importlib.metadata import version

    res["versions"] = {"zenoh": version("eclipse-zenoh"), "rerun": version("rerun-sdk")}
    pool = SnapshotPool(desc, args.rate)
    if args.gc_freeze:
        gc.collect()
        gc.freeze()  # everything built so far leaves the collector's generations
    if args.switch_interval_us > 0:
        # How long a thread holding the GIL may keep it while the loop thread waits for it.
        sys.setswitchinterval(args.switch_interval_us * 1e-6)
    with tempfile.TemporaryDirectory(prefix="prong-bench-tel-") as tmp:
        work = Path(tmp)
        raw: dict[str, list[dict[str, Any]]] = {name: [] for name in args.scenarios}
        for rnd in range(args.rounds):  # interleaved, so that the machine's load hits all
            for name in args.scenarios:
                log.info("round %d, scenario %s", rnd, name)
                raw[name].append(scenario(name, desc, pool, args, work))
        res["loop"] = {name: summarise(runs, name != "no_telemetry")
                       for name, runs in raw.items()}
        if "probe" in res["loop"]:
            res["latency"] = res["loop"]["probe"].pop("latency")
        if args.flood_n > 0:
            res["throughput"] = {}
            for rate in args.flood_rates:
                log.info("throughput at %g/s", rate)
                res["throughput"][f"{rate:g}"] = throughput(desc, pool, args, work, rate)
    loop = res["loop"]
    with_tel = [s for s in loop if s != "no_telemetry"]
    if with_tel:
        worst = max(loop[s]["enqueue_cpu_us"]["p99"] for s in with_tel)
        res["enqueue_cpu_p99_us_worst"] = worst
        res["enqueue_wall_p99_us_worst"] = max(loop[s]["enqueue_us"]["p99"] for s in with_tel)
        res["enqueue_meets_target"] = worst <= TARGET_ENQUEUE_P99_US
    if "detached" in loop:
        res["misses_vs_detached"] = miss_verdicts(loop)
    res["elapsed_s"] = time.perf_counter() - t_start
    return res


# ---------------------------------------------------------------------------------------------
# output


def format_table(r: Mapping[str, Any]) -> str:
    """Human-readable report of :func:`run_benchmark`'s figures."""
    p = r["params"]
    lines = [f"telemetry benchmark, {r['date']}, {r['machine']} (python {r['python']}, zenoh "
             f"{r['versions']['zenoh']}, rerun {r['versions']['rerun']}; load average at start "
             f"{r['load_average_1min_at_start']:.1f})",
             f"loop {p['rate']:g} Hz, {p['rounds']} x {p['duration']:g} s per scenario "
             f"(interleaved), {p['work_us']:g} µs of controller work per tick; viewer and "
             f"probe at nice {p.get('viewer_nice', 0)}; loop thread "
             + (f"SCHED_FIFO {p['fifo']}" if p.get("fifo") else "SCHED_OTHER")
             + ("; gc.freeze()" if p.get("gc_freeze") else ""), "",
             "1. loop          overruns  skipped  tick p99/max [ms]  build p99 [µs]   "
             "enqueue p50/p99/max [µs]      dropped",
             "                 (rounds)                              wall / CPU       "
             "wall              CPU p99"]
    for name, s in r["loop"].items():
        b, e, ec = s.get("build_us"), s.get("enqueue_us"), s.get("enqueue_cpu_us")
        rounds = "+".join(str(x) for x in s["overruns_per_round"])
        row = (f"   {name:13s} {s['overruns']:5d} ({rounds:>9s}) {s['skipped']:5d}   "
               f"{s['tick_ms']['p99']:6.3f} / {s['tick_ms']['max']:6.2f}   ")
        if b and e and ec:
            row += (f"{b['p99']:6.1f} / {s['build_cpu_us']['p99']:5.1f}   "
                    f"{e['p50']:5.1f} / {e['p99']:6.1f} / {e['max']:7.1f}  {ec['p99']:5.1f}"
                    f"   {s['publisher'].get('queue_dropped', 0)}")
        else:
            row += "     -                   -"
        lines.append(row)
    lines.append("   garbage-collector pauses (any thread) [ms]: " + ", ".join(
        f"{name} {s['gc_pauses_ms']['n']} max {s['gc_pauses_ms']['max']:.2f}"
        for name, s in r["loop"].items()))
    if "enqueue_cpu_p99_us_worst" in r:
        lines.append(f"   enqueue p99, worst scenario: CPU of the loop thread "
                     f"{r['enqueue_cpu_p99_us_worst']:.1f} µs (target <= "
                     f"{TARGET_ENQUEUE_P99_US:g}: "
                     f"{'met' if r['enqueue_meets_target'] else 'MISSED'}); wall "
                     f"{r['enqueue_wall_p99_us_worst']:.1f} µs (includes GIL hand-offs and "
                     "preemption)")
    if "misses_vs_detached" in r:
        lines.append("   overruns vs detached (equal: |a-b| <= 2 sqrt(a+b) + 2): "
                     + ", ".join(f"{k} {v}" for k, v in r["misses_vs_detached"].items()))
    if "viewer" in r["loop"]:
        v = r["loop"]["viewer"].get("viewer", {})
        lines.append(f"   viewer child: exit {v.get('exit_codes')}, state received "
                     f"{v.get('state_received')}, missed {v.get('state_missed')}, rrd "
                     f"{v.get('rrd_bytes', 0) / 1e6:.1f} MB")
    if "latency" in r:
        la = r["latency"]
        lines += ["", "2. latency enqueue -> viewer (state messages, loopback, 400 Hz)",
                  f"   decoded  p50 {la['decoded_ms']['p50']:.2f} ms, p99 "
                  f"{la['decoded_ms']['p99']:.2f} ms, max {la['decoded_ms']['max']:.1f} ms",
                  f"   logged   p50 {la['logged_ms']['p50']:.2f} ms, p99 "
                  f"{la['logged_ms']['p99']:.2f} ms, max {la['logged_ms']['max']:.1f} ms "
                  f"(first half p50 {la['logged_first_half_ms']['p50']:.2f}, second half "
                  f"{la['logged_second_half_ms']['p50']:.2f})",
                  f"   received {la['state_received']}, missed {la['state_missed']}"]
    for rate, t in r.get("throughput", {}).items():
        lines += [f"3. viewer throughput at {rate}/s: {t['offered']} snapshots offered at "
                  f"{t['offered_per_s']:.0f}/s -> {t['logged_per_s']:.0f} logged into Rerun "
                  f"per s, missed {t['state_missed']}, lag at end {t['lag_at_end_ms']:.0f} ms"
                  f" (>= {TARGET_VIEWER_PER_S:g}/s without loss: "
                  f"{'met' if t['meets_target'] else 'no'})"]
    lines += ["", f"elapsed {r['elapsed_s']:.1f} s"]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# command line


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line arguments (``--quick``: tiny sizes for a smoke test)."""
    p = argparse.ArgumentParser(prog="tools/bench_telemetry.py",
                                description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="anymal_b")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--rate", type=float, default=400.0, help="loop rate [Hz]")
    p.add_argument("--duration", type=float, default=5.0, help="per scenario and round [s]")
    p.add_argument("--work-us", type=float, default=400.0,
                   help="controller work per tick [µs] (CPU spin)")
    p.add_argument("--scenarios", default=",".join(SCENARIOS),
                   help=f"comma-separated subset of {','.join(SCENARIOS)}")
    p.add_argument("--flood-n", type=int, default=4000, help="throughput: snapshots (0: skip)")
    p.add_argument("--flood-rates", default="800,2000",
                   help="throughput: offered snapshots per s, comma-separated")
    p.add_argument("--rounds", type=int, default=2,
                   help="rounds of the loop scenarios (interleaved)")
    p.add_argument("--ring", type=int, default=8192, help="probe ring channel [samples]")
    p.add_argument("--fifo", type=int, default=0, metavar="PRIORITY",
                   help="run the loop thread under SCHED_FIFO at this priority (0: off)")
    p.add_argument("--gc-freeze", action="store_true",
                   help="gc.freeze() after start-up (as the robot runtime does before its loop)")
    p.add_argument("--switch-interval-us", type=float, default=0.0,
                   help="sys.setswitchinterval for the loop's process [µs] (0: Python's 5000)")
    p.add_argument("--viewer-nice", type=int, default=10,
                   help="niceness of the viewer and probe processes (0: same as the loop)")
    p.add_argument("--quick", action="store_true", help="tiny sizes (figures not meaningful)")
    p.add_argument("--_probe", dest="probe", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--connect", default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--rrd", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--idle-timeout", type=float, default=20.0, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    a.scenarios = [s for s in a.scenarios.split(",") if s]
    try:
        a.flood_rates = [float(x) for x in a.flood_rates.split(",") if x]
    except ValueError:
        p.error(f"--flood-rates: expected numbers, got {a.flood_rates!r}")
    unknown = set(a.scenarios) - set(SCENARIOS)
    if unknown:
        p.error(f"--scenarios: unknown {sorted(unknown)} (known: {', '.join(SCENARIOS)})")
    if a.quick:
        a.duration = min(a.duration, 0.5)
        a.flood_n = min(a.flood_n, 200)
        a.rounds = 1
    if not (a.rate > 0 and a.duration > 0 and a.work_us >= 0 and a.rounds >= 1
            and all(r > 0 for r in a.flood_rates)):
        p.error("--rate, --duration, --flood-rates must be > 0, --rounds >= 1, --work-us >= 0")
    if a.work_us * 1e-6 >= 1.0 / a.rate:
        p.error(f"--work-us {a.work_us:g} leaves no time in a {1e6 / a.rate:g} µs period")
    if a.probe and (a.connect is None or a.out is None or a.rrd is None or a.ready_file is None):
        p.error("--_probe needs --connect, --out, --rrd and --ready-file")
    if not (a.flood_n >= 0 and a.ring >= 1 and 0 <= a.fifo <= 99
            and a.switch_interval_us >= 0):
        p.error("--flood-n must be >= 0, --ring >= 1, --fifo 0..99, --switch-interval-us >= 0")
    if not a.probe:
        from tools.bench_common import check_robot

        check_robot(p, a.robot)
    return a


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (or the probe helper mode) and print the figures."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.probe:
        return probe_main(args)
    res = run_benchmark(args)
    if args.json:
        print(json.dumps(res, default=_json_default))
    else:
        print(format_table(res))
    return 0


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(type(x).__name__)


if __name__ == "__main__":
    sys.exit(main())
