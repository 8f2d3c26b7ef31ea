from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _suf_models import G0, box_model, bruteforce_static_feasible

from suf import (
    AffineSolver,
    ExactSolver,
    FibonacciSolver,
    QuadraticSolver,
    SingleSolver,
    compute_suf,
)
from suf.lp import SupportLP
from suf.models import load_model
from suf.problem import ContactPoint, ProblemBuilder, tangent_basis


def box_suf(mass: float, mu: float) -> float:
    c = np.sqrt(2) / 2 * mu
    return c * mass * G0 / np.sqrt(1 + c * c)


def test_box_exact_matches_closed_form(box):
    _, builder, q = box
    res = ExactSolver().solve(builder.build(q))
    assert res.status == "optimal"
    assert res.suf_N == pytest.approx(box_suf(10.0, 0.7), rel=1e-6)
    # Worst direction: one of the four side planes, normal (±1, 0, c)/… or (0, ±1, c)/…
    c = np.sqrt(2) / 2 * 0.7
    d = res.direction
    assert abs(d[2]) == pytest.approx(c / np.sqrt(1 + c * c), rel=1e-6)
    assert min(abs(d[0]), abs(d[1])) < 1e-6


def test_box_other_methods_bound_exact(box):
    _, builder, q = box
    prob = builder.build(q)
    exact = box_suf(10.0, 0.7)
    assert AffineSolver().solve(prob).suf_N <= exact * (1 + 1e-6)
    quad = QuadraticSolver().solve(prob).suf_N
    assert quad <= exact * (1 + 1e-6)
    assert quad == pytest.approx(exact, rel=1e-4)   # pyramid: the quadratic law is exact
    fib = FibonacciSolver(256).solve(prob).suf_N
    assert 0.9 * exact < fib <= exact * (1 + 1e-9)
    # Straight down the RFP is unbounded: single hits the force bound.
    single = SingleSolver().solve(prob)
    assert single.suf_N == pytest.approx(prob.force_bound_N)
    up = SingleSolver(np.array([0.0, 0.0, 1.0])).solve(prob)
    assert up.suf_N == pytest.approx(10.0 * G0, rel=1e-6)   # lifting the body off


def test_box_scales_with_mass_and_friction():
    for mass, mu in ((5.0, 0.4), (20.0, 1.0)):
        model = box_model(mass)
        b = ProblemBuilder(model, [ContactPoint(parent=f) for f in ("c0", "c1", "c2", "c3")],
                           "ee", mu, tau_max=np.ones(0))
        res = compute_suf(b.build(pin.neutral(model)), "exact")
        assert res.suf_N == pytest.approx(box_suf(mass, mu), rel=1e-6)


def _independent_feasible(s, F: np.ndarray, mu: float) -> bool:
    """Brute-force oracle: full variables (τ, λ) with W = [B  J_cᵀ], scipy linprog."""
    model = load_model(s.urdf).copy()
    data = model.createData()
    fids = []
    for i, c in enumerate(s.contacts):
        fid = model.getFrameId(c.parent)
        if np.any(c.position_m != 0):
            fr = model.frames[fid]
            fid = model.addFrame(pin.Frame(f"p{i}", fr.parentJoint, fid,
                                           fr.placement * pin.SE3(np.eye(3), c.position_m),
                                           pin.FrameType.OP_FRAME))
            data = model.createData()
        fids.append(fid)
    pin.computeJointJacobians(model, data, s.q)
    pin.updateFramePlacements(model, data)
    Jc = np.vstack([pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3]
                    for f in fids])
    Je = pin.getFrameJacobian(model, data, model.getFrameId(s.end_effector),
                              pin.LOCAL_WORLD_ALIGNED)[:3]
    h = pin.computeGeneralizedGravity(model, data, s.q)
    return bruteforce_static_feasible(Jc, Je, h, model.effortLimit[6:], mu, F)


def test_exact_agrees_with_bruteforce_feasibility(scenario_problems):
    solver = ExactSolver()
    for name, s, _, prob in scenario_problems[::2]:
        res = solver.solve(prob)
        assert res.status == "optimal", name
        F = res.suf_N * res.direction
        assert _independent_feasible(s, 0.999 * F, 0.7), name
        assert not _independent_feasible(s, 1.001 * F, 0.7), name


def test_orderings(scenario_problems):
    ex, af, qu = ExactSolver(), AffineSolver(), QuadraticSolver()
    fi, si = FibonacciSolver(128), SingleSolver()
    for name, _, _, prob in scenario_problems:
        e = ex.solve(prob).suf_N
        a = af.solve(prob).suf_N
        qd = qu.solve(prob).suf_N
        assert e > 1.0, name
        assert a <= e * (1 + 1e-6), name
        assert qd <= e * (1 + 1e-6), name
        assert a <= qd * (1 + 1e-6), name
        assert fi.solve(prob).suf_N <= e * (1 + 1e-9), name
        assert si.solve(prob).suf_N >= e * (1 - 1e-9), name


def test_complete_polytope_is_the_rfp(scenario_problems):
    _, _, _, prob = scenario_problems[-1]
    res = ExactSolver().solve(prob, complete=True)
    poly = res.polytope
    assert poly is not None
    assert np.min(poly.offsets) == pytest.approx(res.suf_N, rel=1e-9)
    lp = SupportLP(ray=True)
    lp.load(prob)
    # Every facet supports the RFP, every vertex lies on its boundary.
    sup = SupportLP()
    sup.load(prob)
    for n, off in zip(poly.normals, poly.offsets, strict=True):
        assert sup.support(n).value == pytest.approx(off, rel=1e-6, abs=1e-6)
    for v in poly.vertices[:20]:
        assert lp.ray(v).value == pytest.approx(np.linalg.norm(v), rel=1e-6)


def test_normal_forces_carry_the_weight_at_zero_force(scenario_problems):
    for name, s, builder, _ in scenario_problems:
        # force_bound_N = 0 pins F = 0; any feasible λ must carry the whole weight.
        b0 = ProblemBuilder(builder.model, s.contacts, s.end_effector, 0.7, force_bound_N=0.0)
        lp = SupportLP()
        lp.load(b0.build(s.q))
        out = lp.support(np.array([1.0, 0.0, 0.0]))
        assert out.status == "optimal", name
        assert np.allclose(out.F, 0.0)
        mass = sum(inert.mass for inert in builder.model.inertias)
        assert out.lam.reshape(-1, 3)[:, 2].sum() == pytest.approx(mass * 9.81, rel=1e-6), name


def test_weight_alone(box):
    _, builder, q = box
    prob = builder.build(q)
    lam = np.linalg.lstsq(prob.G, prob.g, rcond=None)[0]
    assert prob.is_feasible(np.zeros(3), lam)
    assert lam.reshape(-1, 3)[:, 2].sum() == pytest.approx(10.0 * G0)


def test_infeasible_when_torques_cannot_hold_the_robot(scenario_problems):
    _, s, _, _ = scenario_problems[-1]
    b = ProblemBuilder(load_model(s.urdf), s.contacts, s.end_effector, 0.7,
                       tau_max=np.full(load_model(s.urdf).nv - 6, 0.5))
    prob = b.build(s.q)
    for solver in (ExactSolver(), AffineSolver(), QuadraticSolver(), FibonacciSolver(16),
                   SingleSolver()):
        res = solver.solve(prob)
        assert res.status == "infeasible", solver
        assert res.suf_N == 0.0


def test_tangent_basis_and_wall_contact():
    for n in (np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
              np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])):
        t1, t2 = tangent_basis(n)
        R = np.column_stack([t1, t2, n])
        assert np.allclose(R.T @ R, np.eye(3))
        assert np.linalg.det(R) == pytest.approx(1.0)
    t1, t2 = tangent_basis(np.array([0, 0, 1.0]))
    assert np.allclose(t1, [1, 0, 0]) and np.allclose(t2, [0, 1, 0])


def test_wall_contact_rotates_the_pyramid():
    """A body pressed against a wall by its own contacts: rotating the whole scene about y by
    90° with gravity rotated gives the same SUF as the floor case."""
    model = box_model()
    model.gravity.linear = np.array([9.81, 0.0, 0.0])  # 'down' is +x: the wall normal is −x
    contacts = [ContactPoint(parent=f, normal=np.array([-1.0, 0.0, 0.0]))
                for f in ("c0", "c1", "c2", "c3")]
    q = pin.neutral(model)
    # Rotate the body so its contact plane (local z = 0 plane) faces the wall: about y by −90°.
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.0, -np.pi / 2, 0.0)).coeffs()
    b = ProblemBuilder(model, contacts, "ee", 0.7, tau_max=np.ones(0))
    res = ExactSolver().solve(b.build(q))
    assert res.suf_N == pytest.approx(box_suf(10.0, 0.7), rel=1e-6)


def test_wbc_model_contacts_give_a_close_suf():
    from hal.description import load_description
    from suf.models import foot_contacts, wbc_contacts
    from wbc.model import build_model

    desc = load_description("anymal_b_kinova")
    robot = build_model(desc)
    q = desc.q_stand_pinocchio
    b1 = ProblemBuilder(robot.model, wbc_contacts(robot, robot.contact_names[:4]),
                        "j2s6s200_end_effector", 0.7, robot.tau_max_Nm)
    b2 = ProblemBuilder(load_model("anymal-kinova.urdf"), foot_contacts(),
                        "j2s6s200_end_effector", 0.7, desc.tau_max_Nm)
    s1 = ExactSolver().solve(b1.build(q)).suf_N
    s2 = ExactSolver().solve(b2.build(q)).suf_N
    assert s1 > 0 and s2 > 0
    # Sphere centres are 3 cm above the soles: the SUF moves a little, not much.
    assert s1 == pytest.approx(s2, rel=0.1)
