"""The safety supervisor: checks every tick, latches faults, decides to lower onto the prongs.

:meth:`Supervisor.check` runs once per control tick on plain data (the driver's joint state,
the estimate, the controller's torques, the phase, the latest SUF) and returns a
:class:`SafetyVerdict`:

* ``damping`` (latched until :meth:`Supervisor.reset`): e-stop; an actuator fault or expired
  actuator watchdog; an actuator that missed ``max_missed`` consecutive commands; the
  torso tilted beyond ``max_tilt_rad`` (falling); a winding above its limit. The control path
  then sends damping (STYLE: a latched fault swaps in the safe controller).
* ``request = "lower"`` while standing: the robot is close to being pushed over — the
  estimated external force on the base (``ext_force_world_N``) reached ``push_lower_ratio`` of
  what the stance can reject in that force's direction (the rejectable-force polytope's extent
  along it, :attr:`safety.suf_worker.SufSample.support_N`; the SUF, its smallest extent, until
  that is known), now or extrapolated ``push_horizon_s`` ahead along its trend; or its SUF (a
  push on the torso it cannot resist) fell below ``suf_lower_N``; or the commanded torques
  used more than ``torque_margin_lower`` of the limits for ``margin_hold_s``. Leaning on the
  prongs makes it far more robust (the paper's point), so the supervisor asks the phase logic
  to lower. The thresholds and their reasoning are in docs/safety.md.
* warnings (events only): SUF below ``suf_warn_N``, temperature within 5 °C of its limit, a
  stale SUF.

It never raises on bad input: a NaN in the state is itself a fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import numpy.typing as npt

from hal.types import ImuSample, JointCommand, JointState, StatusBits
from safety.suf_worker import SufSample

FloatArray = npt.NDArray[np.float64]


NOT_RESETTABLE = ("controller", "bus")
"""Sources of latched faults that :meth:`Supervisor.reset` refuses to clear."""


class Severity(IntEnum):
    """Severity of a safety event."""

    INFO = 0
    WARN = 1
    FAULT = 2


@dataclass(frozen=True)
class SafetyEvent:
    """Something the supervisor noticed (for telemetry and the run summary)."""

    t_s: float
    severity: Severity
    source: str
    message: str


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the supervisor (SI units).

    Attributes:
        max_missed: An actuator that has not answered this many consecutive commands is a
            fault (50 ms at 400 Hz). Counted in commands, not wall time, so a lockstep sim
            that pauses does not look like a dead actuator.
        max_tilt_rad: Torso tilt (angle between base z and world z) that means falling [rad].
        suf_warn_N: Warn when the SUF is below this [N].
        suf_lower_N: Lower onto the prongs when the SUF, while standing, is below this [N].
        max_suf_age_s: A SUF older than this is not used [s].
        torque_margin_lower: Lower when max |τ|/τ̄ exceeds this for ``margin_hold_s``.
        margin_hold_s: [s].
        temperature_margin_C: Warn this far below the winding limit [°C].
        startup_grace_s: Staleness is not judged before this controller time [s].
        push_lower_ratio: Lower when the estimated push reaches this fraction of the
            rejectable force in its direction (now or extrapolated).
        push_min_N: Pushes smaller than this are not judged (their direction is noise) [N].
        push_horizon_s: How far ahead the push's trend is extrapolated [s] (about the time
            an emergency lowering needs to put weight on the prongs).
        push_trend_window_s: Time constant of the trend's smoothing [s].
        max_support_angle_rad: The support sample is used when it was computed for a
            direction within this angle of the current push; otherwise the SUF is [rad].
    """

    max_missed: int = 20
    max_tilt_rad: float = 0.6
    suf_warn_N: float = 40.0
    suf_lower_N: float = 20.0
    max_suf_age_s: float = 0.2
    torque_margin_lower: float = 0.9
    margin_hold_s: float = 0.2
    temperature_margin_C: float = 5.0
    startup_grace_s: float = 0.05
    push_lower_ratio: float = 0.7
    push_min_N: float = 15.0
    push_horizon_s: float = 0.3
    push_trend_window_s: float = 0.1
    max_support_angle_rad: float = 0.35


@dataclass
class SafetyVerdict:
    """The supervisor's answer for one tick."""

    damping: bool = False
    request: str | None = None
    events: list[SafetyEvent] = field(default_factory=list)
    fault: str | None = None


class Supervisor:
    """Per-tick safety checks with latched faults.

    Args:
        joint_names: Joint order (for messages).
        tau_max_Nm: Torque limits [N·m].
        max_temperature_C: Winding limit [°C].
        config: Thresholds.
    """

    def __init__(self, joint_names: tuple[str, ...], tau_max_Nm: npt.ArrayLike,
                 max_temperature_C: float, config: SafetyConfig | None = None) -> None:
        self.joint_names = joint_names
        self.tau_max = np.asarray(tau_max_Nm, dtype=float)
        self.max_temperature_C = float(max_temperature_C)
        self.cfg = config or SafetyConfig()
        self.latched: str | None = None
        self.estopped_by: str | None = None
        self.events: list[SafetyEvent] = []
        self.n_events = 0
        """Events raised since start (``events`` keeps only the last 512)."""
        self.lower_requests = 0
        self.push_ratio = 0.0
        """The last push ratio judged: estimated force / rejectable force in its direction."""
        self.max_push_ratio = 0.0
        """Its largest value while standing."""
        self._push_prev: tuple[float, float] | None = None
        self._push_rate = 0.0
        self._margin_since: float | None = None
        self._warned: set[str] = set()
        self._faulted_sources: set[str] = set()

    # ------------------------------------------------------------------ operator
    def estop(self, t_s: float, who: str = "operator") -> None:
        """Latch an emergency stop (damping until :meth:`reset`)."""
        self.estopped_by = who
        self._latch(t_s, "estop", f"emergency stop by {who}")

    def reset(self, t_s: float, who: str = "operator") -> tuple[bool, str]:
        """Clear a latched fault or e-stop (the caller re-enables the actuators)."""
        if self.latched is None:
            return False, "nothing latched"
        if self.latched.split(":", 1)[0] in NOT_RESETTABLE:
            return False, (f"{self.latched}: a control-path fault is not reset; restart the "
                           "robot process")
        self._event(t_s, Severity.INFO, "reset", f"{who} reset: {self.latched}")
        self.latched = None
        self.estopped_by = None
        self._warned.clear()
        self._faulted_sources.clear()
        return True, "reset"

    # ------------------------------------------------------------------ checks
    def _event(self, t: float, sev: Severity, source: str, msg: str) -> SafetyEvent:
        e = SafetyEvent(t, sev, source, msg)
        self.events.append(e)
        del self.events[:-512]
        self.n_events += 1
        return e

    def _latch(self, t: float, source: str, msg: str) -> SafetyEvent | None:
        """Latch a fault (the first one stays latched); an event once per source."""
        if self.latched is None:
            self.latched = f"{source}: {msg}"
        elif source in self._faulted_sources:
            return None
        self._faulted_sources.add(source)
        return self._event(t, Severity.FAULT, source, msg)

    def _warn_once(self, t: float, key: str, source: str, msg: str) -> SafetyEvent | None:
        if key in self._warned:
            return None
        self._warned.add(key)
        return self._event(t, Severity.WARN, source, msg)

    @staticmethod
    def _add(out: list[SafetyEvent], e: SafetyEvent | None) -> None:
        if e is not None:
            out.append(e)

    def latch_fault(self, t_s: float, source: str, message: str) -> SafetyEvent | None:
        """Latch a fault found outside the supervisor's own checks at ``t_s`` [s].

        ``source`` ``controller`` (an estimator or controller error) or ``bus`` (a receive or
        send failed): the control path's state is suspect after these, so :meth:`reset` does
        not clear them and the robot process has to be restarted. Returns the event (None:
        this source had already been reported while latched).
        """
        return self._latch(t_s, source, message)

    def pre_check(self, t_s: float, state: JointState, imu: ImuSample,
                  q_est: npt.ArrayLike) -> SafetyVerdict:
        """Judge the live data before the controller runs.

        Actuator faults and watchdogs, staleness, non-finite state, tilt, temperature, e-stop.

        ``q_est`` is the live estimate of this tick (pinocchio free-flyer q, quaternion x y z
        w); when the estimator failed, pass the IMU orientation in ``q_est[3:7]`` so that the
        tilt is still judged.
        """
        v = SafetyVerdict()
        # judged on live data also once a fault is latched: a robot that tilts after a
        # controller fault is reported (once per source), though the first fault stays latched
        v.events.extend(self._faults(t_s, state, imu, np.asarray(q_est, dtype=float)))
        if self.latched is not None:
            v.damping = True
            v.fault = self.latched
        return v

    def post_check(self, t_s: float, tau_cmd_Nm: npt.ArrayLike | None, phase: str,
                   suf: SufSample | None = None,
                   ext_force_world_N: npt.ArrayLike | None = None) -> SafetyVerdict:
        """Judge the controller's output: torque margin [N·m], SUF [N] and push while standing.

        ``ext_force_world_N``: the estimated external force on the base (world [N]; None:
        no estimate). Returns ``request = "lower"`` when the robot should lean on its prongs.
        """
        cfg = self.cfg
        v = SafetyVerdict()
        if self.latched is not None:
            v.damping = True
            v.fault = self.latched
            return v
        if tau_cmd_Nm is not None:
            ratio = float(np.max(np.abs(np.asarray(tau_cmd_Nm, dtype=float)) / self.tau_max))
            if ratio > cfg.torque_margin_lower:
                self._margin_since = t_s if self._margin_since is None else self._margin_since
                if phase == "STAND" and t_s - self._margin_since >= cfg.margin_hold_s:
                    v.request = "lower"
                    v.events.append(self._event(
                        t_s, Severity.WARN, "torque_margin",
                        f"torques at {100 * ratio:.0f} % of their limits for "
                        f"{t_s - self._margin_since:.2f} s: lowering onto the prongs"))
            else:
                self._margin_since = None
        if ext_force_world_N is not None:
            push = self._push_check(t_s, np.asarray(ext_force_world_N, dtype=float), phase,
                                    suf)
            if push is not None:
                v.request = "lower"
                v.events.append(push)
        if suf is not None and math.isfinite(suf.suf_N):
            if suf.age_s(t_s) <= cfg.max_suf_age_s:
                if suf.suf_N < cfg.suf_lower_N and phase == "STAND":
                    v.request = "lower"
                    v.events.append(self._event(
                        t_s, Severity.WARN, "suf",
                        f"SUF {suf.suf_N:.1f} N < {cfg.suf_lower_N:.0f} N while standing: "
                        "lowering onto the prongs"))
                elif suf.suf_N < cfg.suf_warn_N:
                    warn = self._warn_once(t_s, f"suf_warn_{phase}", "suf",
                                           f"SUF {suf.suf_N:.1f} N below "
                                           f"{cfg.suf_warn_N:.0f} N in {phase}")
                    if warn:
                        v.events.append(warn)
                else:
                    self._warned.discard(f"suf_warn_{phase}")
        if v.request is not None:
            self.lower_requests += 1
        return v

    def _push_check(self, t: float, force: FloatArray, phase: str,
                    suf: SufSample | None) -> SafetyEvent | None:
        """The push against the rejectable force in its direction (module docstring)."""
        cfg = self.cfg
        mag = float(np.linalg.norm(force))
        if not math.isfinite(mag):
            return None
        if self._push_prev is not None:
            t0, m0 = self._push_prev
            dt = t - t0
            if dt > 0.0:
                a = min(1.0, dt / cfg.push_trend_window_s)
                self._push_rate += a * ((mag - m0) / dt - self._push_rate)
        self._push_prev = (t, mag)
        if phase != "STAND" or suf is None or suf.age_s(t) > cfg.max_suf_age_s:
            self.push_ratio = 0.0
            return None
        limit = suf.suf_N
        what = "SUF"
        if mag > 1e-9 and math.isfinite(suf.support_N):
            cos = float(force @ suf.support_direction) / mag
            if cos >= math.cos(cfg.max_support_angle_rad):
                limit, what = suf.support_N, "rejectable force in its direction"
        if not (math.isfinite(limit) and limit > 0.0):
            return None
        ahead = mag + max(0.0, self._push_rate) * cfg.push_horizon_s
        self.push_ratio = mag / limit
        self.max_push_ratio = max(self.max_push_ratio, self.push_ratio)
        if mag < cfg.push_min_N or ahead / limit < cfg.push_lower_ratio:
            return None
        return self._event(t, Severity.WARN, "push",
                           f"push {mag:.0f} N (rising {max(0.0, self._push_rate):.0f} N/s) "
                           f"at {100 * mag / limit:.0f} % of the {what} {limit:.0f} N "
                           f"(threshold {100 * cfg.push_lower_ratio:.0f} %, "
                           f"{cfg.push_horizon_s:.2f} s ahead): lowering onto the prongs")

    def check(self, t_s: float, state: JointState, imu: ImuSample, q_est: npt.ArrayLike,
              tau_cmd_Nm: npt.ArrayLike | None, phase: str,
              suf: SufSample | None = None) -> SafetyVerdict:
        """:meth:`pre_check` then :meth:`post_check` in one call (one verdict)."""
        v = self.pre_check(t_s, state, imu, q_est)
        if v.damping:
            return v
        post = self.post_check(t_s, tau_cmd_Nm, phase, suf)
        post.events[:0] = v.events
        return post

    @staticmethod
    def safe_command(n_joints: int) -> JointCommand:
        """The command of the safe path: every joint in damping."""
        return JointCommand.damping(n_joints)

    def _faults(self, t: float, state: JointState, imu: ImuSample,
                q: FloatArray) -> list[SafetyEvent]:
        cfg = self.cfg
        out: list[SafetyEvent] = []
        bits = int(StatusBits.FAULT) | int(StatusBits.WATCHDOG)
        bad = np.flatnonzero(np.asarray(state.status) & bits)
        if bad.size:
            names = [self.joint_names[j] for j in bad]
            self._add(out, self._latch(t, "actuator", f"fault or watchdog on {names}"))
        if t >= cfg.startup_grace_s:
            stale = np.flatnonzero((np.asarray(state.missed) >= cfg.max_missed)
                                   | np.isinf(np.asarray(state.age_s)))
            if stale.size:
                names = [self.joint_names[j] for j in stale]
                self._add(out, self._latch(t, "stale", f"no answer to the last "
                                       f"{cfg.max_missed} commands from {names}"))
        if not np.all(np.isfinite(q)) or not np.all(np.isfinite(state.q)):
            self._add(out, self._latch(t, "state", "non-finite state estimate or joint position"))
            return out
        qx, qy = float(q[3]), float(q[4])
        # tilt: angle between base z and world z: cos = 1 - 2(qx² + qy²)
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
        tilt = math.acos(max(-1.0, min(1.0, cos_tilt)))
        if tilt > cfg.max_tilt_rad:
            self._add(out, self._latch(t, "tilt", f"torso tilted {math.degrees(tilt):.0f}° "
                                   "(falling)"))
        hot = np.flatnonzero(np.asarray(state.temperature_C) > self.max_temperature_C)
        if hot.size:
            self._add(out, self._latch(t, "temperature",
                                   f"winding above {self.max_temperature_C:.0f} °C on "
                                   f"{[self.joint_names[j] for j in hot]}"))
        else:
            warm = np.flatnonzero(np.asarray(state.temperature_C) >
                                  self.max_temperature_C - cfg.temperature_margin_C)
            if warm.size:
                e = self._warn_once(t, "warm", "temperature",
                                    f"windings near their limit on "
                                    f"{[self.joint_names[j] for j in warm]}")
                if e:
                    out.append(e)
        return out
