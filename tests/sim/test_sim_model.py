"""The MuJoCo model (hal.sim.model) with real physics, and the conventions (hal.sim.conventions).

The closed loops here are test-local: joint PD plus a static feed-forward (the joint torques that
balance gravity with the weight spread over the contacts, computed by MuJoCo itself), written to
the motors with plain MuJoCo calls. No part of the sim bank is involved.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hal.description import RobotDescription
from hal.sim import conventions as cv
from hal.sim.model import (
    SOLIMP,
    SOLREF,
    BoxSpec,
    SceneConfig,
    SimIndex,
    build_mujoco_model,
    contact_forces,
    friction_cone_violation,
    other_robot_contacts,
)
from wbc.model import RobotModel, build_model

G = 9.81


@pytest.fixture(scope="module", params=["anymal", "anymal_kinova"])
def robot(request: pytest.FixtureRequest) -> tuple[RobotDescription, RobotModel]:
    desc = request.getfixturevalue(request.param)
    return desc, build_model(desc)


def _data_at(m: mujoco.MjModel, idx: SimIndex, q_pin: np.ndarray) -> mujoco.MjData:
    d = mujoco.MjData(m)
    d.qpos[idx.qpos_slice] = cv.q_pin_to_mj(q_pin)
    mujoco.mj_forward(m, d)
    return d


def _static_feedforward(m: mujoco.MjModel, d: mujoco.MjData, idx: SimIndex,
                        sites: list[int]) -> np.ndarray:
    """Joint torques [N·m] balancing gravity with minimum-norm contact forces at the sites."""
    jac = np.zeros((3 * len(sites), m.nv))
    jp = np.zeros((3, m.nv))
    for k, s in enumerate(sites):
        mujoco.mj_jacSite(m, d, jp, None, s)
        jac[3 * k:3 * k + 3] = jp
    g = d.qfrc_bias[idx.qvel_slice]
    lam = np.linalg.lstsq(jac[:, :6].T, g[:6], rcond=None)[0]
    return g[6:] - jac[:, 6:].T @ lam


def _gains(rm: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    kp = np.full(rm.n_joints, 500.0)
    kd = np.full(rm.n_joints, 10.0)
    kp[12:], kd[12:] = 100.0, 2.0  # the arm's light wrist links
    return kp, kd


def _hold(m: mujoco.MjModel, d: mujoco.MjData, idx: SimIndex, rm: RobotModel,
          q_ref: np.ndarray, sites: list[int], duration_s: float, settle_s: float):
    """Run PD + feed-forward; return (site positions at settle_s and at the end, max penetration
    after settle_s [m], other robot contacts seen, cone violations seen)."""
    tau_ff = _static_feedforward(m, d, idx, sites)
    kp, kd = _gains(rm)
    qa, da = idx.joint_qpos_adr, idx.joint_dof_adr
    n, n_settle = round(duration_s / m.opt.timestep), round(settle_s / m.opt.timestep)
    p_settled = None
    max_pen = 0.0
    others: set[str] = set()
    violations = []
    for k in range(n):
        d.ctrl[idx.actuator_ids] = tau_ff + kp * (q_ref - d.qpos[qa]) - kd * d.qvel[da]
        mujoco.mj_step(m, d)
        if k == n_settle:
            p_settled = np.array([d.site_xpos[s] for s in sites])
        if k >= n_settle:
            if d.ncon:
                max_pen = max(max_pen, float(-d.contact.dist[:d.ncon].min()))
            if k % 20 == 0:
                others.update(other_robot_contacts(m, d, idx))
                violations += friction_cone_violation(m, d, idx)
    p_end = np.array([d.site_xpos[s] for s in sites])
    return p_settled, p_end, max_pen, others, violations


# ------------------------------------------------------------------------------------------
# Compilation and settings


def test_model_compiles_with_the_contact_settings(robot) -> None:
    desc, _ = robot
    m, idx = build_mujoco_model(desc)
    assert m.opt.timestep == 0.0005
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.impratio == 100.0
    assert m.jnt_type[idx.free_joint_id] == mujoco.mjtJoint.mjJNT_FREE
    assert m.body_parentid[idx.base_body_id] == 0
    for g in range(m.ngeom):
        assert m.geom_condim[g] == 3
        np.testing.assert_allclose(m.geom_solref[g], SOLREF)
        np.testing.assert_allclose(m.geom_solimp[g, :3], SOLIMP)
    for g in idx.robot_geom_ids:
        assert m.geom_friction[g, 0] == desc.friction
    assert m.geom_friction[idx.floor_geom_id, 0] == desc.friction
    for a, tau in zip(idx.actuator_ids, desc.tau_max_Nm, strict=True):
        assert m.actuator_ctrllimited[a]
        np.testing.assert_array_equal(m.actuator_ctrlrange[a], [-tau, tau])
        assert m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE  # a motor: ctrl is torque
    assert m.sensor_dim[[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, n)
                         for n in ("imu_quat", "imu_gyro", "imu_accel")]].tolist() == [4, 3, 3]
    assert set(idx.foot_geom_ids) == set(desc.feet)
    assert set(idx.prong_geom_ids) == {p.name for p in desc.prongs}
    for f, b in idx.foot_body_ids.items():
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) == f[:2] + "_SHANK"
    with pytest.raises(ValueError, match="timestep_s"):
        build_mujoco_model(desc, timestep_s=0.0)


def test_imu_sensors_at_rest(robot) -> None:
    desc, rm = robot
    m, idx = build_mujoco_model(desc)
    q = rm.q_stand()
    q[2] += 1.0
    d = _data_at(m, idx, q)
    quat = d.sensordata[idx.imu_quat_adr:idx.imu_quat_adr + 4]
    pin.framesForwardKinematics(rm.model, rm.data, q)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    np.testing.assert_allclose(rot.reshape(3, 3), rm.data.oMf[rm.imu_frame_id].rotation,
                               atol=1e-12)
    acc = d.sensordata[idx.imu_accel_adr:idx.imu_accel_adr + 3]
    # Free fall at the first instant (no contact, no motor torque): specific force is zero.
    np.testing.assert_allclose(acc, 0.0, atol=1e-9)
    np.testing.assert_allclose(d.sensordata[idx.imu_gyro_adr:idx.imu_gyro_adr + 3], 0.0)


@pytest.mark.parametrize("height", [0.36, 0.40, 0.45, 0.4881, 0.52])
def test_only_feet_touch_flat_ground(robot, height: float) -> None:
    """The shins clear the floor (>= 3.3 mm) while the feet spheres rest on it."""
    desc, rm = robot
    m, idx = build_mujoco_model(desc)
    q = rm.stand_at_height(height)
    q[2] -= 1e-4  # press the spheres 0.1 mm into the floor: they must be the only contacts
    d = _data_at(m, idx, q)
    touching = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in
                np.concatenate([d.contact.geom1[:d.ncon], d.contact.geom2[:d.ncon]])}
    expected = {*desc.feet, "floor"}
    if height == 0.36:
        expected |= {p.name for p in desc.prongs}
    assert touching == expected
    assert other_robot_contacts(m, d, idx) == []
    feet = set(idx.foot_geom_ids.values())
    clearance = min(mujoco.mj_geomDistance(m, d, g, idx.floor_geom_id, 0.05, None)
                    for g in idx.robot_geom_ids - feet - set(idx.prong_geom_ids.values()))
    assert clearance > 0.0033 - 1e-4


# ------------------------------------------------------------------------------------------
# Physics: standing and resting on the prongs


def test_drop_in_standing_pose_settles(robot) -> None:
    desc, rm = robot
    m, idx = build_mujoco_model(desc)
    q = rm.q_stand()
    data = rm.new_data()
    pin.framesForwardKinematics(rm.model, data, q)
    sink = -min(data.oMf[i].translation[2] - desc.foot_radius_m
                for i in rm.foot_contact_frame_ids.values())
    assert sink == pytest.approx(0.0088, abs=2e-4)  # the SRDF pose is 8.8 mm in the floor
    q[2] += sink + 0.003  # drop from 3 mm above the floor
    d = _data_at(m, idx, q)
    sites = list(idx.foot_contact_site_ids.values())
    p0, p1, pen, others, violations = _hold(m, d, idx, rm, q[7:], sites, 2.0, 0.5)
    assert d.qpos[2] == pytest.approx(0.488, abs=2e-3)
    assert pen < 5e-4
    creep = np.abs(p1 - p0)[:, :2].max()
    assert creep < 1e-3
    assert others == set()
    assert violations == []
    forces = contact_forces(m, d, idx)
    total = sum(forces.values())
    np.testing.assert_allclose(total, [0.0, 0.0, float(np.sum(m.body_mass)) * G],
                               atol=0.01 * rm.mass_kg * G)
    for f in desc.feet:
        assert forces[f][2] > 0.15 * rm.mass_kg * G
    for p in desc.prongs:
        np.testing.assert_array_equal(forces[p.name], 0.0)


def test_prong_configuration_touches_with_both_prongs(robot) -> None:
    desc, rm = robot
    m, idx = build_mujoco_model(desc)
    q = rm.q_on_prongs()
    d = _data_at(m, idx, q)
    data = rm.new_data()
    pin.framesForwardKinematics(rm.model, data, q)
    for p in desc.prongs:
        g = idx.prong_geom_ids[p.name]
        assert abs(mujoco.mj_geomDistance(m, d, g, idx.floor_geom_id, 0.05, None)) < 1e-9
        np.testing.assert_allclose(d.site_xpos[idx.prong_site_ids[p.name]],
                                   data.oMf[rm.prong_frame_ids[p.name]].translation, atol=1e-9)
    for f in desc.feet:
        g = idx.foot_geom_ids[f]
        assert abs(mujoco.mj_geomDistance(m, d, g, idx.floor_geom_id, 0.05, None)) < 1e-9
    # Real physics: held there for 1 s, both prongs carry load and stay within 1 mm.
    sites = [*idx.foot_contact_site_ids.values(), *idx.prong_site_ids.values()]
    tips0 = np.array([d.site_xpos[s] for s in idx.prong_site_ids.values()])
    _, p1, pen, others, violations = _hold(m, d, idx, rm, q[7:], sites, 1.0, 0.3)
    tips1 = p1[len(desc.feet):]
    assert np.abs(tips1 - tips0).max() < 1e-3
    assert pen < 5e-4
    assert others == set() and violations == []
    forces = contact_forces(m, d, idx)
    for p in desc.prongs:
        assert forces[p.name][2] > 0.03 * rm.mass_kg * G, (p.name, forces[p.name])
    assert sum(forces.values())[2] == pytest.approx(float(np.sum(m.body_mass)) * G, rel=0.01)


# ------------------------------------------------------------------------------------------
# Contact readout


def test_friction_cone_check_flags_a_violation(anymal) -> None:
    rm = build_model(anymal)
    m, idx = build_mujoco_model(anymal)
    q = rm.q_stand()
    q[2] += 0.0088 - 1e-4
    d = _data_at(m, idx, q)
    assert d.ncon == 4 and friction_cone_violation(m, d, idx) == []
    # Overwrite the first contact's force with one outside its cone: normal 10 N, tangent 8 N.
    c = d.contact[0]
    f = np.zeros(6)
    mujoco.mj_contactForce(m, d, 0, f)
    assert f[0] > 0
    adr = int(c.efc_address)
    d.efc_force[adr:adr + 3] = [10.0, 8.0, 0.0]  # elliptic: [normal, t1, t2]
    bad = friction_cone_violation(m, d, idx)
    assert len(bad) == 1
    assert bad[0].normal_N == pytest.approx(10.0) and bad[0].tangential_N == pytest.approx(8.0)
    assert bad[0].mu == anymal.friction and bad[0].geom in anymal.feet


def test_scene_objects_and_floor_friction(anymal) -> None:
    scene = SceneConfig(box=BoxSpec(size_m=(0.2, 0.2, 0.2), position_m=(0.8, 0.0, 0.1),
                                    mass_kg=2.0),
                        obstacle=BoxSpec(size_m=(0.1, 1.0, 0.15), position_m=(-0.8, 0.0, 0.075)),
                        floor_friction=0.4)
    rm = build_model(anymal)
    m, idx = build_mujoco_model(anymal, scene=scene)
    assert idx.box_body_id is not None and idx.obstacle_geom_id is not None
    assert m.body_mass[idx.box_body_id] == 2.0
    assert idx.qpos_slice == slice(0, rm.nq)  # the robot comes first
    q = rm.q_stand()
    q[2] += 0.0088 - 1e-4
    d = _data_at(m, idx, q)
    for _ in range(200):
        mujoco.mj_step(m, d)
    mus = {float(d.contact.friction[i, 0]) for i in range(d.ncon)}
    assert mus == {0.4}  # the floor's friction governs its contacts (priority)
    box_z = d.xpos[idx.box_body_id][2]
    assert box_z == pytest.approx(0.1, abs=1e-3)  # rests on the floor
    with pytest.raises(ValueError, match=r"scene\.box\.mass_kg"):
        build_mujoco_model(anymal, scene=SceneConfig(box=BoxSpec((0.1, 0.1, 0.1),
                                                                 (0, 0, 0.05), 0.0)))
    with pytest.raises(ValueError, match=r"scene\.obstacle\.position_m"):
        build_mujoco_model(anymal, scene=SceneConfig(obstacle=BoxSpec((0.1, 0.1, 0.1),
                                                                      (0, 0, 0.0))))
    with pytest.raises(ValueError, match=r"scene\.floor_friction"):
        build_mujoco_model(anymal, scene=SceneConfig(floor_friction=-1.0))


def test_push_on_the_base_body(anymal) -> None:
    """xfrc_applied on index.base_body_id accelerates the floating base as F / m in the air."""
    rm = build_model(anymal)
    m, idx = build_mujoco_model(anymal)
    q = rm.q_stand()
    q[2] = 2.0
    d = mujoco.MjData(m)
    d.qpos[idx.qpos_slice] = cv.q_pin_to_mj(q)
    d.xfrc_applied[idx.base_body_id, :3] = [30.0, 0.0, 0.0]
    mujoco.mj_forward(m, d)
    # CoM acceleration of the whole free robot = F / m (only the push and gravity act on it).
    data = rm.new_data()
    v = np.zeros(rm.nv)
    a = cv.a_mj_to_pin(q, v, d.qacc[idx.qvel_slice])
    pin.centerOfMass(rm.model, data, q, v, a)
    np.testing.assert_allclose(data.acom[0], [30.0 / rm.mass_kg, 0.0, -G], atol=1e-9)


# ------------------------------------------------------------------------------------------
# Conventions


def test_quaternion_helpers() -> None:
    xyzw = np.array([0.1, -0.2, 0.3, 0.9])
    np.testing.assert_array_equal(cv.quat_xyzw_to_wxyz(xyzw), [0.9, 0.1, -0.2, 0.3])
    np.testing.assert_array_equal(cv.quat_wxyz_to_xyzw(cv.quat_xyzw_to_wxyz(xyzw)), xyzw)
    unit = xyzw / np.linalg.norm(xyzw)
    ref = pin.Quaternion(unit[3], unit[0], unit[1], unit[2]).toRotationMatrix()
    np.testing.assert_allclose(cv.quat_xyzw_to_matrix(xyzw), ref, atol=1e-15)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, cv.quat_xyzw_to_wxyz(unit))
    np.testing.assert_allclose(mat.reshape(3, 3), ref, atol=1e-15)
    with pytest.raises(ValueError, match="quat_xyzw"):
        cv.quat_xyzw_to_matrix([0, 0, 0, 0])
    with pytest.raises(ValueError, match="q_pin"):
        cv.q_pin_to_mj([0.0, 1.0])


def test_state_round_trips_and_velocity_integration(anymal) -> None:
    """qvel_mj = T v_pin: integrating either velocity for a short time gives the same pose."""
    rm = build_model(anymal)
    m, _ = build_mujoco_model(anymal)
    rng = np.random.default_rng(11)
    for _ in range(5):
        q = pin.randomConfiguration(rm.model, -np.ones(rm.nq), np.ones(rm.nq))
        v = rng.normal(size=rm.nv)
        np.testing.assert_array_equal(cv.q_mj_to_pin(cv.q_pin_to_mj(q)), q)
        np.testing.assert_allclose(cv.v_mj_to_pin(q, cv.v_pin_to_mj(q, v)), v, atol=1e-15)
        t = cv.velocity_map(q)
        np.testing.assert_allclose(cv.v_pin_to_mj(q, v), t @ v, atol=1e-15)
        f = rng.normal(size=rm.nv)
        np.testing.assert_allclose(cv.qfrc_mj_to_pin(q, f), t.T @ f, atol=1e-15)
        np.testing.assert_allclose(cv.qfrc_pin_to_mj(q, cv.qfrc_mj_to_pin(q, f)), f, atol=1e-14)
        # Power is the same in both conventions.
        assert f @ cv.v_pin_to_mj(q, v) == pytest.approx(cv.qfrc_mj_to_pin(q, f) @ v)
        dt = 1e-7
        q_next_pin = pin.integrate(rm.model, q, v * dt)
        qpos = cv.q_pin_to_mj(q)
        mujoco.mj_integratePos(m, qpos, cv.v_pin_to_mj(q, v), dt)
        np.testing.assert_allclose(cv.q_mj_to_pin(qpos), q_next_pin, atol=1e-12)
        a = rng.normal(size=rm.nv)
        np.testing.assert_allclose(cv.a_mj_to_pin(q, v, cv.a_pin_to_mj(q, v, a)), a, atol=1e-13)


def test_contact_force_sign_when_the_robot_geom_comes_first(anymal) -> None:
    """Standing on a slab (sphere vs box: the robot's sphere is MuJoCo's geom1, unlike against
    the floor plane) still reports the force of the environment on the robot, upwards."""
    rm = build_model(anymal)
    slab = BoxSpec(size_m=(2.0, 2.0, 0.05), position_m=(0.0, 0.0, 0.025))
    m, idx = build_mujoco_model(anymal, scene=SceneConfig(obstacle=slab))
    q = rm.q_stand()
    q[2] += 0.05 + 0.0088 - 1e-4
    d = _data_at(m, idx, q)
    pairs = {(int(d.contact.geom1[i]), int(d.contact.geom2[i])) for i in range(d.ncon)}
    assert pairs == {(idx.foot_geom_ids[f], idx.obstacle_geom_id) for f in anymal.feet}
    _hold(m, d, idx, rm, q[7:], list(idx.foot_contact_site_ids.values()), 0.5, 0.25)
    total = sum(contact_forces(m, d, idx).values())
    np.testing.assert_allclose(total, [0.0, 0.0, rm.mass_kg * G], atol=0.01 * rm.mass_kg * G)
    assert friction_cone_violation(m, d, idx) == []
