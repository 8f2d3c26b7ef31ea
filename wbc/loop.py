"""The fixed-rate control loop: absolute-deadline schedule, per-stage timing, overrun counting.

One tick: ``receive (drain the bus) -> step (estimate, supervise, control) -> send -> publish``.
The loop never waits on anything but the bus drain and its own deadline. Two pacings:

``realtime``
    Ticks are scheduled at ``t0 + k·period`` on the monotonic clock; the loop sleeps until the
    next deadline (coarse sleep, then a short spin). A tick that ends after its deadline is an
    overrun; if the loop falls a whole period behind, the missed ticks are skipped (counted)
    rather than run back to back.
``bus``
    The bus paces the loop (the sim bank's lockstep mode): the receive waits until every
    actuator answered the last command. No sleeping; deadlines are not meaningful.

Timing per tick and stage is kept in preallocated ring buffers (no allocation per tick) and
summarised as median / p99 / max.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from hal.timing import sleep_until
from hal.types import ImuSample, JointCommand, JointState

Pacing = Literal["realtime", "bus"]


class Bus(Protocol):
    """What the loop needs of the HAL driver."""

    def receive(self, timeout_s: float = 0.0) -> tuple[JointState, ImuSample]:
        """Drain the bus; wait up to ``timeout_s`` [s] for the actuators' answers."""
        ...

    def send(self, cmd: JointCommand) -> None:
        """Send one command per actuator."""
        ...


class TickHandler(Protocol):
    """Compute this tick's command; may record extra stage times in ``timer``."""

    def __call__(self, tick: int, t_s: float, state: JointState, imu: ImuSample,
                 timer: StageTimer) -> JointCommand:
        """Return the command of tick ``tick`` at controller time ``t_s`` [s]."""
        ...


STAGES = ("receive", "estimate", "supervise", "control", "send", "publish", "tick")


class StageTimer:
    """Ring buffers of per-stage durations [s] (preallocated; ``capacity`` ticks)."""

    def __init__(self, capacity: int = 1 << 16, stages: tuple[str, ...] = STAGES) -> None:
        self.capacity = capacity
        self.stages = stages
        self._buf = {s: np.zeros(capacity) for s in stages}
        self._n = 0
        self._current = dict.fromkeys(stages, 0.0)

    def record(self, stage: str, seconds: float) -> None:
        """Set this tick's duration of ``stage`` [s] (accumulates within a tick)."""
        self._current[stage] = self._current.get(stage, 0.0) + seconds

    def end_tick(self) -> None:
        """Commit the current tick's durations."""
        i = self._n % self.capacity
        for s in self.stages:
            self._buf[s][i] = self._current[s]
            self._current[s] = 0.0
        self._n += 1

    def last(self, stage: str) -> float:
        """The last committed duration of ``stage`` [s]."""
        return float(self._buf[stage][(self._n - 1) % self.capacity]) if self._n else 0.0

    def stats(self) -> dict[str, dict[str, float]]:
        """Median, p99 and max per stage [ms] over the buffered ticks."""
        n = min(self._n, self.capacity)
        out: dict[str, dict[str, float]] = {}
        for s in self.stages:
            if n == 0:
                out[s] = {"median_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0}
                continue
            a = self._buf[s][:n] * 1e3
            out[s] = {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
                      "max_ms": float(a.max())}
        return out


MAX_OVERRUN_TIMES = 100_000
"""Overrun times kept by :class:`LoopStats` (bounded: the loop never grows without limit)."""


@dataclass
class LoopStats:
    """Health of the loop (cumulative)."""

    ticks: int = 0
    overruns: int = 0
    """Ticks that ended after their deadline."""
    skipped: int = 0
    """Whole periods skipped after falling behind."""
    min_slack_s: float = math.inf
    """Smallest time left before a deadline at the end of a tick [s]."""
    realtime: dict[str, object] = field(default_factory=dict)
    """What the real-time setup obtained (SCHED_FIFO, affinity, mlockall)."""
    overrun_at_s: list[float] = field(default_factory=list)
    """Clock time [s] at the end of each overrun tick (the first ``MAX_OVERRUN_TIMES``): lets
    a benchmark tell the loop's own misses from whole-machine stalls seen by a probe at the
    same moments (tools/bench_realtime.py)."""

    def as_dict(self) -> dict[str, object]:
        """JSON-able copy."""
        return {"ticks": self.ticks, "overruns": self.overruns, "skipped": self.skipped,
                "deadline_miss_fraction": self.overruns / max(self.ticks, 1),
                "min_slack_ms": (None if math.isinf(self.min_slack_s)
                                 else 1e3 * self.min_slack_s),
                "realtime": self.realtime, "overrun_at_s": list(self.overrun_at_s)}


#: The open /dev/cpu_dma_latency request (kept for the life of the process: closing the file
#: withdraws the request).
_PM_QOS_FD: int | None = None


def hold_cpu_latency(latency_us: int = 0, path: str = "/dev/cpu_dma_latency") -> object:
    """Ask the kernel's PM QoS to keep the CPUs out of idle states deeper than ``latency_us``.

    What cyclictest does: the request holds while the file stays open, so the descriptor is
    kept for the life of the process. On a VM whose idle vCPUs halt (cpuidle ``haltpoll``),
    a 0 µs request makes the guest poll instead of halting, which here cut the wake-up
    latency of a 400 Hz sleeping loop from p99 100 ms to 1.5 ms (docs/realtime.md).
    Returns the latency held [µs] or the reason it failed (never raises).
    """
    global _PM_QOS_FD
    if _PM_QOS_FD is not None:
        return latency_us
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError as exc:
        return f"unavailable: {exc}"
    try:
        os.write(fd, int(latency_us).to_bytes(4, "little", signed=True))
    except OSError as exc:
        os.close(fd)
        return f"failed: {exc}"
    _PM_QOS_FD = fd
    return latency_us


def setup_realtime(priority: int = 80, cpu: int | None = None,
                   gil_switch_interval_us: float | None = 200.0) -> dict[str, object]:
    """Try SCHED_FIFO, CPU affinity, mlockall and a 0 µs CPU-latency request.

    ``gil_switch_interval_us`` shortens how long another Python thread of this process (the
    telemetry publisher, the operator server) may keep the interpreter lock while the loop
    thread waits for it (Python's default is 5 ms, two periods at 400 Hz); None keeps it.
    With the viewer attached (tools/bench_telemetry.py, docs/telemetry.md) SCHED_FIFO alone
    leaves 2.5× the detached misses, SCHED_FIFO with 200 µs no more than detached.
    SCHED_FIFO is set for the calling thread (the loop's) with ``SCHED_RESET_ON_FORK``: threads
    and processes it starts afterwards (the telemetry threads, Zenoh's threads, the SUF worker
    process) run under normal scheduling instead of inheriting FIFO at the loop's priority,
    where a SUF process starting up (importing pinocchio, building its model) would starve the
    sim bank's actuators.
    Reports what worked, per item (never raises).
    """
    report: dict[str, object] = {}
    if gil_switch_interval_us is not None:
        sys.setswitchinterval(gil_switch_interval_us * 1e-6)
        report["gil_switch_interval_us"] = gil_switch_interval_us
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0),
                              os.sched_param(priority))
        report["sched_fifo"] = priority
    except (OSError, AttributeError) as exc:
        report["sched_fifo"] = f"not permitted: {exc}"
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            report["affinity"] = [cpu]
        except (OSError, AttributeError) as exc:
            report["affinity"] = f"failed: {exc}"
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        mcl_current, mcl_future = 1, 2
        if libc.mlockall(mcl_current | mcl_future) == 0:
            report["mlockall"] = True
        else:
            report["mlockall"] = f"failed: errno {ctypes.get_errno()}"
    except OSError as exc:
        report["mlockall"] = f"unavailable: {exc}"
    report["cpu_dma_latency_us"] = hold_cpu_latency(0)
    return report


class FixedRateLoop:
    """Call ``step(tick, t_s)`` at a fixed rate; count overruns in :attr:`stats`.

    Args:
        step: One whole tick (receive to send); ``t_s`` is controller time, tick · period [s].
        rate_hz: Control rate [Hz]; the period must be a whole number of microseconds.
        pacing: ``realtime`` (deadline schedule) or ``bus`` (the step's receive waits for the
            lockstep sim; no sleeping).
        clock: Monotonic clock [s].
        stats: Where to count (shared with whoever reports the deadline misses).
    """

    def __init__(self, step: Callable[[int, float], object], rate_hz: float = 400.0, *,
                 pacing: Pacing = "realtime", clock: Callable[[], float] = time.monotonic,
                 stats: LoopStats | None = None) -> None:
        period_us = 1e6 / rate_hz if rate_hz > 0 else math.nan
        if not rate_hz > 0 or abs(period_us - round(period_us)) > 1e-6:
            raise ValueError(f"rate {rate_hz} Hz: the period must be a whole number of µs")
        self.step = step
        self.rate_hz = rate_hz
        self.period_s = round(period_us) * 1e-6
        self.pacing = pacing
        self.clock = clock
        self.stats = stats if stats is not None else LoopStats()
        self.tick = 0

    @property
    def t_s(self) -> float:
        """Controller time of the current tick [s] (tick · period)."""
        return self.tick * self.period_s

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        """Run until ``duration_s`` of controller time or until ``stop`` is set."""
        stop = stop or threading.Event()
        n_ticks = None if duration_s is None else round(duration_s / self.period_s)
        next_deadline = self.clock() + self.period_s
        stats, clock, step = self.stats, self.clock, self.step
        while not stop.is_set() and (n_ticks is None or self.tick < n_ticks):
            step(self.tick, self.t_s)
            end = clock()
            self.tick += 1
            stats.ticks += 1
            if self.pacing == "realtime":
                slack = next_deadline - end
                stats.min_slack_s = min(stats.min_slack_s, slack)
                if slack < 0.0:
                    stats.overruns += 1
                    if len(stats.overrun_at_s) < MAX_OVERRUN_TIMES:
                        stats.overrun_at_s.append(end)
                    behind = int(-slack // self.period_s)
                    if behind:
                        stats.skipped += behind
                        next_deadline += behind * self.period_s
                else:
                    sleep_until(next_deadline, clock)
                next_deadline += self.period_s


class ControlLoop:
    """Run ``handler`` at a fixed rate over ``bus``: receive -> handler -> send -> after_tick.

    For loops whose tick is a handler between a bus's receive and send (tests, tools); the
    robot process's staged tick is :class:`deploy.tick.RobotTick` on a :class:`FixedRateLoop`.

    Args:
        bus: The HAL driver (receive / send).
        handler: Computes the command of a tick.
        rate_hz: Control rate [Hz]; the period must be a whole number of microseconds.
        pacing: ``realtime`` (deadline schedule) or ``bus`` (lockstep sim).
        receive_timeout_s: How long a receive may wait for the actuators' answers [s]
            (``bus`` pacing: long, e.g. 1 s; ``realtime``: 0, the answers of the last command
            arrived during the previous period).
        clock: Monotonic clock [s].
        after_tick: Optional callback after each send (telemetry enqueue; must not block).
    """

    def __init__(self, bus: Bus, handler: TickHandler, rate_hz: float = 400.0, *,
                 pacing: Pacing = "realtime", receive_timeout_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 after_tick: Callable[[int, float, StageTimer], None] | None = None) -> None:
        self._loop = FixedRateLoop(self._step, rate_hz, pacing=pacing, clock=clock)
        self.bus = bus
        self.handler = handler
        self.rate_hz = rate_hz
        self.period_s = self._loop.period_s
        self.pacing = pacing
        self.receive_timeout_s = (receive_timeout_s if receive_timeout_s is not None
                                  else (1.0 if pacing == "bus" else 0.0))
        self.clock = clock
        self.after_tick = after_tick
        self.timer = StageTimer()
        self.stats = self._loop.stats

    @property
    def tick(self) -> int:
        """Index of the current tick."""
        return self._loop.tick

    @property
    def t_s(self) -> float:
        """Controller time of the current tick [s] (tick · period)."""
        return self._loop.t_s

    def _step(self, tick: int, t_s: float) -> None:
        timer, clock = self.timer, self.clock
        start = clock()
        state, imu = self.bus.receive(self.receive_timeout_s)
        t1 = clock()
        timer.record("receive", t1 - start)
        cmd = self.handler(tick, t_s, state, imu, timer)
        t2 = clock()
        self.bus.send(cmd)
        t3 = clock()
        timer.record("send", t3 - t2)
        if self.after_tick is not None:
            self.after_tick(tick, t_s, timer)
        end = clock()
        timer.record("publish", end - t3)
        timer.record("tick", end - start)
        timer.end_tick()

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        """Run until ``duration_s`` of controller time or until ``stop`` is set."""
        self._loop.run(duration_s, stop)
