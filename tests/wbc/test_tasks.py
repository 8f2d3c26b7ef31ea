"""Tasks: Jacobians and J̇q̇ against finite differences on the real ANYmal model."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hal.description import RobotDescription
from wbc.tasks import (
    Contact,
    VariableLayout,
    base_angular_acceleration_task,
    base_linear_acceleration_task,
    compute_terms,
    contact_force_regularisation_task,
    contact_jacobian_and_drift,
    even_normal_force_reference,
    floating_base_eom_task,
    friction_block,
    friction_task,
    orientation_error_world,
    swing_foot_task,
    torque_limits_task,
    torque_map,
    torque_minimisation_task,
)

EPS = 1e-6


def build_model(desc: RobotDescription) -> pin.Model:
    model = pin.buildModelFromUrdf(str(desc.urdf_path), pin.JointModelFreeFlyer())
    base = model.getFrameId(desc.base_link)
    for p in desc.prongs:
        model.addFrame(
            pin.Frame(p.name, model.frames[base].parentJoint, base,
                      pin.SE3(np.eye(3), np.asarray(p.contact_point_m)), pin.FrameType.OP_FRAME)
        )
    return model


@pytest.fixture(scope="module")
def model(anymal: RobotDescription) -> pin.Model:
    return build_model(anymal)


def random_state(model: pin.Model, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    q[:3] = rng.normal(size=3)
    v = rng.normal(size=model.nv)
    return q, v


def contact_points(model, data, q, frames):
    pin.framesForwardKinematics(model, data, q)
    return np.concatenate([data.oMf[f].translation for f in frames])


def all_contacts(model: pin.Model, desc: RobotDescription) -> list[Contact]:
    names = [*desc.feet, *(p.name for p in desc.prongs)]
    return [Contact(n, model.getFrameId(n)) for n in names]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_contact_jacobian_and_drift_against_finite_differences(model, anymal, seed):
    data = model.createData()
    fd = model.createData()
    q, v = random_state(model, seed)
    contacts = all_contacts(model, anymal)
    frames = [c.frame_id for c in contacts]
    compute_terms(model, data, q, v)
    J, drift = contact_jacobian_and_drift(model, data, contacts)
    assert J.shape == (18, model.nv)
    # Velocity: d/dt p(integrate(q, v t)) = J v.
    p_plus = contact_points(model, fd, pin.integrate(model, q, v * EPS), frames)
    p_minus = contact_points(model, fd, pin.integrate(model, q, -v * EPS), frames)
    np.testing.assert_allclose(J @ v, (p_plus - p_minus) / (2 * EPS), atol=1e-6)
    # Drift: with q̈ = 0 (constant v), d/dt (J(q(t)) v) = J̇ q̇.
    Jv = []
    for sign in (1.0, -1.0):
        compute_terms(model, fd, pin.integrate(model, q, sign * v * EPS), v)
        Jv.append(contact_jacobian_and_drift(model, fd, contacts)[0] @ v)
    np.testing.assert_allclose(drift, (Jv[0] - Jv[1]) / (2 * EPS), atol=1e-5)
    # Prong rows: the prongs are rigid on the base, so their Jacobian is zero on the joints.
    np.testing.assert_allclose(J[12:, 6:], 0.0)


@pytest.mark.parametrize("seed", [3, 4])
def test_base_angular_task_against_finite_differences(model, anymal, seed):
    data = model.createData()
    fd = model.createData()
    q, v = random_state(model, seed)
    lay = VariableLayout(model.nv, 4)
    base = model.getFrameId(anymal.base_link)
    compute_terms(model, data, q, v)
    R_des = pin.exp3(np.array([0.1, -0.2, 0.05])) @ data.oMf[base].rotation
    task = base_angular_acceleration_task(model, data, lay, base, R_des, kp=50.0, kd=10.0)
    J = task.motion.jacobian
    assert task.A.shape == (3, lay.n)
    np.testing.assert_allclose(task.A[:, model.nv :], 0.0)

    def rot(qq):
        pin.framesForwardKinematics(model, fd, qq)
        return fd.oMf[base].rotation.copy()

    R0 = rot(q)
    omega_fd = pin.log3(rot(pin.integrate(model, q, v * EPS)) @ R0.T) / EPS
    np.testing.assert_allclose(J @ v, omega_fd, atol=1e-5)
    # The world angular velocity is R ω_local.
    np.testing.assert_allclose(J @ v, R0 @ v[3:6], atol=1e-12)
    # Drift of the angular part (LOCAL_WORLD_ALIGNED) vanishes for a free-flyer base.
    np.testing.assert_allclose(task.motion.drift, 0.0, atol=1e-12)
    # Error: R_des = exp(e) R with e in world axes.
    np.testing.assert_allclose(task.motion.error, [0.1, -0.2, 0.05], atol=1e-12)
    omega = R0 @ v[3:6]
    np.testing.assert_allclose(task.b, 50.0 * task.motion.error - 10.0 * omega, atol=1e-12)


def test_orientation_pd_reduces_error(model):
    # Integrating ω̇ = kp e - kd ω on SO(3) (world-frame ω) converges to R_des.
    R_des = pin.exp3(np.array([0.3, 0.2, -0.4]))
    R = np.eye(3)
    omega = np.zeros(3)
    dt = 1e-3
    e0 = np.linalg.norm(orientation_error_world(R, R_des))
    for _ in range(3000):
        e = orientation_error_world(R, R_des)
        omega = omega + dt * (100.0 * e - 20.0 * omega)
        R = pin.exp3(omega * dt) @ R
    assert np.linalg.norm(orientation_error_world(R, R_des)) < 1e-3 * e0


@pytest.mark.parametrize("seed", [5, 6])
def test_position_tasks_against_finite_differences(model, anymal, seed):
    data = model.createData()
    fd = model.createData()
    q, v = random_state(model, seed)
    lay = VariableLayout(model.nv, 2)
    compute_terms(model, data, q, v)
    base = model.getFrameId(anymal.base_link)
    foot = model.getFrameId("LF_FOOT")
    for fid, builder in ((base, base_linear_acceleration_task), (foot, swing_foot_task)):
        p_ref = data.oMf[fid].translation + np.array([0.01, -0.02, 0.03])
        task = builder(model, data, lay, fid, p_ref, kp=(100.0, 100.0, 200.0), kd=20.0,
                       a_world_ref=np.array([0.0, 0.0, 1.0]))
        m = task.motion
        p_plus = contact_points(model, fd, pin.integrate(model, q, v * EPS), [fid])
        p_minus = contact_points(model, fd, pin.integrate(model, q, -v * EPS), [fid])
        np.testing.assert_allclose(m.jacobian @ v, (p_plus - p_minus) / (2 * EPS), atol=1e-6)
        Jv = []
        for sign in (1.0, -1.0):
            compute_terms(model, fd, pin.integrate(model, q, sign * v * EPS), v)
            Jv.append(pin.getFrameJacobian(model, fd, fid, pin.LOCAL_WORLD_ALIGNED)[:3] @ v)
        np.testing.assert_allclose(m.drift, (Jv[0] - Jv[1]) / (2 * EPS), atol=1e-5)
        np.testing.assert_allclose(m.error, [0.01, -0.02, 0.03], atol=1e-12)
        np.testing.assert_allclose(m.error_rate, -m.jacobian @ v, atol=1e-12)
        expected = np.array([0.0, 0.0, 1.0]) + m.kp * m.error + 20.0 * m.error_rate
        np.testing.assert_allclose(m.acceleration_desired, expected)
        np.testing.assert_allclose(task.b, expected - m.drift)


def test_eom_rows_and_torque_map_match_inverse_dynamics(model, anymal):
    data = model.createData()
    rng = np.random.default_rng(7)
    q, v = random_state(model, 7)
    contacts = all_contacts(model, anymal)
    lay = VariableLayout(model.nv, len(contacts))
    terms = compute_terms(model, data, q, v)
    J_c, _ = contact_jacobian_and_drift(model, data, contacts)
    qdd = rng.normal(size=model.nv)
    lam = rng.normal(size=lay.n_forces) * 50.0
    x = np.concatenate([qdd, lam])
    # Inverse dynamics with external contact forces: M q̈ + h − J_cᵀ λ = [0; τ] when valid.
    generalized = pin.rnea(model, model.createData(), q, v, qdd) - J_c.T @ lam
    eom = floating_base_eom_task(terms, J_c, lay)
    np.testing.assert_allclose(eom.A @ x - eom.b, generalized[:6], atol=1e-9)
    T, t0 = torque_map(terms, J_c, lay)
    np.testing.assert_allclose(T @ x + t0, generalized[6:], atol=1e-9)
    lim = torque_limits_task(T, t0, anymal.tau_max_Nm)
    tau = T @ x + t0
    inside = (lim.C @ x >= lim.lb - 1e-9) & (lim.C @ x <= lim.ub + 1e-9)
    np.testing.assert_array_equal(inside, np.abs(tau) <= anymal.tau_max_Nm)
    tmin = torque_minimisation_task(T, t0, weight=2.0)
    np.testing.assert_allclose(tmin.weight * (tmin.A @ x - tmin.b), 2.0 * tau, atol=1e-9)


def test_friction_pyramid_with_tilted_normal():
    n = np.array([0.3, -0.2, 1.0])
    c = Contact("c", 0, normal_world=n, mu=0.8, fz_min_N=1.0, fz_max_N=100.0)
    nn = c.normal_world
    t1, t2 = c.tangents_world
    np.testing.assert_allclose([nn @ t1, nn @ t2, t1 @ t2], 0.0, atol=1e-12)
    G, lo, up = friction_block(c, mu=0.5)
    k = 0.8 / np.sqrt(2.0)

    def ok(f):
        y = G @ f
        return bool(np.all(y >= lo - 1e-12) and np.all(y <= up + 1e-12))

    for a, b_, fn, expected in [
        (0.0, 0.0, 50.0, True),
        (0.99 * k * 50.0, -0.99 * k * 50.0, 50.0, True),  # pyramid corner, inside
        (1.01 * k * 50.0, 0.0, 50.0, False),
        (0.0, -1.01 * k * 50.0, 50.0, False),
        (0.0, 0.0, 0.5, False),  # below fz_min
        (0.0, 0.0, 101.0, False),  # above fz_max
    ]:
        f = a * t1 + b_ * t2 + fn * nn
        assert ok(f) is expected, (a, b_, fn)


def test_friction_task_and_force_reference(model, anymal):
    contacts = all_contacts(model, anymal)
    contacts[0] = Contact(contacts[0].name, contacts[0].frame_id, fz_max_N=5.0)
    lay = VariableLayout(model.nv, len(contacts))
    task = friction_task(contacts, lay, mu=anymal.friction)
    assert task.C.shape == (5 * len(contacts), lay.n)
    np.testing.assert_allclose(task.C[:, : model.nv], 0.0)
    ref = even_normal_force_reference(contacts, 300.0)
    assert ref.reshape(-1, 3)[:, 2].sum() == pytest.approx(300.0)
    assert ref[2] == pytest.approx(5.0)
    x = np.concatenate([np.zeros(model.nv), ref])
    y = task.C @ x
    assert np.all(y >= task.lb - 1e-9) and np.all(y <= task.ub + 1e-9)
    reg = contact_force_regularisation_task(lay, ref, weight=0.3)
    np.testing.assert_allclose(reg.A @ x - reg.b, 0.0)
    assert reg.weight.shape == (lay.n_forces,)


def test_bad_contact_and_task_shapes_are_rejected():
    with pytest.raises(ValueError, match="normal_world"):
        Contact("c", 0, normal_world=np.zeros(3))
    with pytest.raises(ValueError, match="mu"):
        Contact("c", 0, mu=-1.0)
    with pytest.raises(ValueError, match="fz_max_N"):
        Contact("c", 0, fz_min_N=10.0, fz_max_N=5.0)
    from wbc.tasks import Task

    with pytest.raises(ValueError, match="task 'bad'"):
        Task.equality("bad", np.zeros((3, 4)), np.zeros(2))
