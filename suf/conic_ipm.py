"""A small dense primal-dual interior-point solver for conic programs (LP, SOC and PSD cones).

Problem form (the same as Clarabel's without a quadratic term)::

    minimise    cᵀx
    subject to  A x + s = b,   s ∈ K,
    K = R₊^{m0} × SOC(d_q)^{p_q} × PSD(d_s)^{p_s}

and its dual ``maximise −bᵀz  s.t.  Aᵀz + c = 0,  z ∈ K`` (K is self-dual). The rows of ``A``
and ``b`` are ordered as the cones: the ``m0`` nonnegative rows, then ``p_q`` second-order
cones of dimension ``d_q`` (each ``(t, u)`` with ``t ≥ ‖u‖``, ``t`` first), then ``p_s`` PSD
cones of ``d_s × d_s`` symmetric matrices, each as ``svec``: the upper triangle column by
column, ``(0,0), (0,1), (1,1), (0,2), …``, off-diagonal entries times √2 (Clarabel's
``PSDTriangleConeT`` convention, so that ``svec(X)·svec(Y) = tr(XY)``). All cones of one kind
have one size, so every cone operation is one batched numpy call over stacked arrays; there
is no Python loop over cones.

Method: the homogeneous self-dual embedding (variables ``x, s, z, τ, κ``) as in ECOS and
Clarabel, Nesterov–Todd scaling, Mehrotra predictor–corrector (centring ``σ = (1 − α_aff)³``,
step ``0.99`` of the way to the boundary). Each Newton system is reduced to the normal
equations ``(W⁻ᵀA)ᵀ(W⁻ᵀA) Δx = r`` (``W`` the NT scaling, per cone a ``t × t`` matrix),
factorised once per iteration with LAPACK ``dpotrf`` and solved for three right-hand sides
(``dpotrs``). ``A`` must have full column rank (a tiny diagonal regularisation is added only if
the factorisation fails). The normal matrix can be formed by a caller-supplied function that
knows the structure of ``A`` (:class:`NormalBuilder`), e.g. Kronecker-structured rows.

Stopping criteria (``x̂ = x/τ`` etc.; ∞-norms): *optimal* when
``‖Ax̂ + ŝ − b‖ ≤ ε_feas · max(1, ‖b‖ + ‖x̂‖ + ‖ŝ‖)``,
``‖Aᵀẑ + c‖ ≤ ε_feas · max(1, ‖c‖ + ‖x̂‖ + ‖ẑ‖)`` and the duality gap
``|cᵀx̂ + bᵀẑ| ≤ ε_abs`` or ``≤ ε_rel · min(|cᵀx̂|, |bᵀẑ|)``;
*infeasible* (primal) when the normalised ``z`` (``‖z‖ = 1``) has ``bᵀz < −ε_inf`` and
``‖Aᵀz‖ ≤ ε_inf · |bᵀz|`` (a Farkas certificate: ``z ∈ K``, ``Aᵀz = 0``, ``bᵀz < 0``);
*unbounded* (dual infeasible) when the normalised ``x`` has ``cᵀx < −ε_inf`` and
``‖Ax + s‖ ≤ ε_inf · |cᵀx|``. Otherwise, after ``max_iter`` iterations: *max_iterations*;
a non-finite value, a failed factorisation or a vanishing step: *numerical_error*.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

_DEBUG = False
_SQRT2 = float(np.sqrt(2.0))

STATUSES = ("optimal", "infeasible", "unbounded", "max_iterations", "numerical_error")


@dataclass(frozen=True)
class Cones:
    """Cone sizes of ``K = R₊^nonneg × SOC(soc_dim)^n_soc × PSD(psd_dim)^n_psd``.

    Attributes:
        nonneg: number of nonnegative rows.
        soc_dim: dimension of each second-order cone (≥ 2 when ``n_soc > 0``).
        n_soc: number of second-order cones.
        psd_dim: side of each PSD matrix (≥ 1 when ``n_psd > 0``).
        n_psd: number of PSD cones.
    """

    nonneg: int = 0
    soc_dim: int = 0
    n_soc: int = 0
    psd_dim: int = 0
    n_psd: int = 0

    def __post_init__(self) -> None:
        for name in ("nonneg", "soc_dim", "n_soc", "psd_dim", "n_psd"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if self.n_soc > 0 and self.soc_dim < 2:
            raise ValueError(f"soc_dim: must be >= 2, got {self.soc_dim}")
        if self.n_psd > 0 and self.psd_dim < 1:
            raise ValueError(f"psd_dim: must be >= 1, got {self.psd_dim}")

    @property
    def psd_svec(self) -> int:
        """Length of one PSD cone's svec, ``d(d+1)/2``."""
        return self.psd_dim * (self.psd_dim + 1) // 2

    @property
    def m(self) -> int:
        """Number of rows of A (the dimension of K)."""
        return self.nonneg + self.soc_dim * self.n_soc + self.psd_svec * self.n_psd

    @property
    def degree(self) -> int:
        """Barrier degree ν (1 per nonnegative row or SOC, d per PSD cone)."""
        return self.nonneg + self.n_soc + self.psd_dim * self.n_psd


@dataclass
class Settings:
    """Tolerances and limits (defaults: the Clarabel settings the SUF used, 1e-9)."""

    max_iter: int = 100
    tol_gap_abs: float = 1e-9
    tol_gap_rel: float = 1e-9
    tol_feas: float = 1e-9
    tol_infeas: float = 1e-8
    step_fraction: float = 0.99


@dataclass
class Solution:
    """Result of :meth:`ConicIPM.solve`.

    Attributes:
        status: one of :data:`STATUSES`.
        x, s, z: primal, slack and dual vectors (for *optimal* divided by τ; for
            *infeasible* / *unbounded* the normalised certificate in z resp. x, s).
        obj: ``cᵀx`` (nan unless optimal).
        iterations: interior-point iterations.
    """

    status: str
    x: FloatArray
    s: FloatArray
    z: FloatArray
    obj: float
    iterations: int


#: ``build(K_nonneg (m0,), K_soc (p_q, d_q, d_q), K_psd (p_s, t, t)) -> H (n, n)``:
#: the normal matrix ``Σ_blocks (K A_blk)ᵀ (K A_blk)`` for the cone scalings ``K = W⁻ᵀ``.
NormalBuilder = Callable[[FloatArray, FloatArray, FloatArray], FloatArray]


def _svec_indices(d: int) -> tuple[IntArray, IntArray, IntArray]:
    """(rows, cols, full): svec position k holds (rows[k], cols[k]); full[i, j] = k."""
    rc = [(r, c) for c in range(d) for r in range(c + 1)]
    rows = np.array([r for r, _ in rc], dtype=np.intp)
    cols = np.array([c for _, c in rc], dtype=np.intp)
    full = np.empty((d, d), dtype=np.intp)
    for k, (r, c) in enumerate(rc):
        full[r, c] = k
        full[c, r] = k
    return rows, cols, full


class ConicIPM:
    """Reusable solver for one problem size (work arrays and index tables kept).

    Args:
        n: number of variables.
        cones: the cone sizes (rows of A in that order).
        settings: tolerances (:class:`Settings`).
        normal_builder: optional structured normal-matrix builder (:data:`NormalBuilder`);
            default: dense ``BᵀB`` with ``B = W⁻ᵀA``.
    """

    def __init__(self, n: int, cones: Cones, settings: Settings | None = None,
                 normal_builder: NormalBuilder | None = None) -> None:
        if n < 1:
            raise ValueError(f"n: must be >= 1, got {n}")
        self.n = int(n)
        self.cones = cones
        self.settings = settings or Settings()
        self.normal_builder = normal_builder
        self.refine = 1
        c = cones
        self.m = c.m
        self.nu = c.degree
        self._i1 = c.nonneg
        self._i2 = c.nonneg + c.soc_dim * c.n_soc
        dq, ds, t = c.soc_dim, c.psd_dim, c.psd_svec
        # identity element e of K (flat) and the SOC sign vector J = diag(1, −1, …).
        e = np.zeros(self.m)
        e[:self._i1] = 1.0
        if c.n_soc:
            e[self._i1:self._i2].reshape(c.n_soc, dq)[:, 0] = 1.0
        self._J = np.concatenate([[1.0], -np.ones(max(dq - 1, 0))])
        if c.n_psd:
            rows, cols, full = _svec_indices(ds)
            self._ps_rows, self._ps_cols, self._ps_full = rows, cols, full
            self._ps_diag = np.flatnonzero(rows == cols)
            # mat(u)[i, j] = u[full[i, j]] * unscale[i, j]; svec(X)[k] = X[rows, cols] * scale
            self._ps_scale = np.where(rows == cols, 1.0, _SQRT2)
            self._ps_unscale = np.where(np.eye(ds, dtype=bool), 1.0, 1.0 / _SQRT2)
            e[self._i2:].reshape(c.n_psd, t)[:, self._ps_diag] = 1.0
            # symmetric Kronecker table: K[a, b] for a = (i, j), b = (k, l) in svec order
            ia, ja = rows[:, None], cols[:, None]
            kb, lb = rows[None, :], cols[None, :]
            self._kr_I, self._kr_J = np.broadcast_arrays(ia, ja)
            self._kr_K, self._kr_L = np.broadcast_arrays(kb, lb)
            self._kr_C = 0.5 * self._ps_scale[:, None] * self._ps_scale[None, :]
        self._e = e
        self._Kq = np.zeros((c.n_soc, dq, dq))
        self._Ks = np.zeros((c.n_psd, t, t))
        self._Kl = np.zeros(c.nonneg)
        self._lam = np.zeros(self.m)

    # ----------------------------------------------------------------------------- helpers

    def _blocks(self, v: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        c = self.cones
        return (v[:self._i1], v[self._i1:self._i2].reshape(c.n_soc, c.soc_dim),
                v[self._i2:].reshape(c.n_psd, c.psd_svec))

    def _mat(self, u: FloatArray) -> FloatArray:
        """(…, t) svec → (…, d, d) symmetric matrices."""
        return u[..., self._ps_full] * self._ps_unscale

    def _svec(self, X: FloatArray) -> FloatArray:
        """(…, d, d) symmetric → (…, t) svec."""
        return X[..., self._ps_rows, self._ps_cols] * self._ps_scale

    def _min_eig(self, v: FloatArray) -> float:
        """Smallest 'eigenvalue' of v over all cones (v ∈ int K iff > 0)."""
        vl, vq, vs = self._blocks(v)
        out = np.inf
        if vl.size:
            out = min(out, float(vl.min()))
        if vq.size:
            out = min(out, float((vq[:, 0] - np.linalg.norm(vq[:, 1:], axis=1)).min()))
        if vs.size:
            out = min(out, float(np.linalg.eigvalsh(self._mat(vs))[:, 0].min()))
        return out

    def _scaling(self, s: FloatArray, z: FloatArray) -> bool:
        """NT scaling of every cone: fills self._K* (= W⁻ᵀ) and self._lam (= W z = W⁻ᵀ s)."""
        sl, sq, ss = self._blocks(s)
        zl, zq, zs = self._blocks(z)
        lam_l, lam_q, lam_s = self._blocks(self._lam)
        if sl.size:
            np.sqrt(zl / sl, out=self._Kl)
            np.sqrt(sl * zl, out=lam_l)
        if sq.size:
            J = self._J
            ns2 = sq[:, 0] ** 2 - np.einsum("ij,ij->i", sq[:, 1:], sq[:, 1:])
            nz2 = zq[:, 0] ** 2 - np.einsum("ij,ij->i", zq[:, 1:], zq[:, 1:])
            if ns2.min() <= 0.0 or nz2.min() <= 0.0:
                return False
            ns, nz = np.sqrt(ns2), np.sqrt(nz2)
            sb = sq / ns[:, None]
            zb = zq / nz[:, None]
            gam = np.sqrt(0.5 * (1.0 + np.einsum("ij,ij->i", sb, zb)))
            wb = (sb + zb * J) / (2.0 * gam)[:, None]
            eta = np.sqrt(ns / nz)
            w0, w1 = wb[:, 0], wb[:, 1:]
            K = self._Kq
            # W⁻¹ = (1/η) [[w0, −w1ᵀ], [−w1, I + w1 w1ᵀ / (1 + w0)]]
            K[:, 1:, 1:] = w1[:, :, None] * (w1 / (1.0 + w0)[:, None])[:, None, :]
            K[:, 1:, 1:] += np.eye(self.cones.soc_dim - 1)
            K[:, 0, 0] = w0
            K[:, 0, 1:] = -w1
            K[:, 1:, 0] = -w1
            K /= eta[:, None, None]
            lam_q[:] = np.einsum("pij,pj->pi", K, sq)
        if ss.size:
            try:
                L = np.linalg.cholesky(self._mat(ss))
                L2 = np.linalg.cholesky(self._mat(zs))
            except np.linalg.LinAlgError:
                return False
            U, sig, Vt = np.linalg.svd(np.swapaxes(L2, 1, 2) @ L)
            isq = 1.0 / np.sqrt(sig)
            # R = L V Σ^{-1/2}, R⁻¹ = Σ^{-1/2} Uᵀ L2ᵀ; W⁻ᵀ(X) = R⁻¹ X R⁻ᵀ
            Ri = (isq[:, :, None] * np.swapaxes(U, 1, 2)) @ np.swapaxes(L2, 1, 2)
            self._Ks[:] = (Ri[:, self._kr_I, self._kr_K] * Ri[:, self._kr_J, self._kr_L]
                           + Ri[:, self._kr_I, self._kr_L] * Ri[:, self._kr_J, self._kr_K]
                           ) * self._kr_C
            lam_s[:] = 0.0
            lam_s[:, self._ps_diag] = sig
            self._sig = sig
        return True

    def _apply_K(self, u: FloatArray, out: FloatArray, transpose: bool = False) -> FloatArray:
        """out = W⁻ᵀ u (or W⁻¹ u with transpose=True), cone by cone."""
        ul, uq, us = self._blocks(u)
        ol, oq, os_ = self._blocks(out)
        if ul.size:
            np.multiply(ul, self._Kl, out=ol)
        if uq.size:
            oq[:] = np.einsum("pji,pj->pi" if transpose else "pij,pj->pi", self._Kq, uq)
        if us.size:
            os_[:] = np.einsum("pji,pj->pi" if transpose else "pij,pj->pi", self._Ks, us)
        return out

    def _jordan(self, u: FloatArray, v: FloatArray) -> FloatArray:
        """u ∘ v (Jordan product of K, cone by cone)."""
        out = np.empty(self.m)
        ul, uq, us = self._blocks(u)
        vl, vq, vs = self._blocks(v)
        ol, oq, os_ = self._blocks(out)
        if ul.size:
            np.multiply(ul, vl, out=ol)
        if uq.size:
            oq[:, 0] = np.einsum("ij,ij->i", uq, vq)
            oq[:, 1:] = uq[:, :1] * vq[:, 1:] + vq[:, :1] * uq[:, 1:]
        if us.size:
            U, V = self._mat(us), self._mat(vs)
            UV = U @ V
            os_[:] = self._svec(0.5 * (UV + np.swapaxes(UV, 1, 2)))
        return out

    def _lam_solve(self, d: FloatArray) -> FloatArray:
        """λ \\ d: the u with λ ∘ u = d."""
        out = np.empty(self.m)
        ll, lq, ls = self._blocks(self._lam)
        dl, dq, ds = self._blocks(d)
        ol, oq, os_ = self._blocks(out)
        if dl.size:
            np.divide(dl, ll, out=ol)
        if dq.size:
            l0, l1 = lq[:, 0], lq[:, 1:]
            den = l0 * l0 - np.einsum("ij,ij->i", l1, l1)
            u0 = (l0 * dq[:, 0] - np.einsum("ij,ij->i", l1, dq[:, 1:])) / den
            oq[:, 0] = u0
            oq[:, 1:] = (dq[:, 1:] - u0[:, None] * l1) / l0[:, None]
        if ds.size:
            sig = self._sig
            os_[:] = ds * (2.0 / (sig[:, self._ps_rows] + sig[:, self._ps_cols]))
        return out

    def _max_step(self, dsz: FloatArray) -> float:
        """Largest α with λ + α Δ ∈ K for both rows of dsz (2, m) (scaled directions)."""
        ll, lq, ls = self._blocks(self._lam)
        c = self.cones
        worst = 0.0  # max over cones of −(smallest eigenvalue of λ^{-1/2}-scaled Δ)
        if ll.size:
            worst = max(worst, float((-dsz[:, :self._i1] / ll).max()))
        if lq.size:
            dq = dsz[:, self._i1:self._i2].reshape(2, c.n_soc, c.soc_dim)
            nl = np.sqrt(lq[:, 0] ** 2 - np.einsum("ij,ij->i", lq[:, 1:], lq[:, 1:]))
            lb = lq / nl[:, None]
            b0, b1 = lb[:, 0], lb[:, 1:]
            t1 = np.einsum("pj,kpj->kp", b1, dq[:, :, 1:])
            v0 = (b0 * dq[:, :, 0] - t1) / nl
            v1 = dq[:, :, 1:] + b1 * (t1 / (1.0 + b0) - dq[:, :, 0])[:, :, None]
            worst = max(worst, float((np.linalg.norm(v1, axis=2) / nl - v0).max()))
        if ls.size:
            ds_ = dsz[:, self._i2:].reshape(2, c.n_psd, c.psd_svec)
            isq = 1.0 / np.sqrt(self._sig)
            M = self._mat(ds_) * (isq[:, :, None] * isq[:, None, :])
            worst = max(worst, float(-np.linalg.eigvalsh(M)[..., 0].min()))
        return np.inf if worst <= 0.0 else 1.0 / worst

    def _normal(self, A: FloatArray, B: FloatArray) -> FloatArray:
        """B = W⁻ᵀ A (block by block) and the normal matrix H = BᵀB (or the builder's)."""
        c = self.cones
        i1, i2 = self._i1, self._i2
        if i1:
            np.multiply(A[:i1], self._Kl[:, None], out=B[:i1])
        if c.n_soc:
            np.matmul(self._Kq, A[i1:i2].reshape(c.n_soc, c.soc_dim, self.n),
                      out=B[i1:i2].reshape(c.n_soc, c.soc_dim, self.n))
        if c.n_psd:
            np.matmul(self._Ks, A[i2:].reshape(c.n_psd, c.psd_svec, self.n),
                      out=B[i2:].reshape(c.n_psd, c.psd_svec, self.n))
        if self.normal_builder is not None:
            return self.normal_builder(self._Kl, self._Kq, self._Ks)
        return B.T @ B

    # ------------------------------------------------------------------------------ solve

    def solve(self, c: FloatArray, A: FloatArray, b: FloatArray) -> Solution:
        """Solve ``min cᵀx s.t. Ax + s = b, s ∈ K`` (A dense (m, n), C-contiguous)."""
        n, m = self.n, self.m
        if A.shape != (m, n) or b.shape != (m,) or c.shape != (n,):
            raise ValueError(f"A, b, c: expected shapes ({m}, {n}), ({m},), ({n},), got "
                             f"{A.shape}, {b.shape}, {c.shape}")
        st = self.settings
        A = np.ascontiguousarray(A, dtype=float)
        e = self._e
        nu = self.nu
        # Initial point (as ECOS): x = argmin ‖Ax − b‖, s = b − Ax, z = −A(AᵀA)⁻¹c, shifted.
        H0 = A.T @ A
        reg = 1e-12 * max(1.0, float(np.abs(np.diag(H0)).max()))
        H0[np.diag_indices(n)] += reg
        F0, info = lapack.dpotrf(H0, lower=0, clean=0)
        if info != 0:
            return self._fail("numerical_error", 0)
        x = lapack.dpotrs(F0, A.T @ b, lower=0)[0]
        s = b - A @ x
        z = -(A @ lapack.dpotrs(F0, c, lower=0)[0])
        for v in (s, z):
            a = self._min_eig(v)
            if a <= 0.0 or not np.isfinite(a):
                v += (1.0 - min(a, 0.0)) * e if np.isfinite(a) else e
        tau = kappa = 1.0
        self._c_b = (c, b)
        self._A = A
        B = np.empty((m, n))
        nb = float(np.abs(b).max(initial=0.0))
        nc = float(np.abs(c).max(initial=0.0))
        frac = st.step_fraction
        it = 0
        while True:
            # residuals and termination
            Atz = A.T @ z
            Ax = A @ x
            rx = -Atz - c * tau
            rz = s + Ax - b * tau
            cx = float(c @ x)
            bz = float(b @ z)
            rt = kappa + cx + bz
            sz = float(s @ z)
            mu = (sz + tau * kappa) / (nu + 1)
            if not (np.isfinite(mu) and np.isfinite(rt)):
                return self._fail("numerical_error", it)
            nx = float(np.abs(x).max(initial=0.0)) / tau
            ns = float(np.abs(s).max(initial=0.0)) / tau
            nz = float(np.abs(z).max(initial=0.0)) / tau
            pres = float(np.abs(rz).max(initial=0.0)) / tau
            dres = float(np.abs(rx).max(initial=0.0)) / tau
            pcost, dcost = cx / tau, -bz / tau
            gap = abs(pcost - dcost)
            if _DEBUG:
                print(it, f'p {pres:.1e} d {dres:.1e} gap {gap:.1e} mu {mu:.1e} tau {tau:.1e} k {kappa:.1e} pc {pcost:.9g}')
            if (pres <= st.tol_feas * max(1.0, nb + nx + ns)
                    and dres <= st.tol_feas * max(1.0, nc + nx + nz)
                    and (gap <= st.tol_gap_abs
                         or gap <= st.tol_gap_rel * min(abs(pcost), abs(dcost)))):
                return Solution("optimal", x / tau, s / tau, z / tau, pcost, it)
            zn = float(np.abs(z).max(initial=0.0))
            if bz < 0.0 and zn > 0.0 and -bz / zn > st.tol_infeas \
                    and float(np.abs(Atz).max(initial=0.0)) <= st.tol_infeas * -bz:
                return Solution("infeasible", x / zn, s / zn, z / zn, np.nan, it)
            xn = float(np.abs(x).max(initial=0.0))
            if cx < 0.0 and xn > 0.0 and -cx / xn > st.tol_infeas \
                    and float(np.abs(Ax + s).max(initial=0.0)) <= st.tol_infeas * -cx:
                return Solution("unbounded", x / xn, s / xn, z / xn, np.nan, it)
            if it >= st.max_iter:
                return Solution("max_iterations", x / tau, s / tau, z / tau, pcost, it)
            it += 1
            # scaling, normal matrix, factorisation
            if not self._scaling(s, z):
                return self._fail("numerical_error", it)
            lam = self._lam
            H = self._normal(A, B)
            F, info = lapack.dpotrf(H, lower=0, clean=0)
            if info != 0:
                H[np.diag_indices(n)] += 1e-12 * max(1.0, float(np.abs(np.diag(H)).max()))
                F, info = lapack.dpotrf(H, lower=0, clean=0)
                if info != 0:
                    return self._fail("numerical_error", it)
            # constant system K [x2; z2] = [−c; b]
            bt = self._apply_K(b, np.empty(m))
            x2, q2, z2 = self._ksolve(F, A, B, -c, bt)
            den0 = float(c @ x2 + b @ z2)
            Krz = self._apply_K(rz, np.empty(m))
            # predictor (σ = 0): λ \ (λ∘λ) = λ, d_κ = τκ
            dx, q, dz, dtau = self._newton(F, B, rx, lam - Krz, -rt + kappa,
                                           x2, q2, z2, den0, tau, kappa)
            dsz = np.empty((2, m))
            np.subtract(-lam, q, out=dsz[0])
            dsz[1] = q
            dkappa = -kappa - kappa * dtau / tau
            a_aff = min(1.0, self._max_step(dsz), _ratio(tau, dtau), _ratio(kappa, dkappa))
            sigma = (1.0 - a_aff) ** 3
            # corrector
            ds_vec = self._jordan(lam, lam) + self._jordan(dsz[0], dsz[1]) - sigma * mu * e
            dk = tau * kappa + dtau * dkappa - sigma * mu
            w = self._lam_solve(ds_vec)
            g = 1.0 - sigma
            dx, q, dz, dtau = self._newton(F, B, g * rx, w - g * Krz, -g * rt + dk / tau,
                                           x2, q2, z2, den0, tau, kappa)
            np.subtract(-w, q, out=dsz[0])
            dsz[1] = q
            dkappa = (-dk - kappa * dtau) / tau
            alpha = min(1.0, frac * min(self._max_step(dsz), _ratio(tau, dtau),
                                        _ratio(kappa, dkappa)))
            if not alpha > 1e-12:
                return self._fail("numerical_error", it)
            ds = -g * rz - A @ dx + b * dtau
            x += alpha * dx
            s += alpha * ds
            z += alpha * dz
            tau += alpha * dtau
            kappa += alpha * dkappa

    def _newton(self, F: FloatArray, B: FloatArray, px: FloatArray, pzt: FloatArray,
                pt: float, x2: FloatArray, q2: FloatArray, z2: FloatArray, den0: float,
                tau: float, kappa: float
                ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Solve the reduced Newton system; returns (dx, W dz, dz, dτ)."""
        x1, q1, z1 = self._ksolve(F, self._A, B, px, pzt)
        cb = self._c_b
        dtau = (pt - float(cb[0] @ x1) - float(cb[1] @ z1)) / (den0 - kappa / tau)
        return x1 + dtau * x2, q1 + dtau * q2, z1 + dtau * z2, dtau

    def _ksolve(self, F: FloatArray, A: FloatArray, B: FloatArray, px: FloatArray,
                pzt: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Solve Aᵀz = px, Ax − (WᵀW) z = p_z given pzt = W⁻ᵀ p_z; returns (x, W z, z).

        One step of iterative refinement on the dual equation ``Aᵀz = px`` (the normal
        equations lose accuracy there as the scaling becomes ill-conditioned).
        """
        x = lapack.dpotrs(F, px + B.T @ pzt, lower=0)[0]
        q = B @ x - pzt
        z = self._apply_K(q, np.empty(self.m), transpose=True)
        for _ in range(self.refine):
            r = px - A.T @ z
            dx = lapack.dpotrs(F, r, lower=0)[0]
            dq = B @ dx
            x += dx
            q += dq
            z += self._apply_K(dq, np.empty(self.m), transpose=True)
        return x, q, z

    def _fail(self, status: str, it: int) -> Solution:
        nan = np.full(self.n, np.nan)
        return Solution(status, nan, np.full(self.m, np.nan), np.full(self.m, np.nan),
                        np.nan, it)


def _ratio(v: float, dv: float) -> float:
    return -v / dv if dv < 0.0 else np.inf
