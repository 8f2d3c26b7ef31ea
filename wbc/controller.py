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
from wbc.errors import InfeasibleProblem, NonFiniteInput, SolverError
from wbc.formulation import Level, LevelBuilder, MotionRows, Regularisation, WbcProblem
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
    """Task-space gains.

    Base position [1/s², 1/s], base orientation [1/s², 1/s], swing feet [1/s², 1/s]; and the
    support-wrench task that holds the base with the feet when both prongs are down (the base
    then has no freedom, so a slip of the prongs becomes a force the feet add to their share):
    ``support_lin_kp`` [N/m], ``support_lin_kd`` [N·s/m] on the prong tips' horizontal
    position, ``support_pitch_kp`` [N·m/rad], ``support_pitch_kd`` [N·m·s/rad] on the torso's
    pitch about the base origin.
    """

    base_kp: float = 400.0
    base_kd: float = 40.0
    ang_kp: float = 400.0
    ang_kd: float = 40.0
    swing_kp: float = 150.0
    swing_kd: float = 20.0
    support_lin_kp: float = 3000.0
    support_lin_kd: float = 400.0
    support_pitch_kp: float = 1000.0
    support_pitch_kd: float = 50.0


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
    relaxed: str | None = None
    """Level 1 was infeasible and this tick's solution relaxes its hard limits by least
    violation: ``"friction"`` (the friction pyramids became the highest-priority soft level,
    torque limits and normal-force bounds stayed hard) or ``"torque+friction"`` (the torque
    limits too, as the level above the pyramids; the command clips the torques to the
    limits) or ``"normal+torque+friction"`` (a contact would have to pull: the normal bounds
    too, first). None: every hard limit held."""
    degraded: bool = False
    """A level failed in both backends: the solution is that of the levels above it."""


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
            (the safe path), e.g. 400 ticks = 1 s at 400 Hz.
        lift_caps_on_infeasible: When level 1 is infeasible while some contacts' normal forces
            are capped by a blend, solve again without those caps (the contact keeps carrying
            what it must) and report them in :attr:`WbcOutput.caps_lifted`.
        relax_on_infeasible: When level 1 is still infeasible, relax its hard limits by least
            violation instead of raising (:attr:`WbcOutput.relaxed`): first the friction
            pyramids (a soft level right below the dynamics, so the smallest violation is
            found before any task is served), then, if the torque limits alone cannot hold
            either, the torque limits as a soft level above the pyramids. Normal-force bounds
            (unilateral contacts, blend caps) stay hard: a contact cannot pull. A loaded robot
            gets the best command within its actuator limits, never damping from a solver.
        support_force: With both prongs down, add the feet's horizontal-force task to the
            torso-linear level (:meth:`_support_force`).
    """

    def __init__(self, rm: RobotModel, rate_hz: float = 400.0, *, backend: str = "daqp",
                 joint_kd_Nms_rad: float = 0.5,
                 regularisation: Regularisation | None = None,
                 degrade_from_level: int | None = 1, max_degraded_ticks: int = 400,
                 lift_caps_on_infeasible: bool = True,
                 relax_on_infeasible: bool = True, support_force: bool = True) -> None:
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
        self.relax_on_infeasible = bool(relax_on_infeasible)
        self.support_force = bool(support_force)
        self.relaxed_ticks = 0
        """Ticks whose level 1 was relaxed by least violation (total)."""
        self.last_relaxed: str | None = None
        """The infeasibility that caused the last relaxed tick."""
        self.joint_kd = joint_kd_Nms_rad
        self._frame_of = {n: rm.contact_frame_ids([n])[0] for n in rm.contact_names}
        self._prong_names = tuple(rm.prong_frame_ids)
        self._foot_names = frozenset(rm.foot_contact_frame_ids)
        self._contacts: dict[tuple[str, ...], tuple[Contact, ...]] = {}
        self._model = rm.model
        self._base = rm.base_frame_id
        self._lower = np.tril_indices(rm.model.nv, -1)
        self.last_problem: WbcProblem | None = None
        """The problem of the last compute (for tests and post-mortems)."""
        self._errors: dict[str, FloatArray] = {}
        self._prong_anchor: FloatArray | None = None
        self._pitch_anchor = np.eye(3)
        """Torso orientation when both prongs touched down (base to world)."""
        """Mean horizontal position of the prong tips when both touched down, world [m]."""
        self._times: dict[str, float] = {}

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

    def compute(self, q: FloatArray, v: FloatArray, targets: PhaseTargets,
                ext_wrench_world: FloatArray | None = None) -> WbcOutput:
        """Solve the hierarchy at the estimated (q, v) for the phase's targets.

        ``ext_wrench_world`` (6,): an estimated external wrench on the base, force [N] and
        moment about the base origin [N·m] in the world frame (:mod:`wbc.external_wrench`);
        it enters the dynamics as a feed-forward, so the contact forces resist it.

        Raises:
            NonFiniteInput: q, v or a target is not finite.
            InfeasibleProblem: level 1 cannot hold (also with the blend caps lifted) and
                relaxing is off, or even the relaxed hierarchy has no solution.
            SolverError: a level failed (carries the problem).
        """
        try:
            return self._compute(q, v, targets, ext_wrench_world)
        except InfeasibleProblem as first:
            err = first
            capped = tuple(n for n, fz in (targets.fz_max_N or {}).items()
                           if n in targets.contacts and math.isfinite(fz))
            if self.lift_caps_on_infeasible and capped:
                uncapped = dataclasses.replace(
                    targets, fz_max_N={n: fz for n, fz in targets.fz_max_N.items()
                                       if n not in capped})
                try:
                    out = self._compute(q, v, uncapped, ext_wrench_world)
                except InfeasibleProblem as again:
                    err = again
                else:
                    self.caps_lifted_ticks += 1
                    return dataclasses.replace(out, caps_lifted=capped)
            if not self.relax_on_infeasible or self.last_problem is None:
                raise
            out = self._relaxed(self.last_problem, err)
            return dataclasses.replace(out, caps_lifted=capped) if capped else out

    def _compute(self, q: FloatArray, v: FloatArray, targets: PhaseTargets,
                 ext_wrench_world: FloatArray | None = None) -> WbcOutput:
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
        w_base = f_world = None
        if ext_wrench_world is not None:
            ew = np.asarray(ext_wrench_world, dtype=float).reshape(6)
            if not np.isfinite(ew).all():
                raise NonFiniteInput("ext_wrench_world", "not finite")
            # an estimate beyond the robot's weight is not a push it can resist (a slipping or
            # falling robot breaks the observer's stance model): bounded, direction kept
            f_n = float(np.linalg.norm(ew[:3]))
            if f_n > self.builder.weight_N:
                ew = ew * (self.builder.weight_N / f_n)
            Rt = oMb.rotation.T
            w_base = np.concatenate([Rt @ ew[:3], Rt @ ew[3:]])
            f_world = ew[:3]
        linear = [MotionRows("base_linear", J6[:3], rhs_lin)]
        support = self._support_force(contacts, targets, f_world, oMb.rotation, vel6[3:])
        if support is not None:
            linear.append(support)
        motion = ([MotionRows("base_angular", J6[3:], rhs_ang)], linear, swing)
        problem = self.builder.build_rows(data, q, v, contacts, motion, M, h, w_base, f_world)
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
        self._errors = errors
        self._times = {"model": t1 - t0, "build": t2 - t1}
        return self._output(problem, sol, errors, {**self._times, "solve": t3 - t2},
                            degraded=any(r.status == "dropped" for r in sol.levels))

    def _output(self, problem: WbcProblem, sol: HqpSolution, errors: dict[str, FloatArray],
                times: dict[str, float], *, relaxed: str | None = None,
                degraded: bool = False) -> WbcOutput:
        forces_all = sol.forces.copy()
        forces = {c.name: forces_all[i] for i, c in enumerate(problem.contacts)}
        return WbcOutput(
            tau_Nm=sol.tau.copy(), qdd=sol.qdd.copy(), forces_N=forces, task_errors=errors,
            level_status=tuple([r.status for r in sol.levels]), times_s=times, solution=sol,
            relaxed=relaxed, degraded=degraded)

    def _relaxed(self, problem: WbcProblem, cause: InfeasibleProblem) -> WbcOutput:
        """Level 1 is infeasible: solve with its limits relaxed by least violation.

        The hierarchy becomes ``[dynamics + torque limits + normal bounds (hard)], [friction
        pyramids (soft)], levels 2-5``; if that is infeasible too, ``[dynamics + normal
        bounds (hard)], [torque limits (soft)], [pyramids (soft)], levels 2-5``; and last
        (a contact would have to pull: the robot is leaving the ground) every inequality
        soft, the normal bounds first. The reports of the relaxation levels are left out of
        the solution, so it has the five levels.
        """
        t0 = time.perf_counter()
        L0 = problem.levels[0]
        k = len(problem.contacts)
        n = L0.A.shape[1]
        nf = 5 * k
        normal = np.zeros(L0.C.shape[0], dtype=bool)
        normal[4:nf:5] = True
        pyramid = np.zeros_like(normal)
        pyramid[:nf] = ~normal[:nf]
        torque = np.zeros_like(normal)
        torque[nf:] = True
        empty = np.zeros((0, n))

        def soft(name: str, rows: npt.NDArray[np.bool_]) -> Level:
            return Level(name, empty, np.zeros(0), np.zeros(0), L0.C[rows], L0.lb[rows],
                         L0.ub[rows], (name,), ((0, 0),), ((0, int(rows.sum())),))

        def hard(rows: npt.NDArray[np.bool_]) -> Level:
            return dataclasses.replace(L0, C=L0.C[rows], lb=L0.lb[rows], ub=L0.ub[rows],
                                       task_names=L0.task_names[:2], eq_rows=L0.eq_rows[:2],
                                       in_rows=((0, 0), (0, 0)))

        rest = problem.levels[1:]
        none = np.zeros_like(normal)
        stages = (("friction", (hard(normal | torque), soft("friction_relaxed", pyramid))),
                  ("torque+friction", (hard(normal), soft("torque_relaxed", torque),
                                       soft("friction_relaxed", pyramid))),
                  ("normal+torque+friction", (hard(none), soft("normal_relaxed", normal),
                                              soft("torque_relaxed", torque),
                                              soft("friction_relaxed", pyramid))))
        last: SolverError = cause
        for name, head in stages:
            relaxed = dataclasses.replace(problem, levels=(*head, *rest), stacked=None)
            sol = self._solve_relaxed(relaxed, len(head))
            if sol is None:
                continue
            extra = len(head) - 1
            sol = dataclasses.replace(sol, levels=(sol.levels[0], *sol.levels[1 + extra:]))
            self.relaxed_ticks += 1
            self.last_relaxed = str(cause)
            return self._output(problem, sol, self._errors,
                                {**self._times, "solve": time.perf_counter() - t0},
                                relaxed=name)
        raise last

    def _solve_relaxed(self, relaxed: WbcProblem, n_head: int) -> HqpSolution | None:
        """Solve a relaxed hierarchy; a failing task level keeps the levels above it."""
        for solver in (self.solver, self.fallback):
            try:
                return solver.solve(relaxed)
            except SolverError as exc:
                k = exc.level_index
                if k >= n_head:  # a task level failed: the solution of the levels above
                    try:
                        return solver.solve(relaxed, n_levels=k)
                    except SolverError:
                        pass
        return None

    def _support_force(self, contacts: tuple[Contact, ...], targets: PhaseTargets,
                       f_world: FloatArray | None, R_world_base: FloatArray,
                       w_world: FloatArray) -> MotionRows | None:
        """Both prongs down: the feet's horizontal force = their share + a PD force.

        Two rows on the stance feet's forces (world): their horizontal sum equals that of the
        level-5 force reference (the feet's share of the estimated push) plus a PD force
        ``kp (a − p) − kd ṗ`` on the prong tips' mean horizontal position ``p``, ``a`` where
        they touched down. With both prongs down the torso tasks have no freedom, so without
        these rows nothing would react when the prongs slip under a push the sensors cannot
        see: the feet push the robot back to where its prongs stood. The tips, not the base:
        a torso that rolls or pitches about its prongs (a lean) moves the base, not the tips.
        A third row does the same for the pitch about the base origin (the horizontal axis
        square to the prong line): the moment of the feet's forces equals their share plus
        ``kp e − kd ω`` of the torso's pitch away from where it was when both prongs touched
        down, so when a push tips the torso over one prong (the other unloads: the sensors
        cannot see it before), the feet take the moment over. The pitch row is there only
        while all four feet stand without a blend cap (not while legs are being freed or
        placed: then the remaining feet have no such moment to spare). No row about the prong
        line itself: there the observed push is fed forward, and an extra roll moment of the
        feet presses one side harder and lifts the robot off its prongs (the contacts cannot
        pull).
        """
        names = targets.contacts
        if not self.support_force or not all(p in names for p in self._prong_names):
            self._prong_anchor = None
            return None
        feet = [i for i, c in enumerate(contacts) if c.name in self._foot_names]
        if not feet:
            return None
        model, data = self._model, self.data
        tips = [self._frame_of[p] for p in self._prong_names]
        axis = data.oMf[tips[1]].translation - data.oMf[tips[0]].translation
        pitch = np.cross(np.array([0.0, 0.0, 1.0]), axis)
        n_pitch = float(np.linalg.norm(pitch))
        pitch = pitch / n_pitch if n_pitch > 1e-9 else np.array([0.0, 1.0, 0.0])
        o = data.oMf[self._base].translation
        p = np.mean([data.oMf[f].translation[:2] for f in tips], axis=0)
        pd = np.mean([pin.getFrameVelocity(model, data, f, _LWA).linear[:2] for f in tips],
                     axis=0)
        if self._prong_anchor is None:
            self._prong_anchor = p.copy()
            self._pitch_anchor = R_world_base.copy()
        nv = model.nv
        k = len(contacts)
        all_feet = len(feet) == len(self._foot_names) and all(
            contacts[i].fz_max_N == math.inf for i in feet)
        J = np.zeros((3 if all_feet else 2, nv + 3 * k))
        for i in feet:
            c0 = nv + 3 * i
            J[0, c0] = 1.0
            J[1, c0 + 1] = 1.0
            if all_feet:  # (r × f) · u = f · (u × r)
                J[2, c0:c0 + 3] = np.cross(pitch,
                                           data.oMf[contacts[i].frame_id].translation - o)
        g = targets.gains
        ref = self.builder.force_reference(contacts, f_world)
        target = J[:, nv:] @ ref
        target[:2] += g.support_lin_kp * (self._prong_anchor - p) - g.support_lin_kd * pd
        if all_feet:
            e_pitch = float(orientation_error_world(R_world_base, self._pitch_anchor) @ pitch)
            target[2] += (g.support_pitch_kp * e_pitch
                          - g.support_pitch_kd * float(w_world @ pitch))
        return MotionRows("support_force", J, target)

    def _degraded(self, problem: WbcProblem, first: SolverError, second: SolverError,
                  err: SolverError) -> HqpSolution:
        """Both backends failed: solve the higher levels only, or raise ``err``.

        The levels above the failing one are solved (by either backend). A failure the
        verification found (``level_index`` 0, a solution outside the hard limits by more
        than the tolerance) names no level: the other backend's failing level is tried.
        """
        lowest = max(self.degrade_from_level or 0, 1)
        if (self.degrade_from_level is None or isinstance(second, InfeasibleProblem)
                or self.consecutive_degraded >= self.max_degraded_ticks):
            raise err from first
        levels = sorted({k for k in (first.level_index, second.level_index) if k >= lowest},
                        reverse=True)
        last: SolverError = err
        for k in levels:
            for solver in (self.solver, self.fallback):
                try:
                    sol = self._solve_above(solver, problem, k)
                except SolverError as third:
                    last = third
                    continue
                self.degraded_ticks += 1
                self.consecutive_degraded += 1
                self.last_degraded_error = str(err)
                return sol
        raise err from last

    @staticmethod
    def _solve_above(solver: HqpSolver, problem: WbcProblem, k: int) -> HqpSolution:
        """The levels above level ``k`` only (the hard limits and the higher tasks).

        Level 0's hard limits are first enforced by the QP of level 1; when level 1 itself
        fails, the torque minimisation (level 5) takes its place, so the hard limits are
        still solved for.
        """
        if k >= 2:
            return solver.solve(problem, n_levels=k)
        L = problem.levels
        sol = solver.solve(dataclasses.replace(problem, levels=(L[0], L[-1]), stacked=None))
        first, reg = sol.levels
        dropped = tuple(dataclasses.replace(first, name=lv.name, status="dropped", time_s=0.0,
                                            iterations=0) for lv in L[1:-1])
        return dataclasses.replace(sol, levels=(first, *dropped, reg))

    def command(self, out: WbcOutput, v: FloatArray) -> JointCommand:
        """Actuator command of a solution: torque feed-forward plus joint damping.

        The torques are clipped to the limits (only a relaxed solution can exceed them; the
        actuators would saturate there anyway, and the command says what they will do).
        """
        n = self.rm.n_joints
        cmd = JointCommand.zeros(n, JointMode.PVT)
        tmax = self.builder.tau_max_Nm
        np.clip(out.tau_Nm, -tmax, tmax, out=cmd.tau_ff)
        dq = np.asarray(v[6:], dtype=float)
        cmd.dq_ref[:] = dq + out.qdd[6:] * self.dt
        cmd.kd[:] = self.joint_kd
        return cmd


def rotation_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rotation matrix (base to world) from roll, pitch, yaw [rad] (Z-Y-X convention)."""
    return np.asarray(pin.rpy.rpyToMatrix(roll, pitch, yaw))
