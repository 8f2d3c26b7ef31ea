"""The rejectable-force problem at one configuration: Eq. 1-4 of the paper as matrices.

Unknowns: the end-effector force ``F`` [N] (3, world-aligned, applied BY the environment ON
the robot), the contact forces ``λ`` [N] (3 per contact, world-aligned, applied by the ground on
the robot) and the actuated joint torques ``τ`` [N·m].

Eq. 1 with a free-flyer base splits into its 6 unactuated rows and its actuated rows::

    J_cbᵀ λ + J_ebᵀ F = d_b                         (base rows: Newton-Euler of the whole robot)
    τ = d_a − J_caᵀ λ − J_eaᵀ F                     (actuated rows: define the torques)

with ``d = M(q) q̈_d + h(q, q̇)`` (``pinocchio.rnea``). Eliminating ``τ`` exactly is the same
problem as the paper's ``W = [B  J_fᵀ  J_pᵀ]`` (the null space of ``W`` is ``(−J_caᵀ N_b, N_b)``
with ``N_b`` the null space of ``J_cbᵀ``) and smaller. What remains, in ``x = (F, λ)``::

    H F + G λ = g                         (6 rows, G = J_cbᵀ, H = J_ebᵀ, g = d_b)
    A_F F + A_λ λ ≤ b                     (friction pyramid rows, then torque rows)

The friction pyramid of each contact uses its surface normal ``n`` (world) and two tangents
``t1, t2``: ``±t_k·λ ≤ (√2/2) μ n·λ`` (4 rows; they imply ``n·λ ≥ 0``). Torque rows:
``−τ̄ ≤ d_a − J_caᵀ λ − J_eaᵀ F ≤ τ̄``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from suf.errors import SufInputError

FloatArray = npt.NDArray[np.float64]

#: Default bound on each component of F [N]: makes the LPs bounded when the RFP is not.
DEFAULT_FORCE_BOUND_N = 1.0e4


@dataclass(frozen=True)
class ContactPoint:
    """A point contact with the environment.

    Attributes:
        parent: Name of the pinocchio frame the point is fixed to.
        position_m: Point in the parent frame [m] (zeros: the frame origin itself).
        normal: Unit surface normal in world, pointing from the surface into the robot.
        name: Label used in messages and plots.
        radius_m: 0 for a point fixed in the parent frame. > 0: the point is the centre of a
            sphere of this radius [m] (a foot or a prong tip) and the contact is where the
            sphere touches the surface, ``centre − radius·normal`` (world), taken as a point
            of the parent body at the current configuration (its Jacobian is
            ``J_centre + radius·[normal]× J_ω``). Exact for a rigid sphere on a plane.
    """

    parent: str
    position_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    normal: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    name: str = ""
    radius_m: float = 0.0

    def label(self) -> str:
        """Name of the contact for messages."""
        return self.name or self.parent


@dataclass(frozen=True)
class SufProblem:
    """Matrices of the RFP at one configuration (see the module docstring; units N, N·m).

    Attributes:
        H: (6, 3) base rows of J_eᵀ.
        G: (6, m) base rows of J_cᵀ, m = 3 · number of contacts.
        g: (6,) base rows of d = M q̈_d + h.
        A_F: (p, 3) inequality coefficients of F.
        A_lam: (p, m) inequality coefficients of λ.
        b: (p,) inequality right-hand side.
        n_friction_rows: the first rows of A are friction rows, the rest torque rows.
        force_bound_N: bound on |F_i| used by the LP methods [N].
        tau_offset: (nτ,) d_a, so τ = tau_offset − tau_lam λ − tau_F F [N·m].
        tau_lam: (nτ, m).
        tau_F: (nτ, 3).
        tau_max: (nτ,) torque limits used [N·m].
        mu: friction coefficient.
    """

    H: FloatArray
    G: FloatArray
    g: FloatArray
    A_F: FloatArray
    A_lam: FloatArray
    b: FloatArray
    n_friction_rows: int
    force_bound_N: float
    tau_offset: FloatArray
    tau_lam: FloatArray
    tau_F: FloatArray
    tau_max: FloatArray
    mu: float

    @property
    def n_lambda(self) -> int:
        """Number of contact-force unknowns (3 per contact)."""
        return self.G.shape[1]

    @property
    def n_rows(self) -> int:
        """Number of inequality rows."""
        return self.b.shape[0]

    def torques(self, F: FloatArray, lam: FloatArray) -> FloatArray:
        """Joint torques [N·m] that balance the end-effector force F [N] and contact forces λ."""
        return self.tau_offset - self.tau_lam @ lam - self.tau_F @ F

    def is_feasible(self, F: FloatArray, lam: FloatArray, tol: float = 1e-6) -> bool:
        """Whether (F, λ) satisfies every constraint within ``tol`` (absolute, N or N·m)."""
        eq = self.H @ F + self.G @ lam - self.g
        ineq = self.A_F @ F + self.A_lam @ lam - self.b
        return bool(np.all(np.abs(eq) <= tol) and np.all(ineq <= tol))


def _skew(v: FloatArray) -> FloatArray:
    """[v]×: the matrix with [v]× w = v × w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def contact_positions(builder: ProblemBuilder, q: FloatArray) -> FloatArray:
    """World positions [m] of the contact points of ``builder`` at ``q`` (sphere bottoms)."""
    model, data = builder.model, builder.data
    pin.framesForwardKinematics(model, data, q)
    out = np.empty((builder.n_contacts, 3))
    for i, (fid, c) in enumerate(zip(builder.contact_frames, builder.contacts, strict=True)):
        out[i] = data.oMf[fid].translation - c.radius_m * np.asarray(c.normal, dtype=float)
    return out


def tangent_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit tangents (t1, t2) with (t1, t2, n) right-handed; t1 ⟂ world y when possible.

    For n = e_z this gives t1 = e_x, t2 = e_y (the paper's pyramid axes).
    """
    n = normal / np.linalg.norm(normal)
    ref = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t1 = np.cross(ref, n)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    return t1, t2


class ProblemBuilder:
    """Builds :class:`SufProblem` for one model, contact set and end-effector, many times.

    The model is copied; contacts given as points in a parent frame become extra frames of the
    copy. All work arrays are preallocated; :meth:`build` costs a few Jacobians and one RNEA.

    Args:
        model: pinocchio model with a free-flyer root joint (nv = 6 + nτ).
        contacts: contact points (frames, or points fixed in a frame), each with its normal.
        end_effector: frame where F is applied.
        mu: friction coefficient (> 0).
        tau_max: (nτ,) torque limits [N·m]; None: the model's effortLimit.
        force_bound_N: bound on each component of F for the LPs [N].
    """

    def __init__(
        self,
        model: pin.Model,
        contacts: Sequence[ContactPoint],
        end_effector: str,
        mu: float,
        tau_max: FloatArray | None = None,
        force_bound_N: float = DEFAULT_FORCE_BOUND_N,
    ) -> None:
        if model.joints[1].shortname() != "JointModelFreeFlyer":
            raise SufInputError("model: the root joint must be a free flyer")
        if not (np.isfinite(mu) and mu > 0.0):
            raise SufInputError(f"mu: must be a finite number > 0, got {mu!r}")
        if len(contacts) == 0:
            raise SufInputError("contacts: at least one contact is needed")
        self.model = model.copy()
        self.n_tau = self.model.nv - 6
        if tau_max is None:
            tau_max = np.asarray(self.model.effortLimit[6:], dtype=float)
        tau_max = np.asarray(tau_max, dtype=float)
        if tau_max.shape != (self.n_tau,):
            raise SufInputError(f"tau_max: expected {self.n_tau} values (one per actuated "
                                f"joint, pinocchio order), got {tau_max.shape[0]}")
        if not np.all(np.isfinite(tau_max)) or np.any(tau_max <= 0.0):
            raise SufInputError("tau_max: every limit must be finite and > 0 [N·m]")
        self.tau_max = tau_max.copy()
        self.mu = float(mu)
        self.force_bound_N = float(force_bound_N)
        self.contacts = tuple(contacts)
        self.contact_frames: list[int] = []
        for i, c in enumerate(self.contacts):
            if not self.model.existFrame(c.parent):
                raise SufInputError(f"contacts[{i}]: unknown frame {c.parent!r}")
            nrm = np.asarray(c.normal, dtype=float)
            if nrm.shape != (3,) or not np.isclose(np.linalg.norm(nrm), 1.0, atol=1e-6):
                raise SufInputError(f"contacts[{i}].normal: expected a unit 3-vector")
            pos = np.asarray(c.position_m, dtype=float)
            if pos.shape != (3,) or not np.all(np.isfinite(pos)):
                raise SufInputError(f"contacts[{i}].position: expected 3 finite numbers [m]")
            if not (np.isfinite(c.radius_m) and c.radius_m >= 0.0):
                raise SufInputError(f"contacts[{i}].radius: expected a finite radius >= 0 [m]")
            fid = self.model.getFrameId(c.parent)
            if np.any(pos != 0.0):
                parent = self.model.frames[fid]
                placement = parent.placement * pin.SE3(np.eye(3), pos)
                name = f"_suf_contact_{i}"
                fid = self.model.addFrame(
                    pin.Frame(name, parent.parentJoint, fid, placement, pin.FrameType.OP_FRAME))
            self.contact_frames.append(fid)
        if not self.model.existFrame(end_effector):
            raise SufInputError(f"end_effector: unknown frame {end_effector!r}")
        self.ee_frame = self.model.getFrameId(end_effector)
        self.data = self.model.createData()
        nc = len(self.contacts)
        m = 3 * nc
        c = 0.5 * np.sqrt(2.0) * self.mu
        # Friction rows are constant in world coordinates: [±t_k − c n] λ ≤ 0.
        fr = np.zeros((4 * nc, m))
        for i, ct in enumerate(self.contacts):
            n = np.asarray(ct.normal, dtype=float)
            t1, t2 = tangent_basis(n)
            for k, t in enumerate((t1, -t1, t2, -t2)):
                fr[4 * i + k, 3 * i:3 * i + 3] = t - c * n
        self._fric = fr
        # Sphere contacts: J_point = J_centre + r [n]x J_omega (all world-aligned).
        self._sphere = [(i, float(ct.radius_m) * _skew(np.asarray(ct.normal, dtype=float)))
                        for i, ct in enumerate(self.contacts) if ct.radius_m > 0.0]
        self._Jc = np.zeros((m, self.model.nv))
        self._zero_v = np.zeros(self.model.nv)

    @property
    def n_contacts(self) -> int:
        """Number of contacts."""
        return len(self.contacts)

    def build(
        self, q: FloatArray, v: FloatArray | None = None, a: FloatArray | None = None
    ) -> SufProblem:
        """Matrices at configuration q (static if v and a are None).

        Args:
            q: (nq,) pinocchio configuration (base position [m], quaternion x,y,z,w, joints).
            v: (nv,) velocity (base linear/angular in the base frame [m/s, rad/s], joints).
            a: (nv,) desired acceleration q̈_d in the same convention.
        """
        model, data = self.model, self.data
        v = self._zero_v if v is None else v
        a = self._zero_v if a is None else a
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        Jc = self._Jc
        for i, fid in enumerate(self.contact_frames):
            Jc[3 * i:3 * i + 3] = pin.getFrameJacobian(
                model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        for i, rn in self._sphere:
            Jw = pin.getFrameJacobian(model, data, self.contact_frames[i],
                                      pin.LOCAL_WORLD_ALIGNED)[3:]
            Jc[3 * i:3 * i + 3] += rn @ Jw
        Je = pin.getFrameJacobian(model, data, self.ee_frame, pin.LOCAL_WORLD_ALIGNED)[:3]
        d = pin.rnea(model, data, q, v, a)
        JcT = Jc.T
        JeT = Je.T
        nt = self.n_tau
        tau_lam = JcT[6:].copy()
        tau_F = JeT[6:].copy()
        d_a = d[6:].copy()
        nf = self._fric.shape[0]
        A_lam = np.empty((nf + 2 * nt, Jc.shape[0]))
        A_lam[:nf] = self._fric
        A_lam[nf:nf + nt] = -tau_lam
        A_lam[nf + nt:] = tau_lam
        A_F = np.zeros((nf + 2 * nt, 3))
        A_F[nf:nf + nt] = -tau_F
        A_F[nf + nt:] = tau_F
        b = np.empty(nf + 2 * nt)
        b[:nf] = 0.0
        b[nf:nf + nt] = self.tau_max - d_a
        b[nf + nt:] = self.tau_max + d_a
        return SufProblem(
            H=JeT[:6].copy(), G=JcT[:6].copy(), g=d[:6].copy(), A_F=A_F, A_lam=A_lam, b=b,
            n_friction_rows=nf, force_bound_N=self.force_bound_N, tau_offset=d_a,
            tau_lam=tau_lam, tau_F=tau_F, tau_max=self.tau_max, mu=self.mu,
        )
