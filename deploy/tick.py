"""The robot's control tick, stage by stage, in the order it runs.

One call of :meth:`RobotTick.step` is one control period::

    1 receive      drain the buses: joint states, IMU                      (hal driver)
    2 estimate     floating-base state from joints + IMU + contacts,      (wbc estimator,
                   external wrench on the base from the joint torques      wbc.external_wrench)
    3 pre-check    operator e-stop/reset, actuator faults, staleness,     (safety supervisor)
                   tilt, temperature on this tick's live data
    4 phases       operator phase requests, the trial script, the phase   (wbc phases, script)
                   logic's targets
    5 controller   five-level HQP -> torques and joint references         (wbc controller)
    6 post-check   torque margin, SUF margin; may ask to lower            (safety supervisor)
    7 command      the controller's command, or the supervisor's safe
                   command (damping) when a fault is latched
    8 send         one command frame per actuator                         (hal driver)
    9 publish      telemetry snapshot handed over (never blocks)          (deploy.telemetry)

and returns a :class:`TickRecord`: what the tick saw, decided and sent. The summary, the
telemetry tap and the benchmarks read records, nothing else.

The safe path belongs to the supervisor: any exception of stages 2-6 is latched as a
control-path fault (:meth:`safety.supervisor.Supervisor.latch_fault`) and the tick sends the
supervisor's safe command. Once latched, stages 4-6 are skipped but receive, estimate and the
pre-check keep running on live data, so the operator's status and reset see the robot as it is.
A failed receive or send is a bus fault: latched too, and the tick marks itself ``fatal`` so the
runtime stops the loop (the actuators' own watchdogs take them to damping).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from deploy.mailbox import Mailbox, Pending, SafetyCommand
from hal.actuator_bus import ActuatorBus
from hal.types import ImuSample, JointCommand, JointState
from safety.suf_worker import SufSample
from safety.supervisor import SafetyEvent, Supervisor
from wbc.controller import PhaseTargets, WbcOutput, WholeBodyController
from wbc.estimator import StateEstimator
from wbc.external_wrench import ExternalWrenchObserver, WrenchEstimate
from wbc.joint_pd import JointPdStand
from wbc.loop import LoopStats, StageTimer
from wbc.phases import Phase, PhaseEvent, PhaseManager, Request
from wbc.script import ScriptRunner

FloatArray = npt.NDArray[np.float64]
log = logging.getLogger(__name__)

_perf = time.perf_counter


@dataclass(frozen=True)
class TickEvent:
    """Something the phase logic or the supervisor reported during a tick."""

    t_s: float
    severity: str
    """``info``, ``warning``, ``error`` or ``critical``."""
    source: str
    """``wbc.phases`` or ``safety.<check>``."""
    message: str


@dataclass
class TickRecord:
    """What one tick saw, decided and sent.

    The arrays are this tick's own copies except ``state`` and ``imu``, which are the
    driver's buffers (valid until the next receive: copy them to keep them).

    Attributes:
        tick: Index of the tick.
        t_s: Controller time [s] (tick · period).
        phase: Phase after the phase stage (``STAND`` for the joint-PD controller).
        state: Joint state received this tick (pinocchio joint order).
        imu: IMU sample received this tick.
        q: Estimated pinocchio configuration (world position [m], quaternion x y z w, joints
            [rad]); the last good estimate when this tick's failed.
        v: Estimated velocity (base-local linear [m/s] and angular [rad/s], joints [rad/s]).
        targets: What the phase logic asked of the controller (None: none this tick).
        ext: The external-wrench estimate of this tick (a copy; None: no observer).
        wbc: The whole-body controller's output (None: not run this tick).
        command: The command sent.
        suf: The SUF worker's latest sample at this tick (None: none yet or no worker).
        safe_path: The supervisor's safe command was sent.
        fault: The latched fault, if any.
        lower_requested: The supervisor asked to lower onto the prongs this tick.
        events: Events raised this tick.
        stage_s: Durations of this tick's stages [s] (receive, estimate, supervise, control,
            send; publish and tick are in the loop's timer for the previous tick).
        truth: What :attr:`RobotTick.truth_probe` returned this tick (the sim's ground truth
            for tests and plots; never seen by the controller).
    """

    tick: int
    t_s: float
    phase: str
    state: JointState
    imu: ImuSample
    q: FloatArray
    v: FloatArray
    targets: PhaseTargets | None
    wbc: WbcOutput | None
    command: JointCommand
    suf: SufSample | None
    safe_path: bool
    fault: str | None
    lower_requested: bool
    events: list[TickEvent] = field(default_factory=list)
    stage_s: dict[str, float] = field(default_factory=dict)
    truth: object = None
    ext: WrenchEstimate | None = None


class SufFeed(Protocol):
    """The SUF worker as the tick uses it (``safety.suf_worker``)."""

    def submit(self, q: npt.ArrayLike, contacts: list[str], t_s: float,
               direction: npt.ArrayLike | None = None) -> None:
        """Ask for the SUF of configuration ``q`` with ``contacts`` at ``t_s`` [s].

        ``direction``: also the stance's support along it (world).
        """
        ...

    def latest(self) -> SufSample | None:
        """The newest computed sample (never waits)."""
        ...


class Controller(Protocol):
    """Stage 5: the command of one tick from the estimate and the phase targets."""

    def control(self, q: FloatArray, v: FloatArray, targets: PhaseTargets | None,
                state: JointState, ext_wrench_world: FloatArray | None = None
                ) -> tuple[WbcOutput | None, JointCommand]:
        """The controller's output (None if it has none) and the actuator command.

        ``ext_wrench_world``: the estimated external wrench on the base (force [N], moment
        about the base origin [N·m], world) for the controller to resist (None: none).
        """
        ...


class WbcController:
    """The five-level HQP whole-body controller as a tick stage."""

    def __init__(self, wbc: WholeBodyController) -> None:
        self.wbc = wbc

    def control(self, q: FloatArray, v: FloatArray, targets: PhaseTargets | None,
                state: JointState, ext_wrench_world: FloatArray | None = None
                ) -> tuple[WbcOutput | None, JointCommand]:
        """HQP solve and the joint command (torques, joint references and gains)."""
        if targets is None:
            raise ValueError("the whole-body controller needs phase targets")
        out = self.wbc.compute(q, v, targets, ext_wrench_world)
        return out, self.wbc.command(out, v)


class PdController:
    """Joint PD around the standing pose with gravity feed-forward (no phases, no HQP)."""

    def __init__(self, pd: JointPdStand) -> None:
        self.pd = pd

    def control(self, q: FloatArray, v: FloatArray, targets: PhaseTargets | None,
                state: JointState, ext_wrench_world: FloatArray | None = None
                ) -> tuple[WbcOutput | None, JointCommand]:
        """The PD command from the measured joint state (the wrench is not used)."""
        return None, self.pd.command(state)


class RobotTick:
    """One control period, receive to publish (see the module docstring for the stages).

    Args:
        bus: The actuators (the HAL driver).
        estimator: State estimator.
        supervisor: Safety supervisor (owns the safe path).
        controller: Stage 5.
        phases: Phase logic (None: the controller needs none, e.g. joint PD).
        script: Trial script (None: operator requests only).
        mailbox: Operator requests.
        suf: SUF worker fed every ``suf_every`` ticks (None: no SUF in the loop).
        n_joints: Number of actuators.
        receive_timeout_s: How long the receive may wait [s] (lockstep sim: long; realtime: 0).
        timer: Stage durations.
        loop_stats: The loop's counters (deadline misses for the telemetry).
        publish: Stage 9 (None: no telemetry); must not block and must not raise.
        observer: External-wrench observer run after the estimate (None: none).
        feedforward: Hand the observer's estimate to the controller (once it has settled).
    """

    def __init__(self, bus: ActuatorBus, estimator: StateEstimator, supervisor: Supervisor,
                 controller: Controller, phases: PhaseManager | None,
                 script: ScriptRunner | None, mailbox: Mailbox, *, suf: SufFeed | None,
                 suf_every: int, n_joints: int, receive_timeout_s: float,
                 timer: StageTimer, loop_stats: LoopStats,
                 publish: Callable[[TickRecord], None] | None = None,
                 observer: ExternalWrenchObserver | None = None,
                 feedforward: bool = True) -> None:
        self.bus = bus
        self.estimator = estimator
        self.supervisor = supervisor
        self.controller = controller
        self.phases = phases
        self.script = script
        self.mailbox = mailbox
        self.suf = suf
        self.suf_every = max(1, int(suf_every))
        self.n = n_joints
        self.receive_timeout_s = receive_timeout_s
        self.timer = timer
        self.loop_stats = loop_stats
        self.publish = publish
        self.observer = observer
        self.feedforward = bool(feedforward)
        self.fatal: str | None = None
        """Set when the bus failed: the runtime stops the loop."""
        self.truth_probe: Callable[[int, float], object] | None = None
        """Called right after the receive, while a lockstep sim waits for this tick's
        commands: reads the sim's ground truth into :attr:`TickRecord.truth` (tests, plots)."""
        self.last: TickRecord | None = None
        self._q = np.zeros(7 + n_joints)
        self._q[6] = 1.0
        self._v = np.zeros(6 + n_joints)
        self._wbc_last: WbcOutput | None = None
        self._seen_phase_events = 0
        self._seen_safety_events = 0

    # ------------------------------------------------------------------ the tick
    def step(self, tick: int, t_s: float) -> TickRecord:
        """Run one control period at controller time ``t_s`` [s]; never raises."""
        timer, sup = self.timer, self.supervisor
        stage: dict[str, float] = {}
        t_start = _perf()

        # 1 receive
        try:
            state, imu = self.bus.receive(self.receive_timeout_s)
        except Exception as exc:
            return self._bus_failed(tick, t_s, "receive", exc, stage, t_start)
        truth = self.truth_probe(tick, t_s) if self.truth_probe is not None else None
        t0 = _perf()
        stage["receive"] = t0 - t_start

        # 2 estimate (runs on the safe path too: the pre-check judges live data)
        estimate_ok = True
        ext: WrenchEstimate | None = None
        try:
            contacts = self.phases.contacts if self.phases is not None else []
            est = self.estimator.update(state, imu, list(contacts), t_s)
            self._q[:] = est.q
            self._v[:] = est.v
            ext = self._observe(state, contacts, t_s) if est.ok else None
        except Exception as exc:
            estimate_ok = False
            self._q[3:7] = imu.quat_xyzw  # the tilt check still sees the IMU
            sup.latch_fault(t_s, "controller", f"estimator: {type(exc).__name__}: {exc}")
        t1 = _perf()
        stage["estimate"] = t1 - t0

        # 3 pre-check: operator safety commands first, so an e-stop acts this tick
        pending = self.mailbox.take()
        phase_requests = [p for p in pending if not self._serve_safety(p, t_s)]
        pre = sup.pre_check(t_s, state, imu, self._q)
        t2 = _perf()
        stage["supervise"] = t2 - t1

        targets: PhaseTargets | None = None
        out: WbcOutput | None = None
        suf: SufSample | None = None
        lower = False
        cmd: JointCommand | None = None
        if not pre.damping and estimate_ok:
            try:
                # 4 phases
                targets = self._phase_stage(phase_requests, t_s)
                # 5 controller
                ff = self._feedforward(ext)
                out, cmd = self.controller.control(self._q, self._v, targets, state, ff)
                if out is not None and out.caps_lifted and self.phases is not None:
                    self.phases.release_stalled(out.caps_lifted, t_s)
                t3 = _perf()
                stage["control"] = t3 - t2
                # 6 post-check
                suf = self._suf(tick, t_s, ext)
                post = sup.post_check(
                    t_s, None if out is None else out.tau_Nm, self._phase_name(), suf,
                    ext.force_world_N if ext is not None and ext.valid
                    and not ext.prongs_assumed else None)
                lower = self._maybe_lower(post.request, t_s)
                stage["supervise"] += _perf() - t3
            except Exception as exc:
                sup.latch_fault(t_s, "controller", f"{type(exc).__name__}: {exc}")
                log.error("controller fault at t = %.3f s, going to damping: %s", t_s, exc)
                cmd = None
        for p in phase_requests:  # not served: the safe path refuses phase changes
            p.answer(False, f"safe path: {sup.latched}")

        # 7 command: the supervisor's safe command whenever a fault is latched
        safe = sup.latched is not None or cmd is None
        if safe:
            cmd = sup.safe_command(self.n)
        elif out is not None:
            self._wbc_last = out
        assert cmd is not None

        # 8 send
        t4 = _perf()
        try:
            self.bus.send(cmd)
        except Exception as exc:
            return self._bus_failed(tick, t_s, "send", exc, stage, t_start, state, imu)
        stage["send"] = _perf() - t4

        record = TickRecord(
            tick=tick, t_s=t_s, phase=self._phase_name(), state=state, imu=imu,
            q=self._q.copy(), v=self._v.copy(), targets=targets, wbc=None if safe else out,
            command=cmd, suf=suf if suf is not None else self._latest_suf(),
            safe_path=safe, fault=sup.latched, lower_requested=lower,
            events=self._new_events(), stage_s=stage, truth=truth,
            ext=None if ext is None else ext.copy())
        for s, d in stage.items():
            timer.record(s, d)

        # 9 publish (the tap never raises and never blocks)
        t5 = _perf()
        if self.publish is not None:
            self.publish(record)
        end = _perf()
        timer.record("publish", end - t5)
        timer.record("tick", end - t_start)
        timer.end_tick()
        self.last = record
        return record

    # ------------------------------------------------------------------ stage helpers
    def _feedforward(self, ext: WrenchEstimate | None) -> FloatArray | None:
        """The wrench the controller resists (world: force [N], moment [N·m]; None: none).

        What the sensors observe outright: standing, the whole estimate; on the prongs the
        push square to the prong line that rolls the robot about them (the rest of the
        estimate depends on the commanded prong forces: feeding it back would close a loop
        through the controller's own commands).
        """
        if not self.feedforward or ext is None or not ext.valid:
            return None
        if not ext.prongs_assumed:
            return ext.observed_wrench_world
        return np.concatenate([ext.line_push_world_N, np.zeros(3)])

    def _observe(self, state: JointState, contacts: list[str] | tuple[str, ...],
                 t_s: float) -> WrenchEstimate | None:
        """The external-wrench observer on this tick's estimate and measured torques."""
        if self.observer is None:
            return None
        last = self._wbc_last
        prongs = None
        if last is not None:
            prongs = {n: f for n, f in last.forces_N.items() if n in self.observer.prong_names}
        return self.observer.update(self._q, self._v, state.tau, list(contacts), t_s, prongs)

    def _serve_safety(self, p: Pending, t_s: float) -> bool:
        """Answer ``p`` if it is the supervisor's; False leaves it to the phase stage."""
        sup = self.supervisor
        if p.command is SafetyCommand.ESTOP:
            sup.estop(t_s)
            p.answer(True, "emergency stop latched: damping")
        elif p.command is SafetyCommand.DAMPING:
            sup.estop(t_s, who="damping request")
            p.answer(True, "damping latched")
        elif p.command is SafetyCommand.RESET:
            p.answer(*sup.reset(t_s))
        elif p.command is SafetyCommand.STATUS:
            p.answer(True, f"phase {self._phase_name()}; latched {sup.latched}")
        elif p.command is None:
            p.answer(False, f"unknown command {p.text!r}")
        else:
            return False
        return True

    def _phase_stage(self, requests: list[Pending], t_s: float) -> PhaseTargets | None:
        """Operator phase requests, then the script, then this tick's targets."""
        ph = self.phases
        if ph is None:
            for p in requests:
                p.answer(False, "this controller has no phases")
            requests.clear()
            return None
        for p in requests:
            p.answer(*ph.request(str(p.command), t_s))
        requests.clear()
        if self.script is not None:
            step = self.script.due(ph.phase, ph.phase_since, t_s)
            if step is not None:
                if step.request is None:
                    self.script.done(step, t_s)
                    log.info("trial finished at t = %.2f s", t_s)
                elif ph.request(step.request, t_s)[0]:
                    self.script.done(step, t_s)
        forces = self._wbc_last.forces_N if self._wbc_last is not None else None
        return ph.targets(t_s, self._q, self._v, forces)

    def _suf(self, tick: int, t_s: float, ext: WrenchEstimate | None) -> SufSample | None:
        if self.suf is None:
            return None
        if tick % self.suf_every == 0:
            contacts = self.phases.contacts if self.phases is not None else []
            push = (ext.force_world_N if ext is not None and ext.valid
                    and ext.force_norm_N > 1.0 else None)
            self.suf.submit(self._q, list(contacts), t_s, push)
        return self.suf.latest()

    def _latest_suf(self) -> SufSample | None:
        return None if self.suf is None else self.suf.latest()

    def _maybe_lower(self, request: str | None, t_s: float) -> bool:
        """The supervisor asked to lower: the phase logic decides (only from STAND)."""
        ph = self.phases
        if request != "lower" or ph is None or ph.phase is not Phase.STAND:
            return False
        ok, _ = ph.request(Request.LOWER, t_s, urgent=True)
        if ok and self.script is not None:
            self.script.skip_phase(Phase.STAND)
        return ok

    def _phase_name(self) -> str:
        return self.phases.phase.value if self.phases is not None else Phase.STAND.value

    def _new_events(self) -> list[TickEvent]:
        out: list[TickEvent] = []
        ph = self.phases
        if ph is not None and ph.n_events != self._seen_phase_events:
            new = ph.events[-min(ph.n_events - self._seen_phase_events, len(ph.events)):]
            self._seen_phase_events = ph.n_events
            out += [_phase_event(e) for e in new]
        sup = self.supervisor
        if sup.n_events != self._seen_safety_events:
            new_s = sup.events[-min(sup.n_events - self._seen_safety_events, len(sup.events)):]
            self._seen_safety_events = sup.n_events
            out += [_safety_event(e) for e in new_s]
        return out

    def _bus_failed(self, tick: int, t_s: float, what: str, exc: Exception,
                    stage: dict[str, float], t_start: float, state: JointState | None = None,
                    imu: ImuSample | None = None) -> TickRecord:
        """A receive or send raised: latch, try the safe command once, stop the loop."""
        msg = f"{what} failed: {type(exc).__name__}: {exc}"
        self.supervisor.latch_fault(t_s, "bus", msg)
        self.fatal = msg
        log.error("bus fault at t = %.3f s: %s", t_s, msg)
        cmd = self.supervisor.safe_command(self.n)
        if what == "receive":
            try:
                self.bus.send(cmd)
            except Exception:  # the bus is gone: the actuators' watchdogs take over
                log.exception("safe command not sent")
        record = TickRecord(
            tick=tick, t_s=t_s, phase=self._phase_name(),
            state=state if state is not None else JointState.empty(self.n),
            imu=imu if imu is not None else ImuSample(), q=self._q.copy(), v=self._v.copy(),
            targets=None, wbc=None, command=cmd, suf=self._latest_suf(), safe_path=True,
            fault=self.supervisor.latched, lower_requested=False, events=self._new_events(),
            stage_s=stage)
        self.timer.record("tick", _perf() - t_start)
        self.timer.end_tick()
        self.last = record
        return record


_PHASE_SEVERITY = {"fault": "error", "warning": "warning"}
_SAFETY_SEVERITY = ("info", "warning", "critical")


def _phase_event(e: PhaseEvent) -> TickEvent:
    return TickEvent(e.t_s, _PHASE_SEVERITY.get(e.kind, "info"), "wbc.phases", e.message)


def _safety_event(e: SafetyEvent) -> TickEvent:
    return TickEvent(e.t_s, _SAFETY_SEVERITY[int(e.severity)], f"safety.{e.source}", e.message)
