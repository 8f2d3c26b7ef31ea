"""The conic interior-point method of :mod:`suf.conic_ipm`, compiled with numba.

Same problem form, method, statuses and stopping criteria as :class:`suf.conic_ipm.ConicIPM`
(that module is the readable reference and the tests check that both agree)::

    minimise cᵀx  subject to  A x + s = b,  s ∈ K = R₊^{m0} × SOC(d_q)^{p_q} × PSD(d_s)^{p_s}

with the rows of ``A`` in cone order and PSD cones in svec (upper triangle column by column,
off-diagonal × √2, Clarabel's ``PSDTriangleConeT``). A whole solve — initial point, every
iteration, termination — is one call into compiled code (:func:`_ipm`); there is no Python in
the loop and one LAPACK call per iteration (``dpotrf`` on the lower triangle of the normal
matrix, in place, through numba's own LAPACK binding; run with one OpenBLAS thread,
:func:`suf.blas.limit_blas_threads`); the cone operations on the small blocks are
hand-written (Cholesky, one-sided Jacobi SVD for the Nesterov–Todd scaling of PSD blocks,
Jacobi eigenvalues with a Gershgorin / Cholesky pre-test for the step length).

``A`` is given in two parts that are added (:class:`SparseRows` + optional :class:`KronPart`):

* ``rest``: any sparse matrix in CSR form (a dense ``A`` is converted to it by
  :meth:`ConicNB.solve`);
* ``kron``: rows of the cone blocks of one kind (all SOC or all PSD blocks) that have the
  Kronecker form ``A_i[r, cols[e, l]] = S[r, e] · a[i, l]`` — block ``i`` of ``t`` rows, a
  constant ``t × E`` pattern ``S`` and one vector ``a_i ∈ R^k`` per block. The SUF programs
  (:mod:`suf.robust`) are of this form: the control-law coefficients ``(z0, Ṽ, W)`` enter row
  ``i`` through the null-space row ``a_zi``. The normal matrix of that part is then
  ``Σ_i (Sᵀ G_i S) ⊗ a_i a_iᵀ`` (``G_i = W_i⁻¹ W_i⁻ᵀ`` the block's scaling), one small
  matrix product per iteration instead of an ``m × n × n`` product.

Layout inside the kernel (invisible to the caller): the variables are permuted so that the
Kronecker columns come last, slot by slot (``off + e k + l``; ``cols`` must name distinct
columns), ``S`` is kept by columns (the SUF patterns have one nonzero per column), only the
lower triangle of the normal matrix is formed — its Kronecker block from the E(E+1)/2 (10
for the affine program) unique entries of each ``Sᵀ G_i S`` and the k(k+1)/2 products
``a_il a_il'``, accumulated four blocks at a time — and the mat-vecs of the Kronecker part
run over all blocks at once (inner loops over the blocks, contiguous). Compiled with the
fastmath flags ``reassoc`` and ``contract`` only (sums may be reordered and fused; NaN and
infinity semantics are kept, so the non-finite checks still work).

Robustness over the reference (which stalled on some quadratic programs, see
:data:`REGULARISATION`): the normal matrix gets a static diagonal regularisation relative to
its largest diagonal entry, and every Newton solve is followed by iterative refinement on the
unregularised system, so the regularisation does not change the answer.

JIT compile time: the first call in a process compiles (or loads from numba's on-disk cache,
``cache=True``); :func:`warmup` does that on a tiny program and returns the seconds it took.
The SUF solvers call it in their constructor, so no solve pays it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit, types
from numba.np.linalg import _LAPACK, ensure_lapack

from suf.conic_ipm import STATUSES, Cones, Settings, Solution

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Static regularisation of the normal matrix, relative to max(1, its largest diagonal).
REGULARISATION = 1e-13
#: Iterative-refinement steps after each Newton solve (on the unregularised system).
REFINE_STEPS = 1

# LAPACK dpotrf through numba's own binding (the one np.linalg.cholesky uses), called in
# place: no copy of the matrix and no zeroing of the other triangle.
ensure_lapack()
_potrf = _LAPACK().numba_xxpotrf(types.float64)
_KIND_D = ord("d")
_UPPER = ord("U")

_jit = njit(cache=True, fastmath={"reassoc", "contract"}, nogil=True)


@dataclass(frozen=True)
class SparseRows:
    """A sparse (m, n) matrix in CSR form (row pointer, column indices, values)."""

    indptr: IntArray
    indices: IntArray
    data: FloatArray

    @staticmethod
    def from_dense(A: FloatArray) -> SparseRows:
        """The nonzeros of a dense matrix, row by row."""
        r, c = np.nonzero(A)
        indptr = np.zeros(A.shape[0] + 1, dtype=np.int64)
        np.cumsum(np.bincount(r, minlength=A.shape[0]), out=indptr[1:])
        return SparseRows(indptr, c.astype(np.int64), np.ascontiguousarray(A[r, c],
                                                                           dtype=float))


@dataclass(frozen=True)
class KronPart:
    """Kronecker-structured rows of the SOC (``kind="soc"``) or PSD (``"psd"``) blocks.

    Block ``i`` (of that kind, ``t`` rows) gets ``A_i[r, cols[e, l]] += S[r, e] · a[i, l]``.

    Attributes:
        kind: ``"soc"`` or ``"psd"``.
        S: (t, E) pattern, the same for every block.
        cols: (E, k) column of slot ``e`` and coefficient ``l`` (distinct columns).
        a: (p, k) coefficients, one row per block (p = number of blocks of that kind).
    """

    kind: str
    S: FloatArray
    cols: IntArray
    a: FloatArray


def dense_matrix(cones: Cones, n: int, rest: SparseRows, kron: KronPart | None = None
                 ) -> FloatArray:
    """The dense (m, n) matrix ``A = rest + kron`` (a numpy reference, for checks)."""
    m = cones.m
    A = np.zeros((m, n))
    rows = np.repeat(np.arange(m), np.diff(rest.indptr))
    np.add.at(A, (rows, rest.indices), rest.data)
    if kron is not None:
        t, koff = ((cones.soc_dim, cones.nonneg) if kron.kind == "soc"
                   else (cones.psd_svec, cones.nonneg + cones.soc_dim * cones.n_soc))
        for i in range(kron.a.shape[0]):
            rows_i = koff + i * t + np.arange(t)
            for e in range(kron.S.shape[1]):
                np.add.at(A, (rows_i[:, None], kron.cols[e][None, :]),
                          np.outer(kron.S[:, e], kron.a[i]))
    return A


# =================================================================== small dense kernels


@_jit
def _chol_small(M: Any, L: Any) -> bool:  # pragma: no cover - compiled
    """L = lower Cholesky factor of the d × d symmetric M; False if not positive definite."""
    d = M.shape[0]
    for j in range(d):
        acc = M[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 0.0:
            return False
        ljj = np.sqrt(acc)
        L[j, j] = ljj
        for i in range(j + 1, d):
            acc = M[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / ljj
        for i in range(j):
            L[i, j] = 0.0
    return True


@_jit
def _rotate_columns(A: Any, p: int, q: int, cs: float, sn: float) -> None:  # pragma: no cover
    """Apply the plane rotation (cs, sn) to columns p and q of A (in place)."""
    for i in range(A.shape[0]):
        ap = A[i, p]
        aq = A[i, q]
        A[i, p] = cs * ap - sn * aq
        A[i, q] = sn * ap + cs * aq


@_jit
def _svd_small(W: Any, U: Any, sig: Any) -> None:  # pragma: no cover - compiled
    """One-sided Jacobi SVD: W (d × d, overwritten) = U diag(sig) Vᵀ (V not formed)."""
    d = W.shape[0]
    for _sweep in range(30):
        rotated = False
        for p in range(d - 1):
            for q in range(p + 1, d):
                al = 0.0
                be = 0.0
                ga = 0.0
                for i in range(d):
                    al += W[i, p] * W[i, p]
                    be += W[i, q] * W[i, q]
                    ga += W[i, p] * W[i, q]
                if abs(ga) <= 1e-15 * np.sqrt(al * be) or ga == 0.0:
                    continue
                rotated = True
                zeta = (be - al) / (2.0 * ga)
                tt = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / np.sqrt(1.0 + tt * tt)
                sn = cs * tt
                _rotate_columns(W, p, q, cs, sn)
        if not rotated:
            break
    for j in range(d):
        acc = 0.0
        for i in range(d):
            acc += W[i, j] * W[i, j]
        sj = np.sqrt(acc)
        sig[j] = sj
        for i in range(d):
            U[i, j] = W[i, j] / sj if sj > 0.0 else (1.0 if i == j else 0.0)


@_jit
def _min_eig_small(M: Any) -> float:  # pragma: no cover - compiled
    """Smallest eigenvalue of the symmetric d × d M (cyclic Jacobi; M is overwritten)."""
    d = M.shape[0]
    for _sweep in range(30):
        off = 0.0
        dia = 0.0
        for p in range(d):
            dia += M[p, p] * M[p, p]
            for q in range(p + 1, d):
                off += M[p, q] * M[p, q]
        if off <= 1e-30 * dia or off == 0.0:
            break
        for p in range(d - 1):
            for q in range(p + 1, d):
                apq = M[p, q]
                if abs(apq) <= 1e-17 * (abs(M[p, p]) + abs(M[q, q])) or apq == 0.0:
                    continue
                theta = (M[q, q] - M[p, p]) / (2.0 * apq)
                tt = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                cs = 1.0 / np.sqrt(tt * tt + 1.0)
                sn = tt * cs
                _rotate_columns(M, p, q, cs, sn)
                for k in range(d):
                    mpk = M[p, k]
                    mqk = M[q, k]
                    M[p, k] = cs * mpk - sn * mqk
                    M[q, k] = sn * mpk + cs * mqk
    out = M[0, 0]
    for p in range(1, d):
        out = min(out, M[p, p])
    return out


@_jit
def _mat(u: Any, o: int, full: Any, unscale: Any, X: Any) -> None:  # pragma: no cover
    """X = mat(u[o:o+t]) (d × d symmetric)."""
    d = X.shape[0]
    for i in range(d):
        for j in range(d):
            X[i, j] = u[o + full[i, j]] * unscale[i, j]


# ======================================================================== the problem data


@_jit
def _matvec(x: Any, out: Any, rp: Any, rc: Any, rv: Any, kind: int, koff: int, kt: int,
            sptr: Any, srow: Any, sval: Any, kaT: Any, off: int, Y: Any
            ) -> None:  # pragma: no cover - compiled
    """A x into out (rest part, then the Kronecker rows; x in the internal column order).

    Kronecker part: ``Y[e, i] = a_i · x_e`` (``x_e`` slot e's k variables) for all blocks at
    once (inner loops over the blocks, ``kaT`` = aᵀ), then row ``o_i + r`` gets
    ``Σ_e S[r, e] Y[e, i]``.
    """
    m = out.shape[0]
    for r in range(m):
        acc = 0.0
        for p in range(rp[r], rp[r + 1]):
            acc += rv[p] * x[rc[p]]
        out[r] = acc
    if kind == 0:
        return
    k, nb = kaT.shape
    E = sptr.shape[0] - 1
    for e in range(E):
        base = off + e * k
        for i in range(nb):
            Y[e, i] = 0.0
        lc = 0
        while lc + 3 < k:
            x0 = x[base + lc]
            x1 = x[base + lc + 1]
            x2 = x[base + lc + 2]
            x3 = x[base + lc + 3]
            for i in range(nb):
                Y[e, i] += (x0 * kaT[lc, i] + x1 * kaT[lc + 1, i]) \
                    + (x2 * kaT[lc + 2, i] + x3 * kaT[lc + 3, i])
            lc += 4
        while lc < k:
            x0 = x[base + lc]
            for i in range(nb):
                Y[e, i] += x0 * kaT[lc, i]
            lc += 1
        for p in range(sptr[e], sptr[e + 1]):
            o = koff + srow[p]
            v = sval[p]
            for i in range(nb):
                out[o + i * kt] += v * Y[e, i]


@_jit
def _rmatvec(y: Any, out: Any, rp: Any, rc: Any, rv: Any, kind: int, koff: int, kt: int,
             sptr: Any, srow: Any, sval: Any, kaT: Any, off: int, Y: Any
             ) -> None:  # pragma: no cover - compiled
    """Aᵀ y into out (internal column order; Y (E, blocks) work array)."""
    out[:] = 0.0
    m = y.shape[0]
    for r in range(m):
        yr = y[r]
        if yr != 0.0:
            for p in range(rp[r], rp[r + 1]):
                out[rc[p]] += rv[p] * yr
    if kind == 0:
        return
    k, nb = kaT.shape
    E = sptr.shape[0] - 1
    for e in range(E):
        for i in range(nb):
            Y[e, i] = 0.0
        for p in range(sptr[e], sptr[e + 1]):
            o = koff + srow[p]
            v = sval[p]
            for i in range(nb):
                Y[e, i] += v * y[o + i * kt]
        base = off + e * k
        for lc in range(k):
            acc = 0.0
            for i in range(nb):
                acc += Y[e, i] * kaT[lc, i]
            out[base + lc] += acc


@_jit
def _normal(H: Any, Gl: Any, Gq: Any, Gs: Any, m0: int, dq: int, pq: int, t: int, ps: int,
            rp: Any, rc: Any, rv: Any, kind: int, sptr: Any, srow: Any, sval: Any, ka: Any,
            off: int, kP: Any, ksym: Any, MT: Any, T: Any, Cr: Any, used: Any, glist: Any,
            w: Any, mark: Any, touched: Any) -> None:  # pragma: no cover - compiled
    """Lower triangle of H = Σ_blocks A_blkᵀ G_blk A_blk (G = the block scalings' KᵀK).

    The upper triangle is left zero (the factorisation reads only the lower one). Columns in
    the internal order: the Kronecker variables last, slot by slot (``off + e k + l``).
    """
    H[:, :] = 0.0
    # rest part: nonnegative rows (1 × 1 blocks), SOC blocks, PSD blocks
    for r in range(m0):
        g = Gl[r]
        for p1 in range(rp[r], rp[r + 1]):
            v1 = g * rv[p1]
            c1 = rc[p1]
            for p2 in range(rp[r], rp[r + 1]):
                c2 = rc[p2]
                if c2 <= c1:
                    H[c1, c2] += v1 * rv[p2]
    for blk in range(pq + ps):
        if blk < pq:
            o = m0 + blk * dq
            tb = dq
        else:
            o = m0 + pq * dq + (blk - pq) * t
            tb = t
        for r1 in range(tb):
            for p1 in range(rp[o + r1], rp[o + r1 + 1]):
                c1 = rc[p1]
                v1 = rv[p1]
                for r2 in range(tb):
                    g = Gq[blk, r1, r2] if blk < pq else Gs[blk - pq, r1, r2]
                    g *= v1
                    for p2 in range(rp[o + r2], rp[o + r2 + 1]):
                        c2 = rc[p2]
                        if c2 <= c1:
                            H[c1, c2] += g * rv[p2]
    if kind == 0:
        return
    nb, k = ka.shape
    E = sptr.shape[0] - 1
    kt = t if kind == 2 else dq
    koff = m0 if kind == 1 else m0 + pq * dq
    nused = 0
    for i in range(nb):
        # MT[(e ≥ f), i] = (Sᵀ G_i S)[e, f] (S sparse by columns)
        q = 0
        for e in range(E):
            for f in range(e + 1):
                acc = 0.0
                for pe in range(sptr[e], sptr[e + 1]):
                    re = srow[pe]
                    for pf in range(sptr[f], sptr[f + 1]):
                        g = Gq[i, re, srow[pf]] if kind == 1 else Gs[i, re, srow[pf]]
                        acc += sval[pe] * g * sval[pf]
                MT[q, i] = acc
                q += 1
        # cross terms with the rest part's nonzeros in this block: w[u, e] = (Sᵀ G_i u_g)[e]
        # per rest column g (slot u, u_g its entries in the block's rows), then Cr[u, e k + l]
        # accumulates w[u, e] a_il over the blocks
        o = koff + i * kt
        nt = 0
        for r in range(kt):
            for p1 in range(rp[o + r], rp[o + r + 1]):
                g1 = rc[p1]
                if used[g1] < 0:
                    used[g1] = nused
                    glist[nused] = g1
                    Cr[nused, :] = 0.0
                    mark[nused] = -1
                    nused += 1
                u = used[g1]
                if mark[u] != i:
                    mark[u] = i
                    touched[nt] = u
                    nt += 1
                    for e in range(E):
                        w[u, e] = 0.0
                v1 = rv[p1]
                for e in range(E):
                    acc = 0.0
                    for pe in range(sptr[e], sptr[e + 1]):
                        g = Gq[i, srow[pe], r] if kind == 1 else Gs[i, srow[pe], r]
                        acc += sval[pe] * g
                    w[u, e] += v1 * acc
        for tt in range(nt):
            u = touched[tt]
            for e in range(E):
                we = w[u, e]
                if we != 0.0:
                    base = e * k
                    for lc in range(k):
                        Cr[u, base + lc] += we * ka[i, lc]
    for u in range(nused):
        g1 = glist[u]
        used[g1] = -1
        for j in range(E * k):
            val = Cr[u, j]
            c2 = off + j
            if c2 > g1:
                H[c2, g1] += val
            elif c2 < g1:
                H[g1, c2] += val
            else:
                H[g1, g1] += 2.0 * val
    # Kronecker × Kronecker: T[(e ≥ f), (l ≤ l')] = Σ_i MT[(e, f), i] a_il a_il', four
    # blocks at a time (one load and store of T per four products)
    nq, nsym = T.shape
    T[:, :] = 0.0
    i = 0
    while i + 3 < nb:
        for q in range(nq):
            m_0 = MT[q, i]
            m_1 = MT[q, i + 1]
            m_2 = MT[q, i + 2]
            m_3 = MT[q, i + 3]
            for j in range(nsym):
                T[q, j] += (m_0 * kP[i, j] + m_1 * kP[i + 1, j]) \
                    + (m_2 * kP[i + 2, j] + m_3 * kP[i + 3, j])
        i += 4
    while i < nb:
        for q in range(nq):
            m_0 = MT[q, i]
            for j in range(nsym):
                T[q, j] += m_0 * kP[i, j]
        i += 1
    q = 0
    for e in range(E):
        for f in range(e + 1):
            for lc in range(k):
                row = off + e * k + lc
                col = off + f * k
                lmax = lc + 1 if e == f else k
                for l2 in range(lmax):
                    H[row, col + l2] += T[q, ksym[lc, l2]]
            q += 1


@_jit
def _chol_solve(L: Any, r: Any, out: Any) -> None:  # pragma: no cover - compiled
    """(L Lᵀ)⁻¹ r into out, L the lower factor of :func:`_factor` (C order)."""
    n = r.shape[0]
    for i in range(n):  # L y = r (dot products on rows of L, 4 partial sums)
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        a3 = 0.0
        j = 0
        while j + 3 < i:
            a0 += L[i, j] * out[j]
            a1 += L[i, j + 1] * out[j + 1]
            a2 += L[i, j + 2] * out[j + 2]
            a3 += L[i, j + 3] * out[j + 3]
            j += 4
        while j < i:
            a0 += L[i, j] * out[j]
            j += 1
        out[i] = (r[i] - ((a0 + a1) + (a2 + a3))) / L[i, i]
    for k in range(n - 1, -1, -1):  # Lᵀ x = y (axpy on rows of L)
        xk = out[k] / L[k, k]
        out[k] = xk
        for i in range(k):
            out[i] -= xk * L[k, i]


# ============================================================================ cone algebra


@_jit
def _min_eig(v: Any, m0: int, dq: int, pq: int, ds: int, ps: int, full: Any, unscale: Any,
             X: Any) -> float:  # pragma: no cover - compiled
    """Smallest 'eigenvalue' of v over all cones (inf if K is empty)."""
    out = np.inf
    for r in range(m0):
        out = min(out, v[r])
    for i in range(pq):
        o = m0 + i * dq
        acc = 0.0
        for j in range(1, dq):
            acc += v[o + j] * v[o + j]
        out = min(out, v[o] - np.sqrt(acc))
    t = ds * (ds + 1) // 2
    for i in range(ps):
        _mat(v, m0 + pq * dq + i * t, full, unscale, X)
        out = min(out, _min_eig_small(X))
    return out


@_jit
def _scaling(s: Any, z: Any, m0: int, dq: int, pq: int, ds: int, ps: int, rows: Any,
             cols: Any, full: Any, unscale: Any, scl: Any, Kl: Any, Kq: Any, Ks: Any,
             lam: Any, sig: Any, X1: Any, X2: Any, L1: Any, L2: Any, Mw: Any,
             U: Any, Ri: Any) -> bool:  # pragma: no cover - compiled
    """NT scaling at (s, z): Kl, Kq, Ks (= W⁻ᵀ per block), λ = W⁻ᵀ s, sig (PSD λ)."""
    for r in range(m0):
        if not (s[r] > 0.0 and z[r] > 0.0):
            return False
        Kl[r] = np.sqrt(z[r] / s[r])
        lam[r] = Kl[r] * s[r]
    for i in range(pq):
        o = m0 + i * dq
        ns2 = s[o] * s[o]
        nz2 = z[o] * z[o]
        for j in range(1, dq):
            ns2 -= s[o + j] * s[o + j]
            nz2 -= z[o + j] * z[o + j]
        if not (ns2 > 0.0 and nz2 > 0.0):
            return False
        ns = np.sqrt(ns2)
        nz = np.sqrt(nz2)
        dot = 0.0
        for j in range(dq):
            dot += (s[o + j] / ns) * (z[o + j] / nz)
        gam = np.sqrt(0.5 + 0.5 * dot)
        w0 = (s[o] / ns + z[o] / nz) / (2.0 * gam)
        eta = np.sqrt(nz / ns)
        K = Kq[i]
        K[0, 0] = w0 * eta
        for j in range(1, dq):
            wj = (s[o + j] / ns - z[o + j] / nz) / (2.0 * gam)
            K[0, j] = -wj * eta
            K[j, 0] = -wj * eta
        for j in range(1, dq):
            wj = -K[0, j] / eta
            for lc in range(1, dq):
                wl = -K[0, lc] / eta
                K[j, lc] = eta * ((1.0 if j == lc else 0.0) + wj * wl / (1.0 + w0))
        for j in range(dq):
            acc = 0.0
            for lc in range(dq):
                acc += K[j, lc] * s[o + lc]
            lam[o + j] = acc
    t = ds * (ds + 1) // 2
    for i in range(ps):
        o = m0 + pq * dq + i * t
        _mat(s, o, full, unscale, X1)
        _mat(z, o, full, unscale, X2)
        if not _chol_small(X1, L1):
            return False
        if not _chol_small(X2, L2):
            return False
        # Mw = L2ᵀ L1 = U Σ Vᵀ; R⁻¹ = Σ^{-1/2} Uᵀ L2ᵀ; W⁻ᵀ(X) = R⁻¹ X R⁻ᵀ; λ = svec(Σ)
        for a in range(ds):
            for bb in range(ds):
                acc = 0.0
                for kk in range(ds):
                    acc += L2[kk, a] * L1[kk, bb]
                Mw[a, bb] = acc
        _svd_small(Mw, U, sig[i])
        for a in range(ds):
            isq = 1.0 / np.sqrt(sig[i, a])
            for bb in range(ds):
                acc = 0.0
                for kk in range(ds):
                    acc += U[kk, a] * L2[bb, kk]
                Ri[a, bb] = isq * acc
        for a in range(t):
            ia = rows[a]
            ja = cols[a]
            for bb in range(t):
                kb = rows[bb]
                lb = cols[bb]
                Ks[i, a, bb] = 0.5 * scl[a] * scl[bb] * (Ri[ia, kb] * Ri[ja, lb]
                                                        + Ri[ia, lb] * Ri[ja, kb])
        for a in range(t):
            lam[o + a] = 0.0
        for a in range(ds):
            lam[o + full[a, a]] = sig[i, a]
    return True


@_jit
def _apply_K(v: Any, out: Any, trans: bool, m0: int, dq: int, pq: int, t: int, ps: int,
             Kl: Any, Kq: Any, Ks: Any) -> None:  # pragma: no cover - compiled
    """W⁻ᵀ v (trans=False) or W⁻¹ v (trans=True) into out, block by block."""
    for r in range(m0):
        out[r] = Kl[r] * v[r]
    for i in range(pq):
        o = m0 + i * dq
        for j in range(dq):
            acc = 0.0
            for lc in range(dq):
                acc += Kq[i, j, lc] * v[o + lc]
            out[o + j] = acc
    o0 = m0 + pq * dq
    for i in range(ps):
        o = o0 + i * t
        for j in range(t):
            acc = 0.0
            if trans:
                for lc in range(t):
                    acc += Ks[i, lc, j] * v[o + lc]
            else:
                for lc in range(t):
                    acc += Ks[i, j, lc] * v[o + lc]
            out[o + j] = acc


@_jit
def _gram(m0: int, dq: int, pq: int, t: int, ps: int, Kl: Any, Kq: Any, Ks: Any, Gl: Any,
          Gq: Any, Gs: Any) -> None:  # pragma: no cover - compiled
    """G = KᵀK per block (K = W⁻ᵀ)."""
    for r in range(m0):
        Gl[r] = Kl[r] * Kl[r]
    for i in range(pq):
        for a in range(dq):
            for bb in range(dq):
                acc = 0.0
                for kk in range(dq):
                    acc += Kq[i, kk, a] * Kq[i, kk, bb]
                Gq[i, a, bb] = acc
    for i in range(ps):
        for a in range(t):
            for bb in range(a, t):
                acc = 0.0
                for kk in range(t):
                    acc += Ks[i, kk, a] * Ks[i, kk, bb]
                Gs[i, a, bb] = acc
                Gs[i, bb, a] = acc


@_jit
def _jordan(u: Any, v: Any, out: Any, m0: int, dq: int, pq: int, ds: int, ps: int,
            rows: Any, cols: Any, full: Any, unscale: Any, scl: Any, X1: Any, X2: Any
            ) -> None:  # pragma: no cover - compiled
    """The Jordan product u ∘ v of K into out."""
    for r in range(m0):
        out[r] = u[r] * v[r]
    for i in range(pq):
        o = m0 + i * dq
        acc = 0.0
        for j in range(dq):
            acc += u[o + j] * v[o + j]
        out[o] = acc
        for j in range(1, dq):
            out[o + j] = u[o] * v[o + j] + v[o] * u[o + j]
    t = ds * (ds + 1) // 2
    for i in range(ps):
        o = m0 + pq * dq + i * t
        _mat(u, o, full, unscale, X1)
        _mat(v, o, full, unscale, X2)
        for a in range(t):
            ia = rows[a]
            ja = cols[a]
            acc = 0.0
            for kk in range(ds):
                acc += X1[ia, kk] * X2[kk, ja] + X2[ia, kk] * X1[kk, ja]
            out[o + a] = 0.5 * acc * scl[a]


@_jit
def _lam_solve(lam: Any, d: Any, out: Any, m0: int, dq: int, pq: int, ds: int, ps: int,
               rows: Any, cols: Any, sig: Any) -> None:  # pragma: no cover - compiled
    """The u with λ ∘ u = d into out."""
    for r in range(m0):
        out[r] = d[r] / lam[r]
    for i in range(pq):
        o = m0 + i * dq
        l0 = lam[o]
        n2 = l0 * l0
        dot = l0 * d[o]
        for j in range(1, dq):
            n2 -= lam[o + j] * lam[o + j]
            dot -= lam[o + j] * d[o + j]
        u0 = dot / n2
        out[o] = u0
        for j in range(1, dq):
            out[o + j] = (d[o + j] - u0 * lam[o + j]) / l0
    t = ds * (ds + 1) // 2
    for i in range(ps):
        o = m0 + pq * dq + i * t
        for a in range(t):
            out[o + a] = d[o + a] * 2.0 / (sig[i, rows[a]] + sig[i, cols[a]])


@_jit
def _max_step(lam: Any, dv: Any, m0: int, dq: int, pq: int, ds: int, ps: int, full: Any,
              unscale: Any, sig: Any, X: Any, Y: Any, Z: Any
              ) -> float:  # pragma: no cover - compiled
    """−min over cones of the smallest eigenvalue of the λ-relative direction dv (≥ 0)."""
    worst = 0.0
    for r in range(m0):
        worst = max(worst, -dv[r] / lam[r])
    for i in range(pq):
        o = m0 + i * dq
        n2 = lam[o] * lam[o]
        for j in range(1, dq):
            n2 -= lam[o + j] * lam[o + j]
        nl = np.sqrt(n2)
        b0 = lam[o] / nl
        t1 = 0.0
        for j in range(1, dq):
            t1 += (lam[o + j] / nl) * dv[o + j]
        v0 = b0 * dv[o] - t1
        f = t1 / (1.0 + b0) - dv[o]
        acc = 0.0
        for j in range(1, dq):
            vj = dv[o + j] + (lam[o + j] / nl) * f
            acc += vj * vj
        worst = max(worst, (np.sqrt(acc) - v0) / nl)
    t = ds * (ds + 1) // 2
    for i in range(ps):
        o = m0 + pq * dq + i * t
        _mat(dv, o, full, unscale, X)
        lb = np.inf  # Gershgorin lower bound of the smallest eigenvalue
        for a in range(ds):
            rad = 0.0
            for bb in range(ds):
                X[a, bb] /= np.sqrt(sig[i, a] * sig[i, bb])
                if bb != a:
                    rad += abs(X[a, bb])
            lb = min(lb, X[a, a] - rad)
        if -lb <= worst:  # Gershgorin: this cone cannot be the most restrictive one
            continue
        for a in range(ds):  # nor if X + worst·I is positive definite
            for bb in range(ds):
                Y[a, bb] = X[a, bb]
            Y[a, a] += worst
        if worst > 0.0 and _chol_small(Y, Z):
            continue
        worst = max(worst, -_min_eig_small(X))
    return worst


@_jit
def _ratio(v: float, dv: float) -> float:  # pragma: no cover - compiled
    return -v / dv if dv < 0.0 else np.inf


# ============================================================================== the solver


@_jit
def _factor(H: Any, reg: float) -> bool:  # pragma: no cover - compiled
    """H + reg·max(1, max diag)·I → its lower Cholesky factor, in place (LAPACK dpotrf).

    Reads and writes only the lower triangle (C order) of H. False if the matrix is not
    numerically positive definite.
    """
    n = H.shape[0]
    dmax = 1.0
    for i in range(n):
        dmax = max(dmax, abs(H[i, i]))
    for i in range(n):
        H[i, i] += reg * dmax
    # the C-order lower triangle is the Fortran-order upper one
    return _potrf(_KIND_D, _UPPER, n, H.ctypes, n) == 0


@_jit
def _unpermute(x: Any, perm: Any, scale: float, out: Any) -> None:  # pragma: no cover
    """out[perm[j]] = scale · x[j] (internal column order → the caller's)."""
    for j in range(x.shape[0]):
        out[perm[j]] = scale * x[j]


@_jit
def _ipm(c0: Any, b: Any, dims: Any, tols: Any, rp: Any, rc0: Any, rv: Any, kind: int,
         kS: Any, kcol: Any, ka: Any, x_out: Any, s_out: Any, z_out: Any, info: Any
         ) -> int:  # pragma: no cover - compiled
    """One solve from the initial point to termination.

    dims = (m0, dq, pq, ds, ps, max_iter, refine_steps); tols = (gap_abs, gap_rel, feas,
    infeas, step_fraction, regularisation). Returns the status code (index in STATUSES) and
    writes x, s, z and info = (iterations, objective).
    """
    m0, dq, pq, ds, ps = dims[0], dims[1], dims[2], dims[3], dims[4]
    max_iter, nref = dims[5], dims[6]
    tol_abs, tol_rel, tol_feas, tol_inf, frac, reg = (tols[0], tols[1], tols[2], tols[3],
                                                      tols[4], tols[5])
    n = c0.shape[0]
    m = b.shape[0]
    t = ds * (ds + 1) // 2
    nu = m0 + pq + ds * ps
    # svec tables
    rows = np.empty(t, dtype=np.int64)
    cols = np.empty(t, dtype=np.int64)
    full = np.empty((ds, ds), dtype=np.int64)
    q = 0
    for cc in range(ds):
        for rr in range(cc + 1):
            rows[q] = rr
            cols[q] = cc
            full[rr, cc] = q
            full[cc, rr] = q
            q += 1
    scl = np.empty(t)
    for a in range(t):
        scl[a] = 1.0 if rows[a] == cols[a] else np.sqrt(2.0)
    unscale = np.empty((ds, ds))
    for i in range(ds):
        for j in range(ds):
            unscale[i, j] = 1.0 if i == j else 1.0 / np.sqrt(2.0)
    e = np.zeros(m)
    for r in range(m0):
        e[r] = 1.0
    for i in range(pq):
        e[m0 + i * dq] = 1.0
    for i in range(ps):
        for a in range(ds):
            e[m0 + pq * dq + i * t + full[a, a]] = 1.0
    # work arrays
    Kl = np.ones(m0)
    Kq = np.zeros((pq, dq, dq))
    Ks = np.zeros((ps, t, t))
    Gl = np.ones(m0)
    Gq = np.zeros((pq, dq, dq))
    Gs = np.zeros((ps, t, t))
    for i in range(pq):
        for j in range(dq):
            Gq[i, j, j] = 1.0
    for i in range(ps):
        for j in range(t):
            Gs[i, j, j] = 1.0
    sig = np.ones((ps, ds))
    lam = np.zeros(m)
    X1 = np.empty((ds, ds))
    X2 = np.empty((ds, ds))
    L1 = np.zeros((ds, ds))
    L2 = np.zeros((ds, ds))
    Mw = np.empty((ds, ds))
    U = np.empty((ds, ds))
    Ri = np.empty((ds, ds))
    # Kronecker part: S by columns, the variables permuted so that the Kronecker columns come
    # last in slot order (internal column j = original perm[j]); rest columns renumbered
    kt = kS.shape[0]
    koff = m0 if kind == 1 else m0 + pq * dq
    nbk, kk_ = ka.shape
    E = kS.shape[1] if kind != 0 else 0
    sptr = np.zeros(E + 1, dtype=np.int64)
    for ee in range(E):
        cnt = 0
        for r in range(kt):
            if kS[r, ee] != 0.0:
                cnt += 1
        sptr[ee + 1] = sptr[ee] + cnt
    srow = np.empty(sptr[E], dtype=np.int64)
    sval = np.empty(sptr[E])
    for ee in range(E):
        p = sptr[ee]
        for r in range(kt):
            if kS[r, ee] != 0.0:
                srow[p] = r
                sval[p] = kS[r, ee]
                p += 1
    perm = np.empty(n, dtype=np.int64)
    iperm = np.full(n, -1, dtype=np.int64)
    off = n - E * kk_
    for ee in range(E):
        for lc in range(kk_):
            cc = kcol[ee, lc]
            if cc < 0 or cc >= n or iperm[cc] >= 0:
                return -1
            iperm[cc] = off + ee * kk_ + lc
    j = 0
    for cc in range(n):
        if iperm[cc] < 0:
            iperm[cc] = j
            j += 1
    for cc in range(n):
        perm[iperm[cc]] = cc
    rc = np.empty_like(rc0)
    for p in range(rc0.shape[0]):
        rc[p] = iperm[rc0[p]]
    c = np.empty(n)
    for cc in range(n):
        c[cc] = c0[perm[cc]]
    ksym = np.empty((kk_, kk_), dtype=np.int64)  # packed index of the pair (lc, l')
    q = 0
    for lc in range(kk_):
        for l2 in range(lc, kk_):
            ksym[lc, l2] = q
            ksym[l2, lc] = q
            q += 1
    kP = np.empty((nbk, q))
    for i in range(nbk):
        for lc in range(kk_):
            for l2 in range(lc, kk_):
                kP[i, ksym[lc, l2]] = ka[i, lc] * ka[i, l2]
    nq = E * (E + 1) // 2
    MT = np.empty((nq, nbk))
    T = np.empty((nq, q))
    Cr = np.empty((n, max(E, 1) * kk_))
    used = np.full(n, -1, dtype=np.int64)
    glist = np.empty(n, dtype=np.int64)
    wE = np.empty((n, max(E, 1)))
    mark = np.full(n, -1, dtype=np.int64)
    touched = np.empty(n, dtype=np.int64)
    kaT = np.ascontiguousarray(ka.T)
    Yk = np.empty((E, nbk))
    H = np.empty((n, n))
    x = np.empty(n)
    s = np.empty(m)
    z = np.empty(m)
    tmp_n = np.empty(n)
    tmp_n2 = np.empty(n)
    tmp_m = np.empty(m)
    tmp_m2 = np.empty(m)
    info[0] = 0.0
    info[1] = np.nan

    # ---- initial point: x = argmin ‖Ax − b‖, s = b − Ax, z = −A(AᵀA)⁻¹c, shifted into K
    _normal(H, Gl, Gq, Gs, m0, dq, pq, t, ps, rp, rc, rv, kind, sptr, srow, sval, ka, off,
            kP, ksym, MT, T, Cr, used, glist, wE, mark, touched)
    if not _factor(H, 1e-12):
        x_out[:] = np.nan
        s_out[:] = np.nan
        z_out[:] = np.nan
        return 4
    L = H
    _rmatvec(b, tmp_n, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
    _chol_solve(L, tmp_n, x)
    _matvec(x, tmp_m, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
    for r in range(m):
        s[r] = b[r] - tmp_m[r]
    _chol_solve(L, c, tmp_n)
    _matvec(tmp_n, tmp_m, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
    for r in range(m):
        z[r] = -tmp_m[r]
    for w in (s, z):
        amin = _min_eig(w, m0, dq, pq, ds, ps, full, unscale, X1)
        if not np.isfinite(amin):
            w[:] = e
        elif amin <= 0.0:
            for r in range(m):
                w[r] += (1.0 - amin) * e[r]

    tau = 1.0
    kappa = 1.0
    nb_ = 0.0
    for r in range(m):
        nb_ = max(nb_, abs(b[r]))
    nc_ = 0.0
    for j in range(n):
        nc_ = max(nc_, abs(c[j]))
    mu0 = np.inf
    it = 0
    Ax = np.empty(m)
    rz = np.empty(m)
    Atz = np.empty(n)
    rx = np.empty(n)
    bt = np.empty(m)
    Krz = np.empty(m)
    dvec = np.empty(m)
    wv = np.empty(m)
    ds_ = np.empty(m)
    dz_ = np.empty(m)
    X0 = np.empty(n)
    X1v = np.empty(n)
    Q0 = np.empty(m)
    Q1 = np.empty(m)
    px = np.empty(n)
    pz = np.empty(m)
    while True:
        _matvec(x, Ax, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
        cx = 0.0
        for j in range(n):
            cx += c[j] * x[j]
        bz = 0.0
        sz = 0.0
        for r in range(m):
            rz[r] = s[r] + Ax[r] - b[r] * tau
            bz += b[r] * z[r]
            sz += s[r] * z[r]
        rt = kappa + cx + bz
        mu = (sz + tau * kappa) / (nu + 1)
        if not (np.isfinite(mu) and np.isfinite(rt)):
            break
        if it == 0:
            mu0 = min(mu0, mu)
        _rmatvec(z, Atz, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
        for j in range(n):
            rx[j] = -Atz[j] - c[j] * tau
        pcost = cx / tau
        dcost = -bz / tau
        gap = abs(pcost - dcost)
        if gap <= tol_abs or gap <= tol_rel * min(abs(pcost), abs(dcost)):
            nx = np.abs(x).max() / tau if n else 0.0
            pres = np.abs(rz).max() / tau if m else 0.0
            dres = np.abs(rx).max() / tau if n else 0.0
            ns_ = np.abs(s).max() / tau if m else 0.0
            nz_ = np.abs(z).max() / tau if m else 0.0
            if (pres <= tol_feas * max(1.0, nb_ + nx + ns_)
                    and dres <= tol_feas * max(1.0, nc_ + nx + nz_)):
                _unpermute(x, perm, 1.0 / tau, x_out)
                s_out[:] = s / tau
                z_out[:] = z / tau
                info[0] = it
                info[1] = pcost
                return 0
        if kappa >= tau * 1e-3:
            zn = np.abs(z).max() if m else 0.0
            if bz < 0.0 and zn > 0.0 and -bz / zn > tol_inf \
                    and (np.abs(Atz).max() if n else 0.0) <= tol_inf * -bz:
                _unpermute(x, perm, 1.0 / zn, x_out)
                s_out[:] = s / zn
                z_out[:] = z / zn
                info[0] = it
                return 1
            xn = np.abs(x).max() if n else 0.0
            if cx < 0.0 and xn > 0.0 and -cx / xn > tol_inf:
                for r in range(m):
                    tmp_m[r] = abs(Ax[r] + s[r])
                if (tmp_m.max() if m else 0.0) <= tol_inf * -cx:
                    _unpermute(x, perm, 1.0 / xn, x_out)
                    s_out[:] = s / xn
                    z_out[:] = z / xn
                    info[0] = it
                    return 2
        if it >= max_iter:
            _unpermute(x, perm, 1.0 / tau, x_out)
            s_out[:] = s / tau
            z_out[:] = z / tau
            info[0] = it
            info[1] = pcost
            return 3
        it += 1
        refine = nref if mu < 1e-5 * mu0 else 0
        # ---- scaling, normal matrix, factorisation
        if not _scaling(s, z, m0, dq, pq, ds, ps, rows, cols, full, unscale, scl, Kl, Kq, Ks,
                        lam, sig, X1, X2, L1, L2, Mw, U, Ri):
            break
        _apply_K(b, bt, False, m0, dq, pq, t, ps, Kl, Kq, Ks)
        _apply_K(rz, Krz, False, m0, dq, pq, t, ps, Kl, Kq, Ks)
        _gram(m0, dq, pq, t, ps, Kl, Kq, Ks, Gl, Gq, Gs)
        _normal(H, Gl, Gq, Gs, m0, dq, pq, t, ps, rp, rc, rv, kind, sptr, srow, sval, ka,
                off, kP, ksym, MT, T, Cr, used, glist, wE, mark, touched)
        if not _factor(H, reg):
            break
        L = H
        # constant system K [x2; z2] = [−c; b] and the predictor (σ = 0)
        for j in range(n):
            px[j] = -c[j]
        _ksolve(L, px, bt, refine, X0, Q0, tmp_n, tmp_n2, tmp_m, tmp_m2, m0, dq, pq, t, ps,
                Kl, Kq, Ks, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
        for r in range(m):
            pz[r] = lam[r] - Krz[r]
        _ksolve(L, rx, pz, refine, X1v, Q1, tmp_n, tmp_n2, tmp_m, tmp_m2, m0, dq, pq, t, ps,
                Kl, Kq, Ks, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
        cx2 = 0.0
        cx1 = 0.0
        for j in range(n):
            cx2 += c[j] * X0[j]
            cx1 += c[j] * X1v[j]
        bq2 = 0.0
        bq1 = 0.0
        for r in range(m):
            bq2 += bt[r] * Q0[r]
            bq1 += bt[r] * Q1[r]
        den = cx2 + bq2 - kappa / tau
        dtau = (-rt + kappa - cx1 - bq1) / den
        for r in range(m):
            qq = Q1[r] + dtau * Q0[r]
            ds_[r] = -lam[r] - qq
            dz_[r] = qq
        dkappa = -kappa - kappa * dtau / tau
        worst = max(_max_step(lam, ds_, m0, dq, pq, ds, ps, full, unscale, sig, X1, X2, L1),
                    _max_step(lam, dz_, m0, dq, pq, ds, ps, full, unscale, sig, X1, X2, L1))
        a_aff = min(1.0, np.inf if worst <= 0.0 else 1.0 / worst, _ratio(tau, dtau),
                    _ratio(kappa, dkappa))
        sigma = (1.0 - a_aff) ** 3
        # ---- corrector
        _jordan(lam, lam, dvec, m0, dq, pq, ds, ps, rows, cols, full, unscale, scl, X1, X2)
        _jordan(ds_, dz_, tmp_m, m0, dq, pq, ds, ps, rows, cols, full, unscale, scl, X1, X2)
        for r in range(m):
            dvec[r] += tmp_m[r] - sigma * mu * e[r]
        dk = tau * kappa + dtau * dkappa - sigma * mu
        _lam_solve(lam, dvec, wv, m0, dq, pq, ds, ps, rows, cols, sig)
        g = 1.0 - sigma
        for j in range(n):
            px[j] = g * rx[j]
        for r in range(m):
            pz[r] = wv[r] - g * Krz[r]
        _ksolve(L, px, pz, refine, X1v, Q1, tmp_n, tmp_n2, tmp_m, tmp_m2, m0, dq, pq, t, ps,
                Kl, Kq, Ks, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
        cx1 = 0.0
        for j in range(n):
            cx1 += c[j] * X1v[j]
        bq1 = 0.0
        for r in range(m):
            bq1 += bt[r] * Q1[r]
        dtau = (-g * rt + dk / tau - cx1 - bq1) / den
        for j in range(n):
            X1v[j] += dtau * X0[j]  # dx
        for r in range(m):
            qq = Q1[r] + dtau * Q0[r]
            Q1[r] = qq
            ds_[r] = -wv[r] - qq
            dz_[r] = qq
        dkappa = (-dk - kappa * dtau) / tau
        worst = max(_max_step(lam, ds_, m0, dq, pq, ds, ps, full, unscale, sig, X1, X2, L1),
                    _max_step(lam, dz_, m0, dq, pq, ds, ps, full, unscale, sig, X1, X2, L1))
        alpha = min(1.0, frac * min(np.inf if worst <= 0.0 else 1.0 / worst,
                                    _ratio(tau, dtau), _ratio(kappa, dkappa)))
        if not alpha > 1e-12:
            break
        _apply_K(Q1, dz_, True, m0, dq, pq, t, ps, Kl, Kq, Ks)
        _matvec(X1v, tmp_m, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
        for j in range(n):
            x[j] += alpha * X1v[j]
        for r in range(m):
            s[r] += alpha * (b[r] * dtau - g * rz[r] - tmp_m[r])
            z[r] += alpha * dz_[r]
        tau += alpha * dtau
        kappa += alpha * dkappa
    x_out[:] = np.nan
    s_out[:] = np.nan
    z_out[:] = np.nan
    info[0] = it
    return 4


@_jit
def _ksolve(L: Any, px: Any, pzt: Any, refine: int, X: Any, Q: Any, tn: Any, tn2: Any,
            tm: Any, tm2: Any, m0: int, dq: int, pq: int, t: int, ps: int, Kl: Any, Kq: Any,
            Ks: Any, rp: Any, rc: Any, rv: Any, kind: int, koff: int, kt: int, sptr: Any,
            srow: Any, sval: Any, kaT: Any, off: int, Yk: Any
            ) -> None:  # pragma: no cover - compiled
    """Solve ``Aᵀz = px, Ax − (WᵀW) z = p_z`` for pzt = W⁻ᵀ p_z: X and Q = W z.

    With B = W⁻ᵀA: X = H⁻¹(px + Bᵀ pzt), Q = B X − pzt, then ``refine`` steps of iterative
    refinement on ``Bᵀ Q = px`` (H = BᵀB + regularisation).
    """
    n = px.shape[0]
    m = pzt.shape[0]
    _apply_K(pzt, tm, True, m0, dq, pq, t, ps, Kl, Kq, Ks)
    _rmatvec(tm, tn, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
    for j in range(n):
        tn[j] += px[j]
    _chol_solve(L, tn, X)
    for step in range(refine + 1):
        _matvec(X, tm, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
        _apply_K(tm, Q, False, m0, dq, pq, t, ps, Kl, Kq, Ks)
        for r in range(m):
            Q[r] -= pzt[r]
        if step == refine:
            break
        # residual px − BᵀQ
        _apply_K(Q, tm2, True, m0, dq, pq, t, ps, Kl, Kq, Ks)
        _rmatvec(tm2, tn, rp, rc, rv, kind, koff, kt, sptr, srow, sval, kaT, off, Yk)
        for j in range(n):
            tn[j] = px[j] - tn[j]
        _chol_solve(L, tn, tn2)
        for j in range(n):
            X[j] += tn2[j]


# ============================================================================ Python side

_EMPTY_S = np.zeros((0, 0))
_EMPTY_COLS = np.zeros((0, 0), dtype=np.int64)
_KINDS = {"soc": 1, "psd": 2}


class ConicNB:
    """Compiled solver for one problem size (same interface as :class:`ConicIPM`).

    Args:
        n: number of variables.
        cones: the cone sizes (rows of A in that order).
        settings: tolerances (:class:`suf.conic_ipm.Settings`).
    """

    def __init__(self, n: int, cones: Cones, settings: Settings | None = None) -> None:
        if n < 1:
            raise ValueError(f"n: must be >= 1, got {n}")
        self.n = int(n)
        self.cones = cones
        self.m = cones.m
        self.settings = st = settings or Settings()
        self._dims = np.array([cones.nonneg, cones.soc_dim, cones.n_soc, cones.psd_dim,
                               cones.n_psd, st.max_iter, REFINE_STEPS], dtype=np.int64)
        self._tols = np.array([st.tol_gap_abs, st.tol_gap_rel, st.tol_feas, st.tol_infeas,
                               st.step_fraction, REGULARISATION])
        self._info = np.zeros(2)

    def solve(self, c: FloatArray, A: FloatArray, b: FloatArray) -> Solution:
        """Solve ``min cᵀx s.t. Ax + s = b, s ∈ K`` (A dense (m, n))."""
        n, m = self.n, self.m
        if A.shape != (m, n) or b.shape != (m,) or c.shape != (n,):
            raise ValueError(f"A, b, c: expected shapes ({m}, {n}), ({m},), ({n},), got "
                             f"{A.shape}, {b.shape}, {c.shape}")
        return self.solve_structured(c, b, SparseRows.from_dense(np.asarray(A, dtype=float)))

    def solve_structured(self, c: FloatArray, b: FloatArray, rest: SparseRows,
                         kron: KronPart | None = None) -> Solution:
        """Solve with ``A = rest + kron`` (see the module docstring)."""
        n, m = self.n, self.m
        if c.shape != (n,) or b.shape != (m,) or rest.indptr.shape != (m + 1,):
            raise ValueError(f"c, b, rest: expected {n} variables and {m} rows, got "
                             f"{c.shape}, {b.shape}, indptr {rest.indptr.shape}")
        if kron is None:
            kind, kS, kcol, ka = 0, _EMPTY_S, _EMPTY_COLS, _EMPTY_S
        else:
            kind = _KINDS.get(kron.kind, -1)
            cn = self.cones
            t, p = ((cn.soc_dim, cn.n_soc) if kind == 1 else (cn.psd_svec, cn.n_psd))
            if kind < 0 or kron.S.shape[0] != t or kron.a.shape[0] != p \
                    or kron.cols.shape != (kron.S.shape[1], kron.a.shape[1]):
                raise ValueError(f"kron: kind {kron.kind!r}, S {kron.S.shape}, cols "
                                 f"{kron.cols.shape}, a {kron.a.shape} do not fit the cones "
                                 f"{self.cones}")
            kS, kcol, ka = kron.S, kron.cols, kron.a
        x = np.empty(n)
        s = np.empty(m)
        z = np.empty(m)
        info = self._info
        code = _ipm(np.ascontiguousarray(c, dtype=float), np.ascontiguousarray(b, dtype=float),
                    self._dims, self._tols, rest.indptr, rest.indices, rest.data, kind,
                    np.ascontiguousarray(kS, dtype=float),
                    np.ascontiguousarray(kcol, dtype=np.int64),
                    np.ascontiguousarray(ka, dtype=float), x, s, z, info)
        if code < 0:
            raise ValueError(f"kron: cols must be distinct columns in [0, {n}), got "
                             f"{np.asarray(kron.cols if kron else _EMPTY_COLS).tolist()}")
        return Solution(STATUSES[code], x, s, z, float(info[1]), int(info[0]))


def kernel_cached() -> bool:
    """Whether numba's on-disk cache holds the compiled kernel for the current source.

    True means :func:`warmup` loads it (≈ 0.2 s) instead of compiling (≈ 15-100 s, with the
    machine's load). Reads the cache index the way numba does (its source stamp must match);
    any failure to read it counts as not cached.
    """
    return dispatcher_cached(_ipm)


def dispatcher_cached(dispatcher: Any) -> bool:
    """Whether a ``cache=True`` numba function has an entry for its current source on disk."""
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except (AttributeError, OSError, ValueError, EOFError):
        return False


def cache_dir() -> str:
    """Folder of numba's on-disk cache for this module (``suf/__pycache__`` when writable)."""
    path = getattr(getattr(_ipm, "_cache", None), "_cache_path", None)
    return str(path) if path is not None else "numba's cache directory"


def warmup() -> float:
    """Compile (or load from the cache) the kernel; seconds taken (≈ 0 once done)."""
    global _WARM
    if _WARM:
        return 0.0
    t0 = time.perf_counter()
    # a tiny program touching every code path: nonneg + SOC + PSD and a Kronecker part
    cones = Cones(nonneg=1, soc_dim=3, n_soc=1, psd_dim=2, n_psd=1)
    A = np.array([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0],
                  [-1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    b = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    c = np.array([1.0, 0.0])
    solver = ConicNB(2, cones)
    solver.solve(c, A, b)
    for kind, t in (("soc", 3), ("psd", 3)):
        kron = KronPart(kind, np.eye(t, 1), np.array([[1]], dtype=np.int64), np.ones((1, 1)))
        solver.solve_structured(c, b, SparseRows.from_dense(A), kron)
    _WARM = True
    return time.perf_counter() - t0


_WARM = False
