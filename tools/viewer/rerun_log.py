"""Log decoded telemetry messages to a Rerun recording, stamped with the controller's time.

Entity layout (see docs/telemetry.md): ``world/robot/<joint>/<geom>`` (the URDF's collision
primitives on joint frames moved by forward kinematics of the received q),
``world/base_trajectory``, ``world/contacts/forces`` (arrows, 2 mm/N) and
``world/contacts/state``; ``joints/tau_cmd``, ``joints/tau_meas``, ``joints/tau_limit/*``;
``suf/value``, ``suf/threshold/<name>``; ``rfp/mesh``, ``rfp/suf_sphere``, ``rfp/worst``;
``timing/*``, ``thermal/temperature``, ``can/*``, ``tasks/<name>``; ``log/phase``,
``log/events``; ``telemetry/missed/<topic>``. Timelines: ``tick`` (sequence) and
``controller_time`` (duration [s]).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
import pinocchio as pin
import rerun as rr
import rerun.blueprint as rrb

from deploy.telemetry.schema import META_TOPIC, Message
from hal.description import RobotDescription
from tools.viewer.receiver import SequenceTracker
from tools.viewer.robot_model import RobotModel

FORCE_SCALE_M_PER_N = 0.002
_LEVEL = {"info": "INFO", "warning": "WARN", "error": "ERROR", "critical": "CRITICAL"}
_IN_CONTACT = (40, 200, 80)
_NO_CONTACT = (150, 150, 150)


SUF_COLOUR = (40, 110, 220)
THRESHOLD_COLOURS = {"warn": (230, 150, 20), "lower": (200, 30, 30)}
"""Colours of the SUF line and its thresholds (the SUF view names them in its title)."""


def blueprint() -> rrb.Blueprint:
    """Lay out the views: 3-D robot and contacts, torques, SUF, RFP, timing, and the text logs.

    Each time-series view holds one unit (the unit is in its name): N·m, N, s, °C, fraction
    of the bit rate, counts. The plot legends are off: a Rerun legend is drawn inside the plot
    (in one of its corners) and with 5 to 26 series it hides part of the data. The series are
    named on hover and in the blueprint panel; the titles say which colour is which where
    that is needed to read the plot.
    """
    no_legend = rrb.PlotLegend(visible=False)

    def plot(origin: str, name: str, contents: list[str] | None = None) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=no_legend,
                                  contents=contents or ["+ $origin/**"])

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin="world", name="Robot and contact forces",
                    # Front-left three-quarter view of a robot standing at the origin [m].
                    eye_controls=rrb.EyeControls3D(position=[1.3, 1.1, 0.8],
                                                   look_target=[0.0, 0.0, 0.25],
                                                   eye_up=[0.0, 0.0, 1.0])),
                rrb.TextLogView(origin="log", name="Phase and safety events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                plot("joints", "Joint torques [N·m]: commanded, measured, ±limit (red)"),
                plot("suf", "SUF [N] (blue), warn (orange) and lower (red) thresholds",
                     ["+ $origin/value", "+ $origin/threshold/**"]),
                plot("timing", "Tick stages [s]", ["+ $origin/**",
                                                   "- $origin/deadline_misses"]),
            ),
            rrb.Vertical(
                rrb.Spatial3DView(origin="rfp", name="RFP [N] and SUF sphere"),
                plot("thermal", "Temperatures [°C]"),
                rrb.Tabs(
                    plot("can/bus_load", "CAN bus load [fraction]"),
                    plot("timing/deadline_misses", "Deadline misses [count]"),
                    plot("suf/age_s", "SUF age [s]"),
                    plot("can/counters", "CAN counters [count]"),
                    plot("telemetry/missed", "Telemetry missed [count]"),
                    active_tab=0,
                ),
            ),
            column_shares=[3, 2, 2],
        ),
        # The views fill the window; the side panels open on demand, the time bar stays.
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="controller_time"),
    )


class RerunTelemetryLogger:
    """Turns telemetry messages into Rerun logs on one recording stream.

    Args:
        rec: The recording stream (the caller chooses spawn, serve or save).
        desc: Robot description (same file as the controller).
        model_rate_hz: Rate [Hz, controller time] of the 3-D robot, contacts and trajectory.
        trajectory_s: Length of the drawn base trajectory [s].
    """

    def __init__(self, rec: rr.RecordingStream, desc: RobotDescription,
                 model_rate_hz: float = 50.0, trajectory_s: float = 3.0) -> None:
        self.rec = rec
        self.desc = desc
        self.model = RobotModel(desc)
        self.model_period_s = 1.0 / model_rate_hz
        self._last_model_t = -math.inf
        self._trajectory: deque[np.ndarray] = deque(maxlen=max(2, int(trajectory_s
                                                                       * model_rate_hz)))
        self._phase: str | None = None
        self._current_time = 0.0
        self._suf = math.nan
        self._suf_dir = np.zeros(3)
        self.logged: dict[str, int] = {}

    def log_static(self) -> None:
        """Log the robot's geometry, series names and styles (once, before any message)."""
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for p in self.model.primitives:
            path = f"world/robot/{p.joint}/{p.name}"
            q = pin.Quaternion(p.rotation)
            xyzw = [q.x, q.y, q.z, q.w]
            rec.log(path, rr.Transform3D(translation=p.translation_m,
                                         quaternion=rr.Quaternion(xyzw=xyzw)),
                    static=True)
            color = (230, 120, 40) if p.kind == "capsule" else (170, 170, 190)
            if p.kind == "box":
                rec.log(path, rr.Boxes3D(sizes=[p.size_m], colors=[color],
                                         fill_mode="solid"), static=True)
            elif p.kind == "cylinder":
                rec.log(path, rr.Cylinders3D(radii=[p.size_m[0]], lengths=[p.size_m[1]],
                                             colors=[color], fill_mode="solid"), static=True)
            elif p.kind == "sphere":
                rec.log(path, rr.Ellipsoids3D(radii=[p.size_m[0]], colors=[color],
                                              fill_mode="solid"), static=True)
            else:
                rec.log(path, rr.Capsules3D(radii=[p.size_m[0]], lengths=[p.size_m[1]],
                                            colors=[color], fill_mode="solid"), static=True)
        names = list(self.desc.joint_names)
        for series in ("tau_cmd", "tau_meas"):
            rec.log(f"joints/{series}", rr.SeriesLines(names=[f"{n} {series}" for n in names]),
                    static=True)
        rec.log("joints/tau_limit", rr.SeriesLines(names=["+tau_max", "-tau_max"],
                                                   colors=[(200, 30, 30), (200, 30, 30)]),
                static=True)
        rec.log("thermal/temperature", rr.SeriesLines(names=names), static=True)
        rec.log("suf/value", rr.SeriesLines(names=["SUF"], colors=[SUF_COLOUR], widths=[2.0]),
                static=True)
        for name, colour in THRESHOLD_COLOURS.items():
            rec.log(f"suf/threshold/{name}", rr.SeriesLines(names=[name], colors=[colour]),
                    static=True)
        rec.log("world/ground", rr.Boxes3D(centers=[[0, 0, -0.005]], sizes=[[3.0, 2.0, 0.01]],
                                           colors=[(90, 90, 90)], fill_mode="solid"),
                static=True)

    # ------------------------------------------------------------------ per message

    def log(self, msg: Message, tracker: SequenceTracker | None = None) -> None:
        """Log one message at its controller time."""
        rec = self.rec
        rec.set_time("tick", sequence=msg.tick)
        rec.set_time("controller_time", duration=msg.time_s)
        self._current_time = msg.time_s
        f = msg.fields
        handler = getattr(self, f"_log_{msg.topic}", None)
        if handler is not None:
            handler(f)
        self.logged[msg.topic] = self.logged.get(msg.topic, 0) + 1
        if msg.topic == META_TOPIC and tracker is not None:
            for topic in tracker.topics:
                c = tracker.topics[topic]
                rec.log(f"telemetry/missed/{topic}",
                        rr.Scalars([float(c.missed + tracker.tail_missed(topic))]))

    def _log_state(self, f: Mapping[str, Any]) -> None:
        rec = self.rec
        tau_cmd = np.asarray(f["tau_cmd_Nm"])
        rec.log("joints/tau_cmd", rr.Scalars(tau_cmd))
        rec.log("joints/tau_meas", rr.Scalars(np.asarray(f["tau_meas_Nm"])))
        phase = str(f["phase"])
        if phase != self._phase:
            rec.log("log/phase", rr.TextLog(f"phase {phase}", level="INFO"))
            self._phase = phase
        t = self._current_time
        if t - self._last_model_t < self.model_period_s - 1e-9:
            return
        self._last_model_t = t
        q = np.asarray(f["q"], dtype=float)
        poses = self.model.joint_poses(q)
        for joint, (pos, quat) in poses.items():
            rec.log(f"world/robot/{joint}",
                    rr.Transform3D(translation=pos, quaternion=rr.Quaternion(xyzw=quat)))
        self._trajectory.append(q[:3].copy())
        rec.log("world/base_trajectory", rr.LineStrips3D([np.array(self._trajectory)],
                                                         colors=[(60, 120, 230)]))
        points = self.model.contact_points(q)
        forces: Mapping[str, Any] = f["contact_forces_N"]
        state: Mapping[str, Any] = f["contact_state"]
        names = [n for n in forces if n in points]
        if names:
            origins = np.array([points[n] for n in names])
            vecs = np.array([np.asarray(forces[n]) for n in names]) * FORCE_SCALE_M_PER_N
            colors = [_IN_CONTACT if state.get(n, False) else _NO_CONTACT for n in names]
            rec.log("world/contacts/forces", rr.Arrows3D(origins=origins, vectors=vecs,
                                                         radii=0.008, colors=colors,
                                                         labels=names, show_labels=False))
            rec.log("world/contacts/state", rr.Points3D(origins, radii=0.035, colors=colors))

    def _log_timing(self, f: Mapping[str, Any]) -> None:
        for name, dt in f["stage_times_s"].items():
            self.rec.log(f"timing/{name}", rr.Scalars([float(dt)]))
        self.rec.log("timing/deadline_misses", rr.Scalars([float(f["deadline_misses"])]))

    def _log_tasks(self, f: Mapping[str, Any]) -> None:
        for name, err in f["task_errors"].items():
            self.rec.log(f"tasks/{name}", rr.Scalars([float(np.linalg.norm(err))]))

    def _log_thermal(self, f: Mapping[str, Any]) -> None:
        self.rec.log("thermal/temperature", rr.Scalars(np.asarray(f["temperature_C"])))
        tau_max = self.desc.tau_max_Nm
        self.rec.log("joints/tau_limit", rr.Scalars([float(tau_max.max()),
                                                     -float(tau_max.max())]))

    def _log_can(self, f: Mapping[str, Any]) -> None:
        for bus, load in f["bus_load"].items():
            self.rec.log(f"can/bus_load/{bus}", rr.Scalars([float(load)]))
        for name, n in f["can_counters"].items():
            self.rec.log(f"can/counters/{name}", rr.Scalars([float(n)]))

    def _log_suf(self, f: Mapping[str, Any]) -> None:
        suf = float(f["suf_N"])
        self._suf = suf
        self._suf_dir = np.asarray(f["suf_direction"], dtype=float)
        if math.isfinite(suf):
            self.rec.log("suf/value", rr.Scalars([suf]))
        self.rec.log("suf/age_s", rr.Scalars([float(f["suf_age_s"])]))
        for name, thr in f["suf_thresholds_N"].items():
            self.rec.log(f"suf/threshold/{name}", rr.Scalars([float(thr)]))
        if math.isfinite(suf):
            self.rec.log("rfp/suf_sphere", rr.Ellipsoids3D(radii=[suf], colors=[(230, 60, 60)],
                                                           fill_mode=rr.components.FillMode.MajorWireframe))
            self.rec.log("rfp/worst", rr.Arrows3D(vectors=[self._suf_dir * suf],
                                                  colors=[(230, 60, 60)]))

    def _log_rfp(self, f: Mapping[str, Any]) -> None:
        self.rec.log("rfp/mesh", rr.Mesh3D(vertex_positions=np.asarray(f["vertices_N"]),
                                           triangle_indices=np.asarray(f["faces"]),
                                           albedo_factor=(80, 140, 230, 120)))

    def _log_events(self, f: Mapping[str, Any]) -> None:
        for severity, text, source in f["events"]:
            self.rec.log("log/events", rr.TextLog(f"[{source}] {text}" if source else text,
                                                  level=_LEVEL.get(severity, "INFO")))

    def log_many(self, msgs: list[Message], tracker: SequenceTracker | None = None) -> None:
        """Log a batch of messages in order."""
        for m in msgs:
            self.log(m, tracker)
