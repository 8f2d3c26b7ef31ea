"""The five-level formulation on the real ANYmal model: standing, on prongs, legs freed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from hal.description import RobotDescription
from wbc.errors import InfeasibleProblem, NonFiniteInput
from wbc.formulation import LEVEL_NAMES, LevelBuilder, Regularisation, build_levels
from wbc.hqp import HqpSolver
from wbc.model import RobotModel, build_model
from wbc.tasks import (
    Contact,
    VariableLayout,
    base_angular_acceleration_task,
    base_linear_acceleration_task,
    compute_terms,
    swing_foot_task,
)

BACKENDS = ["proxsuite", "daqp"]
FRONT = ("LF_FOOT", "RF_FOOT")


@pytest.fixture(scope="module")
def robot(anymal: RobotDescription) -> RobotModel:
    return build_model(anymal)


def contacts_for(robot: RobotModel, names, **kw) -> list[Contact]:
    return [Contact(n, i, **kw) for n, i in zip(names, robot.contact_frame_ids(names), strict=True)]


def motion_tasks(robot, data, q, contacts, swing=(), lift_m=0.1):
    lay = VariableLayout(robot.nv, len(contacts))
    base = robot.base_frame_id
    R_des = pin.Quaternion(q[3:7]).toRotationMatrix()
    swing_tasks = []
    for foot in swing:
        fid = robot.foot_contact_frame_ids[foot]
        p_ref = data.oMf[fid].translation + np.array([0.0, 0.0, lift_m])
        swing_tasks.append(swing_foot_task(robot.model, data, lay, fid, p_ref, 100.0, 20.0,
                                           name=f"swing_{foot}"))
    return [
        [base_angular_acceleration_task(robot.model, data, lay, base, R_des, 100.0, 20.0)],
        [base_linear_acceleration_task(robot.model, data, lay, base, q[:3], 100.0, 20.0)],
        swing_tasks,
        [],
    ]


def standing_terms(robot):
    """The standing configuration at rest: (q, data, v, terms, four foot contacts)."""
    q = robot.q_stand()
    data = robot.new_data()
    v = np.zeros(robot.nv)
    return q, data, v, compute_terms(robot.model, data, q, v), contacts_for(robot,
                                                                            robot.desc.feet)


def solve(robot, q, contact_names, backend, swing=(), tau_max=None, **contact_kw):
    data = robot.new_data()
    v = np.zeros(robot.nv)
    terms = compute_terms(robot.model, data, q, v)
    contacts = contacts_for(robot, contact_names, **contact_kw)
    tasks = motion_tasks(robot, data, q, contacts, swing)
    tau = robot.tau_max_Nm if tau_max is None else tau_max
    problem = build_levels(robot.model, data, q, v, contacts, tasks, tau, robot.desc.friction,
                           terms)
    return problem, HqpSolver(backend).solve(problem), data


def check_physics(robot, problem, sol, q, data, mu):
    # Newton: Σ λ = m (a_com − g).
    com_data = robot.new_data()
    pin.centerOfMass(robot.model, com_data, q, np.zeros(robot.nv), sol.qdd)
    expected = robot.mass_kg * (com_data.acom[0] - robot.model.gravity.linear)
    np.testing.assert_allclose(sol.forces.sum(axis=0), expected, rtol=1e-6, atol=1e-6)
    assert np.all(np.abs(sol.tau) <= robot.tau_max_Nm + 1e-6)
    fz = sol.forces[:, 2]
    assert np.all(fz >= -1e-9)
    assert np.all(np.abs(sol.forces[:, :2]) <= mu / math.sqrt(2.0) * fz[:, None] + 1e-6)
    # Torques agree with inverse dynamics: M q̈ + h − J_cᵀ λ = [0; τ].
    J_c = np.vstack([pin.getFrameJacobian(robot.model, data, c.frame_id,
                                          pin.LOCAL_WORLD_ALIGNED)[:3] for c in problem.contacts])
    gen = pin.rnea(robot.model, robot.new_data(), q, np.zeros(robot.nv), sol.qdd) - J_c.T @ (
        sol.forces.reshape(-1))
    np.testing.assert_allclose(gen[:6], 0.0, atol=1e-6)
    np.testing.assert_allclose(gen[6:], sol.tau, atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_standing_on_four_feet(robot, backend):
    q = robot.q_stand()
    problem, sol, data = solve(robot, q, robot.desc.feet, backend)
    assert [lv.name for lv in problem.levels] == list(LEVEL_NAMES)
    assert problem.levels[0].A.shape == (18, 30)
    np.testing.assert_allclose(sol.qdd, 0.0, atol=1e-9)
    check_physics(robot, problem, sol, q, data, robot.desc.friction)
    assert [r.status for r in sol.levels][3] == "empty"
    assert sol.levels[1].residual < 1e-9 and sol.levels[2].residual < 1e-9
    # The force regularisation keeps the internal (sideways) forces small.
    assert np.abs(sol.forces[:, :2]).max() < 6.0


def test_force_regularisation_removes_internal_forces(robot):
    q, data, v, terms, contacts = standing_terms(robot)
    tasks = motion_tasks(robot, data, q, contacts)
    side = []
    for fw in (0.0, 3.0):
        b = LevelBuilder(robot.model, robot.tau_max_Nm, robot.desc.friction,
                         Regularisation(force_weight=fw))
        sol = HqpSolver("daqp").solve(b.build(data, q, v, contacts, tasks, terms))
        side.append(np.abs(sol.forces[:, :2]).max())
    assert side[0] > 10.0 > 1.0 > side[1]


@pytest.mark.parametrize("backend", BACKENDS)
def test_on_both_prongs_level3_has_no_freedom(robot, backend):
    q = robot.q_on_prongs()
    names = [*robot.desc.feet, *robot.prong_frame_ids]
    problem, sol, data = solve(robot, q, names, backend)
    assert problem.levels[0].A.shape == (24, 36)
    assert sol.levels[0].rank == 23  # feet + prongs on one rigid base: one dependent row
    assert sol.levels[2].status == "no_freedom"
    assert 2 in sol.no_freedom_levels()
    np.testing.assert_allclose(sol.qdd, 0.0, atol=1e-8)
    check_physics(robot, problem, sol, q, data, robot.desc.friction)
    assert np.all(sol.forces[4:, 2] > 1.0)  # the prongs carry load


@pytest.mark.parametrize("backend", BACKENDS)
def test_front_legs_freed_on_prongs(robot, backend):
    q = robot.q_on_prongs()
    names = ["LH_FOOT", "RH_FOOT", *robot.prong_frame_ids]
    problem, sol, data = solve(robot, q, names, backend, swing=FRONT)
    assert problem.levels[3].task_names == tuple(f"swing_{f}" for f in FRONT)
    assert sol.levels[3].status in ("solved_ls", "solved_qp")
    assert sol.levels[3].residual < 1e-6  # both swing feet get their 10 m/s² upward
    check_physics(robot, problem, sol, q, data, robot.desc.friction)
    for foot in FRONT:
        fid = robot.foot_contact_frame_ids[foot]
        J = pin.getFrameJacobian(robot.model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        np.testing.assert_allclose(J @ sol.qdd, [0.0, 0.0, 10.0], atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_normal_force_cap_blends_a_contact_out(robot, backend):
    q, data, v, terms, contacts = standing_terms(robot)
    contacts[0] = Contact(contacts[0].name, contacts[0].frame_id, fz_max_N=10.0)
    tasks = motion_tasks(robot, data, q, contacts)
    problem = LevelBuilder(robot.model, robot.tau_max_Nm, robot.desc.friction).build(
        data, q, v, contacts, tasks, terms)
    sol = HqpSolver(backend).solve(problem)
    assert sol.forces[0, 2] <= 10.0 + 1e-6
    np.testing.assert_allclose(sol.forces[:, 2].sum(), robot.mass_kg * 9.81, rtol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_too_weak_actuators_are_infeasible(robot, backend):
    # Level 1 alone lets the robot fall, so weak actuators only become infeasible when the
    # feet must push: 50 N per foot needs far more than 0.5 N·m at the joints.
    with pytest.raises(InfeasibleProblem) as info:
        solve(robot, robot.q_stand(), robot.desc.feet, backend,
              tau_max=np.full(robot.nv - 6, 0.5), fz_min_N=50.0)
    assert info.value.context.q is not None


def test_non_finite_state_is_rejected(robot):
    q = robot.q_stand()
    q[4] = math.nan
    data = robot.new_data()
    with pytest.raises(NonFiniteInput, match=r"^q"):
        LevelBuilder(robot.model, robot.tau_max_Nm, 0.7).build(
            data, q, np.zeros(robot.nv), [], [[], [], [], []],
            compute_terms(robot.model, data, robot.q_stand(), np.zeros(robot.nv)))


def test_non_finite_task_target_names_the_task(robot):
    q, data, v, terms, contacts = standing_terms(robot)
    lay = VariableLayout(robot.nv, 4)
    bad = base_linear_acceleration_task(robot.model, data, lay, robot.base_frame_id,
                                        np.array([0.0, math.nan, 0.5]), 100.0, 20.0)
    tasks = motion_tasks(robot, data, q, contacts)
    tasks[1] = [bad]
    problem = LevelBuilder(robot.model, robot.tau_max_Nm, 0.7).build(data, q, v, contacts,
                                                                     tasks, terms)
    with pytest.raises(NonFiniteInput, match=r"level 2 \(torso_linear\)\.b \(task 'base_linear'"):
        HqpSolver("daqp").solve(problem)


# ------------------------------------------------------------------------------------------
# The fast path (LevelBuilder.build_rows, used by WholeBodyController.compute) builds exactly
# the levels of the Task-based path.


def _phase_cases(robot):
    feet = list(robot.desc.feet)
    prongs = list(robot.prong_frame_ids)
    return [
        ("stand", robot.q_stand(), feet, (), {}),
        ("prongs", robot.q_on_prongs(), feet + prongs, (), {}),
        ("blend_out_LF", robot.q_on_prongs(), feet + prongs, (), {"LF_FOOT": 5.0}),
        ("free_front", robot.q_on_prongs(), ["LH_FOOT", "RH_FOOT", *prongs], FRONT, {}),
    ]


@pytest.mark.parametrize("case", range(4))
def test_build_rows_equals_task_build(robot, case):
    from wbc.formulation import MotionRows

    name, q, names, swing, caps = _phase_cases(robot)[case]
    data = robot.new_data()
    v = 0.1 * np.random.default_rng(case).normal(size=robot.nv)
    terms = compute_terms(robot.model, data, q, v)
    contacts = [Contact(n, i, fz_max_N=caps.get(n, math.inf))
                for n, i in zip(names, robot.contact_frame_ids(names), strict=True)]
    tasks = motion_tasks(robot, data, q, contacts, swing)
    builder = LevelBuilder(robot.model, robot.tau_max_Nm, robot.desc.friction)
    ref = builder.build(data, q, v, contacts, tasks, terms)
    nv = robot.nv
    motion = [[MotionRows(t.name, t.A[:, :nv], t.b) for t in lv] for lv in tasks[:3]]
    for _ in range(2):  # the second build comes from the cached template
        fast = builder.build_rows(data, q, v, contacts, motion, terms.M, terms.h)
        for L1, L2 in zip(ref.levels, fast.levels, strict=True):
            for f in ("A", "b", "w", "C", "lb", "ub"):
                np.testing.assert_array_equal(getattr(L1, f), getattr(L2, f),
                                              err_msg=f"{name}: level {L1.name}.{f}")
            assert (L1.name, L1.task_names, L1.eq_rows, L1.in_rows) == (
                L2.name, L2.task_names, L2.eq_rows, L2.in_rows)
        np.testing.assert_array_equal(ref.torque_map, fast.torque_map)
        np.testing.assert_array_equal(ref.torque_offset, fast.torque_offset)
    # the stacked rows are the levels' rows, and residuals from them match the per-level ones
    st = fast.stacked
    assert st is not None and st.starts[-1] == st.A.shape[0]
    for i, L in enumerate(fast.levels):
        np.testing.assert_array_equal(st.A[st.starts[i]:st.starts[i + 1]], L.A)
    sol_ref = HqpSolver("daqp").solve(ref)
    sol_fast = HqpSolver("daqp").solve(fast)
    np.testing.assert_array_equal(sol_ref.x, sol_fast.x)
    for r1, r2 in zip(sol_ref.levels, sol_fast.levels, strict=True):
        assert r1.status == r2.status
        assert math.isclose(r1.residual, r2.residual, rel_tol=1e-9, abs_tol=1e-12)
    # a new problem never aliases the previous one's arrays
    fast2 = builder.build_rows(data, q, v, contacts, motion, terms.M, terms.h)
    assert not np.shares_memory(fast2.stacked.A, fast.stacked.A)
    assert not np.shares_memory(fast2.levels[0].C, fast.levels[0].C)


def test_build_rows_checks_inputs(robot):
    from wbc.formulation import MotionRows

    q, data, v, terms, contacts = standing_terms(robot)
    builder = LevelBuilder(robot.model, robot.tau_max_Nm, robot.desc.friction)
    with pytest.raises(ValueError, match="3 lists"):
        builder.build_rows(data, q, v, contacts, [[], []], terms.M, terms.h)
    bad = q.copy()
    bad[8] = math.nan
    with pytest.raises(NonFiniteInput, match="q"):
        builder.build_rows(data, bad, v, contacts, [[], [], []], terms.M, terms.h)
    J = np.zeros((3, robot.nv))
    p = builder.build_rows(data, q, v, contacts, [[MotionRows("a", J, np.ones(3))], [], []],
                           terms.M, terms.h)
    assert p.levels[1].task_names == ("a",) and p.levels[2].n_eq == 0


def test_controller_compute_builds_the_task_levels(robot):
    """WholeBodyController.compute (fast path) = the Task builders + LevelBuilder.build."""
    from wbc.controller import PhaseTargets, SwingTarget, WholeBodyController, rotation_rpy

    ctrl = WholeBodyController(robot, 400.0, backend="daqp", support_force=False)
    q = robot.q_on_prongs()
    v = 0.05 * np.random.default_rng(7).normal(size=robot.nv)
    prongs = tuple(robot.prong_frame_ids)
    foot_p = np.array([0.35, 0.2, 0.12])
    targets = PhaseTargets(
        phase="FREE_FRONT_LEGS", contacts=("LH_FOOT", "RH_FOOT", *prongs),
        fz_max_N={"LH_FOOT": 40.0, prongs[0]: math.inf},
        base_p_world=q[:3] + np.array([0.0, 0.0, -0.01]), base_v_world=np.array([0.0, 0, 0.02]),
        base_a_world=np.array([0.0, 0.0, 0.1]), R_world_base=rotation_rpy(0.05, 0.0, 0.0),
        base_w_world=np.array([0.1, 0.0, 0.0]),
        swing={"LF_FOOT": SwingTarget(foot_p, np.array([0.0, 0, 0.1]), np.array([0.0, 0, 1.0]))})
    out = ctrl.compute(q, v, targets)
    fast = ctrl.last_problem
    assert fast is not None
    assert [c.fz_max_N for c in fast.contacts] == [40.0, math.inf, math.inf, math.inf]
    data = robot.new_data()
    terms = compute_terms(robot.model, data, q, v)
    contacts = list(fast.contacts)
    lay = VariableLayout(robot.nv, len(contacts))
    g = targets.gains
    base = robot.base_frame_id
    ang = base_angular_acceleration_task(robot.model, data, lay, base, targets.R_world_base,
                                         g.ang_kp, g.ang_kd, omega_world_ref=targets.base_w_world)
    lin = base_linear_acceleration_task(robot.model, data, lay, base, targets.base_p_world,
                                        g.base_kp, g.base_kd, v_world_ref=targets.base_v_world,
                                        a_world_ref=targets.base_a_world)
    s = targets.swing["LF_FOOT"]
    sw = swing_foot_task(robot.model, data, lay, robot.foot_contact_frame_ids["LF_FOOT"], s.p,
                         g.swing_kp, g.swing_kd, v_world_ref=s.v, a_world_ref=s.a,
                         name="swing_LF_FOOT")
    ref = LevelBuilder(robot.model, robot.tau_max_Nm, robot.desc.friction).build(
        data, q, v, contacts, [[ang], [lin], [sw], []], terms)
    for L1, L2 in zip(ref.levels, fast.levels, strict=True):
        for f in ("A", "b", "w", "C", "lb", "ub"):
            np.testing.assert_allclose(getattr(L2, f), getattr(L1, f), rtol=1e-12, atol=1e-12,
                                       err_msg=f"level {L1.name}.{f}")
        assert L1.task_names == L2.task_names
    np.testing.assert_allclose(out.task_errors["base_orientation"], ang.motion.error, atol=1e-15)
    np.testing.assert_allclose(out.task_errors["swing_LF_FOOT"], sw.motion.error, atol=1e-15)
    assert set(out.forces_N) == set(targets.contacts)
    assert out.forces_N["LH_FOOT"][2] <= 40.0 + 1e-6
    bad = PhaseTargets(**{**targets.__dict__, "fz_max_N": {"LH_FOOT": math.nan}})
    with pytest.raises(ValueError, match="fz_max_N"):
        ctrl.compute(q, v, bad)


def test_controller_falls_back_then_reports_both_backends(robot):
    """A real backend capped at one iteration fails; the fallback takes over, or both fail."""
    from wbc.controller import WholeBodyController
    from wbc.errors import SolverError
    from wbc.hqp import DaqpBackend, HqpSolver, ProxsuiteBackend

    q, v, targets = _on_prongs_targets(robot)
    ctrl = WholeBodyController(robot, 400.0, backend="daqp")
    good = ctrl.compute(q, v, targets)
    assert "solved_qp" in good.level_status  # the 5 N cap binds: a QP runs
    ctrl.solver = HqpSolver(DaqpBackend(iter_limit=1))
    out = ctrl.compute(q, v, targets)
    assert ctrl.fallback_solves == 1
    np.testing.assert_allclose(out.tau_Nm, good.tau_Nm, atol=1e-5)
    ctrl.fallback = HqpSolver(ProxsuiteBackend(max_iter=1))
    with pytest.raises(SolverError, match=r"fallback backend \(proxsuite\).*primary \(daqp\)"):
        ctrl.compute(q, v, targets)
    assert ctrl.fallback_solves == 2


class _FailFromLevel:
    """Fault injection around a real backend: every QP at level ≥ ``level`` reports failure
    (the first ``times`` of them, if given)."""

    def __init__(self, inner, level: int, times: int | None = None) -> None:
        self.inner = inner
        self.level = level
        self.times = times
        self.name = f"{inner.name}-fail-from-{level}"
        self.injected = 0

    def solve(self, key, H, g, C, lb, ub, z_guess, first=False):
        from wbc.hqp import QpResult

        if key[0] >= self.level and (self.times is None or self.injected < self.times):
            self.injected += 1
            return QpResult(np.full(H.shape[0], np.nan), "INJECTED_FAILURE", False, False, 0)
        return self.inner.solve(key, H, g, C, lb, ub, z_guess, first)


def _on_prongs_targets(robot):
    from wbc.controller import PhaseTargets

    q = robot.q_on_prongs()
    prongs = tuple(robot.prong_frame_ids)
    targets = PhaseTargets(
        phase="ON_PRONGS", contacts=(*robot.desc.feet, *prongs), fz_max_N={"LF_FOOT": 5.0},
        base_p_world=q[:3].copy(), base_v_world=np.zeros(3), base_a_world=np.zeros(3),
        R_world_base=np.eye(3), base_w_world=np.zeros(3), swing={})
    return q, np.zeros(robot.nv), targets


def test_controller_drops_only_low_priority_levels_for_a_bounded_number_of_ticks(robot):
    """Both backends fail at torque minimisation: the tick uses the optimum of levels 1–4."""
    from wbc.controller import WholeBodyController
    from wbc.errors import SolverError
    from wbc.hqp import DaqpBackend, HqpSolver, ProxsuiteBackend

    q, v, targets = _on_prongs_targets(robot)
    ctrl = WholeBodyController(robot, 400.0, backend="daqp", max_degraded_ticks=3)
    reference = HqpSolver(DaqpBackend(), ls_first=False)
    ctrl.solver = HqpSolver(_FailFromLevel(DaqpBackend(), 4), ls_first=False)
    ctrl.fallback = HqpSolver(_FailFromLevel(ProxsuiteBackend(), 4), ls_first=False)
    out = ctrl.compute(q, v, targets)
    assert out.level_status[4] == "dropped"
    assert ctrl.degraded_ticks == 1 and "torque_min" in (ctrl.last_degraded_error or "")
    expected = reference.solve(ctrl.last_problem, n_levels=4)
    np.testing.assert_allclose(out.tau_Nm, expected.tau, atol=1e-6)
    # The degraded solution still satisfies level 1: torque bounds, friction, dynamics.
    assert np.all(np.abs(out.tau_Nm[:12]) <= robot.tau_max_Nm[:12] + 1e-6)
    full = reference.solve(ctrl.last_problem)
    assert full.levels[1].residual == pytest.approx(out.solution.levels[1].residual, abs=1e-6)
    for _ in range(2):
        ctrl.compute(q, v, targets)
    assert ctrl.consecutive_degraded == 3
    with pytest.raises(SolverError, match="fallback backend"):
        ctrl.compute(q, v, targets)  # the 4th consecutive degraded tick goes to the safe path
    # A healthy tick resets the count.
    ctrl.solver = HqpSolver(DaqpBackend())
    ctrl.compute(q, v, targets)
    assert ctrl.consecutive_degraded == 0


def test_a_failing_torso_level_keeps_the_dynamics_or_raises_when_told(robot):
    """A failure at the torso levels keeps the solution of the levels above (level 1: the
    dynamics and hard limits); with ``degrade_from_level=3`` only swing feet and torque min
    may be dropped and the same failure raises; ``None`` never degrades."""
    from wbc.controller import WholeBodyController
    from wbc.errors import SolverError
    from wbc.hqp import DaqpBackend, HqpSolver, ProxsuiteBackend

    q, v, targets = _on_prongs_targets(robot)
    ctrl = WholeBodyController(robot, 400.0, backend="daqp")
    ctrl.solver = HqpSolver(_FailFromLevel(DaqpBackend(), 1, times=1), ls_first=False)
    ctrl.fallback = HqpSolver(_FailFromLevel(ProxsuiteBackend(), 1, times=1), ls_first=False)
    out = ctrl.compute(q, v, targets)
    assert out.degraded and out.level_status[1:4] == ("dropped",) * 3
    assert ctrl.degraded_ticks == 1
    # the hard limits, with the torque minimisation in the torso levels' place
    L = ctrl.last_problem.levels
    expected = HqpSolver(DaqpBackend()).solve((L[0], L[4]))
    np.testing.assert_allclose(out.solution.x, expected.x, atol=1e-6)
    assert np.all(np.abs(out.tau_Nm) <= robot.tau_max_Nm + 1e-6)
    strict = WholeBodyController(robot, 400.0, backend="daqp", degrade_from_level=3)
    strict.solver = HqpSolver(_FailFromLevel(DaqpBackend(), 1), ls_first=False)
    strict.fallback = HqpSolver(_FailFromLevel(ProxsuiteBackend(), 1), ls_first=False)
    with pytest.raises(SolverError):
        strict.compute(q, v, targets)
    assert strict.degraded_ticks == 0
    never = WholeBodyController(robot, 400.0, backend="daqp", degrade_from_level=None)
    never.solver = HqpSolver(_FailFromLevel(DaqpBackend(), 4), ls_first=False)
    never.fallback = HqpSolver(_FailFromLevel(ProxsuiteBackend(), 4), ls_first=False)
    with pytest.raises(SolverError):
        never.compute(q, v, targets)


def test_hqp_n_levels_validates_and_reports_dropped(robot):
    from wbc.hqp import DaqpBackend, HqpSolver

    q, v, targets = _on_prongs_targets(robot)
    from wbc.controller import WholeBodyController

    ctrl = WholeBodyController(robot, 400.0)
    ctrl.compute(q, v, targets)
    hqp = HqpSolver(DaqpBackend())
    sol = hqp.solve(ctrl.last_problem, n_levels=3)
    assert sol.dropped_levels() == (3, 4)
    with pytest.raises(ValueError, match="n_levels"):
        hqp.solve(ctrl.last_problem, n_levels=0)


def test_on_the_prongs_the_feet_get_a_horizontal_force_task(robot):
    """Both prongs down: level 3 adds rows on the feet's horizontal force (and pitch moment),
    their share of the force reference plus the PD force of the prongs' slip."""
    from wbc.controller import WholeBodyController

    q, v, targets = _on_prongs_targets(robot)
    targets = dataclasses.replace(targets, fz_max_N={})
    ctrl = WholeBodyController(robot, 400.0)
    push = np.array([30.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    ctrl.compute(q, v, targets, push)  # the prongs touch down here: their anchor
    slipped = q.copy()
    slipped[:2] += [-0.01, 0.02]  # the robot, prongs and all, moved (the prongs slipped)
    out = ctrl.compute(slipped, v, targets, push)
    L = ctrl.last_problem.levels[2]
    assert L.task_names == ("base_linear", "support_force")
    g = targets.gains
    ref = ctrl.builder.force_reference(ctrl.last_problem.contacts, push[:3])
    feet = [i for i, c in enumerate(ctrl.last_problem.contacts) if "FOOT" in c.name]
    share = sum(ref[3 * i:3 * i + 2] for i in feet)
    expected = share + g.support_lin_kp * np.array([0.01, -0.02])
    np.testing.assert_allclose(L.b[-3:-1], expected, atol=1e-9)
    got = sum(out.forces_N[ctrl.last_problem.contacts[i].name][:2] for i in feet)
    np.testing.assert_allclose(got, expected, atol=1e-3)  # the contacts have that freedom
    total = sum(out.forces_N.values())
    np.testing.assert_allclose(total[:2], -push[:2], atol=1e-6)  # and resist the push
    # standing, or with the task switched off, there are no such rows
    # the anchor is where the tips were when both prongs came down: no slip, no PD force
    rolled = q.copy()
    rolled[3:7] = [np.sin(0.05), 0.0, 0.0, np.cos(0.05)]
    fresh = WholeBodyController(robot, 400.0)
    fresh.compute(rolled, v, targets, push)
    out = fresh.compute(rolled, v, targets, push)
    np.testing.assert_allclose(fresh.last_problem.levels[2].b[-3:-1], share, atol=1e-9)
    off = WholeBodyController(robot, 400.0, support_force=False)
    off.compute(q, v, targets, push)
    assert off.last_problem.levels[2].task_names == ("base_linear",)
