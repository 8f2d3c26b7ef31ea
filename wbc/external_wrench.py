"""External wrench on the base: a generalized-momentum observer with the contact forces taken out.

The environment acts on the robot through its contacts (feet, prongs) and through anything
else (a push, a leash, an object): ``M(q) v̇ + h(q, v) = Sᵀ τ + Σ_c J_cᵀ f_c + J_bᵀ w``, with
``w`` the wrench on the base this module estimates (force and moment at the base origin).

1. **Momentum observer** (De Luca's residual, on the floating base): with the generalized
   momentum ``p = M v`` and ``ṗ = Sᵀ τ + Cᵀ v − g + τ_ext``, the residual
   ``r_k = K (p_k − p_0 − Σ_j (Sᵀ τ_j + C_jᵀ v_j − g_j + r_{j−1}) dt)`` follows the external
   generalized force ``τ_ext`` through a first-order lag of time constant ``1/K``, without
   differentiating the velocity. Inputs: the estimated (q, v) (IMU + leg kinematics) and the
   measured joint torques.
2. **Contact forces out**: ``Sᵀ τ`` holds every joint, so the leg rows of ``r`` are
   ``J_legᵀ f_foot`` alone (a wrench on the base has no joint columns): each stance foot's force
   follows from its 3 × 3 leg block. Prongs are rigid parts of the torso with no sensor: their
   forces are taken as what the controller commanded. The base rows then give
   ``w = r_base − Σ_feet J_cbᵀ f_foot − Σ_prongs J_pbᵀ f_prong,cmd``.

Observability. Standing (feet only) ``w`` is fully observed. With the prongs down their six
unmeasured force components span every base wrench except the moment about the line through
the two tips: ``w`` is then the part of the push the contacts do not absorb as commanded (zero
while the prongs hold it; it grows once a prong slips or unloads), and only the moment about
the prong line is measured outright. :attr:`WrenchEstimate.prongs_assumed` says which case a
sample is.

Uncertainty: the noise of the estimate, from the jitter of successive samples (exponential
window): what the velocity estimate and the torque sensors put into it. Model errors (mass,
friction in the joints) add a bias it does not show.

Frames: forces world [N], moments world at the base origin [N·m]; pinocchio's free-flyer
convention for (q, v) (base-local linear and angular velocity).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from wbc.model import RobotModel

FloatArray = npt.NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class ObserverConfig:
    """Tuning of the external-wrench observer.

    Attributes:
        gain_1_s: Observer gain K [1/s]: the estimate follows a step with time constant 1/K
            (25/s: 40 ms, 95 % after 0.12 s).
        noise_window_s: Time constant of the exponential windows of the uncertainty [s].
        max_dt_s: Longer gaps between updates are clipped to this [s] (and the momentum
            reference restarts: a gap breaks the integral).
    """

    gain_1_s: float = 25.0
    noise_window_s: float = 0.5
    max_dt_s: float = 0.05

    def __post_init__(self) -> None:
        for k in ("gain_1_s", "noise_window_s", "max_dt_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ObserverConfig.{k}: must be finite and > 0, got {v!r}")


@dataclass
class WrenchEstimate:
    """The observer's estimate at one tick.

    Attributes:
        t_s: Time of the estimate [s].
        force_world_N: External force on the base, world [N].
        moment_world_Nm: External moment about the base origin, world [N·m].
        force_std_N: Standard deviation of each force component [N].
        foot_forces_world_N: Force of the ground on each stance foot from its joint torques,
            world [N].
        prongs_assumed: The prongs are in contact and their forces are the commanded ones
            (see the module docstring: the force then shows what the contacts do not absorb).
        valid: The observer has run long enough to have settled (5 time constants).
        observed_wrench_world: The part of the wrench the sensors measure outright (6,):
            force [N] and moment about the base origin [N·m], world. Without prongs the
            whole wrench; with both prongs down only the moment about the line through their
            tips (as a pure moment), which no prong force can produce; with one prong down,
            none (zeros).
        line_push_world_N: With both prongs down, the horizontal force on the base origin,
            square to the prong line, that has the observed moment about the line [N]
            (world; zeros otherwise): the push that rolls the robot about its prongs, on
            the assumption that it acts at the base origin (the SUF's assumption).
    """

    t_s: float = 0.0
    force_world_N: FloatArray = field(default_factory=lambda: np.zeros(3))
    moment_world_Nm: FloatArray = field(default_factory=lambda: np.zeros(3))
    force_std_N: FloatArray = field(default_factory=lambda: np.zeros(3))
    foot_forces_world_N: dict[str, FloatArray] = field(default_factory=dict)
    prongs_assumed: bool = False
    valid: bool = False
    observed_wrench_world: FloatArray = field(default_factory=lambda: np.zeros(6))
    line_push_world_N: FloatArray = field(default_factory=lambda: np.zeros(3))

    @property
    def force_norm_N(self) -> float:
        """|force| [N]."""
        return float(np.linalg.norm(self.force_world_N))

    def copy(self) -> WrenchEstimate:
        """A deep copy (the observer overwrites its own)."""
        return WrenchEstimate(self.t_s, self.force_world_N.copy(), self.moment_world_Nm.copy(),
                              self.force_std_N.copy(),
                              {k: v.copy() for k, v in self.foot_forces_world_N.items()},
                              self.prongs_assumed, self.valid,
                              self.observed_wrench_world.copy(),
                              self.line_push_world_N.copy())


class ExternalWrenchObserver:
    """Generalized-momentum observer of the external wrench on the base (module docstring).

    Args:
        rm: Robot model (its own pinocchio data is used).
        config: Tuning.
    """

    def __init__(self, rm: RobotModel, config: ObserverConfig | None = None) -> None:
        self.rm = rm
        self.cfg = config or ObserverConfig()
        self._model = rm.model
        self._data = rm.new_data()
        nv = rm.model.nv
        self._nv = nv
        self._feet = dict(rm.foot_contact_frame_ids)
        self._prongs = dict(rm.prong_frame_ids)
        # v-index columns of each leg's joints (the actuated joints start at v index 6)
        self._leg_cols = {f: np.array([6 + j for j in rm.leg_joint_indices(f)])
                          for f in self._feet}
        self._lower = np.tril_indices(nv, -1)
        self._p0: FloatArray | None = None
        self._integral = np.zeros(nv)
        self._r = np.zeros(nv)
        self._t_prev = math.nan
        self._t_start = math.nan
        self._mean = np.zeros(3)
        self._var = np.zeros(3)
        self.estimate = WrenchEstimate()
        self.restarts = 0
        """Times the momentum reference restarted (a gap in the updates, a non-finite input)."""

    @property
    def prong_names(self) -> tuple[str, ...]:
        """Names of the prong contacts."""
        return tuple(self._prongs)

    @property
    def residual(self) -> FloatArray:
        """The momentum residual ``r`` (nv,): the external generalized force [N, N·m]."""
        return self._r

    def reset(self) -> None:
        """Forget the momentum reference (the next update starts the observer again)."""
        self._p0 = None
        self._integral[:] = 0.0
        self._r[:] = 0.0
        self._t_prev = math.nan
        self._t_start = math.nan
        self._mean[:] = 0.0
        self._var[:] = 0.0
        self.estimate = WrenchEstimate()

    def update(self, q: FloatArray, v: FloatArray, tau_Nm: FloatArray,
               contacts: Sequence[str], t_s: float,
               prong_forces_world_N: Mapping[str, FloatArray] | None = None) -> WrenchEstimate:
        """One observer step at time ``t_s`` [s].

        Args:
            q: Estimated configuration (pinocchio free-flyer convention).
            v: Estimated velocity (base-local linear and angular, joints).
            tau_Nm: Measured joint torques, pinocchio joint order [N·m].
            contacts: Contacts in stance (feet and prongs by name).
            t_s: Time [s].
            prong_forces_world_N: Commanded force of each prong in contact, world [N]
                (missing prongs count as carrying nothing).

        Returns:
            The estimate (owned by the observer: copy it to keep it). Non-finite inputs leave
            the previous estimate and restart the observer.
        """
        cfg = self.cfg
        t = float(t_s)
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        tau = np.asarray(tau_Nm, dtype=float)
        if not (math.isfinite(t) and np.isfinite(q).all() and np.isfinite(v).all()
                and np.isfinite(tau).all()):
            self._restart()
            return self.estimate
        model, data = self._model, self._data
        M = pin.crba(model, data, q)
        M[self._lower] = M.T[self._lower]
        C = pin.computeCoriolisMatrix(model, data, q, v)
        g = pin.computeGeneralizedGravity(model, data, q)
        p = M @ v
        beta = C.T @ v - g
        beta[6:] += tau
        dt = t - self._t_prev if math.isfinite(self._t_prev) else math.nan
        if self._p0 is not None and dt == 0.0:  # the same instant again: nothing to integrate
            return self._write(q, contacts, t, prong_forces_world_N, 0.0)
        if self._p0 is None or not 0.0 < dt <= cfg.max_dt_s:
            if self._p0 is not None:
                self.restarts += 1
            self._p0 = p.copy()
            self._integral[:] = 0.0
            self._r[:] = 0.0
            self._t_start = t
            self._t_prev = t
            return self._write(q, contacts, t, prong_forces_world_N, 0.0)
        self._integral += (beta + self._r) * dt
        self._r = cfg.gain_1_s * (p - self._p0 - self._integral)
        self._t_prev = t
        return self._write(q, contacts, t, prong_forces_world_N, dt)

    def _restart(self) -> None:
        if self._p0 is not None:
            self.restarts += 1
        self._p0 = None
        self._t_prev = math.nan

    def _write(self, q: FloatArray, contacts: Sequence[str], t: float,
               prong_forces: Mapping[str, FloatArray] | None, dt: float) -> WrenchEstimate:
        """Take the contact forces out of the residual's base rows (module docstring, 2)."""
        model, data = self._model, self._data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        r = self._r
        w = r[:6].copy()
        feet: dict[str, FloatArray] = {}
        prongs_in = False
        tips: list[FloatArray] = []
        stance = [n for n in contacts if n in self._feet]
        if stance:
            # each stance foot's force from its own leg's rows: J_legᵀ f = r_leg, one batched
            # 3 × 3 solve (a singular leg, e.g. stretched straight: least squares instead)
            Js = [pin.getFrameJacobian(model, data, self._feet[f], _LWA)[:3] for f in stance]
            A = np.stack([J[:, self._leg_cols[f]].T for J, f in zip(Js, stance, strict=True)])
            b = np.stack([r[self._leg_cols[f]] for f in stance])
            try:
                # |det| against the scale of the block: a leg near its singularity
                scale = np.einsum("kij,kij->k", A, A) ** 1.5
                if not (np.abs(np.linalg.det(A)) > 1e-9 * scale).all():
                    raise np.linalg.LinAlgError("a leg is near its singularity")
                fs = np.linalg.solve(A, b[..., None])[..., 0]
            except np.linalg.LinAlgError:
                fs = np.stack([np.linalg.lstsq(a, y, rcond=1e-6)[0] for a, y in
                               zip(A, b, strict=True)])
            for foot, J, f in zip(stance, Js, fs, strict=True):
                feet[foot] = f
                w -= J[:, :6].T @ f
        for name in contacts:
            pid = self._prongs.get(name)
            if pid is not None:
                prongs_in = True
                tips.append(data.oMf[pid].translation)
                fp = None if prong_forces is None else prong_forces.get(name)
                if fp is not None:
                    J = pin.getFrameJacobian(model, data, pid, _LWA)[:3]
                    w -= J[:, :6].T @ np.asarray(fp, dtype=float)
        # w is the generalized force on the free-flyer: force and moment in the base frame
        R = data.oMi[1].rotation
        est = self.estimate
        est.t_s = t
        est.force_world_N = R @ w[:3]
        est.moment_world_Nm = R @ w[3:]
        est.foot_forces_world_N = feet
        est.prongs_assumed = prongs_in
        obs = est.observed_wrench_world
        est.line_push_world_N = np.zeros(3)
        if not prongs_in:
            obs[:3] = est.force_world_N
            obs[3:] = est.moment_world_Nm
        else:
            obs[:] = 0.0
            if len(tips) == 2:
                axis = tips[1] - tips[0]
                n = float(np.linalg.norm(axis))
                if n > 1e-6:
                    axis /= n
                    # moment about the prong line: a · (m_o + (o − p) × F)
                    o_p = data.oMi[1].translation - tips[0]
                    m_line = float(axis @ (est.moment_world_Nm
                                           + np.cross(o_p, est.force_world_N)))
                    obs[3:] = m_line * axis
                    # a horizontal force u at the base origin has the moment
                    # a · (o_p × u) about the line: the largest per newton along
                    # u = (a × o_p) projected on the horizontal plane
                    u = np.cross(axis, o_p)
                    u[2] = 0.0
                    lever = float(axis @ np.cross(o_p, u))
                    if abs(lever) > 1e-6:
                        est.line_push_world_N = (m_line / lever) * u
        settled = 5.0 / self.cfg.gain_1_s
        est.valid = math.isfinite(self._t_start) and t - self._t_start >= settled
        # uncertainty: the tick-to-tick jitter of the estimate (exponential window), which is
        # the noise and not the signal: half the mean squared difference of successive samples
        # is the variance of white noise; a step in the push moves it only for a few ticks
        if dt > 0.0:
            a = min(1.0, dt / self.cfg.noise_window_s)
            d = est.force_world_N - self._mean
            self._mean = est.force_world_N.copy()
            self._var += a * (0.5 * d * d - self._var)
        else:
            self._mean = est.force_world_N.copy()
        est.force_std_N = np.sqrt(self._var)
        return est
