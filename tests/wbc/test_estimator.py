"""State estimator: frame mapping and fault handling on synthetic inputs, then closed loop against
the sim's ground truth (real MuJoCo, real CAN codec over virtual buses, the hal driver, joint PD).

Closed-loop runs print their figures (errors, µs per update); timing is never asserted.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from hal.description import RobotDescription
from hal.driver import ActuatorDriver
from hal.sim.bank import BankConfig, PushProfile
from hal.sim.conventions import quat_xyzw_to_matrix
from hal.sim.faults import FaultConfig
from hal.sim.imu import ImuNoiseConfig
from hal.types import ImuSample, JointCommand, JointState
from tests.integration.helpers import sim_bank_thread
from wbc.estimator import EstimatorConfig, RobotState, StateEstimator, base_from_imu
from wbc.joint_pd import JointPdStand
from wbc.model import RobotModel, build_model

RATE_HZ = 400.0
DT = 1.0 / RATE_HZ
G = np.array([0.0, 0.0, -9.81])


@pytest.fixture(scope="module")
def rm(anymal: RobotDescription) -> RobotModel:
    return build_model(anymal)


# ------------------------------------------------------------------------------ synthetic inputs
def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    q = pin.Quaternion(pin.rpy.rpyToMatrix(roll, pitch, yaw))
    return np.array([q.x, q.y, q.z, q.w])


def rot_angle_deg(qa: np.ndarray, qb: np.ndarray) -> float:
    ra, rb = quat_xyzw_to_matrix(qa), quat_xyzw_to_matrix(qb)
    c = (np.trace(ra.T @ rb) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


@dataclass
class Synthetic:
    """A rigid robot pose and twist turned into the driver's JointState and ImuSample."""

    rm: RobotModel
    q: np.ndarray            # pinocchio configuration
    omega_b: np.ndarray      # base angular velocity, base frame [rad/s]
    acc_w: np.ndarray        # base origin acceleration, world [m/s²]
    js: JointState
    imu: ImuSample
    k: int = 0

    @classmethod
    def standing(cls, rm: RobotModel, quat_wb: np.ndarray | None = None,
                 omega_b: np.ndarray | None = None) -> Synthetic:
        q = rm.stand_at_height(rm.standing_height_m())
        if quat_wb is not None:
            q[3:7] = quat_wb
        js = JointState.empty(rm.n_joints)
        return cls(rm, q, np.zeros(3) if omega_b is None else omega_b, np.zeros(3), js,
                   ImuSample())

    def imu_reading(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """IMU quaternion, gyro and specific force of the current pose (IMU frame)."""
        d = self.rm.new_data()
        pin.framesForwardKinematics(self.rm.model, d, self.q)
        o_m_i = d.oMf[self.rm.imu_frame_id]
        o_m_b = d.oMf[self.rm.base_frame_id]
        r_wi = o_m_i.rotation
        r_bi = o_m_b.rotation.T @ r_wi
        p_bi = o_m_b.rotation.T @ (o_m_i.translation - o_m_b.translation)
        qi = pin.Quaternion(r_wi)
        w = self.omega_b
        # acceleration of the IMU point (rigid body, constant ω): a + R(ω × (ω × p_BI))
        a_imu = self.acc_w + o_m_b.rotation @ np.cross(w, np.cross(w, p_bi))
        f_i = r_wi.T @ (a_imu - G)
        return np.array([qi.x, qi.y, qi.z, qi.w]), r_bi.T @ w, f_i

    def tick(self, t_s: float) -> tuple[JointState, ImuSample]:
        """Publish the current pose as fresh frames stamped ``t_s``."""
        self.k += 1
        self.js.q[:] = self.q[7:]
        self.js.dq[:] = 0.0
        self.js.stamp_s[:] = t_s
        self.js.age_s[:] = 0.0
        quat, gyro, acc = self.imu_reading()
        self.imu = ImuSample(quat, gyro, acc, t_s, self.k % 256)
        return self.js, self.imu

    def advance(self, dt: float) -> None:
        """Rotate the base by ω dt (about its origin, position fixed)."""
        quat = pin.Quaternion(self.q[6], *self.q[3:6])
        dq = pin.Quaternion(pin.exp3(self.omega_b * dt))
        qn = (quat * dq).normalized()
        self.q[3:7] = [qn.x, qn.y, qn.z, qn.w]


# ------------------------------------------------------------------------------ unit tests
def test_imu_mounting_is_pi_about_base_y(rm: RobotModel) -> None:
    est = StateEstimator(rm, RATE_HZ)
    r_bi, p_bi = est.imu_mounting
    np.testing.assert_allclose(r_bi, np.diag([-1.0, 1.0, -1.0]), atol=1e-9)
    assert np.linalg.norm(p_bi) > 0.05  # the IMU is off the base origin


def test_base_from_imu_on_a_rotated_pose(rm: RobotModel) -> None:
    quat_wb = quat_from_rpy(0.3, -0.2, 1.1)
    omega_b = np.array([0.4, -0.7, 1.3])
    syn = Synthetic.standing(rm, quat_wb, omega_b)
    quat_wi, gyro_i, _ = syn.imu_reading()
    # the IMU frame really is upside down relative to the base
    assert rot_angle_deg(quat_wi, quat_wb) == pytest.approx(180.0, abs=1e-6)
    qb, wb = base_from_imu(rm, quat_wi, gyro_i)
    assert rot_angle_deg(qb, quat_wb) < 1e-6
    np.testing.assert_allclose(wb, omega_b, atol=1e-12)


def test_estimator_maps_imu_to_base_orientation_and_twist(rm: RobotModel) -> None:
    quat_wb = quat_from_rpy(-0.15, 0.25, -2.0)
    omega_b = np.array([0.2, 0.1, -0.3])
    syn = Synthetic.standing(rm, quat_wb, omega_b)
    est = StateEstimator(rm, RATE_HZ)
    js, imu = syn.tick(0.0)
    st = est.update(js, imu, [], 0.0)
    assert st.initialized and st.ok
    assert rot_angle_deg(st.q[3:7], quat_wb) < 1e-3
    np.testing.assert_allclose(st.v[3:6], omega_b, atol=1e-12)
    np.testing.assert_allclose(st.q[7:], syn.q[7:])


def test_specific_force_mapping_keeps_a_rotating_base_still(rm: RobotModel) -> None:
    """No contacts: the filter integrates the IMU alone. A base spinning about its own origin
    (the IMU, off-centre, feels a centripetal acceleration) and tilted must not drift."""
    omega_b = np.array([0.0, 0.0, 2.0])
    syn = Synthetic.standing(rm, quat_from_rpy(0.2, -0.1, 0.0), omega_b)
    est = StateEstimator(rm, RATE_HZ)
    for k in range(400):
        js, imu = syn.tick(k * DT)
        st = est.update(js, imu, [], k * DT)
        quat_true = syn.q[3:7].copy()
        syn.advance(DT)
    # 1 s of integration: a wrong frame (gravity 19.6 m/s² off) or no centripetal correction
    # (about 0.3 m/s² here) would show as metres per second
    assert np.linalg.norm(st.v[:3]) < 5e-3, st.v[:3]
    assert rot_angle_deg(st.q[3:7], quat_true) < 1e-3
    np.testing.assert_allclose(st.v[3:6], omega_b, atol=1e-9)


def test_standing_synthetic_height_and_covariance(rm: RobotModel) -> None:
    syn = Synthetic.standing(rm)
    est = StateEstimator(rm, RATE_HZ)
    feet = list(rm.foot_contact_frame_ids)
    for k in range(200):
        js, imu = syn.tick(k * DT)
        st = est.update(js, imu, feet, k * DT)
    assert st.contact_used[:4].all() and not st.contact_used[4:].any()
    assert abs(st.q[2] - syn.q[2]) < 1e-6
    assert np.abs(st.v[:3]).max() < 1e-6
    assert np.all(st.base_velocity_var_m2_s2 < 1e-4)
    assert st.in_contact("LF_FOOT") and not st.in_contact("FRONT_PRONG")


def test_nan_joint_is_rejected_and_its_leg_excluded(rm: RobotModel) -> None:
    syn = Synthetic.standing(rm)
    est = StateEstimator(rm, RATE_HZ)
    feet = {f: True for f in rm.foot_contact_frame_ids}
    for k in range(100):
        st = est.update(*syn.tick(k * DT), feet, k * DT)
    j = rm.joint_names.index("RF_KFE")
    q_before = st.q[7 + j]
    js, imu = syn.tick(100 * DT)
    js.q[j] = np.nan
    js.dq[j - 1] = np.inf
    st = est.update(js, imu, feet, 100 * DT)
    assert st.joint_invalid[j] and st.joint_invalid[j - 1]
    assert np.isfinite(st.q).all() and np.isfinite(st.v).all()
    assert st.q[7 + j] == pytest.approx(q_before)
    assert not st.contact_used[est.contact_names.index("RF_FOOT")]
    assert st.contact_used[est.contact_names.index("LF_FOOT")]
    assert abs(st.q[2] - syn.q[2]) < 1e-4
    assert not st.all_joints_stale and st.ok
    # next tick valid again: the leg is back
    st = est.update(*syn.tick(101 * DT), feet, 101 * DT)
    assert not st.joint_invalid.any()
    assert st.contact_used[:4].all()


def test_nan_imu_is_rejected_and_orientation_held(rm: RobotModel) -> None:
    syn = Synthetic.standing(rm, quat_from_rpy(0.1, 0.0, 0.5))
    est = StateEstimator(rm, RATE_HZ)
    feet = list(rm.foot_contact_frame_ids)
    for k in range(50):
        st = est.update(*syn.tick(k * DT), feet, k * DT)
    js, imu = syn.tick(50 * DT)
    imu.accel_m_s2[1] = np.nan
    st = est.update(js, imu, feet, 50 * DT)
    assert st.imu_invalid and not st.ok
    assert np.isfinite(st.q).all() and np.isfinite(st.v).all()
    assert rot_angle_deg(st.q[3:7], syn.q[3:7]) < 1e-6
    js, imu = syn.tick(51 * DT)
    imu.quat_xyzw[:] = [0.0, 0.0, 0.0, 3.0]     # not a unit quaternion
    st = est.update(js, imu, feet, 51 * DT)
    assert st.imu_invalid
    assert rot_angle_deg(st.q[3:7], syn.q[3:7]) < 1e-6
    st = est.update(*syn.tick(52 * DT), feet, 52 * DT)
    assert st.ok and not st.imu_invalid


def test_stale_joint_predicted_forward_then_flagged(rm: RobotModel) -> None:
    syn = Synthetic.standing(rm)
    est = StateEstimator(rm, RATE_HZ)
    feet = list(rm.foot_contact_frame_ids)
    j = rm.joint_names.index("LH_HFE")
    for k in range(20):
        st = est.update(*syn.tick(k * DT), feet, k * DT)
    # the joint reports a velocity, then its frames stop (stamp frozen, age growing)
    js, imu = syn.tick(20 * DT)
    js.dq[j] = 0.4
    est.update(js, imu, feet, 20 * DT)
    q0 = js.q[j]
    stale_at = []
    for k in range(21, 30):
        js, imu = syn.tick(k * DT)
        js.stamp_s[j] = 20 * DT
        js.age_s[j] = (k - 20) * DT
        js.q[j] = 99.0          # an old value the driver still holds must not be taken
        st = est.update(js, imu, feet, k * DT)
        assert st.q[7 + j] == pytest.approx(q0 + 0.4 * (k - 20) * DT)
        stale_at.append(bool(st.joint_stale[j]))
    # flagged once older than 2 periods; the LH leg then leaves the measurements
    assert stale_at == [False, False] + [True] * 7
    assert not st.contact_used[est.contact_names.index("LH_FOOT")]
    assert st.contact_used[est.contact_names.index("RH_FOOT")]
    assert st.joint_stale.sum() == 1 and not st.all_joints_stale and st.ok


def test_all_joints_or_imu_stale_are_flagged(rm: RobotModel) -> None:
    syn = Synthetic.standing(rm)
    est = StateEstimator(rm, RATE_HZ)
    feet = list(rm.foot_contact_frame_ids)
    for k in range(20):
        st = est.update(*syn.tick(k * DT), feet, k * DT)
    js, imu = syn.tick(19 * DT)            # nothing new from now on
    js, imu = js.copy(), imu.copy()
    flags = []
    for k in range(20, 26):
        js.age_s[:] = (k - 19) * DT
        st = est.update(js, imu, feet, k * DT)
        flags.append((st.all_joints_stale, st.imu_stale))
    assert flags[0] == (False, False)
    assert flags[-1] == (True, True)
    assert not st.ok and not st.contact_used.any()
    assert np.isfinite(st.q).all()


def test_prongs_measure_without_joints(rm: RobotModel) -> None:
    syn = Synthetic.standing(rm)
    syn.q = rm.q_on_prongs()
    est = StateEstimator(rm, RATE_HZ)
    contacts = list(rm.contact_names)
    for k in range(50):
        st = est.update(*syn.tick(k * DT), contacts, k * DT)
    assert st.contact_used.all()
    assert abs(st.q[2] - syn.q[2]) < 1e-6
    js = st  # keep the last estimate
    del js
    # every joint stale: the prongs alone still measure
    js2, imu2 = syn.tick(50 * DT)
    js2.stamp_s[:] = 49 * DT
    js2.age_s[:] = 1.0
    st = est.update(js2, imu2, contacts, 50 * DT)
    assert st.all_joints_stale
    assert st.contact_used.tolist() == [False] * 4 + [True, True]


def test_bad_arguments_name_the_field(rm: RobotModel) -> None:
    est = StateEstimator(rm, RATE_HZ)
    syn = Synthetic.standing(rm)
    js, imu = syn.tick(0.0)
    with pytest.raises(ValueError, match="contacts: unknown contact 'XX_FOOT'"):
        est.update(js, imu, ["XX_FOOT"], 0.0)
    with pytest.raises(ValueError, match="t_s"):
        est.update(js, imu, [], math.nan)
    est.update(js, imu, [], 1.0)
    with pytest.raises(ValueError, match="t_s: went backwards"):
        est.update(js, imu, [], 0.5)
    bad = JointState.empty(3)
    with pytest.raises(ValueError, match="joint_state"):
        est.update(bad, imu, [], 2.0)
    with pytest.raises(ValueError, match="rate_hz"):
        StateEstimator(rm, 0.0)
    with pytest.raises(ValueError, match=r"estimator\.kin_position_std_m"):
        EstimatorConfig(kin_position_std_m=-1.0)


def test_update_returns_its_own_state_and_copy_detaches(rm: RobotModel) -> None:
    syn = Synthetic.standing(rm)
    est = StateEstimator(rm, RATE_HZ)
    a = est.update(*syn.tick(0.0), [], 0.0)
    keep = a.copy()
    b = est.update(*syn.tick(DT), [], DT)
    assert a is b is est.state
    assert isinstance(keep, RobotState) and keep.t_s == 0.0 and b.t_s == DT


# ------------------------------------------------------------------------------ closed loop
IMU_NOISE = ImuNoiseConfig(gyro_noise_std_rad_s=np.full(3, 0.002),
                           accel_noise_std_m_s2=np.full(3, 0.05),
                           orientation_noise_std_rad=np.full(3, 0.001))


@dataclass
class Trace:
    t: np.ndarray
    orient_err_deg: np.ndarray
    pos_err: np.ndarray          # estimate − truth, world [m]
    vel_err: np.ndarray          # estimate − truth, base frame [m/s]
    pos_true: np.ndarray
    joint_stale: np.ndarray      # (ticks, joints)
    used: np.ndarray             # (ticks, contacts)
    us: np.ndarray               # update time [µs]


def run_closed_loop(desc: RobotDescription, seconds: float, *, q_ref: np.ndarray | None = None,
                    contacts: list[str] | None = None, receive_timeout_s: float = 1.0,
                    **bank: Any) -> Trace:
    rm = build_model(desc)
    if q_ref is None:
        q_ref = rm.stand_at_height(rm.standing_height_m())
    contacts = contacts or list(rm.foot_contact_frame_ids)
    ctrl = JointPdStand(rm, q_ref, contacts)
    cfg = BankConfig(mode="lockstep", control_rate_hz=RATE_HZ,
                     initial_base_height_m=float(q_ref[2]) + 0.002,
                     initial_q_joints_rad=tuple(q_ref[7:]), imu_noise=IMU_NOISE, **bank)
    est = StateEstimator(rm, RATE_HZ)
    n = int(seconds * RATE_HZ)
    rows = np.zeros((n, 1 + 1 + 3 + 3 + 3))
    stale = np.zeros((n, rm.n_joints), dtype=bool)
    used = np.zeros((n, len(rm.contact_names)), dtype=bool)
    us = np.zeros(n)
    with sim_bank_thread(desc, cfg) as sim:
        drv = ActuatorDriver(desc, sim.driver_buses, silence_timeout_s=0.05)
        drv.receive(timeout_s=1.0)
        drv.send(JointCommand.damping(desc.n_joints))
        drv.enable(timeout_s=2.0)
        for k in range(n):
            state, imu = drv.receive(timeout_s=receive_timeout_s)
            t = sim.bank.t_s                      # the bank waits for our commands: stable
            q_true, v_true = sim.bank.q_pin(), sim.bank.v_pin()
            t0 = time.perf_counter()
            st = est.update(state, imu, contacts, t)
            us[k] = 1e6 * (time.perf_counter() - t0)
            drv.send(ctrl.command(state))
            rows[k, 0] = t
            rows[k, 1] = rot_angle_deg(st.q[3:7], q_true[3:7])
            rows[k, 2:5] = st.q[:3] - q_true[:3]
            rows[k, 5:8] = st.v[:3] - v_true[:3]
            rows[k, 8:11] = q_true[:3]
            stale[k] = st.joint_stale
            used[k] = st.contact_used
        drv.send_stop()
    return Trace(rows[:, 0], rows[:, 1], rows[:, 2:5], rows[:, 5:8], rows[:, 8:11], stale, used,
                 us)


def report(name: str, tr: Trace, since_s: float = 0.5) -> dict[str, float]:
    s = tr.t >= since_s
    out = {
        "orient_err_max_deg": float(tr.orient_err_deg[s].max()),
        "height_err_max_mm": 1e3 * float(np.abs(tr.pos_err[s, 2]).max()),
        "pos_err_max_mm": 1e3 * float(np.linalg.norm(tr.pos_err[s], axis=1).max()),
        "vel_err_rms_m_s": float(np.sqrt((tr.vel_err[s] ** 2).sum(axis=1).mean())),
        "update_us_median": float(np.median(tr.us[20:])),
        "update_us_p99": float(np.percentile(tr.us[20:], 99)),
    }
    print(f"\n{name}: " + ", ".join(f"{k}={v:.4g}" for k, v in out.items()))
    return out


@pytest.mark.slow
def test_standing_estimate_matches_ground_truth(anymal: RobotDescription) -> None:
    tr = run_closed_loop(anymal, 3.0)
    r = report("stand", tr)
    assert r["orient_err_max_deg"] < 0.5
    assert r["height_err_max_mm"] < 5.0
    assert r["vel_err_rms_m_s"] < 0.05
    assert tr.used[tr.t >= 0.5, :4].all() and not tr.joint_stale.any()


@pytest.mark.slow
def test_push_moves_the_base_and_the_estimate_follows(anymal: RobotDescription) -> None:
    push = PushProfile(force_N=(30.0, 0.0, 0.0), start_s=1.0, ramp_s=0.5, hold_s=1.0)
    tr = run_closed_loop(anymal, 3.2, push=push)
    r = report("push", tr)
    moved = float(np.ptp(tr.pos_true[:, 0]))
    print(f"push: base x moved {1e3 * moved:.1f} mm")
    assert moved > 0.005                                  # the push really moves the base
    assert r["pos_err_max_mm"] < 10.0
    assert r["orient_err_max_deg"] < 0.5
    assert r["vel_err_rms_m_s"] < 0.05


@pytest.mark.slow
def test_one_leg_stale_on_bus_off_stays_bounded(anymal: RobotDescription) -> None:
    """can2 (the LH leg) is off for 0.3 s: its joints go stale, its foot leaves the
    measurements, the leg sags in the actuators' watchdog damping; the estimate stays bounded."""
    faults = FaultConfig.from_mapping({"bus_off": {"bus": "can2", "t0_s": 1.0, "t1_s": 1.3}},
                                      joint_names=anymal.joint_names,
                                      bus_names=[b.name for b in anymal.can.buses])
    tr = run_closed_loop(anymal, 2.5, faults=faults, lockstep_timeout_s=0.005,
                         receive_timeout_s=0.01)
    r = report("bus-off can2", tr)
    lh = [anymal.joint_index(j) for j in ("LH_HAA", "LH_HFE", "LH_KFE")]
    out = (tr.t > 1.02) & (tr.t < 1.28)
    assert tr.joint_stale[out][:, lh].all(axis=1).mean() > 0.9
    assert not tr.used[out, 1].any()                     # LH_FOOT excluded while stale
    assert r["height_err_max_mm"] < 10.0
    assert r["pos_err_max_mm"] < 30.0                    # the feet slip; x, y drift a little
    after = tr.t > 1.6
    assert tr.used[after, 1].mean() > 0.9                # the leg is back


@pytest.mark.slow
def test_on_prongs_all_six_contacts_measured(anymal: RobotDescription) -> None:
    """Resting on both prongs and the four feet (joint PD at the on-prongs pose), pushed."""
    rm = build_model(anymal)
    push = PushProfile(force_N=(30.0, 0.0, 0.0), start_s=0.8, ramp_s=0.3, hold_s=0.6)
    tr = run_closed_loop(anymal, 2.2, q_ref=rm.q_on_prongs(), contacts=list(rm.contact_names),
                         push=push)
    r = report("on prongs", tr)
    assert tr.used[tr.t >= 0.5].all()
    assert r["orient_err_max_deg"] < 0.5
    assert r["height_err_max_mm"] < 5.0
    assert r["pos_err_max_mm"] < 10.0
    assert r["vel_err_rms_m_s"] < 0.05
