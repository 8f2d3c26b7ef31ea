"""The whole-body-control tick and the scripted prong trial (``run_robot --controller wbc``).

Per tick (:meth:`WbcTrial.__call__`): estimate -> phase logic -> HQP -> actuator command. Any
controller error (failed or non-finite solve, non-finite estimate) takes the safe path: the
joints get a damping command, the fault is latched and reported, and nothing derived from the
failed computation is sent.

The default script is the paper's sequence: stand, lower onto the prongs, free the front legs
(obstacle clearance) and hold them up 5 s, put them down, lean right and free the left legs (box
lift), put them down, rise, stand. Operator requests (``request``) use the same phase logic.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hal.description import RobotDescription
from hal.types import ImuSample, JointCommand, JointState
from wbc.controller import WbcOutput, WholeBodyController
from wbc.errors import WbcError
from wbc.loop import StageTimer
from wbc.model import RobotModel, build_model
from wbc.phases import Phase, PhaseConfig, PhaseManager

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScriptStep:
    """Issue ``request`` once the phase is ``when`` and has lasted ``after_s`` [s]."""

    when: Phase
    after_s: float
    request: str


def default_script(cfg: PhaseConfig) -> tuple[ScriptStep, ...]:
    """The trial of the paper's experiments (times include the blends and lifts)."""
    lift = cfg.blend_s + cfg.lift_duration_s
    return (
        ScriptStep(Phase.STAND, 2.0, "lower"),
        ScriptStep(Phase.ON_PRONGS, 1.0, "free-front-legs"),
        ScriptStep(Phase.FREE_FRONT_LEGS, lift + 5.0, "place-feet"),
        ScriptStep(Phase.ON_PRONGS, 1.0, "lean-lift-left"),
        ScriptStep(Phase.LEAN_FREE_LEFT_LEGS, cfg.lean_duration_s + lift + 3.0, "place-feet"),
        ScriptStep(Phase.ON_PRONGS, 1.0, "rise"),
        ScriptStep(Phase.STAND, 2.0, "done"),
    )


class WbcTrial:
    """Estimator + phases + whole-body controller as a :class:`wbc.loop.TickHandler`.

    Args:
        desc: Robot description.
        rate_hz: Control rate [Hz].
        script: Requests to issue (None: the default trial; empty: operator only).
        estimator: State estimator (default :class:`wbc.estimator.StateEstimator`).
        backend: HQP backend.
        on_finish: Called once when the script has run to its end.
        supervisor: A :class:`safety.supervisor.Supervisor` (None: one with default
            thresholds).
        suf_worker: A started :class:`safety.suf_worker.SufWorker` fed every
            ``suf_every`` ticks, or None (no SUF in the loop).
    """

    def __init__(self, desc: RobotDescription, rate_hz: float = 400.0, *,
                 script: tuple[ScriptStep, ...] | None = None, estimator: Any = None,
                 backend: str = "daqp", phase_config: PhaseConfig | None = None,
                 on_finish: Callable[[], None] | None = None,
                 supervisor: Any = None, suf_worker: Any = None) -> None:
        self.desc = desc
        self.rm: RobotModel = build_model(desc)
        self.cfg = phase_config or PhaseConfig()
        self.phases = PhaseManager(self.rm, self.cfg)
        self.controller = WholeBodyController(self.rm, rate_hz, backend=backend)
        if estimator is None:
            from wbc.estimator import StateEstimator

            estimator = StateEstimator(self.rm, rate_hz)
        self.estimator = estimator
        self.script = list(default_script(self.cfg) if script is None else script)
        if supervisor is None:
            from safety.supervisor import Supervisor

            supervisor = Supervisor(desc.joint_names, desc.tau_max_Nm,
                                    desc.actuator.max_temperature_C)
        self.supervisor = supervisor
        self.suf_worker = suf_worker
        self.suf_every = max(1, round(rate_hz / 50.0))
        self.on_finish = on_finish
        self.finished = threading.Event()
        self.fault: str | None = None
        self.last: WbcOutput | None = None
        self.last_suf: Any = None
        """The SUF worker's latest sample as of this tick (None: none yet or no worker)."""
        self.last_q = self.rm.q_stand()
        self.last_v = np.zeros(self.rm.nv)
        self.tau_max = desc.tau_max_Nm
        self.max_tau_ratio = 0.0
        self.max_tau_cmd = np.zeros(desc.n_joints)
        self.solver_failures = 0
        self.level_status: dict[str, int] = {}
        self._height_min = math.inf
        self._height_max = -math.inf
        self._height_last = math.nan
        """Estimated base height [m]: running min / max / last (no per-tick history kept)."""
        self._requests: list[tuple[str, threading.Event | None, list[Any]]] = []
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ operator
    def request(self, what: str, timeout_s: float = 1.0) -> tuple[bool, str]:
        """Queue an operator request for the loop thread; wait for its answer [s]."""
        done = threading.Event()
        box: list[Any] = []
        with self._lock:
            self._requests.append((what, done, box))
        if not done.wait(timeout_s):
            return False, "the control loop did not answer in time"
        return bool(box[0]), str(box[1])

    def post(self, what: str) -> None:
        """Queue a request without waiting for its answer (see :meth:`request`)."""
        with self._lock:
            self._requests.append((what, None, []))

    def _serve_requests(self, t: float) -> None:
        with self._lock:
            pending, self._requests = self._requests, []
        for what, done, box in pending:
            if what == "estop":
                self.supervisor.estop(t)
                ans = (True, "emergency stop latched: damping")
            elif what == "damping":
                self.supervisor.estop(t, who="damping request")
                ans = (True, "damping latched")
            elif what == "reset":
                ans = self.supervisor.reset(t)
                if ans[0] and self.fault is not None and self.fault.startswith("safety"):
                    self.fault = None
            elif what == "status":
                ans = (True, f"phase {self.phases.phase.value}; fault {self.fault}; "
                       f"latched {self.supervisor.latched}")
            elif self.fault is not None:
                ans = (False, f"controller faulted: {self.fault}")
            else:
                ans = self.phases.request(what, t)
            box.extend(ans)
            if done is not None:
                done.set()

    def _run_script(self, t: float) -> None:
        if not self.script or self.fault is not None:
            return
        step = self.script[0]
        ph = self.phases
        if ph.phase is step.when and t - ph.phase_since >= step.after_s:
            self.script.pop(0)
            if step.request == "done":
                self._finish(t)
                return
            ok, _ = ph.request(step.request, t)
            if not ok:
                self.script.insert(0, step)  # retry next tick (e.g. still blending)

    def _finish(self, t: float) -> None:
        log.info("trial finished at t = %.2f s", t)
        self.finished.set()
        if self.on_finish is not None:
            self.on_finish()

    # ------------------------------------------------------------------ tick
    def warmup(self, state: JointState, imu: ImuSample, n: int = 20) -> None:
        """Run the controller on the current reading before the loop starts.

        The first-call costs of the solvers and pinocchio are paid here, not in the first
        real-time ticks.
        """
        scratch = WholeBodyController(self.rm, 1.0 / self.controller.dt,
                                      backend="daqp")
        from wbc.estimator import StateEstimator

        est = StateEstimator(self.rm, 1.0 / self.controller.dt)
        ph = PhaseManager(self.rm, self.cfg)
        for k in range(n):
            try:
                e = est.update(state, imu, list(ph.contacts), k * self.controller.dt)
                scratch.compute(e.q, e.v, ph.targets(k * self.controller.dt, e.q, e.v))
            except Exception:  # warm-up only: the real ticks report errors
                return

    def __call__(self, tick: int, t_s: float, state: JointState, imu: ImuSample,
                 timer: StageTimer) -> JointCommand:
        """Command of one tick (never raises: errors end in the damping command)."""
        n = self.desc.n_joints
        self._serve_requests(t_s)
        if self.fault is not None or self.supervisor.latched is not None:
            # the safe path: still judge the state (reset needs it) but send damping
            self.supervisor.check(t_s, state, imu, self.last_q, None, self.phases.phase.value)
            return JointCommand.damping(n)
        try:
            t0 = time.perf_counter()
            est = self.estimator.update(state, imu, list(self.phases.contacts), t_s)
            t1 = time.perf_counter()
            timer.record("estimate", t1 - t0)
            self._run_script(t_s)
            forces = self.last.forces_N if self.last is not None else None
            targets = self.phases.targets(t_s, est.q, est.v, forces)
            out = self.controller.compute(est.q, est.v, targets)
            if out.caps_lifted:
                self.phases.release_stalled(out.caps_lifted, t_s)
            cmd = self.controller.command(out, est.v)
            t2 = time.perf_counter()
            timer.record("control", t2 - t1)
            suf = None
            if self.suf_worker is not None:
                if tick % self.suf_every == 0:
                    self.suf_worker.submit(est.q, self.phases.contacts, t_s)
                suf = self.suf_worker.latest()
            self.last_suf = suf
            verdict = self.supervisor.check(t_s, state, imu, est.q, out.tau_Nm,
                                            self.phases.phase.value, suf)
            timer.record("supervise", time.perf_counter() - t2)
        except (WbcError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            self.solver_failures += 1
            self.fault = f"{type(exc).__name__}: {exc}"
            log.error("controller fault at t = %.3f s, going to damping: %s", t_s, self.fault)
            self.phases._event(t_s, "fault", self.fault)
            return JointCommand.damping(n)
        self.last = out
        self.last_q, self.last_v = est.q.copy(), est.v.copy()
        if verdict.damping:
            self.fault = f"safety: {verdict.fault}"
            log.error("supervisor latched at t = %.3f s: %s", t_s, verdict.fault)
            self.phases._event(t_s, "fault", self.fault)
            return JointCommand.damping(n)
        if verdict.request == "lower" and self.phases.phase is Phase.STAND:
            ok, _ = self.phases.request("lower", t_s)
            if ok:
                self.script = [st for st in self.script if st.when is not Phase.STAND]
        ratio = np.abs(out.tau_Nm) / self.tau_max
        self.max_tau_ratio = max(self.max_tau_ratio, float(ratio.max()))
        np.maximum(self.max_tau_cmd, np.abs(out.tau_Nm), out=self.max_tau_cmd)
        for s in out.level_status:
            self.level_status[s] = self.level_status.get(s, 0) + 1
        z = float(est.q[2])
        self._height_last = z
        if z < self._height_min:
            self._height_min = z
        if z > self._height_max:
            self._height_max = z
        return cmd

    # ------------------------------------------------------------------ report
    def summary(self) -> dict[str, Any]:
        """What the trial did (phases with their start times, torques, faults)."""
        return {
            "phases": [{"phase": p, "t_s": round(t, 4)} for p, t in self.phases.history],
            "phase": self.phases.phase.value,
            "trial_finished": self.finished.is_set(),
            "events": [{"t_s": round(e.t_s, 4), "kind": e.kind, "message": e.message}
                       for e in self.phases.events],
            "controller_fault": self.fault,
            "safety_latched": self.supervisor.latched,
            "safety_events": [{"t_s": round(e.t_s, 4), "severity": e.severity.name,
                               "source": e.source, "message": e.message}
                              for e in self.supervisor.events],
            "suf_last_N": (None if self.suf_worker is None or self.suf_worker.latest() is None
                           else finite_or_none(self.suf_worker.latest().suf_N)),
            "solver_failures": self.solver_failures,
            "fallback_solves": self.controller.fallback_solves,
            "degraded_ticks": self.controller.degraded_ticks,
            "caps_lifted_ticks": self.controller.caps_lifted_ticks,
            "last_degraded_error": self.controller.last_degraded_error,
            "max_abs_tau_ratio": self.max_tau_ratio,
            "max_abs_tau_cmd_Nm": self.max_tau_cmd.tolist(),
            "level_status_counts": self.level_status,
            "base_height_est_m": {"min": finite_or_none(self._height_min),
                                  "max": finite_or_none(self._height_max),
                                  "last": finite_or_none(self._height_last)},
        }


def finite_or_none(x: float) -> float | None:
    """JSON-friendly float."""
    return x if math.isfinite(x) else None
