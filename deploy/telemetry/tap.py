"""The tick's publish stage: a :class:`~deploy.tick.TickRecord` to a telemetry snapshot.

Runs in the loop thread: a few array copies and the link's non-blocking hand-over. The CAN
counters and bus loads are read every ``can_every`` ticks (they change slowly and flattening
them costs microseconds).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np

from deploy.telemetry.robot_link import CanCounts, can_counters_from, snapshot_from_loop
from deploy.telemetry.schema import TelemetrySnapshot
from deploy.tick import TickRecord
from wbc.loop import LoopStats, StageTimer

log = logging.getLogger(__name__)


class Publisher(Protocol):
    """What the tap needs of the link (:class:`~deploy.telemetry.robot_link.RobotLink`)."""

    def publish(self, snapshot: TelemetrySnapshot, *, copy: bool = False) -> None:
        """Hand the snapshot over (never blocks)."""
        ...


class TelemetryTap:
    """Publishes one snapshot per tick (never raises: telemetry must not stop the robot).

    Args:
        link: The telemetry link.
        counters: ``driver.counters.as_dict`` (CAN frame accounting).
        bus_load: ``driver.bus_load`` (fraction of each bus's bit rate).
        timer: The tick's stage timer (the previous tick's durations are published).
        loop_stats: The loop's counters (deadline misses).
        suf_thresholds_N: The supervisor's SUF warn/lower thresholds [N].
        can_every: Read the CAN counters every this many ticks.
    """

    def __init__(self, link: Publisher, counters: Callable[[], Mapping[str, Any]],
                 bus_load: Callable[[], dict[str, float]], timer: StageTimer,
                 loop_stats: LoopStats, suf_thresholds_N: Mapping[str, float] | None,
                 can_every: int = 10) -> None:
        self.link = link
        self.counters = counters
        self.bus_load = bus_load
        self.timer = timer
        self.loop_stats = loop_stats
        self.suf_thresholds_N = dict(suf_thresholds_N or {})
        self.can_every = max(1, can_every)
        self.errors = 0
        self._can: CanCounts = CanCounts()
        self._load: dict[str, float] = {}

    def __call__(self, rec: TickRecord) -> None:
        """Publish ``rec`` (never raises)."""
        try:
            if rec.tick % self.can_every == 0:
                self._can = can_counters_from(self.counters())
                self._load = self.bus_load()
            out, suf = rec.wbc, rec.suf
            timer = self.timer
            snap = snapshot_from_loop(
                tick=rec.tick, time_s=rec.t_s, phase=rec.phase, q=rec.q, v=rec.v,
                tau_cmd_Nm=out.tau_Nm if out is not None else np.zeros(rec.command.n),
                tau_meas_Nm=rec.state.tau, temperature_C=rec.state.temperature_C,
                contact_forces_N=out.forces_N if out is not None else None,
                task_errors=out.task_errors if out is not None else None,
                stage_times_s={s: timer.last(s) for s in timer.stages},
                deadline_misses=self.loop_stats.overruns,
                can_counters=self._can, bus_load=self._load,
                suf_N=None if suf is None else suf.suf_N,
                suf_age_s=math.inf if suf is None else suf.age_s(rec.t_s),
                suf_direction=None if suf is None else suf.direction,
                suf_thresholds_N=self.suf_thresholds_N or None,
                events=[(e.severity, e.message, e.source) for e in rec.events])
            self.link.publish(snap)
        except Exception:
            self.errors += 1
            if self.errors <= 3:
                log.exception("telemetry snapshot failed (the loop goes on)")
