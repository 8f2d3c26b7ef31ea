"""Tasks of the whole-body controller as value objects, and their builders from pinocchio data.

Decision vector (one per tick): ``x = (q̈, λ)`` with

- ``q̈ ∈ R^nv`` the generalised acceleration in pinocchio's convention: base spatial
  acceleration in the base (LOCAL) frame [m/s², rad/s²], then joint accelerations [rad/s²];
- ``λ ∈ R^{3k}`` the contact forces of the k active contacts (feet and prongs alike, in the
  order of the contact list), each a linear force in the world frame [N] acting on the robot.

A :class:`Task` is an equality ``A x = b`` (one row per task dimension, a weight per row within
its level: the level minimises ``Σ (w_i (A x − b)_i)²``) plus optional inequalities
``lb ≤ C x ≤ ub`` (one-sided rows use ±inf). Motion tasks also carry their :class:`MotionTerms`
(error, Jacobian, J̇q̇, gains) for telemetry and tests.

Every builder reads a pinocchio ``data`` on which :func:`compute_terms` ran for the current
``(q, v)`` (kinematics with zero acceleration, so the frames' classical accelerations are the
drift terms ``J̇ q̇``). Frames: "world" is pinocchio's world frame (z up, gravity −z);
"LOCAL_WORLD_ALIGNED" quantities are taken at the frame origin with world axes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

FloatArray = npt.NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_EMPTY_ROWS = np.zeros(0)


# --------------------------------------------------------------------------------------------
# Layout of the decision vector


@dataclass(frozen=True, slots=True)
class VariableLayout:
    """Layout of ``x = (q̈, λ)``: nv accelerations then 3 force components per contact."""

    nv: int
    n_contacts: int

    @property
    def n(self) -> int:
        """Size of the decision vector."""
        return self.nv + 3 * self.n_contacts

    @property
    def n_forces(self) -> int:
        """Number of contact-force components (3 per contact)."""
        return 3 * self.n_contacts

    @property
    def qdd(self) -> slice:
        """Slice of q̈ in x."""
        return slice(0, self.nv)

    @property
    def forces(self) -> slice:
        """Slice of λ in x."""
        return slice(self.nv, self.n)


# --------------------------------------------------------------------------------------------
# Value objects


@dataclass(frozen=True)
class MotionTerms:
    """What a motion task tracks, in its own frame (stated in :attr:`frame`).

    Attributes:
        frame: Frame of the task-space quantities (e.g. ``"world"``).
        jacobian: J (m × nv): task-space acceleration = J q̈ + J̇ q̇.
        drift: J̇ q̇ (m,) [m/s² or rad/s²].
        error: Position or orientation error reference − current (m,) [m or rad].
        error_rate: Velocity error reference − current (m,) [m/s or rad/s].
        kp: Proportional gains (m,) [1/s²].
        kd: Derivative gains (m,) [1/s].
        acceleration_desired: ẍ_ref + kp e + kd ė (m,) [m/s² or rad/s²].
    """

    frame: str
    jacobian: FloatArray
    drift: FloatArray
    error: FloatArray
    error_rate: FloatArray
    kp: FloatArray
    kd: FloatArray
    acceleration_desired: FloatArray


@dataclass(frozen=True)
class Task:
    """A task in x = (q̈, λ): equality rows ``A x = b`` and inequality rows ``lb ≤ C x ≤ ub``.

    Attributes:
        name: Unique name within a problem.
        A: (m, n) equality matrix (m may be 0).
        b: (m,) equality target.
        weight: (m,) positive row weights within the level (cost ``Σ (w_i (A x − b)_i)²``).
        C: (p, n) inequality matrix (p may be 0).
        lb: (p,) lower bounds (−inf allowed).
        ub: (p,) upper bounds (+inf allowed).
        motion: Error, Jacobian, J̇q̇ and gains of a motion task, else None.
    """

    name: str
    A: FloatArray
    b: FloatArray
    weight: FloatArray
    C: FloatArray
    lb: FloatArray
    ub: FloatArray
    motion: MotionTerms | None = None

    def __post_init__(self) -> None:
        m, n = self.A.shape
        if self.b.shape != (m,) or self.weight.shape != (m,):
            raise ValueError(
                f"task {self.name!r}: A is {self.A.shape}, b {self.b.shape}, "
                f"weight {self.weight.shape} (expected b and weight of shape ({m},))"
            )
        p, nc = self.C.shape
        if nc != n or self.lb.shape != (p,) or self.ub.shape != (p,):
            raise ValueError(
                f"task {self.name!r}: C is {self.C.shape}, lb {self.lb.shape}, ub {self.ub.shape} "
                f"(expected C with {n} columns and bounds of shape ({p},))"
            )

    @property
    def n_eq(self) -> int:
        """Number of equality rows."""
        return int(self.A.shape[0])

    @property
    def n_in(self) -> int:
        """Number of inequality rows."""
        return int(self.C.shape[0])

    @classmethod
    def equality(
        cls,
        name: str,
        A: FloatArray,
        b: FloatArray,
        weight: FloatArray | float = 1.0,
        motion: MotionTerms | None = None,
    ) -> Task:
        """Build an equality-only task ``A x = b`` (scalar weight broadcast to every row)."""
        m, n = A.shape
        w = np.full(m, weight, dtype=float) if np.isscalar(weight) else np.asarray(weight, float)
        return cls(name, A, b, w, np.zeros((0, n)), _EMPTY_ROWS, _EMPTY_ROWS, motion)

    @classmethod
    def inequality(cls, name: str, C: FloatArray, lb: FloatArray, ub: FloatArray) -> Task:
        """Build an inequality-only task ``lb ≤ C x ≤ ub``."""
        n = C.shape[1]
        return cls(name, np.zeros((0, n)), _EMPTY_ROWS, _EMPTY_ROWS, C, lb, ub, None)


@dataclass(frozen=True)
class Contact:
    """An active point contact (foot or prong tip) with a flat surface.

    Attributes:
        name: Frame name (e.g. ``"LF_FOOT"``, ``"FRONT_PRONG"``).
        frame_id: pinocchio frame index of the contact point.
        normal_world: Unit surface normal in the world frame, pointing into the robot.
        mu: Friction coefficient; None uses the problem's default.
        fz_min_N: Lower bound of the normal force [N] (≥ 0: unilateral contact).
        fz_max_N: Upper bound of the normal force [N] (inf: none). A phase ramps it to 0
            before lifting the contact, so the force blends out smoothly.
    """

    name: str
    frame_id: int
    normal_world: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    mu: float | None = None
    fz_min_N: float = 0.0
    fz_max_N: float = math.inf
    tangents_world: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = np.asarray(self.normal_world, dtype=float).reshape(3)
        norm = float(np.linalg.norm(n))
        if not math.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"contact {self.name!r}: normal_world must be a non-zero vector")
        n = n / norm
        if self.mu is not None and not (math.isfinite(self.mu) and self.mu > 0.0):
            raise ValueError(f"contact {self.name!r}: mu must be finite and > 0, got {self.mu}")
        if not (math.isfinite(self.fz_min_N) and self.fz_min_N >= 0.0):
            raise ValueError(f"contact {self.name!r}: fz_min_N must be ≥ 0 [N]")
        if math.isnan(self.fz_max_N) or self.fz_max_N < self.fz_min_N:
            raise ValueError(f"contact {self.name!r}: fz_max_N must be ≥ fz_min_N [N]")
        # Tangent basis: t1 ⟂ n, t2 = n × t1 (right-handed, world frame).
        ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        t1 = ref - n * float(ref @ n)
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        object.__setattr__(self, "normal_world", n)
        object.__setattr__(self, "tangents_world", np.vstack([t1, t2]))


# --------------------------------------------------------------------------------------------
# pinocchio terms


@dataclass(frozen=True)
class DynamicsTerms:
    """Joint-space dynamics at (q, v): ``M q̈ + h = S^T τ + J_c^T λ``.

    Attributes:
        M: Symmetric mass matrix (nv × nv) [kg, kg·m, kg·m²].
        h: Non-linear effects (Coriolis, centrifugal, gravity), (nv,) [N, N·m].
    """

    M: FloatArray
    h: FloatArray


def compute_terms(model: pin.Model, data: pin.Data, q: FloatArray, v: FloatArray) -> DynamicsTerms:
    """Run pinocchio's kinematics and dynamics at (q, v) with zero acceleration.

    After this, ``data`` holds frame placements, joint Jacobians, velocities and the bias
    accelerations (a = 0), so :func:`frame_jacobian_and_drift` gives J and J̇q̇.

    Args:
        model: pinocchio model with a free-flyer root.
        data: Its data (overwritten).
        q: Configuration (nq,): base position [m] and quaternion (x, y, z, w), joints [rad].
        v: Velocity (nv,): base twist in the base frame [m/s, rad/s], joints [rad/s].
    """
    pin.computeAllTerms(model, data, q, v)
    pin.updateFramePlacements(model, data)
    upper = np.triu(data.M)
    return DynamicsTerms(M=upper + np.triu(upper, 1).T, h=data.nle.copy())


def frame_jacobian_and_drift(
    model: pin.Model, data: pin.Data, frame_id: int
) -> tuple[FloatArray, FloatArray]:
    """Return ``(J, J̇q̇)`` of a frame origin, LOCAL_WORLD_ALIGNED, rows (linear, angular).

    J is (6 × nv): ``[ṗ_world; ω_world] = J v``; the drift (6,) is the classical acceleration
    of the frame origin at zero q̈ [m/s², rad/s²], i.e. ``J̇ q̇``.
    """
    J = pin.getFrameJacobian(model, data, frame_id, _LWA)
    drift = pin.getFrameClassicalAcceleration(model, data, frame_id, _LWA).vector
    return J, drift


def contact_jacobian_and_drift(
    model: pin.Model, data: pin.Data, contacts: Sequence[Contact]
) -> tuple[FloatArray, FloatArray]:
    """Augmented contact Jacobian of every contact point (feet and prongs alike).

    Returns:
        J_c: (3k × nv), linear LOCAL_WORLD_ALIGNED rows of each contact point, stacked in
            contact order: ``ṗ_contacts_world = J_c v``.
        drift: (3k,) ``J̇_c q̇`` [m/s²].
    """
    k = len(contacts)
    J_c = np.empty((3 * k, model.nv))
    drift = np.empty(3 * k)
    for i, c in enumerate(contacts):
        J_c[3 * i : 3 * i + 3] = pin.getFrameJacobian(model, data, c.frame_id, _LWA)[:3]
        drift[3 * i : 3 * i + 3] = pin.getFrameClassicalAcceleration(
            model, data, c.frame_id, _LWA
        ).linear
    return J_c, drift


def _gains(value: FloatArray | float, m: int, name: str) -> FloatArray:
    if np.isscalar(value):
        return np.full(m, value, dtype=float)
    g = np.asarray(value, float).reshape(m)
    return g


def _padded(J: FloatArray, layout: VariableLayout) -> FloatArray:
    A = np.zeros((J.shape[0], layout.n))
    A[:, : layout.nv] = J
    return A


# --------------------------------------------------------------------------------------------
# Motion tasks


def orientation_error_world(R_world_base: FloatArray, R_world_base_des: FloatArray) -> FloatArray:
    """Orientation error ``log3(R_des Rᵀ)`` in the world frame [rad].

    The rotation vector that turns the current base orientation into the desired one, with
    world axes (``R_des = exp(e) R``), so ``ω̇_des = kp e + …`` drives R towards R_des.
    Equal to ``R_des log3(R_desᵀ R)`` with the sign flipped.
    """
    return np.asarray(pin.log3(R_world_base_des @ R_world_base.T))


def base_angular_acceleration_task(
    model: pin.Model,
    data: pin.Data,
    layout: VariableLayout,
    base_frame_id: int,
    R_world_base_des: FloatArray,
    kp: FloatArray | float,
    kd: FloatArray | float,
    omega_world_ref: FloatArray | None = None,
    omegadot_world_ref: FloatArray | None = None,
    weight: FloatArray | float = 1.0,
    name: str = "base_angular",
) -> Task:
    """Torso angular acceleration task (world frame), PD on the orientation error.

    ``J_ω q̈ + J̇_ω q̇ = ω̇_ref + kp log3(R_des Rᵀ) + kd (ω_ref − ω)``, where J_ω is the angular
    part of the base frame's LOCAL_WORLD_ALIGNED Jacobian and ω the base angular velocity
    in the world frame [rad/s].

    Args:
        model: pinocchio model.
        data: Its data after :func:`compute_terms`.
        layout: Layout of x.
        base_frame_id: Frame of the torso.
        R_world_base_des: Desired base orientation (3 × 3), base-to-world.
        kp: Orientation gain(s) [1/s²].
        kd: Angular-velocity gain(s) [1/s].
        omega_world_ref: Reference angular velocity, world [rad/s] (default 0).
        omegadot_world_ref: Feed-forward angular acceleration, world [rad/s²] (default 0).
        weight: Row weight(s) within the level.
        name: Task name.
    """
    J6, drift6 = frame_jacobian_and_drift(model, data, base_frame_id)
    J = J6[3:]
    drift = drift6[3:]
    R = data.oMf[base_frame_id].rotation
    omega = pin.getFrameVelocity(model, data, base_frame_id, _LWA).angular
    w_ref = np.zeros(3) if omega_world_ref is None else np.asarray(omega_world_ref, float)
    a_ref = np.zeros(3) if omegadot_world_ref is None else np.asarray(omegadot_world_ref, float)
    e = orientation_error_world(R, np.asarray(R_world_base_des, float))
    de = w_ref - omega
    kp_v, kd_v = _gains(kp, 3, "kp"), _gains(kd, 3, "kd")
    acc_des = a_ref + kp_v * e + kd_v * de
    motion = MotionTerms("world", J, drift, e, de, kp_v, kd_v, acc_des)
    return Task.equality(name, _padded(J, layout), acc_des - drift, weight, motion)


def frame_position_task(
    model: pin.Model,
    data: pin.Data,
    layout: VariableLayout,
    frame_id: int,
    p_world_ref: FloatArray,
    kp: FloatArray | float,
    kd: FloatArray | float,
    v_world_ref: FloatArray | None = None,
    a_world_ref: FloatArray | None = None,
    weight: FloatArray | float = 1.0,
    name: str = "frame_position",
) -> Task:
    """Linear acceleration task of a frame origin in the world frame, PD on its position.

    ``J q̈ + J̇ q̇ = ẍ_ref + kp (x_ref − x) + kd (ẋ_ref − ẋ)`` with J the linear rows of the
    frame's LOCAL_WORLD_ALIGNED Jacobian. Used for the torso position (level 3) and the swing
    feet (level 4).

    Args:
        model: pinocchio model.
        data: Its data after :func:`compute_terms`.
        layout: Layout of x.
        frame_id: The tracked frame (its origin).
        p_world_ref: Reference position, world [m].
        kp: Position gain(s) [1/s²], scalar or per axis.
        kd: Velocity gain(s) [1/s], scalar or per axis.
        v_world_ref: Reference velocity, world [m/s] (default 0).
        a_world_ref: Feed-forward acceleration, world [m/s²] (default 0).
        weight: Row weight(s) within the level.
        name: Task name.
    """
    J6, drift6 = frame_jacobian_and_drift(model, data, frame_id)
    J = J6[:3]
    drift = drift6[:3]
    p = data.oMf[frame_id].translation
    vel = pin.getFrameVelocity(model, data, frame_id, _LWA).linear
    v_ref = np.zeros(3) if v_world_ref is None else np.asarray(v_world_ref, float)
    a_ref = np.zeros(3) if a_world_ref is None else np.asarray(a_world_ref, float)
    e = np.asarray(p_world_ref, float) - p
    de = v_ref - vel
    kp_v, kd_v = _gains(kp, 3, "kp"), _gains(kd, 3, "kd")
    acc_des = a_ref + kp_v * e + kd_v * de
    motion = MotionTerms("world", J, drift, e, de, kp_v, kd_v, acc_des)
    return Task.equality(name, _padded(J, layout), acc_des - drift, weight, motion)


def base_linear_acceleration_task(
    model: pin.Model,
    data: pin.Data,
    layout: VariableLayout,
    base_frame_id: int,
    p_world_ref: FloatArray,
    kp: FloatArray | float,
    kd: FloatArray | float,
    v_world_ref: FloatArray | None = None,
    a_world_ref: FloatArray | None = None,
    weight: FloatArray | float = 1.0,
    name: str = "base_linear",
) -> Task:
    """Torso linear acceleration task of the base frame origin (world); see frame_position_task."""
    return frame_position_task(
        model, data, layout, base_frame_id, p_world_ref, kp, kd, v_world_ref, a_world_ref,
        weight, name,
    )


def swing_foot_task(
    model: pin.Model,
    data: pin.Data,
    layout: VariableLayout,
    foot_frame_id: int,
    p_world_ref: FloatArray,
    kp: FloatArray | float,
    kd: FloatArray | float,
    v_world_ref: FloatArray | None = None,
    a_world_ref: FloatArray | None = None,
    weight: FloatArray | float = 1.0,
    name: str = "swing_foot",
) -> Task:
    """Swing-foot acceleration task (world linear); see :func:`frame_position_task`."""
    return frame_position_task(
        model, data, layout, foot_frame_id, p_world_ref, kp, kd, v_world_ref, a_world_ref,
        weight, name,
    )


# --------------------------------------------------------------------------------------------
# Physics (level 1) and regularisation (level 5)


def contact_acceleration_task(
    J_c: FloatArray, drift_c: FloatArray, layout: VariableLayout, name: str = "contact_accel"
) -> Task:
    """No motion of the contact points: ``J_c q̈ + J̇_c q̇ = 0`` (3k rows, world) [m/s²]."""
    return Task.equality(name, _padded(J_c, layout), -drift_c)


def floating_base_eom_task(
    terms: DynamicsTerms, J_c: FloatArray, layout: VariableLayout, name: str = "eom_floating"
) -> Task:
    """Build the 6 unactuated rows of the equations of motion (Herzog et al. 2016).

    ``M_u q̈ + h_u = J_cuᵀ λ``, i.e. ``[M_u, −J_cuᵀ] x = −h_u`` [N, N·m], where the subscript u
    selects the 6 floating-base rows (base frame).
    """
    A = np.empty((6, layout.n))
    A[:, : layout.nv] = terms.M[:6]
    A[:, layout.nv :] = -J_c[:, :6].T
    return Task.equality(name, A, -terms.h[:6])


def torque_map(
    terms: DynamicsTerms, J_c: FloatArray, layout: VariableLayout
) -> tuple[FloatArray, FloatArray]:
    """Joint torques as an affine map of x from the actuated rows of the EoM.

    ``τ = M_a q̈ + h_a − J_caᵀ λ = T x + t0`` [N·m]; returns ``(T, t0)`` with T (na × n).
    """
    na = layout.nv - 6
    T = np.empty((na, layout.n))
    T[:, : layout.nv] = terms.M[6:]
    T[:, layout.nv :] = -J_c[:, 6:].T
    return T, terms.h[6:].copy()


def torque_limits_task(
    T: FloatArray, t0: FloatArray, tau_max_Nm: FloatArray, name: str = "torque_limits"
) -> Task:
    """Torque bounds as inequalities on x: ``−τ̄ ≤ T x + t0 ≤ τ̄`` [N·m]."""
    return Task.inequality(name, T, -tau_max_Nm - t0, tau_max_Nm - t0)


def friction_block(contact: Contact, mu: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Rows of one contact's pyramid and normal-force bounds on its λ (3 columns, world).

    Friction pyramid (paper Eq. 2, generalised to a surface normal n with tangents t1, t2):
    ``|t_j·λ| ≤ (μ/√2) n·λ`` as 4 one-sided rows, and ``fz_min ≤ n·λ ≤ fz_max`` [N].

    Returns ``(G (5 × 3), lower (5,), upper (5,))``.
    """
    c = (contact.mu if contact.mu is not None else mu) / math.sqrt(2.0)
    n = contact.normal_world
    t1, t2 = contact.tangents_world
    G = np.vstack([t1 - c * n, t1 + c * n, t2 - c * n, t2 + c * n, n])
    inf = math.inf
    lower = np.array([-inf, 0.0, -inf, 0.0, contact.fz_min_N])
    upper = np.array([0.0, inf, 0.0, inf, contact.fz_max_N])
    return G, lower, upper


def friction_task(
    contacts: Sequence[Contact], layout: VariableLayout, mu: float, name: str = "friction"
) -> Task:
    """Friction pyramids and unilateral / bounded normal forces of every contact (5k rows)."""
    k = len(contacts)
    C = np.zeros((5 * k, layout.n))
    lo = np.empty(5 * k)
    up = np.empty(5 * k)
    nv = layout.nv
    for i, c in enumerate(contacts):
        G, gl, gu = friction_block(c, mu)
        C[5 * i : 5 * i + 5, nv + 3 * i : nv + 3 * i + 3] = G
        lo[5 * i : 5 * i + 5] = gl
        up[5 * i : 5 * i + 5] = gu
    return Task.inequality(name, C, lo, up)


def torque_minimisation_task(
    T: FloatArray, t0: FloatArray, weight: FloatArray | float = 1.0, name: str = "torque_min"
) -> Task:
    """Minimise ``Σ (w_i τ_i)²`` with ``τ = T x + t0``: rows ``T x = −t0`` [N·m]."""
    return Task.equality(name, T, -t0, weight)


def contact_force_regularisation_task(
    layout: VariableLayout,
    force_ref_N: FloatArray,
    weight: FloatArray | float = 0.1,
    name: str = "force_reg",
) -> Task:
    """Keep the contact forces near a reference: rows ``λ = λ_ref`` [N] (world, 3k rows).

    Pure torque minimisation leaves internal forces free (±20 N sideways at 74 N normal load,
    enough for the feet to creep); this small-weight term removes them.
    """
    A = np.zeros((layout.n_forces, layout.n))
    A[:, layout.nv :] = np.eye(layout.n_forces)
    return Task.equality(name, A, np.asarray(force_ref_N, float).reshape(-1), weight)


def even_normal_force_reference(contacts: Sequence[Contact], weight_N: float) -> FloatArray:
    """Share a weight evenly along the contact normals: reference forces (3k,) world [N].

    Contacts with a normal-force cap (``fz_max_N``) below the even share get the cap, and the
    rest is shared by the others, so a contact that is being unloaded is not asked to push.
    """
    k = len(contacts)
    share = np.zeros(k)
    free = list(range(k))
    remaining = float(weight_N)
    while free:
        each = remaining / len(free)
        capped = [i for i in free if contacts[i].fz_max_N < each]
        if not capped:
            share[free] = each
            break
        for i in capped:
            share[i] = contacts[i].fz_max_N
            remaining -= contacts[i].fz_max_N
            free.remove(i)
    out = np.empty(3 * k)
    for i, c in enumerate(contacts):
        out[3 * i : 3 * i + 3] = share[i] * c.normal_world
    return out
