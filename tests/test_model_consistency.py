"""pinocchio (wbc.model) and MuJoCo (hal.sim.model) agree, for both robot descriptions.

Acceptance: total mass, joint order and axes, foot frames, gravity torques at the standing pose
(with the conventions of hal.sim.conventions), to 1e-9; also the mass matrix and the bias forces
at a random configuration and velocity, prong tips, IMU and end-effector frames.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hal.description import RobotDescription
from hal.sim import conventions as cv
from hal.sim.model import SimIndex, build_mjcf, build_mujoco_model, make_index
from wbc.model import RobotModel, build_model

TOL = 1e-9


@pytest.fixture(scope="module", params=["anymal", "anymal_kinova"])
def models(request: pytest.FixtureRequest) -> tuple[RobotDescription, RobotModel,
                                                    mujoco.MjModel, SimIndex]:
    desc = request.getfixturevalue(request.param)
    rm = build_model(desc)
    m, idx = build_mujoco_model(desc)
    return desc, rm, m, idx


def _random_state(rm: RobotModel, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rm.q_stand()
    q[:3] = rng.uniform(-1.0, 1.0, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] += rng.uniform(-0.5, 0.5, rm.n_joints)
    v = rng.normal(size=rm.nv) * 2.0
    return q, v


def _mj_at(m: mujoco.MjModel, idx: SimIndex, q: np.ndarray,
           v: np.ndarray | None = None) -> mujoco.MjData:
    d = mujoco.MjData(m)
    d.qpos[idx.qpos_slice] = cv.q_pin_to_mj(q)
    if v is not None:
        d.qvel[idx.qvel_slice] = cv.v_pin_to_mj(q, v)
    mujoco.mj_forward(m, d)
    return d


def _full_mass(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    out = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, out)
    return out


def test_total_mass(models) -> None:
    desc, rm, m, idx = models
    assert rm.mass_kg == pytest.approx(float(m.body_subtreemass[idx.base_body_id]), abs=TOL)
    assert float(np.sum(m.body_mass)) == pytest.approx(rm.mass_kg, abs=TOL)
    expected = {"anymal_b": 30.4754, "anymal_b_kinova": 35.6933}[desc.name]
    assert rm.mass_kg == pytest.approx(expected, abs=1e-4)


def test_joint_order(models) -> None:
    desc, rm, m, idx = models
    mj_names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(j))
                     for j in idx.joint_ids)
    assert rm.joint_names == desc.joint_names == mj_names == idx.joint_names
    assert tuple(rm.model.names[2:]) == desc.joint_names
    act_names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, int(a))
                      for a in idx.actuator_ids)
    assert act_names == desc.joint_names
    assert [int(m.actuator_trnid[a, 0]) for a in idx.actuator_ids] == list(idx.joint_ids)
    np.testing.assert_array_equal(m.actuator_ctrlrange[idx.actuator_ids, 1], desc.tau_max_Nm)
    np.testing.assert_array_equal(m.actuator_gear[idx.actuator_ids, 0], 1.0)
    assert m.nq == rm.nq and m.nv == rm.nv
    assert idx.qpos_slice == slice(0, rm.nq) and idx.qvel_slice == slice(0, rm.nv)


@pytest.mark.parametrize("pose", ["stand", "random"])
def test_joint_axes_and_anchors_in_world(models, pose: str) -> None:
    _, rm, m, idx = models
    q = rm.q_stand() if pose == "stand" else _random_state(rm, 1)[0]
    d = _mj_at(m, idx, q)
    data = rm.new_data()
    jac = pin.computeJointJacobians(rm.model, data, q)  # WORLD frame, columns = joint twists
    for k, jid in enumerate(idx.joint_ids):
        axis_pin = jac[3:, 6 + k]
        np.testing.assert_allclose(d.xaxis[jid], axis_pin, atol=TOL, err_msg=rm.joint_names[k])
        np.testing.assert_allclose(d.xanchor[jid], data.oMi[k + 2].translation, atol=TOL)


@pytest.mark.parametrize("pose", ["stand", "random"])
def test_frames_agree(models, pose: str) -> None:
    desc, rm, m, idx = models
    q = rm.q_stand() if pose == "stand" else _random_state(rm, 2)[0]
    d = _mj_at(m, idx, q)
    data = rm.new_data()
    pin.framesForwardKinematics(rm.model, data, q)
    pairs = [(idx.foot_site_ids[f], rm.foot_frame_ids[f]) for f in desc.feet]
    pairs += [(idx.foot_contact_site_ids[f], rm.foot_contact_frame_ids[f]) for f in desc.feet]
    pairs += [(idx.prong_site_ids[p.name], rm.prong_frame_ids[p.name]) for p in desc.prongs]
    pairs += [(idx.imu_site_id, rm.imu_frame_id), (idx.base_site_id, rm.base_frame_id)]
    if desc.end_effector is not None:
        assert idx.end_effector_site_id is not None and rm.end_effector_frame_id is not None
        pairs.append((idx.end_effector_site_id, rm.end_effector_frame_id))
    for site, frame in pairs:
        name = rm.model.frames[frame].name
        np.testing.assert_allclose(d.site_xpos[site], data.oMf[frame].translation, atol=TOL,
                                   err_msg=name)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), data.oMf[frame].rotation,
                                   atol=TOL, err_msg=name)
    # The foot geoms are the spheres whose centres are the contact frames.
    for f in desc.feet:
        np.testing.assert_allclose(d.geom_xpos[idx.foot_geom_ids[f]],
                                   data.oMf[rm.foot_contact_frame_ids[f]].translation, atol=TOL)
        assert m.geom_size[idx.foot_geom_ids[f], 0] == desc.foot_radius_m
    for p in desc.prongs:
        g = idx.prong_geom_ids[p.name]
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        assert m.geom_size[g, 0] == p.tip_radius_m
        # The capsule runs from the attach point to the tip; the tip's end cap is centred on
        # the prong frame.
        half = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
        base = data.oMf[rm.base_frame_id]
        attach = base.act(p.attach_position_m)
        ends = sorted([d.geom_xpos[g] + half, d.geom_xpos[g] - half],
                      key=lambda e: -np.linalg.norm(e - attach))
        np.testing.assert_allclose(ends[0], data.oMf[rm.prong_frame_ids[p.name]].translation,
                                   atol=TOL)
        np.testing.assert_allclose(ends[1], attach, atol=TOL)


def test_standing_pose_geometry(models) -> None:
    """The SRDF stand pose has the FOOT frames at z = 0 and the spheres 8.8 mm in the floor."""
    desc, rm, _, _ = models
    data = rm.new_data()
    pin.framesForwardKinematics(rm.model, data, rm.q_stand())
    for f in desc.feet:
        assert abs(data.oMf[rm.foot_frame_ids[f]].translation[2]) < 1e-5
        bottom = data.oMf[rm.foot_contact_frame_ids[f]].translation[2] - desc.foot_radius_m
        assert bottom == pytest.approx(-0.0088, abs=2e-4)


@pytest.mark.parametrize("pose", ["stand", "random"])
def test_gravity_torques(models, pose: str) -> None:
    _, rm, m, idx = models
    q = rm.q_stand() if pose == "stand" else _random_state(rm, 3)[0]
    d = _mj_at(m, idx, q, np.zeros(rm.nv))
    g_pin = pin.computeGeneralizedGravity(rm.model, rm.new_data(), q)
    g_mj = cv.qfrc_mj_to_pin(q, d.qfrc_bias[idx.qvel_slice])
    np.testing.assert_allclose(g_mj, g_pin, atol=TOL)
    # Not trivially zero: the base carries the weight.
    world_force = cv.base_rotation_from_q_pin(q) @ g_pin[:3]
    np.testing.assert_allclose(world_force, [0.0, 0.0, rm.mass_kg * 9.81], atol=1e-9)


@pytest.mark.parametrize("seed", [4, 5])
def test_mass_matrix(models, seed: int) -> None:
    _, rm, m, idx = models
    q, _ = _random_state(rm, seed)
    d = _mj_at(m, idx, q)
    m_pin = pin.crba(rm.model, rm.new_data(), q)
    m_pin = np.triu(m_pin) + np.triu(m_pin, 1).T
    m_mj = _full_mass(m, d)[idx.qvel_slice, idx.qvel_slice]
    np.testing.assert_allclose(cv.mass_matrix_mj_to_pin(q, m_mj), m_pin, atol=TOL)


@pytest.mark.parametrize("seed", [6, 7])
def test_bias_forces_at_velocity(models, seed: int) -> None:
    _, rm, m, idx = models
    q, v = _random_state(rm, seed)
    d = _mj_at(m, idx, q, v)
    nle = pin.nonLinearEffects(rm.model, rm.new_data(), q, v)
    m_mj = _full_mass(m, d)[idx.qvel_slice, idx.qvel_slice]
    bias = d.qfrc_bias[idx.qvel_slice]
    np.testing.assert_allclose(cv.bias_mj_to_pin(q, v, m_mj, bias), nle, atol=1e-8)
    # Without the spatial-vs-classical correction they differ by far more than the tolerance.
    assert np.abs(cv.qfrc_mj_to_pin(q, bias) - nle).max() > 1.0


def test_forward_dynamics(models) -> None:
    """Same torques in, same accelerations out (aba vs mj_forward, mapped conventions)."""
    _, rm, m, idx = models
    q, v = _random_state(rm, 8)
    q[2] = 2.0  # in the air: no contact force interferes
    tau = np.random.default_rng(8).uniform(-1, 1, rm.n_joints) * rm.tau_max_Nm
    d = mujoco.MjData(m)
    d.qpos[idx.qpos_slice] = cv.q_pin_to_mj(q)
    d.qvel[idx.qvel_slice] = cv.v_pin_to_mj(q, v)
    d.ctrl[idx.actuator_ids] = tau
    mujoco.mj_forward(m, d)
    assert d.ncon == 0
    a_pin = pin.aba(rm.model, rm.new_data(), q, v, np.concatenate([np.zeros(6), tau]))
    np.testing.assert_allclose(cv.a_mj_to_pin(q, v, d.qacc[idx.qvel_slice]), a_pin,
                               atol=1e-7 * max(1.0, np.abs(a_pin).max()))


def test_mjcf_round_trip(models) -> None:
    desc, rm, _, _ = models
    m2 = mujoco.MjModel.from_xml_string(build_mjcf(desc))
    idx2 = make_index(m2, desc)
    assert idx2.joint_names == desc.joint_names
    # MJCF text keeps about 6 significant digits: the in-process model (build_mujoco_model) is
    # the exact one; the MJCF agrees to about 1e-6 relative.
    assert float(m2.body_subtreemass[idx2.base_body_id]) == pytest.approx(rm.mass_kg, rel=1e-5)
    q = rm.q_stand()
    d = _mj_at(m2, idx2, q, np.zeros(rm.nv))
    g_pin = pin.computeGeneralizedGravity(rm.model, rm.new_data(), q)
    np.testing.assert_allclose(cv.qfrc_mj_to_pin(q, d.qfrc_bias[idx2.qvel_slice]), g_pin,
                               rtol=1e-4, atol=1e-4)


# ------------------------------------------------------------------------------------------
# The pinocchio model's own helpers (contact frames, stand and prong poses)


def test_contact_frames(models) -> None:
    desc, rm, _, _ = models
    names = [*desc.feet, *(p.name for p in desc.prongs)]
    ids = rm.contact_frame_ids(names)
    assert [rm.model.frames[i].name for i in ids] == [
        *(f + "_CONTACT" for f in desc.feet), *(p.name for p in desc.prongs)]
    assert rm.contact_radius_m("LF_FOOT") == desc.foot_radius_m
    assert rm.contact_radius_m("FRONT_PRONG") == desc.prongs[0].tip_radius_m
    with pytest.raises(ValueError, match="unknown contact 'LF_HAND'"):
        rm.contact_frame_ids(["LF_FOOT", "LF_HAND"])
    # The foot contact frame sits 0.02325 m above the FOOT frame along the shank.
    for f in desc.feet:
        np.testing.assert_allclose(rm.foot_spheres[f].offset_m, [0.0, 0.0, 0.02325])


@pytest.mark.parametrize("height", [0.36, 0.42, 0.4881, 0.52])
def test_stand_at_height(models, height: float) -> None:
    desc, rm, _, _ = models
    q = rm.stand_at_height(height)
    assert q[2] == height
    np.testing.assert_array_equal(q[3:7], [0, 0, 0, 1])
    data = rm.new_data()
    pin.framesForwardKinematics(rm.model, data, q)
    standing = rm.standing_foot_positions_m()
    for f in desc.feet:
        p = data.oMf[rm.foot_contact_frame_ids[f]].translation
        np.testing.assert_allclose(p[:2], standing[f][:2], atol=1e-10)
        assert p[2] == pytest.approx(desc.foot_radius_m, abs=1e-10)
    assert np.all(q[7:] >= desc.q_min_rad) and np.all(q[7:] <= desc.q_max_rad)
    if desc.end_effector is not None:
        np.testing.assert_array_equal(q[7 + 12:], desc.q_stand_rad[12:])


def test_q_on_prongs(models) -> None:
    desc, rm, _, _ = models
    q = rm.q_on_prongs()
    data = rm.new_data()
    pin.framesForwardKinematics(rm.model, data, q)
    for p in desc.prongs:
        bottom = data.oMf[rm.prong_frame_ids[p.name]].translation[2] - p.tip_radius_m
        assert bottom == pytest.approx(0.0, abs=1e-12)
    for f in desc.feet:
        assert data.oMf[rm.foot_contact_frame_ids[f]].translation[2] == pytest.approx(
            desc.foot_radius_m, abs=1e-10)
    assert q[2] == pytest.approx(0.36, abs=1e-12)


def test_unreachable_height_is_refused(models) -> None:
    from wbc.model import KinematicsError

    _, rm, _, _ = models
    with pytest.raises(KinematicsError, match="cannot reach"):
        rm.stand_at_height(0.7)
    with pytest.raises(KinematicsError, match="base_height_m"):
        rm.stand_at_height(float("nan"))
