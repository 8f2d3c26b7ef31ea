"""The whole-body controller of one tick: targets of the phase -> tasks -> 5-level HQP -> torques.

:class:`WholeBodyController` turns a :class:`PhaseTargets` (contacts with their force bounds,
torso pose references, swing-foot references; produced by :mod:`wbc.phases`) and the estimated
state into joint torques, through the strict hierarchy of :mod:`wbc.formulation` solved by
:class:`wbc.hqp.HqpSolver` (allocated once, warm-started). A failed or non-finite solve raises
(:class:`wbc.errors.SolverError`, :class:`wbc.errors.NonFiniteInput`) and nothing derived from
it is returned: the caller takes the safe path.

The actuator command is torque-based: ``tau_ff`` = the HQP torques, plus a small joint damping
around the velocity the HQP integrates to (``dq_ref = dq + q̈ dt``); no joint stiffness, so the
whole-body tasks are what holds the robot.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hal.types import JointCommand, JointMode
from wbc.errors import InfeasibleProblem, SolverError
from wbc.formulation import LevelBuilder, MotionRows, Regularisation, WbcProblem
from wbc.hqp import HqpSolution, HqpSolver
from wbc.model import RobotModel
from wbc.tasks import Contact, orientation_error_world

FloatArray = npt.NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class SwingTarget:
    """Reference of a swing foot (contact frame, world).

    Position [m], velocity [m/s], acceleration [m/s²].
    """

    p: FloatArray
    v: FloatArray = field(default_factory=lambda: np.zeros(3))
    a: FloatArray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class Gains:
    """Task-space gains: base position [1/s², 1/s], base orientation [1/s², 1/s], swing feet."""

    base_kp: float = 400.0
    base_kd: float = 40.0
    ang_kp: float = 400.0
    ang_kd: float = 40.0
    swing_kp: float = 150.0
    swing_kd: float = 20.0


@dataclass(frozen=True)
class PhaseTargets:
    """What the phase asks of the controller this tick.

    Attributes:
        phase: Phase name (for telemetry).
        contacts: Names of the contacts in the contact set (feet and prongs), in order.
        fz_max_N: Upper bound on the normal force per contact [N] (ramped to 0 before a
            contact is released, ramped up after it is made: the smooth blend).
        base_p_world: Desired base position, world [m].
        base_v_world: Desired base linear velocity, world [m/s].
        base_a_world: Feed-forward base linear acceleration, world [m/s²].
        R_world_base: Desired base orientation (3 × 3, base to world).
        base_w_world: Desired base angular velocity, world [rad/s].
        swing: Swing-foot references by foot name.
        gains: Task gains.
    """

    phase: str
    contacts: tuple[str, ...]
    fz_max_N: Mapping[str, float]
    base_p_world: FloatArray
    base_v_world: FloatArray
    base_a_world: FloatArray
    R_world_base: FloatArray
    base_w_world: FloatArray
    swing: Mapping[str, SwingTarget]
    gains: Gains = field(default_factory=Gains)


@dataclass
class WbcOutput:
    """Result of one tick.

    Attributes:
        tau_Nm: Joint torques (pinocchio order) [N·m].
        qdd: Generalised acceleration of the solution.
        forces_N: Contact force per contact name, world frame [N] (ground on robot).
        task_errors: Position/orientation errors of the tasks (world) [m], [rad].
        level_status: Status of each level (``solved_ls``, ``solved_qp``, ``no_freedom``...).
        times_s: ``model``, ``build``, ``solve`` durations [s].
    """

    tau_Nm: FloatArray
    qdd: FloatArray
    forces_N: dict[str, FloatArray]
    task_errors: dict[str, FloatArray]
    level_status: tuple[str, ...]
    times_s: dict[str, float]
    solution: HqpSolution | None = None
    caps_lifted: tuple[str, ...] = ()
    """Contacts whose normal-force cap (a make or release blend) was lifted this tick because
    level 1 was infeasible with it: the other contacts cannot carry the load within the
    friction and torque limits. The phase logic must stop releasing them."""


class WholeBodyController:
    """Five-level HQP whole-body controller over feet and prongs.

    Args:
        rm: Robot model (prong tips and foot contact points as frames).
        rate_hz: Control rate [Hz] (for the joint-velocity reference of the command).
        backend: QP backend of the HQP (``daqp`` or ``proxsuite``).
        joint_kd_Nms_rad: Joint damping added by the actuators around the integrated velocity.
        regularisation: Level-5 weights (torques, contact forces).
        degrade_from_level: Lowest-priority levels (this index and below in priority: 3 =
            swing feet and torque minimisation) that may be dropped for a tick when both
            backends fail on them: the tick then uses the optimum of the higher levels, which
            is verified against level 1 (dynamics, friction, torque bounds) like any solution.
            A failure at a higher level, or infeasibility, always raises. ``None``: never.
        max_degraded_ticks: Consecutive degraded ticks allowed; one more raises the error
            (the safe path), e.g. 8 ticks = 20 ms at 400 Hz.
        lift_caps_on_infeasible: When level 1 is infeasible while some contacts' normal forces
            are capped by a blend, solve again without those caps (the contact keeps carrying
            what it must) and report them in :attr:`WbcOutput.caps_lifted`; infeasibility
            without caps still raises.
    """

    def __init__(self, rm: RobotModel, rate_hz: float = 400.0, *, backend: str = "daqp",
                 joint_kd_Nms_rad: float = 0.5,
                 regularisation: Regularisation | None = None,
                 degrade_from_level: int | None = 3, max_degraded_ticks: int = 8,
                 lift_caps_on_infeasible: bool = True) -> None:
        self.rm = rm
        self.dt = 1.0 / rate_hz
        self.data = rm.new_data()
        self.builder = LevelBuilder(rm.model, rm.tau_max_Nm, rm.desc.friction,
                                    regularisation or Regularisation())
        self.solver = HqpSolver(backend)  # type: ignore[arg-type]
        # A second backend for a tick whose QP the first could not solve (numerical trouble,
        # not infeasibility): nothing from the failed solve is used.
        self.fallback = HqpSolver("proxsuite" if backend == "daqp" else "daqp")
        self.fallback_solves = 0
        self.degrade_from_level = degrade_from_level
        self.max_degraded_ticks = int(max_degraded_ticks)
        self.degraded_ticks = 0
        """Ticks solved with low-priority levels dropped (total)."""
        self.consecutive_degraded = 0
        self.last_degraded_error: str | None = None
        self.lift_caps_on_infeasible = bool(lift_caps_on_infeasible)
        self.caps_lifted_ticks = 0
        """Ticks solved with blend caps lifted (total)."""
        self.joint_kd = joint_kd_Nms_rad
        self._frame_of = {n: rm.contact_frame_ids([n])[0] for n in rm.contact_names}
        self._contacts: dict[tuple[str, ...], tuple[Contact, ...]] = {}
        self._model = rm.model
        self._base = rm.base_frame_id
        self._lower = np.tril_indices(rm.model.nv, -1)
        self.last_problem: WbcProblem | None = None
        """The problem of the last compute (for tests and post-mortems)."""

    def _contact_set(self, targets: PhaseTargets) -> tuple[Contact, ...]:
        """Contacts of the targets; geometry cached per name, force caps set per tick."""
        names = targets.contacts
        base = self._contacts.get(names)
        if base is None:
            base = tuple(Contact(n, self._frame_of[n]) for n in names)
            if len(self._contacts) > 256:
                self._contacts.clear()
            self._contacts[names] = base
        caps = targets.fz_max_N
        if not caps:
            return base
        out: list[Contact] | None = None
        for i, c in enumerate(base):
            fz = caps.get(c.name)
            if fz is None or fz == math.inf:
                continue
            fz = float(fz)
            if math.isnan(fz) or fz < c.fz_min_N:
                raise ValueError(f"contact {c.name!r}: fz_max_N must be ≥ fz_min_N [N]")
            if out is None:
                out = list(base)
            capped = object.__new__(Contact)
            capped.__dict__.update(c.__dict__)
            object.__setattr__(capped, "fz_max_N", fz)
            out[i] = capped
        return base if out is None else tuple(out)

    def compute(self, q: FloatArray, v: FloatArray, targets: PhaseTargets) -> WbcOutput:
        """Solve the hierarchy at the estimated (q, v) for the phase's targets.

        Raises:
            NonFiniteInput: q, v or a target is not finite.
            InfeasibleProblem: level 1 cannot hold (also with the blend caps lifted).
            SolverError: a level failed (carries the problem).
        """
        try:
            return self._compute(q, v, targets)
        except InfeasibleProblem:
            capped = tuple(n for n, fz in (targets.fz_max_N or {}).items()
                           if n in targets.contacts and math.isfinite(fz))
            if not (self.lift_caps_on_infeasible and capped):
                raise
            uncapped = dataclasses.replace(
                targets, fz_max_N={n: fz for n, fz in targets.fz_max_N.items()
                                   if n not in capped})
            try:
                out = self._compute(q, v, uncapped)
            except InfeasibleProblem:
                pass
            else:
                self.caps_lifted_ticks += 1
                return dataclasses.replace(out, caps_lifted=capped)
            raise

    def _compute(self, q: FloatArray, v: FloatArray, targets: PhaseTargets) -> WbcOutput:
        model, data = self._model, self.data
        perf = time.perf_counter
        t0 = perf()
        pin.computeAllTerms(model, data, q, v)
        pin.updateFramePlacements(model, data)
        M = data.M.copy()
        M[self._lower] = M.T[self._lower]  # pinocchio fills the upper triangle only
        h = data.nle
        t1 = perf()
        contacts = self._contact_set(targets)
        g = targets.gains
        base = self._base
        J6 = pin.getFrameJacobian(model, data, base, _LWA)
        drift6 = pin.getFrameClassicalAcceleration(model, data, base, _LWA).vector
        vel6 = pin.getFrameVelocity(model, data, base, _LWA).vector
        oMb = data.oMf[base]
        # Torso orientation (world): ω̇ = kp log3(R_des Rᵀ) + kd (ω_ref − ω); torso position.
        e_ang = orientation_error_world(oMb.rotation, targets.R_world_base)
        rhs_ang = (g.ang_kp * e_ang + g.ang_kd * (targets.base_w_world - vel6[3:])) - drift6[3:]
        e_lin = targets.base_p_world - oMb.translation
        rhs_lin = (targets.base_a_world + g.base_kp * e_lin
                   + g.base_kd * (targets.base_v_world - vel6[:3])) - drift6[:3]
        errors = {"base_orientation": e_ang, "base_position": e_lin}
        swing: list[MotionRows] = []
        for f, s in targets.swing.items():
            fid = self._frame_of[f]
            Jf = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
            drift = pin.getFrameClassicalAcceleration(model, data, fid, _LWA).linear
            vel = pin.getFrameVelocity(model, data, fid, _LWA).linear
            e = s.p - data.oMf[fid].translation
            name = f"swing_{f}"
            errors[name] = e
            swing.append(MotionRows(
                name, Jf, (s.a + g.swing_kp * e + g.swing_kd * (s.v - vel)) - drift))
        motion = ([MotionRows("base_angular", J6[3:], rhs_ang)],
                  [MotionRows("base_linear", J6[:3], rhs_lin)], swing)
        problem = self.builder.build_rows(data, q, v, contacts, motion, M, h)
        self.last_problem = problem
        t2 = perf()
        try:
            sol = self.solver.solve(problem)
        except InfeasibleProblem:
            raise
        except SolverError as first:
            self.fallback_solves += 1
            try:
                sol = self.fallback.solve(problem)
            except SolverError as second:
                err = type(second)(
                    f"the fallback backend ({self.fallback.backend.name}) failed too ({second}); "
                    f"the primary ({self.solver.backend.name}) had: {first}",
                    level_index=second.level_index,
                    level_name=second.level_name, status=second.status, qp=second.qp,
                    context=second.context)
                sol = self._degraded(problem, first, second, err)
        else:
            self.consecutive_degraded = 0
        t3 = perf()
        forces_all = sol.forces.copy()
        forces = {c.name: forces_all[i] for i, c in enumerate(contacts)}
        return WbcOutput(
            tau_Nm=sol.tau.copy(), qdd=sol.qdd.copy(), forces_N=forces, task_errors=errors,
            level_status=tuple([r.status for r in sol.levels]),
            times_s={"model": t1 - t0, "build": t2 - t1, "solve": t3 - t2}, solution=sol)

    def _degraded(self, problem: WbcProblem, first: SolverError, second: SolverError,
                  err: SolverError) -> HqpSolution:
        """Both backends failed: solve the higher levels only, or raise ``err``."""
        k = min(first.level_index, second.level_index)
        if (self.degrade_from_level is None or isinstance(second, InfeasibleProblem)
                or k < max(self.degrade_from_level, 1)
                or self.consecutive_degraded >= self.max_degraded_ticks):
            raise err from first
        try:
            sol = self.solver.solve(problem, n_levels=k)
        except SolverError as third:
            raise err from third
        self.degraded_ticks += 1
        self.consecutive_degraded += 1
        self.last_degraded_error = str(err)
        return sol

    def command(self, out: WbcOutput, v: FloatArray) -> JointCommand:
        """Actuator command of a solution: torque feed-forward plus joint damping."""
        n = self.rm.n_joints
        cmd = JointCommand.zeros(n, JointMode.PVT)
        cmd.tau_ff[:] = out.tau_Nm
        dq = np.asarray(v[6:], dtype=float)
        cmd.dq_ref[:] = dq + out.qdd[6:] * self.dt
        cmd.kd[:] = self.joint_kd
        return cmd


def rotation_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rotation matrix (base to world) from roll, pitch, yaw [rad] (Z-Y-X convention)."""
    return np.asarray(pin.rpy.rpyToMatrix(roll, pitch, yaw))
