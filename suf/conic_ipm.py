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
from scipy.linalg import blas, lapack

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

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
        self._t = t
        self._hl, self._hq, self._hs = c.nonneg > 0, c.n_soc > 0, c.n_psd > 0
        self._Iq = np.eye(max(dq - 1, 0))
        self._sig = np.ones((c.n_psd, ds))
        self._vcache: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._Kq = np.zeros((c.n_soc, dq, dq))
        self._Ks = np.zeros((c.n_psd, t, t))
        self._Kl = np.zeros(c.nonneg)
        self._lam = np.zeros(self.m)

    # ----------------------------------------------------------------------------- helpers

    def _views(self, v: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Cone blocks of v (..., m) or (m, r): views (nonneg, soc, psd)."""
        hit = self._vcache.get(id(v))
        if hit is not None:
            return hit
        c = self.cones
        i1, i2 = self._i1, self._i2
        if v.ndim == 2 and v.shape[0] == self.m:  # (m, r) column layout
            r = v.shape[1]
            return (v[:i1], v[i1:i2].reshape(c.n_soc, c.soc_dim, r),
                    v[i2:].reshape(c.n_psd, self._t, r))
        lead = v.shape[:-1]
        return (v[..., :i1], v[..., i1:i2].reshape(*lead, c.n_soc, c.soc_dim),
                v[..., i2:].reshape(*lead, c.n_psd, self._t))

    def _mat(self, u: FloatArray) -> FloatArray:
        """(…, t) svec → (…, d, d) symmetric matrices."""
        return u[..., self._ps_full] * self._ps_unscale

    def _svec(self, X: FloatArray) -> FloatArray:
        """(…, d, d) symmetric → (…, t) svec."""
        return X[..., self._ps_rows, self._ps_cols] * self._ps_scale

    def _min_eig(self, v: FloatArray) -> float:
        """Smallest 'eigenvalue' of v over all cones (v ∈ int K iff > 0)."""
        vl, vq, vs = self._views(v)
        out = np.inf
        if vl.size:
            out = min(out, float(vl.min()))
        if vq.size:
            out = min(out, float((vq[:, 0] - np.linalg.norm(vq[:, 1:], axis=1)).min()))
        if vs.size:
            out = min(out, float(np.linalg.eigvalsh(self._mat(vs))[:, 0].min()))
        return out

    def _scaling(self, v: FloatArray, KU: FloatArray) -> bool:
        """NT scaling from v = (s, z) (2, m): fills self._K* (= W⁻ᵀ) and self._lam.

        KU (m, 3) holds (b, rz, s) on entry and (W⁻ᵀb, W⁻ᵀrz, W⁻ᵀs) on exit.
        """
        vl, vq, vs = self._views(v)
        Ul, Uq, Us = self._views(KU)
        lam_l, lam_q, lam_s = self._views(self._lam)
        if self._hl:
            sl, zl = vl[0], vl[1]
            if sl.min() <= 0.0 or zl.min() <= 0.0:
                return False
            np.sqrt(zl / sl, out=self._Kl)
            Ul *= self._Kl[:, None]
            lam_l[:] = Ul[:, 2]
        if self._hq:
            n2 = vq[..., 0] ** 2 - (vq[..., 1:] ** 2).sum(-1)
            if n2.min() <= 0.0:
                return False
            nr = np.sqrt(n2)
            vb = vq / nr[..., None]
            sb, zb = vb[0], vb[1]
            gam = np.sqrt(0.5 + 0.5 * (sb * zb).sum(-1))
            wb = (sb + zb * self._J) / (2.0 * gam)[:, None]
            w0, w1 = wb[:, 0], wb[:, 1:]
            K = self._Kq
            # W⁻¹ = (1/η) [[w0, −w1ᵀ], [−w1, I + w1 w1ᵀ / (1 + w0)]],  η = (ns/nz)^{1/2}
            np.multiply(w1[:, :, None], (w1 / (1.0 + w0)[:, None])[:, None, :],
                        out=K[:, 1:, 1:])
            K[:, 1:, 1:] += self._Iq
            K[:, 0, 0] = w0
            K[:, 0, 1:] = -w1
            K[:, 1:, 0] = -w1
            K *= np.sqrt(nr[1] / nr[0])[:, None, None]
            Uq[:] = K @ Uq
            lam_q[:] = Uq[:, :, 2]
        if self._hs:
            try:
                L = np.linalg.cholesky(self._mat(vs))
            except np.linalg.LinAlgError:
                return False
            L1, L2t = L[0], np.swapaxes(L[1], 1, 2)
            U, sig, _ = np.linalg.svd(L2t @ L1)
            isq = 1.0 / np.sqrt(sig)
            # R⁻¹ = Σ^{-1/2} Uᵀ L2ᵀ (R = L1 V Σ^{-1/2}); W⁻ᵀ(X) = R⁻¹ X R⁻ᵀ; λ = svec(Σ)
            Ri = (isq[:, :, None] * np.swapaxes(U, 1, 2)) @ L2t
            a, bb = Ri[:, self._kr_I, self._kr_K], Ri[:, self._kr_J, self._kr_L]
            a2, b2 = Ri[:, self._kr_I, self._kr_L], Ri[:, self._kr_J, self._kr_K]
            np.multiply(a * bb + a2 * b2, self._kr_C, out=self._Ks)
            Us[:] = self._Ks @ Us
            lam_s[:] = 0.0
            lam_s[:, self._ps_diag] = sig
            self._sig = sig
        return True

    def _apply_KT(self, q: FloatArray) -> FloatArray:
        """W⁻¹ q for q (m,), cone by cone."""
        out = np.empty((self.m, 1))
        ql, qq, qs = self._views(q[:, None])
        ol, oq, os_ = self._views(out)
        if self._hl:
            np.multiply(ql, self._Kl[:, None], out=ol)
        if self._hq:
            np.matmul(self._Kq, qq, out=oq)  # SOC: W⁻¹ is symmetric
        if self._hs:
            np.matmul(np.swapaxes(self._Ks, 1, 2), qs, out=os_)
        return out[:, 0]

    def _lam_sq(self) -> FloatArray:
        """λ ∘ λ."""
        out = np.empty(self.m)
        ll, lq, _ = self._views(self._lam)
        ol, oq, os_ = self._views(out)
        if self._hl:
            np.multiply(ll, ll, out=ol)
        if self._hq:
            oq[:, 0] = (lq * lq).sum(-1)
            np.multiply(lq[:, 1:], 2.0 * lq[:, :1], out=oq[:, 1:])
        if self._hs:
            os_[:] = 0.0
            os_[:, self._ps_diag] = self._sig ** 2
        return out

    def _jordan(self, u: FloatArray, v: FloatArray) -> FloatArray:
        """The Jordan product u ∘ v of K, cone by cone."""
        out = np.empty(self.m)
        ul, uq, us = self._views(u)
        vl, vq, vs = self._views(v)
        ol, oq, os_ = self._views(out)
        if self._hl:
            np.multiply(ul, vl, out=ol)
        if self._hq:
            oq[:, 0] = (uq * vq).sum(-1)
            oq[:, 1:] = uq[:, :1] * vq[:, 1:] + vq[:, :1] * uq[:, 1:]
        if self._hs:
            UV = self._mat(us) @ self._mat(vs)
            os_[:] = self._svec(UV + np.swapaxes(UV, 1, 2)) * 0.5
        return out

    def _lam_solve(self, d: FloatArray) -> FloatArray:
        """The u with λ ∘ u = d (written λ / d)."""
        out = np.empty(self.m)
        ll, lq, _ = self._views(self._lam)
        dl, dq, ds = self._views(d)
        ol, oq, os_ = self._views(out)
        if self._hl:
            np.divide(dl, ll, out=ol)
        if self._hq:
            l0, l1 = lq[:, 0], lq[:, 1:]
            u0 = (l0 * dq[:, 0] - (l1 * dq[:, 1:]).sum(-1)) / self._lq_n2
            oq[:, 0] = u0
            np.divide(dq[:, 1:] - u0[:, None] * l1, l0[:, None], out=oq[:, 1:])
        if self._hs:
            np.multiply(ds, self._ps_linv, out=os_)
        return out

    def _prepare_lam(self) -> None:
        """Per-iteration quantities of λ used by the step length and by λ ∘ u = d."""
        if self._hq:
            lq = self._views(self._lam)[1]
            self._lq_n2 = lq[:, 0] ** 2 - (lq[:, 1:] ** 2).sum(-1)
            nl = np.sqrt(self._lq_n2)
            self._lq_nl = nl
            self._lq_bar = lq / nl[:, None]
        if self._hs:
            sig = self._sig
            self._ps_linv = 2.0 / (sig[:, self._ps_rows] + sig[:, self._ps_cols])
            isq = 1.0 / np.sqrt(sig)
            self._ps_isq2 = isq[:, :, None] * isq[:, None, :]

    def _max_step(self, dsz: FloatArray) -> float:
        """Largest α with λ + α Δ ∈ K for both rows of dsz (2, m) (scaled directions)."""
        worst = 0.0  # max over cones of −(smallest eigenvalue of the λ-relative Δ)
        dl, dq, ds = self._views(dsz)
        if self._hl:
            worst = max(worst, float((-dl / self._views(self._lam)[0]).max(initial=0.0)))
        if self._hq:
            # Lorentz boost taking λ̄ = λ/‖λ‖_J to e, applied to Δ/‖λ‖_J
            lb, nl = self._lq_bar, self._lq_nl
            b0, b1 = lb[:, 0], lb[:, 1:]
            t1 = (b1 * dq[..., 1:]).sum(-1)
            v0 = b0 * dq[..., 0] - t1
            v1 = dq[..., 1:] + b1 * (t1 / (1.0 + b0) - dq[..., 0])[..., None]
            worst = max(worst, float(((np.sqrt((v1 * v1).sum(-1)) - v0) / nl).max(initial=0.0)))
        if self._hs:
            M = self._mat(ds) * self._ps_isq2
            worst = max(worst, float(-np.linalg.eigvalsh(M)[..., 0].min()))
        return np.inf if worst <= 0.0 else 1.0 / worst

    def _normal(self, A: FloatArray, B: FloatArray) -> FloatArray:
        """B = W⁻ᵀ A (block by block) and the normal matrix H = BᵀB (or the builder's)."""
        Al, Aq, As = self._views(A)
        Bl, Bq, Bs = self._views(B)
        if self._hl:
            np.multiply(Al, self._Kl[:, None], out=Bl)
        if self._hq:
            np.matmul(self._Kq, Aq, out=Bq)
        if self._hs:
            np.matmul(self._Ks, As, out=Bs)
        if self.normal_builder is not None:
            return self.normal_builder(self._Kl, self._Kq, self._Ks)
        # upper triangle of BᵀB (B.T is Fortran-ordered: no copy); dpotrf reads only that
        return np.asarray(blas.dsyrk(1.0, B.T))

    def _ksolve(self, F: FloatArray, B: FloatArray, Px: FloatArray, Pzt: FloatArray,
                refine: bool) -> tuple[FloatArray, FloatArray]:
        """Solve ``Aᵀz = px, Ax − (WᵀW) z = p_z`` for the columns of Px, Pzt = W⁻ᵀ p_z.

        Returns (X, Q) with Q = W z (so z = W⁻¹ Q and Aᵀz = BᵀQ). ``refine``: one step of
        iterative refinement on ``Aᵀz = px`` (the normal equations lose accuracy there as
        the scaling becomes ill-conditioned).
        """
        X = lapack.dpotrs(F, Px + B.T @ Pzt, lower=0)[0]
        Q = B @ X - Pzt
        if refine:
            dX = lapack.dpotrs(F, Px - B.T @ Q, lower=0)[0]
            X += dX
            Q += B @ dX
        return X, Q

    # ------------------------------------------------------------------------------ solve

    def solve(self, c: FloatArray, A: FloatArray, b: FloatArray) -> Solution:
        """Solve ``min cᵀx s.t. Ax + s = b, s ∈ K`` (A dense (m, n))."""
        n, m = self.n, self.m
        if A.shape != (m, n) or b.shape != (m,) or c.shape != (n,):
            raise ValueError(f"A, b, c: expected shapes ({m}, {n}), ({m},), ({n},), got "
                             f"{A.shape}, {b.shape}, {c.shape}")
        A = np.ascontiguousarray(A, dtype=float)
        b = np.ascontiguousarray(b, dtype=float)
        c = np.ascontiguousarray(c, dtype=float)
        e = self._e
        # Initial point (as ECOS): x = argmin ‖Ax − b‖, s = b − Ax, z = −A(AᵀA)⁻¹c, shifted
        # into the cone interior.
        H0 = A.T @ A
        H0[np.diag_indices(n)] += 1e-12 * max(1.0, float(np.abs(np.diag(H0)).max(initial=0.0)))
        F0, info = lapack.dpotrf(H0, lower=0, clean=0)
        if info != 0:
            return self._fail("numerical_error", 0)
        X0 = lapack.dpotrs(F0, np.column_stack([A.T @ b, c]), lower=0)[0]
        x = X0[:, 0].copy()
        v = np.empty((2, m))
        s, z = v[0], v[1]
        s[:] = b - A @ x
        z[:] = -(A @ X0[:, 1])
        for w in (s, z):
            a = self._min_eig(w)
            if not np.isfinite(a):
                w[:] = e
            elif a <= 0.0:
                w += (1.0 - a) * e
        B = np.empty((m, n))
        KU = np.empty((m, 3))
        dsz = np.empty((2, m))
        # views of the arrays that live through the whole solve (ids stay unique meanwhile)
        self._vcache = {}
        self._vcache = {id(a): self._views(a) for a in (v, B, KU, dsz, A, self._lam)}
        try:
            return self._loop(A, b, c, x, v, B, KU, dsz)
        finally:
            self._vcache = {}

    def _loop(self, A: FloatArray, b: FloatArray, c: FloatArray, x: FloatArray,
              v: FloatArray, B: FloatArray, KU: FloatArray, dsz: FloatArray) -> Solution:
        """The interior-point iterations from the initial point (x, v = (s, z))."""
        st = self.settings
        n = self.n
        e = self._e
        nu = self.nu
        s, z = v[0], v[1]
        tau = kappa = 1.0
        nb = float(np.abs(b).max(initial=0.0))
        nc = float(np.abs(c).max(initial=0.0))
        frac = st.step_fraction
        mu0 = np.inf
        it = 0
        while True:
            # residuals and termination
            Ax = A @ x
            rz = s + Ax - b * tau
            cx = float(c @ x)
            bz = float(b @ z)
            rt = kappa + cx + bz
            mu = (float(s @ z) + tau * kappa) / (nu + 1)
            if not (np.isfinite(mu) and np.isfinite(rt)):
                return self._fail("numerical_error", it)
            mu0 = min(mu0, mu) if it == 0 else mu0
            Atz = A.T @ z
            rx = -Atz - c * tau
            pcost, dcost = cx / tau, -bz / tau
            gap = abs(pcost - dcost)
            if gap <= st.tol_gap_abs or gap <= st.tol_gap_rel * min(abs(pcost), abs(dcost)):
                nx = float(np.abs(x).max(initial=0.0)) / tau
                pres = float(np.abs(rz).max(initial=0.0)) / tau
                dres = float(np.abs(rx).max(initial=0.0)) / tau
                ns = float(np.abs(s).max(initial=0.0)) / tau
                nz = float(np.abs(z).max(initial=0.0)) / tau
                if (pres <= st.tol_feas * max(1.0, nb + nx + ns)
                        and dres <= st.tol_feas * max(1.0, nc + nx + nz)):
                    return Solution("optimal", x / tau, s / tau, z / tau, pcost, it)
            if kappa >= tau * 1e-3:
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
            refine = mu < 1e-5 * mu0
            # scaling, normal matrix, factorisation
            KU[:, 0] = b
            KU[:, 1] = rz
            KU[:, 2] = s
            if not self._scaling(v, KU):
                return self._fail("numerical_error", it)
            self._prepare_lam()
            lam = self._lam
            bt, Krz = KU[:, 0], KU[:, 1]
            H = self._normal(A, B)
            F, info = lapack.dpotrf(H, lower=0, clean=0)
            if info != 0:
                H[np.diag_indices(n)] += 1e-12 * max(1.0, float(np.abs(np.diag(H)).max()))
                F, info = lapack.dpotrf(H, lower=0, clean=0)
                if info != 0:
                    return self._fail("numerical_error", it)
            # constant system K [x2; z2] = [−c; b] and the predictor (σ = 0) together:
            # λ \ (λ∘λ) = λ, d_κ = τκ.
            X, Q = self._ksolve(F, B, np.column_stack([-c, rx]),
                                np.column_stack([bt, lam - Krz]), refine)
            x2, q2 = X[:, 0], Q[:, 0]
            den = float(c @ x2 + bt @ q2) - kappa / tau
            dtau = (-rt + kappa - float(c @ X[:, 1]) - float(bt @ Q[:, 1])) / den
            q = Q[:, 1] + dtau * q2
            np.subtract(-lam, q, out=dsz[0])
            dsz[1] = q
            dkappa = -kappa - kappa * dtau / tau
            a_aff = min(1.0, self._max_step(dsz), _ratio(tau, dtau), _ratio(kappa, dkappa))
            sigma = (1.0 - a_aff) ** 3
            # corrector
            dvec = self._lam_sq() + self._jordan(dsz[0], dsz[1])
            dvec -= (sigma * mu) * e
            dk = tau * kappa + dtau * dkappa - sigma * mu
            w = self._lam_solve(dvec)
            g = 1.0 - sigma
            X, Q = self._ksolve(F, B, (g * rx)[:, None], (w - g * Krz)[:, None], refine)
            x1, q1 = X[:, 0], Q[:, 0]
            dtau = (-g * rt + dk / tau - float(c @ x1) - float(bt @ q1)) / den
            dx = x1 + dtau * x2
            q = q1 + dtau * q2
            np.subtract(-w, q, out=dsz[0])
            dsz[1] = q
            dkappa = (-dk - kappa * dtau) / tau
            alpha = min(1.0, frac * min(self._max_step(dsz), _ratio(tau, dtau),
                                        _ratio(kappa, dkappa)))
            if not alpha > 1e-12:
                return self._fail("numerical_error", it)
            dz = self._apply_KT(q)
            ds = b * dtau - g * rz - A @ dx
            x += alpha * dx
            s += alpha * ds
            z += alpha * dz
            tau += alpha * dtau
            kappa += alpha * dkappa

    def _fail(self, status: str, it: int) -> Solution:
        nan = np.full(self.n, np.nan)
        return Solution(status, nan, np.full(self.m, np.nan), np.full(self.m, np.nan),
                        np.nan, it)


def _ratio(v: float, dv: float) -> float:
    return -v / dv if dv < 0.0 else np.inf
