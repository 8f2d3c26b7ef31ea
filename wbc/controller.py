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

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hal.types import JointCommand, JointMode
from wbc.errors import InfeasibleProblem, SolverError
from wbc.formulation import LevelBuilder, Regularisation
from wbc.hqp import HqpSolution, HqpSolver
from wbc.model import RobotModel
from wbc.tasks import (
    Contact,
    Task,
    VariableLayout,
    base_angular_acceleration_task,
    base_linear_acceleration_task,
    compute_terms,
    swing_foot_task,
)

FloatArray = npt.NDArray[np.float64]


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
        base_R_world: Desired base orientation (3 × 3, base to world).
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
    base_R_world: FloatArray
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


class WholeBodyController:
    """Five-level HQP whole-body controller over feet and prongs.

    Args:
        rm: Robot model (prong tips and foot contact points as frames).
        rate_hz: Control rate [Hz] (for the joint-velocity reference of the command).
        backend: QP backend of the HQP (``daqp`` or ``proxsuite``).
        joint_kd_Nms_rad: Joint damping added by the actuators around the integrated velocity.
        regularisation: Level-5 weights (torques, contact forces).
    """

    def __init__(self, rm: RobotModel, rate_hz: float = 400.0, *, backend: str = "daqp",
                 joint_kd_Nms_rad: float = 0.5,
                 regularisation: Regularisation | None = None) -> None:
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
        self.joint_kd = joint_kd_Nms_rad
        self._frame_of = {n: rm.contact_frame_ids([n])[0] for n in rm.contact_names}
        self._contacts: dict[tuple[tuple[str, float], ...], tuple[Contact, ...]] = {}

    def _contact_set(self, targets: PhaseTargets) -> tuple[Contact, ...]:
        key = tuple((n, float(targets.fz_max_N.get(n, math.inf))) for n in targets.contacts)
        hit = self._contacts.get(key)
        if hit is None:
            hit = tuple(Contact(n, self._frame_of[n], fz_max_N=fz) for n, fz in key)
            if len(self._contacts) > 256:
                self._contacts.clear()
            self._contacts[key] = hit
        return hit

    def compute(self, q: FloatArray, v: FloatArray, targets: PhaseTargets) -> WbcOutput:
        """Solve the hierarchy at the estimated (q, v) for the phase's targets.

        Raises:
            NonFiniteInput: q, v or a target is not finite.
            SolverError: a level failed (carries the problem).
        """
        rm, model, data = self.rm, self.rm.model, self.data
        t0 = time.perf_counter()
        terms = compute_terms(model, data, q, v)
        t1 = time.perf_counter()
        contacts = self._contact_set(targets)
        layout = VariableLayout(model.nv, len(contacts))
        g = targets.gains
        ang = base_angular_acceleration_task(
            model, data, layout, rm.base_frame_id, targets.base_R_world, g.ang_kp, g.ang_kd,
            omega_world_ref=targets.base_w_world)
        lin = base_linear_acceleration_task(
            model, data, layout, rm.base_frame_id, targets.base_p_world, g.base_kp, g.base_kd,
            v_world_ref=targets.base_v_world, a_world_ref=targets.base_a_world)
        swing: list[Task] = [
            swing_foot_task(model, data, layout, self._frame_of[f], s.p, g.swing_kp, g.swing_kd,
                            v_world_ref=s.v, a_world_ref=s.a, name=f"swing_{f}")
            for f, s in targets.swing.items()]
        problem = self.builder.build(data, q, v, contacts, [[ang], [lin], swing, []], terms)
        t2 = time.perf_counter()
        try:
            sol = self.solver.solve(problem)
        except InfeasibleProblem:
            raise
        except SolverError:
            self.fallback_solves += 1
            sol = self.fallback.solve(problem)
        t3 = time.perf_counter()
        errors = {"base_orientation": ang.motion.error if ang.motion else np.zeros(3),
                  "base_position": lin.motion.error if lin.motion else np.zeros(3)}
        for t in swing:
            if t.motion is not None:
                errors[t.name] = t.motion.error
        forces = {c.name: sol.forces[i].copy() for i, c in enumerate(contacts)}
        return WbcOutput(
            tau_Nm=sol.tau.copy(), qdd=sol.qdd.copy(), forces_N=forces, task_errors=errors,
            level_status=tuple(r.status for r in sol.levels),
            times_s={"model": t1 - t0, "build": t2 - t1, "solve": t3 - t2}, solution=sol)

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
