"""State estimator: base pose and twist from the IMU, leg and prong kinematics, and a Kalman filter.

Design (in the style of Bloesch et al. 2013, "State estimation for legged robots: consistent
fusion of leg kinematics and IMU", simplified as stated here):

* **Orientation and angular velocity: straight from the IMU.** The IMU frame is fixed on the base
  (``imu_link``; ANYmal's is rotated by π about the base's y axis, z down). With the constant
  base→IMU rotation ``R_BI`` and offset ``p_BI`` read from the pinocchio model (placement of
  :attr:`RobotModel.imu_frame_id` relative to the base frame), the base orientation is
  ``R_WB = R_WI · R_BIᵀ`` and the base angular velocity in the base frame is ``ω_B = R_BI ω_I``.
  The orientation is *not* a filter state (unlike Bloesch's EKF): the IMU node already fuses its
  gyro and accelerometer into an orientation, and with ``R_WB`` known every remaining model is
  linear, so the filter is an exact linear Kalman filter instead of an EKF linearised on an
  uncertain rotation. Biases are not estimated (the IMU node's job, as for the orientation).
* **Position and linear velocity: a linear Kalman filter whose state keeps the stance points**,
  ``x = [p_WB (3), v_WB (3), c_1 … c_N (3 each)]`` in world [m], [m/s], with ``c_i`` the world
  position of contact ``i``'s sphere centre (feet and prongs, :attr:`RobotModel.contact_names`).
  Keeping the stance points in the state (Bloesch's choice, rather than latching them at
  touchdown) makes the filter consistent: a latched point carries the base position error of the
  moment it was latched, which a separate "anchor" measurement would count as independent
  information and so shrink the covariance below the truth; in the state, the point and the base
  stay correlated and the reported covariance is honest (absolute x, y and yaw-free position then
  drift like a random walk, which they do physically).

  - *Process model*: the IMU specific force, rotated to world, plus gravity drives the base:
    ``a_W = R_WB (R_BI f_I − ω_B × (ω_B × p_BI)) + g`` (the centripetal term moves the IMU's
    reading to the base origin; the ``ω̇ × p_BI`` term is neglected), ``p += v dt + ½ a dt²``,
    ``v += a dt``, white-acceleration process noise. A stance point rolls with its sphere:
    ``c_i += dt · ω_Wi × ρ_i e_z`` (``ω_Wi`` the foot's angular velocity in world from the
    encoders and the gyro, ``ρ_i`` the sphere radius), plus a slip random walk. A contact that is
    not in stance has no meaning; it is re-initialised at touchdown from the current estimate,
    ``c_i = p + R_WB r_i`` with the covariance that implies (correlated with ``p``).
  - *Measurements*, per stance contact ``i`` (not excluded this tick), from the encoders through
    forward kinematics of the legs (pinocchio, base at the origin): ``r_i`` the contact centre in
    the base frame, ``u_i = J_i q̇`` its velocity relative to the base and ``ψ_i`` the foot's
    angular velocity relative to the base:

      position  ``R_WB r_i = c_i − p``                                 (Bloesch's measurement)
      velocity  ``v = R_WB(ω_B + ψ_i) × ρ_i e_z − R_WB(ω_B × r_i + u_i)``   (leg odometry)

    The velocity row is the time derivative of the position row with the rolling contact; it
    uses the encoders' velocity channel (a separate signal) and makes the velocity estimate
    follow within a tick instead of through the position loop. The legs' velocity rows share
    one ``H``, so they enter as their average with covariance ``σ_v² / k`` (the same
    information as ``k`` separate rows, a smaller system to solve). Optional *flat ground*
    (default on, all of the paper's trials are on a flat floor): ``c_i,z = ground + ρ_i`` for
    stance points, which keeps the height absolute instead of drifting.
  - *Slip rejection*: with three or more usable stance contacts, a contact whose kinematic
    velocity measurement is further than ``slip_gate_m_s`` from the per-axis median of all of
    them is excluded that tick (a slipping or falsely reported contact disagrees with the rest)
    and its stance point re-initialised when it agrees again.
* **Joint positions and velocities: the encoders.**

Faults (never raise on sensor data; the supervisor reads the flags and decides):

* *stale joint*: a joint whose frame was not refreshed since the previous update is predicted
  forward, ``q += q̇ dt`` with its last velocity (for at most ``max_joint_predict_s``, then it
  holds still); it is flagged stale once the frame's age
  (:attr:`JointState.age_s`) exceeds ``stale_periods`` control periods, and any contact whose
  leg holds a stale joint is excluded from the measurements (its stance point is
  re-initialised when the leg is fresh again: the foot may have moved meanwhile). All joints
  stale: :attr:`RobotState.all_joints_stale`, no leg kinematics (the IMU predicts; prongs in
  stance, rigid on the base, still measure).
* *stale IMU*: no new sample (stamp and counter unchanged) for longer than ``stale_periods``
  periods. Orientation is then integrated from the last angular velocity and the filter predicts
  at constant velocity (inflated process noise) with the kinematic updates only;
  :attr:`RobotState.imu_stale` is set.
* *non-finite inputs*: a NaN / inf joint value is rejected (as if stale for that tick, flagged
  in :attr:`RobotState.joint_invalid`); a non-finite or non-unit IMU sample is rejected
  (:attr:`RobotState.imu_invalid`). Nothing non-finite enters the filter; if the filter itself
  ever became non-finite it is re-initialised (counted in :attr:`StateEstimator.resets`).

Cost: buffers are preallocated; the measurement layout (rows of ``H``, ``R``) is cached and
reused while the stance set and joint health do not change; ``S = H P Hᵀ + R`` is solved by
LAPACK ``dposv`` (Cholesky), whose failure (``S`` not positive definite) re-initialises the
filter like a non-finite state would. :meth:`StateEstimator.update` returns the estimator's own
:class:`RobotState`, overwritten by the next update (``.copy()`` it to keep it).

Conventions: ``q = [p_WB [m], quat_WB (x, y, z, w), joints [rad]]``, ``v = [v_B [m/s], ω_B
[rad/s], q̇ [rad/s]]`` with the base twist in the *base* frame (pinocchio's free-flyer); world
z up, gravity ``(0, 0, −g)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.linalg.lapack import dposv as _dposv

from hal.types import ImuSample, JointState
from wbc.model import RobotModel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

GRAVITY_M_S2 = 9.81
"""Gravity magnitude used by the process model [m/s²] (MuJoCo's default)."""

__all__ = ["EstimatorConfig", "RobotState", "StateEstimator", "base_from_imu"]


@dataclass(frozen=True)
class EstimatorConfig:
    """Tuning of :class:`StateEstimator` (standard deviations, thresholds).

    Attributes:
        stale_periods: A joint or the IMU is stale when its last frame is older than this many
            control periods.
        accel_noise_std_m_s2: White-acceleration process noise of the base [m/s²] (IMU noise
            plus unmodelled vibration).
        accel_noise_no_imu_std_m_s2: The same while the IMU is stale or invalid (the filter then
            predicts at constant velocity) [m/s²].
        contact_walk_std_m_sqrt_s: Random walk of a stance point (slip allowance) [m/√s].
        kin_position_std_m: Noise of a contact position from forward kinematics [m].
        kin_velocity_std_m_s: Noise of the base velocity from one leg's odometry [m/s].
        ground_std_m: Noise of the flat-ground height measurement of a stance point [m].
        flat_ground: Use the flat-ground measurement (stance points at ``ground_height_m`` +
            their radius).
        ground_height_m: Height of the flat ground in world [m].
        slip_gate_m_s: Slip rejection threshold on a leg's velocity measurement [m/s].
        initial_base_xy_m: Base (x, y) at initialisation, world [m] (a convention: unobservable).
        initial_position_std_m: Initial standard deviation of the base position [m].
        initial_velocity_std_m_s: Initial standard deviation of the base velocity [m/s].
        initial_base_height_m: Base height at initialisation when no contact is in stance [m];
            ``None`` uses :meth:`RobotModel.standing_height_m`.
        max_dt_s: Larger time steps are clamped to this (a gap in the loop) [s].
        max_joint_predict_s: A stale joint is predicted forward (``q += q̇ dt``) while its frame
            is younger than this; beyond, it holds its position and its velocity is taken as 0
            [s].
    """

    stale_periods: float = 2.0
    accel_noise_std_m_s2: float = 0.5
    accel_noise_no_imu_std_m_s2: float = 3.0
    contact_walk_std_m_sqrt_s: float = 0.002
    kin_position_std_m: float = 0.002
    kin_velocity_std_m_s: float = 0.02
    ground_std_m: float = 0.005
    flat_ground: bool = True
    ground_height_m: float = 0.0
    slip_gate_m_s: float = 0.3
    initial_base_xy_m: tuple[float, float] = (0.0, 0.0)
    initial_position_std_m: float = 0.005
    initial_velocity_std_m_s: float = 0.05
    initial_base_height_m: float | None = None
    max_dt_s: float = 0.05
    max_joint_predict_s: float = 0.05

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("flat_ground",):
                continue
            if f.name == "initial_base_xy_m":
                if len(v) != 2 or not all(math.isfinite(float(a)) for a in v):
                    raise ValueError(f"estimator.{f.name}: expected 2 finite values [m], got {v!r}")
                continue
            if v is None and f.name == "initial_base_height_m":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"estimator.{f.name}: expected a finite number, got {v!r}")
            if f.name != "ground_height_m" and not v > 0.0:
                raise ValueError(f"estimator.{f.name}: must be > 0, got {v!r}")


@dataclass
class RobotState:
    """The estimator's output: the robot's configuration and velocity, with health flags.

    Attributes:
        t_s: Time of the estimate [s] (the ``t_s`` given to :meth:`StateEstimator.update`).
        q: Configuration, pinocchio free-flyer: base position in world [m], base orientation
            quaternion base→world (x, y, z, w), joint positions [rad] (``nq``).
        v: Velocity, pinocchio free-flyer: base linear velocity [m/s] and angular velocity
            [rad/s] in the *base* frame, joint velocities [rad/s] (``nv``).
        contact_names: Names of the contacts, feet then prongs (:attr:`RobotModel.contact_names`).
        contact: Contacts reported in stance this tick (by the caller), per name.
        contact_used: Stance contacts whose kinematics entered the filter this tick.
        base_position_var_m2: Covariance diagonal of the base position, world [m²].
        base_velocity_var_m2_s2: Covariance diagonal of the base linear velocity, world [m²/s²].
        joint_stale: Joints whose last frame is older than the threshold (predicted forward).
        joint_invalid: Joints whose value this tick was non-finite (rejected, predicted).
        all_joints_stale: Every joint is stale or invalid: no kinematics this tick.
        imu_stale: No new IMU sample for longer than the threshold.
        imu_invalid: This tick's IMU sample was rejected (non-finite or not a unit quaternion).
        initialized: The filter has been initialised (needs one valid IMU sample).
        slip_rejected: Stance contacts excluded this tick by the slip gate.
    """

    t_s: float
    q: FloatArray
    v: FloatArray
    contact_names: tuple[str, ...]
    contact: BoolArray
    contact_used: BoolArray
    base_position_var_m2: FloatArray = field(default_factory=lambda: np.zeros(3))
    base_velocity_var_m2_s2: FloatArray = field(default_factory=lambda: np.zeros(3))
    joint_stale: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    joint_invalid: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    all_joints_stale: bool = False
    imu_stale: bool = False
    imu_invalid: bool = False
    initialized: bool = False
    slip_rejected: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def ok(self) -> bool:
        """Initialised, with a valid fresh IMU and at least one fresh joint."""
        return self.initialized and not (self.imu_stale or self.imu_invalid
                                         or self.all_joints_stale)

    @property
    def base_position_m(self) -> FloatArray:
        """Base position in world [m] (a view of ``q``)."""
        return self.q[:3]

    @property
    def base_quat_xyzw(self) -> FloatArray:
        """Base orientation quaternion base→world (x, y, z, w) (a view of ``q``)."""
        return self.q[3:7]

    def in_contact(self, name: str) -> bool:
        """Whether contact ``name`` was reported in stance."""
        return bool(self.contact[self.contact_names.index(name)])

    def copy(self) -> RobotState:
        """Deep copy."""
        return RobotState(self.t_s, self.q.copy(), self.v.copy(), self.contact_names,
                          self.contact.copy(), self.contact_used.copy(),
                          self.base_position_var_m2.copy(), self.base_velocity_var_m2_s2.copy(),
                          self.joint_stale.copy(), self.joint_invalid.copy(),
                          self.all_joints_stale, self.imu_stale, self.imu_invalid,
                          self.initialized, self.slip_rejected.copy())


# ---------------------------------------------------------------------------- rotation helpers
def _quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product of two quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _quat_to_matrix(q: Sequence[float], out: FloatArray) -> None:
    """Write the rotation matrix of a unit quaternion (x, y, z, w) into ``out`` (3x3)."""
    x, y, z, w = q
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - z * w)
    out[0, 2] = 2.0 * (x * z + y * w)
    out[1, 0] = 2.0 * (x * y + z * w)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - x * w)
    out[2, 0] = 2.0 * (x * z - y * w)
    out[2, 1] = 2.0 * (y * z + x * w)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


def _imu_mounting(rm: RobotModel) -> tuple[tuple[float, float, float, float], FloatArray,
                                           FloatArray]:
    """Return the IMU frame's placement in the base frame: ``(quat_BI (x,y,z,w), R_BI, p_BI)``."""
    data = rm.new_data()
    q0 = pin.neutral(rm.model)
    pin.framesForwardKinematics(rm.model, data, q0)
    b_m_i = data.oMf[rm.base_frame_id].actInv(data.oMf[rm.imu_frame_id])
    quat = pin.Quaternion(b_m_i.rotation).normalized()
    return ((float(quat.x), float(quat.y), float(quat.z), float(quat.w)),
            b_m_i.rotation.copy(), b_m_i.translation.copy())


def base_from_imu(rm: RobotModel, quat_imu_xyzw: npt.ArrayLike, gyro_imu_rad_s: npt.ArrayLike
                  ) -> tuple[FloatArray, FloatArray]:
    """Map an IMU reading to the base: ``(quat_WB (x, y, z, w), ω_B [rad/s] in the base frame)``.

    ``R_WB = R_WI R_BIᵀ`` and ``ω_B = R_BI ω_I`` with ``R_BI`` the IMU frame's fixed rotation
    relative to the base (pinocchio model). The same mapping :class:`StateEstimator` applies;
    a convenience for tests and tools (not preallocated).
    """
    quat_bi, r_bi, _ = _imu_mounting(rm)
    qi = np.asarray(quat_imu_xyzw, dtype=float)
    qi = qi / np.linalg.norm(qi)
    conj = (-quat_bi[0], -quat_bi[1], -quat_bi[2], quat_bi[3])
    qb = np.array(_quat_mul(tuple(qi), conj))
    return qb / np.linalg.norm(qb), r_bi @ np.asarray(gyro_imu_rad_s, dtype=float)


# ---------------------------------------------------------------------------- the estimator
class StateEstimator:
    """Base pose and twist from IMU + leg/prong kinematics (see the module docstring).

    Args:
        rm: Robot model (its :meth:`RobotModel.new_data` is used; ``rm.data`` is not touched).
        rate_hz: Nominal update rate [Hz]; sets the staleness threshold.
        config: Tuning; defaults if ``None``.

    Attributes:
        state: The :class:`RobotState` every update overwrites and returns.
        resets: Times the filter was re-initialised because it became non-finite or its
            innovation covariance was not positive definite.
        slip_rejections: Contact-ticks excluded by the slip gate (cumulative).
    """

    def __init__(self, rm: RobotModel, rate_hz: float,
                 config: EstimatorConfig | None = None) -> None:
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float) \
                or not math.isfinite(rate_hz) or rate_hz <= 0:
            raise ValueError(f"rate_hz: expected a finite rate > 0 Hz, got {rate_hz!r}")
        self.rm = rm
        self.rate_hz = float(rate_hz)
        self.config = cfg = config or EstimatorConfig()
        self.period_s = 1.0 / self.rate_hz
        self.stale_age_s = cfg.stale_periods * self.period_s
        self._model = rm.model
        self._data = rm.new_data()
        nj = rm.n_joints
        self._nj = nj
        names = rm.contact_names
        self._names = names
        self._name_index = {n: i for i, n in enumerate(names)}
        nc = len(names)
        self._nc = nc
        self._radius = np.array([rm.contact_radius_m(n) for n in names])
        feet = [i for i, n in enumerate(names) if n in rm.foot_contact_frame_ids]
        self._feet = [(i, rm.foot_contact_frame_ids[names[i]]) for i in feet]
        nf = len(feet)
        if feet != list(range(nf)):
            raise ValueError("rm.contact_names: expected the feet first, then the prongs")
        self._prongs = slice(nf, nc)
        self._has_prongs = nc > nf
        # joints of the leg of each contact (prongs: none)
        self._leg = np.zeros((nc, nj), dtype=bool)
        for i in feet:
            self._leg[i, rm.leg_joint_indices(names[i])] = True
        self._quat_bi, self._r_bi, self._p_bi = _imu_mounting(rm)
        self._quat_bi_conj = (-self._quat_bi[0], -self._quat_bi[1], -self._quat_bi[2],
                              self._quat_bi[3])
        # kinematics buffers (base at the origin, identity orientation)
        self._q_fk = pin.neutral(rm.model)
        self._v_fk = np.zeros(rm.nv)
        self._r = np.zeros((nc, 3))            # contact centre r_i, base frame [m]
        self._la = np.zeros((nc, 6))           # [ω_B × r_i + u_i, ω_B + ψ_i], base frame
        self._wla = np.zeros((nc, 6))          # the same in world axes
        self._wr = np.zeros((nc, 3))           # R_WB r_i [m]
        self._vm = np.zeros((nc, 3))           # leg odometry base velocity, world [m/s]
        self._skew = np.zeros((3, 3))
        # (a_x, a_y, a_z) @ _ez = (a_y, −a_x, 0) = a × e_z
        self._ez = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        self._roll_w = np.zeros((nc, 3))       # rolling velocity of each sphere centre, world
        if self._has_prongs:
            data = rm.new_data()
            pin.framesForwardKinematics(rm.model, data, pin.neutral(rm.model))
            for i in range(nf, nc):
                self._r[i] = data.oMf[rm.prong_frame_ids[names[i]]].translation
        self._r_prongs = self._r[self._prongs].copy()
        self._rho_col = self._radius[:, None].copy()
        # joint estimates
        self._qj = np.zeros(nj)
        self._dqj = np.zeros(nj)
        self._last_stamp = np.full(nj, -np.inf)
        self._fresh = np.zeros(nj, dtype=bool)
        self._bad = np.zeros(nj, dtype=bool)
        self._unusable = np.zeros(nj, dtype=bool)
        self._have_joint = np.zeros(nj, dtype=bool)
        # IMU
        self._quat_wb: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
        self._rot = np.eye(3)                  # R_WB
        self._omega = np.zeros(3)              # ω_B [rad/s]
        self._acc_w = np.zeros(3)              # base acceleration, world [m/s²]
        self._f_b = np.zeros(3)
        self._zero3 = np.zeros(3)
        self._imu_key: tuple[float, int] | None = None
        self._imu_last_new_t = -math.inf
        self._have_imu = False
        # filter: x = [p, v, c_1..c_nc]; measurement rows: per contact 3 position + 1 ground,
        # then 3 rows of the legs' averaged velocity
        n = 6 + 3 * nc
        self._n = n
        self._x = np.zeros(n)
        self._xc = self._x[6:].reshape(nc, 3)
        self._P = np.zeros((n, n))
        mrows = 4 * nc + 3
        self._H = np.zeros((mrows, n))
        for i in range(nc):
            ci = 6 + 3 * i
            for k in range(3):
                self._H[4 * i + k, k] = -1.0
                self._H[4 * i + k, ci + k] = 1.0
            self._H[4 * i + 3, ci + 2] = 1.0
        for k in range(3):
            self._H[4 * nc + k, 3 + k] = 1.0
        self._z = np.zeros(mrows)
        self._z4 = self._z[:4 * nc].reshape(nc, 4)
        self._z4[:, 3] = cfg.ground_height_m + self._radius
        self._Rm = np.zeros(mrows)
        r4 = self._Rm[:4 * nc].reshape(nc, 4)
        r4[:, :3] = cfg.kin_position_std_m ** 2
        r4[:, 3] = cfg.ground_std_m ** 2
        self._rowmask = np.zeros(mrows, dtype=bool)
        self._mask4 = self._rowmask[:4 * nc].reshape(nc, 4)
        # process noise: P.flat[q_idx] += q_val (cached for the last dt)
        idx = []
        for k in range(3):
            idx += [k * n + k, k * n + 3 + k, (3 + k) * n + k, (3 + k) * n + 3 + k]
        idx += [j * n + j for j in range(6, n)]
        self._q_idx = np.array(idx, dtype=np.int64)
        self._q_val = np.zeros(len(idx))
        self._q_dense = np.zeros((n, n))
        self._n_updates = 0
        self._q_key = (math.nan, False)
        self._c_valid = np.zeros(nc, dtype=bool)
        self._stance = np.zeros(nc, dtype=bool)
        self._usable = np.zeros(nc, dtype=bool)
        self._measured = np.zeros(nc, dtype=bool)
        self._rows_key = b""
        self._contact_key = b""
        self._steady = False
        self._all_fresh = False
        self._n_use = 0
        self._rows = np.zeros(0, dtype=np.int64)
        self._h = np.zeros((0, n))
        self._rm_mat = np.zeros((0, 0))
        self._use_w = np.zeros(nc)
        self._initialized = False
        self._t_prev = math.nan
        self.resets = 0
        self.slip_rejections = 0
        self.state = RobotState(
            t_s=math.nan, q=pin.neutral(rm.model), v=np.zeros(rm.nv), contact_names=names,
            contact=np.zeros(nc, dtype=bool), contact_used=np.zeros(nc, dtype=bool),
            joint_stale=np.zeros(nj, dtype=bool), joint_invalid=np.zeros(nj, dtype=bool),
            slip_rejected=np.zeros(nc, dtype=bool))

    # ------------------------------------------------------------------ public
    @property
    def contact_names(self) -> tuple[str, ...]:
        """Contacts the estimator knows, feet then prongs."""
        return self._names

    @property
    def imu_mounting(self) -> tuple[FloatArray, FloatArray]:
        """The IMU frame in the base frame: ``(R_BI, p_BI [m])`` (copies)."""
        return self._r_bi.copy(), self._p_bi.copy()

    @property
    def initialized(self) -> bool:
        """Whether the filter has been initialised."""
        return self._initialized

    def reset(self) -> None:
        """Forget everything; the next update with valid inputs re-initialises."""
        self._initialized = False
        self._t_prev = math.nan
        self._have_joint[:] = False
        self._have_imu = False
        self._imu_key = None
        self._imu_last_new_t = -math.inf
        self._last_stamp[:] = -np.inf
        self._c_valid[:] = False
        self._steady = False

    def update(self, joint_state: JointState, imu: ImuSample,
               contacts: Mapping[str, bool] | Sequence[str], t_s: float) -> RobotState:
        """Fuse one tick of measurements; return the estimate (owned by the estimator).

        Args:
            joint_state: Latest joint state from the driver (pinocchio joint order).
            imu: Latest IMU sample (IMU frame).
            contacts: Contacts in stance: ``{name: bool}`` or a sequence of names (feet
                ``LF_FOOT``…, prongs ``FRONT_PRONG``…).
            t_s: Time of this tick [s], monotonic (the controller's clock).

        Raises:
            ValueError: ``t_s`` not finite or going backwards, a contact name unknown, or an
                input array of the wrong shape (these are caller bugs, not sensor faults).
        """
        st = self.state
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s: must be finite, got {t_s!r}")
        if math.isnan(self._t_prev):
            dt = 0.0
        else:
            dt = t - self._t_prev
            if dt < -1e-9:
                raise ValueError(f"t_s: went backwards ({self._t_prev} s -> {t} s)")
            dt = min(max(dt, 0.0), self.config.max_dt_s)
        self._t_prev = t
        self._parse_contacts(contacts, st.contact)
        self._read_joints(joint_state, dt, st)
        imu_ok = self._read_imu(imu, dt, t, st)
        self._kinematics()
        if not self._initialized:
            if imu_ok and not st.all_joints_stale:
                self._initialize(st)
            else:
                st.contact_used[:] = False
                st.slip_rejected[:] = False
        else:
            self._predict(dt, imu_ok)
            ok = self._correct(st)
            if not ok or not math.isfinite(float(self._x.sum()) + float(self._P.sum())):
                self.resets += 1
                self._initialize(st)
        self._write_state(st, t)
        return st

    # ------------------------------------------------------------------ inputs
    def _parse_contacts(self, contacts: Mapping[str, bool] | Sequence[str],
                        out: BoolArray) -> None:
        out[:] = False
        idx = self._name_index
        if isinstance(contacts, Mapping):
            for name, on in contacts.items():
                i = idx.get(name)
                if i is None:
                    raise ValueError(f"contacts: unknown contact {name!r} "
                                     f"(known: {', '.join(self._names)})")
                out[i] = bool(on)
        else:
            if isinstance(contacts, str):
                raise ValueError("contacts: expected a sequence of names or a mapping, got a str")
            for name in contacts:
                i = idx.get(name)
                if i is None:
                    raise ValueError(f"contacts: unknown contact {name!r} "
                                     f"(known: {', '.join(self._names)})")
                out[i] = True

    def _read_joints(self, js: JointState, dt: float, st: RobotState) -> None:
        nj = self._nj
        q, dq, age, stamp = js.q, js.dq, js.age_s, js.stamp_s
        if q.shape != (nj,) or dq.shape != (nj,) or age.shape != (nj,) or stamp.shape != (nj,):
            raise ValueError(f"joint_state: q, dq, age_s, stamp_s must have shape ({nj},), got "
                             f"{q.shape}, {dq.shape}, {age.shape}, {stamp.shape}")
        fresh, bad = self._fresh, self._bad
        # a frame is new if its receive stamp changed since the last update
        np.not_equal(stamp, self._last_stamp, out=fresh)
        self._last_stamp[:] = stamp
        np.isfinite(q + dq, out=bad)
        self._all_fresh = bool(fresh.all() and bad.all())
        if self._all_fresh:                       # every joint fresh and finite (fast path)
            self._qj[:] = q
            self._dqj[:] = dq
            self._have_joint[:] = True
            st.joint_stale[:] = False
            st.joint_invalid[:] = False
            st.all_joints_stale = False
            return
        np.logical_not(bad, out=bad)              # bad = non-finite value this tick
        fresh &= np.isfinite(stamp)
        fresh &= ~bad
        # the others are predicted forward, q += q̇ dt (held still beyond the horizon)
        self._qj += self._dqj * dt
        self._qj[fresh] = q[fresh]
        self._dqj[fresh] = dq[fresh]
        self._have_joint |= fresh
        self._dqj[~fresh & ~(age <= self.config.max_joint_predict_s)] = 0.0
        stale = st.joint_stale
        np.greater(age, self.stale_age_s, out=stale)
        stale |= ~np.isfinite(age)
        stale &= ~fresh
        stale |= ~self._have_joint
        st.joint_invalid[:] = bad
        st.all_joints_stale = bool(np.all(stale | bad))

    def _read_imu(self, imu: ImuSample, dt: float, t: float, st: RobotState) -> bool:
        """Take the IMU sample if new and valid; return whether a valid fresh sample is in."""
        key = (float(imu.stamp_s), int(imu.counter))
        is_new = key != self._imu_key and math.isfinite(key[0])
        self._imu_key = key
        invalid = False
        if is_new:
            qi, gyro, acc = imu.quat_xyzw, imu.gyro_rad_s, imu.accel_m_s2
            if qi.shape != (4,) or gyro.shape != (3,) or acc.shape != (3,):
                raise ValueError(f"imu: expected quat_xyzw (4,), gyro_rad_s (3,), accel_m_s2 "
                                 f"(3,), got {qi.shape}, {gyro.shape}, {acc.shape}")
            x, y, z, w = qi.tolist()
            g0, g1, g2 = gyro.tolist()
            a0, a1, a2 = acc.tolist()
            nrm = math.sqrt(x * x + y * y + z * z + w * w)
            if not math.isfinite(nrm + g0 + g1 + g2 + a0 + a1 + a2) or abs(nrm - 1.0) > 0.05:
                invalid = True
            else:
                qb = _quat_mul((x / nrm, y / nrm, z / nrm, w / nrm), self._quat_bi_conj)
                n2 = math.sqrt(qb[0] * qb[0] + qb[1] * qb[1] + qb[2] * qb[2] + qb[3] * qb[3])
                self._quat_wb = (qb[0] / n2, qb[1] / n2, qb[2] / n2, qb[3] / n2)
                _quat_to_matrix(self._quat_wb, self._rot)
                r = self._r_bi
                om, fb = self._omega, self._f_b
                om[0], om[1], om[2] = g0, g1, g2
                fb[0], fb[1], fb[2] = a0, a1, a2
                om[:] = r @ om
                fb[:] = r @ fb
                # move the specific force from the IMU point to the base origin (centripetal)
                w0, w1, w2 = om.tolist()
                p0, p1, p2 = self._p_bi.tolist()
                c0, c1, c2 = w1 * p2 - w2 * p1, w2 * p0 - w0 * p2, w0 * p1 - w1 * p0
                fb[0] -= w1 * c2 - w2 * c1
                fb[1] -= w2 * c0 - w0 * c2
                fb[2] -= w0 * c1 - w1 * c0
                np.dot(self._rot, fb, out=self._acc_w)
                self._acc_w[2] -= GRAVITY_M_S2
                self._imu_last_new_t = t
                self._have_imu = True
        ok = is_new and not invalid
        if not ok and self._initialized and dt > 0.0:
            # hold the angular velocity and integrate the orientation (body-frame increment)
            w0, w1, w2 = self._omega.tolist()
            wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            if wn * dt > 1e-12:
                s = math.sin(0.5 * wn * dt) / wn
                qn = _quat_mul(self._quat_wb, (w0 * s, w1 * s, w2 * s, math.cos(0.5 * wn * dt)))
                n2 = math.sqrt(qn[0] * qn[0] + qn[1] * qn[1] + qn[2] * qn[2] + qn[3] * qn[3])
                self._quat_wb = (qn[0] / n2, qn[1] / n2, qn[2] / n2, qn[3] / n2)
                _quat_to_matrix(self._quat_wb, self._rot)
        st.imu_invalid = invalid
        st.imu_stale = (not self._have_imu) or (t - self._imu_last_new_t > self.stale_age_s)
        return ok

    # ------------------------------------------------------------------ kinematics
    def _kinematics(self) -> None:
        """Contact centres and velocities (base frame, then world axes) and leg odometry."""
        model, data = self._model, self._data
        qf, vf = self._q_fk, self._v_fk
        qf[7:] = self._qj
        vf[3:6] = self._omega
        vf[6:] = self._dqj
        pin.forwardKinematics(model, data, qf, vf)
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        r, la = self._r, self._la
        for i, fid in self._feet:
            r[i] = pin.updateFramePlacement(model, data, fid).translation
            la[i] = pin.getFrameVelocity(model, data, fid, lwa).vector
        if self._has_prongs:                      # rigid on the base: ω × r, ω
            w0, w1, w2 = self._omega.tolist()
            sk = self._skew
            sk[0, 1], sk[0, 2], sk[1, 0] = -w2, w1, w2
            sk[1, 2], sk[2, 0], sk[2, 1] = -w0, -w1, w0
            la[self._prongs, :3] = self._r_prongs @ sk.T
            la[self._prongs, 3:] = self._omega
        rot_t = self._rot.T
        np.matmul(r, rot_t, out=self._wr)
        np.matmul(la.reshape(-1, 3), rot_t, out=self._wla.reshape(-1, 3))
        # leg odometry: v = R(ω_B + ψ_i) × ρ e_z − R(ω_B × r_i + u_i), world [m/s]; the first
        # term is the rolling velocity of the sphere centre
        wla, vm, roll = self._wla, self._vm, self._roll_w
        np.matmul(wla[:, 3:], self._ez, out=roll)
        roll *= self._rho_col
        np.subtract(roll, wla[:, :3], out=vm)

    # ------------------------------------------------------------------ filter
    def _initialize(self, st: RobotState) -> None:
        cfg = self.config
        x, P = self._x, self._P
        x[:] = 0.0
        P[:] = 0.0
        self._stance[:] = st.contact
        self._usable_mask(st)
        use = self._usable
        wr = self._wr
        if use.any():
            h = float(np.mean(cfg.ground_height_m + self._radius[use] - wr[use, 2]))
        elif cfg.initial_base_height_m is not None:
            h = cfg.initial_base_height_m
        else:
            h = self.rm.standing_height_m()
        x[0], x[1], x[2] = cfg.initial_base_xy_m[0], cfg.initial_base_xy_m[1], h
        if use.any():  # level the initial velocity with the legs' odometry
            x[3:6] = self._vm[use].mean(axis=0)
        sp2 = cfg.initial_position_std_m ** 2
        sv2 = cfg.initial_velocity_std_m_s ** 2
        for k in range(3):
            P[k, k] = sp2
            P[3 + k, 3 + k] = sv2
        self._c_valid[:] = False
        for i in range(self._nc):
            if use[i]:
                self._touchdown(i)
            else:
                self._xc[i] = x[:3] + wr[i]
                ci = 6 + 3 * i
                for k in range(3):
                    P[ci + k, ci + k] = 1.0
        st.contact_used[:] = use
        st.slip_rejected[:] = False
        self._steady = False
        self._rows_key = b""
        self._initialized = True

    def _usable_mask(self, st: RobotState) -> None:
        """Stance contacts whose leg has no stale or invalid joint (prongs: always)."""
        use = self._usable
        bad = self._unusable
        np.logical_or(st.joint_stale, st.joint_invalid, out=bad)
        if bad.any():
            np.logical_not(self._leg[:, bad].any(axis=1), out=use)
            use &= self._stance
        else:
            use[:] = self._stance

    def _touchdown(self, i: int) -> None:
        """(Re)initialise stance point ``i`` at ``p + R r_i``, correlated with ``p``."""
        x, P = self._x, self._P
        ci = 6 + 3 * i
        x[ci:ci + 3] = x[:3] + self._wr[i]
        P[ci:ci + 3, :] = P[0:3, :]
        P[:, ci:ci + 3] = P[:, 0:3]
        P[ci:ci + 3, ci:ci + 3] = P[0:3, 0:3]
        s2 = self.config.kin_position_std_m ** 2
        for k in range(3):
            P[ci + k, ci + k] += s2
        self._c_valid[i] = True

    def _predict(self, dt: float, imu_ok: bool) -> None:
        if dt <= 0.0:
            return
        cfg = self.config
        x, P = self._x, self._P
        # base: constant acceleration input (scalar arithmetic: cheaper than 6-vector numpy)
        a0, a1, a2 = self._acc_w.tolist() if imu_ok else (0.0, 0.0, 0.0)
        p0, p1, p2, v0, v1, v2 = x[:6].tolist()
        h = 0.5 * dt * dt
        x[:6] = (p0 + dt * v0 + h * a0, p1 + dt * v1 + h * a1, p2 + dt * v2 + h * a2,
                 v0 + dt * a0, v1 + dt * a1, v2 + dt * a2)
        # stance points roll with their spheres: c += dt ω_W × ρ e_z (only valid stance points
        # matter; the others are re-initialised before use)
        xc, roll = self._xc, self._roll_w
        roll *= dt
        xc += roll
        # P = F P Fᵀ + Q with F = [[I, dt I], [0, I]] on the base block (identity elsewhere)
        P[0:3, :] += dt * P[3:6, :]
        P[:, 0:3] += dt * P[:, 3:6]
        key = (dt, imu_ok)
        if key != self._q_key:
            self._q_key = key
            sa2 = (cfg.accel_noise_std_m_s2 if imu_ok else cfg.accel_noise_no_imu_std_m_s2) ** 2
            qv = self._q_val
            for k in range(3):
                qv[4 * k:4 * k + 4] = (sa2 * dt ** 3 / 3.0, sa2 * dt ** 2 / 2.0,
                                       sa2 * dt ** 2 / 2.0, sa2 * dt)
            qv[12:] = cfg.contact_walk_std_m_sqrt_s ** 2 * dt
            self._q_dense[:] = 0.0
            self._q_dense.flat[self._q_idx] = qv
        P += self._q_dense

    def _correct(self, st: RobotState) -> bool:
        """Kinematic measurement update; return False if the update failed numerically."""
        ckey = st.contact.tobytes()
        if self._steady and self._all_fresh and ckey == self._contact_key \
                and self._spread_ok(self._n_use):
            # same stance set as last tick, every joint fresh, no slip: same layout, same flags
            return self._kalman_update()
        self._contact_key = ckey
        cfg = self.config
        stance = self._stance
        stance[:] = st.contact
        self._c_valid &= stance                   # swing: the point is forgotten
        st.slip_rejected[:] = False
        use = self._usable
        self._usable_mask(st)                     # all joints stale: only prongs remain
        n_use = int(np.count_nonzero(use))
        all_usable = n_use == int(np.count_nonzero(stance))
        vm = self._vm
        n_slip = 0
        if not self._spread_ok(n_use):            # slip gate around the per-axis median
            vs = np.sort(vm[use], axis=0)
            med = 0.5 * (vs[(n_use - 1) // 2] + vs[n_use // 2])
            dev = np.abs(vm - med).max(axis=1)
            slip = use & (dev > cfg.slip_gate_m_s)
            n_slip = int(np.count_nonzero(slip))
            if 0 < n_slip < n_use:
                st.slip_rejected[:] = slip
                self.slip_rejections += n_slip
                use &= ~slip
                n_use -= n_slip
            else:
                n_slip = 0
        st.contact_used[:] = use
        self._n_use = n_use
        # a stance point excluded this tick (stale leg, slip) is forgotten: the foot may move
        # meanwhile, so it is re-initialised when the leg is usable again
        self._c_valid &= use
        self._steady = False
        if n_use == 0:
            return True
        # stance points usable for the first time since touchdown: initialise them
        new = use & ~self._c_valid
        any_new = bool(new.any())
        if any_new:
            for i in np.flatnonzero(new):
                self._touchdown(int(i))
        meas = self._measured
        np.logical_and(use, ~new, out=meas)
        key = meas.tobytes() + use.tobytes()
        if key != self._rows_key:                 # the measurement layout changed
            self._rows_key = key
            mask4 = self._mask4
            mask4[:, :3] = meas[:, None]
            mask4[:, 3] = meas if cfg.flat_ground else False
            self._rowmask[-3:] = True
            self._Rm[-3:] = cfg.kin_velocity_std_m_s ** 2 / n_use
            self._rows = np.flatnonzero(self._rowmask)
            self._h = self._H[self._rows]
            self._rm_mat = np.diag(self._Rm[self._rows])
            self._use_w = use / float(n_use)
        # next tick may reuse this layout if nothing changes (see the fast path above)
        self._steady = all_usable and n_slip == 0 and not any_new
        return self._kalman_update()

    def _spread_ok(self, n_use: int) -> bool:
        """Whether every usable leg's velocity is within the slip gate of the others' median.

        True below three legs (no majority to compare with) and, as a cheap sufficient test,
        when the per-axis spread of the measurements is below the gate.
        """
        if n_use < 3:
            return True
        vmu = self._vm[self._usable]
        return float((vmu.max(axis=0) - vmu.min(axis=0)).max()) <= self.config.slip_gate_m_s

    def _kalman_update(self) -> bool:
        """Batched update with the cached layout (rows, H, R); False if S is not PD."""
        x, P, vm = self._x, self._P, self._vm
        self._z4[:, :3] = self._wr
        np.dot(self._use_w, vm, out=self._z[-3:])  # the legs' velocities, averaged
        rows, h = self._rows, self._h
        hp = h @ P
        s = hp @ h.T
        s += self._rm_mat
        innov = self._z[rows] - h @ x
        _, kt, info = _dposv(s, hp, overwrite_a=1)   # Kᵀ = S⁻¹ H P
        if info != 0:
            return False
        x += innov @ kt
        P -= hp.T @ kt
        self._n_updates += 1
        if self._n_updates % 50 == 0:             # rounding asymmetry: cheap to remove now and then
            P += P.T
            P *= 0.5
        return True

    # ------------------------------------------------------------------ output
    def _write_state(self, st: RobotState, t: float) -> None:
        st.t_s = t
        st.initialized = self._initialized
        q, v, x = st.q, st.v, self._x
        q[0:3] = x[0:3]
        q[3], q[4], q[5], q[6] = self._quat_wb
        q[7:] = self._qj
        np.dot(self._rot.T, x[3:6], out=v[0:3])   # v_B = R_WBᵀ v_W
        v[3:6] = self._omega
        v[6:] = self._dqj
        p = self._P
        st.base_position_var_m2[:] = (p[0, 0], p[1, 1], p[2, 2])
        st.base_velocity_var_m2_s2[:] = (p[3, 3], p[4, 4], p[5, 5])
