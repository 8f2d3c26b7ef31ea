"""Affine (SOCP, Sec. IV) and quadratic (SDP, appendix) control-law approximations of the SUF.

Reparametrisation (the paper's null-space form, after eliminating τ, see :mod:`suf.problem`):
``λ = λ0 + L F + N z`` with ``G λ0 = g`` (least squares), ``L = −G⁺H`` and ``N`` a basis of the
null space of ``G``. Every inequality row ``i`` becomes ``a_Fi·F + a_zi·z ≤ b_i`` with
``a_F = A_F + A_λ L``, ``a_z = A_λ N``, ``b = b − A_λ λ0`` (rows normalised).

The disturbance ball is ``F = ρ u``, ``‖u‖ ≤ 1``.

* affine law ``z = z0 + Ṽ u`` (``Ṽ = ρ V`` of the paper): row ``i`` holds for every ``u`` iff
  ``a_zi·z0 + ‖ρ a_Fi + Ṽᵀ a_zi‖ ≤ b_i`` — a 4-D second-order cone, jointly convex in
  ``(ρ, z0, Ṽ)``; maximise ρ.
* quadratic law ``z_l = z0_l + Ṽ_l·u + uᵀ W_l u``: with ``c_i = ρ a_Fi + Ṽᵀ a_zi``,
  ``Q_i = Σ_l a_zil W_l``, row ``i`` holds for every ``‖u‖ ≤ 1`` iff (S-lemma, exact here) some
  ``ξ_i ≥ 0`` makes ``[[b_i − a_zi·z0 − ξ_i, −c_iᵀ/2], [−c_i/2, ξ_i I − Q_i]] ⪰ 0``.

Both are conservative: affine ≤ quadratic ≤ exact. Backends (all stop at the same tolerances,
:data:`TOLERANCE` = 1e-8 gap and feasibility):

* ``"nb"`` (default): :mod:`suf.conic_nb`, the interior-point method compiled with numba, on
  the structured data (sparse rest + the Kronecker rows ``a_zi``, see ``_structured``); a
  solve is one call into compiled code. The kernel is compiled (or loaded from numba's cache)
  in the constructor (:func:`suf.conic_nb.warmup`).
* ``"ipm"``: :mod:`suf.conic_ipm`, the same method in numpy on dense data (the readable
  reference; numpy call overhead makes it slower than Clarabel).
* ``"clarabel"``: sparse CSC data, pattern built once per problem size.

For ``"nb"`` and ``"ipm"`` any answer other than optimal / infeasible / unbounded is re-solved
with Clarabel and counted in ``info["fallbacks"]``. The SUF values of the backends agree with
Clarabel's at 1e-9 to ≤ 4e-8 relative; their times are in docs/suf.md
(``tools/bench_suf_conic.py``). The elimination (:func:`robust_rows`) is compiled too (numba,
LAPACK SVD; :func:`robust_rows_reference` is its numpy reference).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import clarabel
import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from numba import njit

from suf.conic_ipm import Cones, ConicIPM, Settings, Solution
from suf.conic_nb import (
    ConicNB,
    KronPart,
    SparseRows,
    cache_dir,
    dispatcher_cached,
    kernel_cached,
    warmup,
)
from suf.errors import SolverError
from suf.problem import SufProblem
from suf.result import SufResult

FloatArray = npt.NDArray[np.float64]

_SQRT2 = np.sqrt(2.0)


@dataclass(frozen=True)
class RobustRows:
    """Inequality rows in the (F, z) parametrisation (normalised rows).

    Attributes:
        a_F: (p, 3), a_z: (p, k), b: (p,) — ``a_F F + a_z z ≤ b``.
        consistent: False if G has rank < 6 and some F in every ball breaks the equalities.
    """

    a_F: FloatArray
    a_z: FloatArray
    b: FloatArray
    consistent: bool


def robust_rows(prob: SufProblem) -> RobustRows:
    """Eliminate the equalities: ``λ = λ0 + L F + N z`` (SVD of G; one compiled call)."""
    a_F, a_z, b, consistent = _eliminate(
        np.ascontiguousarray(prob.G, dtype=float), np.ascontiguousarray(prob.g, dtype=float),
        np.ascontiguousarray(prob.H, dtype=float), np.ascontiguousarray(prob.A_F, dtype=float),
        np.ascontiguousarray(prob.A_lam, dtype=float), np.ascontiguousarray(prob.b, dtype=float))
    return RobustRows(a_F, a_z, b, bool(consistent))


def _warm_eliminate() -> None:
    """Compile (or load from numba's cache) :func:`_eliminate` before the first solve."""
    global _ELIMINATE_WARM
    if not _ELIMINATE_WARM:
        G = np.eye(2, 3)
        _eliminate(G, np.zeros(2), np.zeros((2, 3)), np.ones((1, 3)), np.ones((1, 3)),
                   np.ones(1))
        _ELIMINATE_WARM = True


_ELIMINATE_WARM = False


def compiled_code_cached() -> bool:
    """Whether every compiled piece of the conic solvers is in numba's on-disk cache."""
    return kernel_cached() and dispatcher_cached(_eliminate)


def ensure_compiled(what: str = "affine SOCP solver",
                    announce: Callable[[str], None] | None = None) -> float:
    """Compile (or load from numba's cache) the conic solvers' code; seconds taken.

    Args:
        what: The solver named in the messages.
        announce: Called with a progress line before compiling, and with the time taken after,
            when numba's cache does not hold the code yet (the first run on a machine: 15-100
            s, depending on the load); not called when the code is loaded from the cache.

    The compiled code is kept in numba's on-disk cache (``cache=True``; ``suf/__pycache__``,
    gitignored), so later processes load it in ≈ 0.2 s.
    """
    t0 = time.perf_counter()
    cold = announce is not None and not compiled_code_cached()
    if cold and announce is not None:
        announce(f"compiling the {what} (numba, cached after the first run) ...")
    _warm_eliminate()
    warmup()
    dt = time.perf_counter() - t0
    if cold and announce is not None:
        announce(f"compiled in {dt:.0f} s (cache: {cache_dir()})")
    return dt


def robust_rows_reference(prob: SufProblem) -> RobustRows:
    """:func:`robust_rows` in numpy (the readable reference the tests compare with)."""
    G = prob.G
    U, s, Vt = np.linalg.svd(G)
    tol = max(G.shape) * np.finfo(float).eps * (s[0] if s.size else 1.0) * 1e3
    r = int(np.sum(s > tol))
    Ur, sr, Vr = U[:, :r], s[:r], Vt[:r].T
    Gp = Vr @ np.diag(1.0 / sr) @ Ur.T
    N = Vt[r:].T
    lam0 = Gp @ prob.g
    L = -Gp @ prob.H
    consistent = True
    if r < G.shape[0]:
        Uo = U[:, r:]
        scale = 1.0 + np.abs(prob.g).max() + np.abs(prob.H).max()
        consistent = bool(np.abs(Uo.T @ prob.H).max() < 1e-9 * scale
                          and np.abs(Uo.T @ prob.g).max() < 1e-9 * scale)
    a_F = prob.A_F + prob.A_lam @ L
    a_z = prob.A_lam @ N
    b = prob.b - prob.A_lam @ lam0
    nrm = np.sqrt((a_F * a_F).sum(axis=1) + (a_z * a_z).sum(axis=1))
    # Rows that depend on neither F nor z (e.g. a joint whose axis passes through the
    # end-effector) are constants: they only decide feasibility of the nominal point.
    keep = nrm > 1e-9 * max(1.0, float(nrm.max(initial=0.0)))
    if np.any(b[~keep] < -1e-9 * max(1.0, float(np.abs(b).max()))):
        consistent = False
    nrm = nrm[keep]
    return RobustRows(a_F[keep] / nrm[:, None], a_z[keep] / nrm[:, None], b[keep] / nrm,
                      consistent)


@njit(cache=True, nogil=True)
def _eliminate(G: FloatArray, g: FloatArray, Hm: FloatArray, A_F: FloatArray,
               A_lam: FloatArray, b: FloatArray
               ) -> tuple[FloatArray, FloatArray, FloatArray, bool]:  # pragma: no cover
    """:func:`robust_rows_reference` compiled (same steps, LAPACK SVD)."""
    U, s, Vt = np.linalg.svd(G)
    nr, nl = G.shape
    tol = max(nr, nl) * np.finfo(np.float64).eps * (s[0] if s.size else 1.0) * 1e3
    r = 0
    for v in s:
        if v > tol:
            r += 1
    # Gp = V_r Σ_r⁻¹ U_rᵀ (nl × nr)
    Gp = np.zeros((nl, nr))
    for q in range(r):
        iv = 1.0 / s[q]
        for a in range(nl):
            va = Vt[q, a] * iv
            for c in range(nr):
                Gp[a, c] += va * U[c, q]
    N = np.ascontiguousarray(Vt[r:].T)
    lam0 = Gp @ g
    L = -(Gp @ Hm)
    consistent = True
    if r < nr:
        Uo = np.ascontiguousarray(U[:, r:])
        scale = 1.0 + np.abs(g).max() + np.abs(Hm).max()
        consistent = (np.abs(Uo.T @ Hm).max() < 1e-9 * scale
                      and np.abs(Uo.T @ g).max() < 1e-9 * scale)
    a_F = A_F + A_lam @ L
    a_z = A_lam @ N
    bb = b - A_lam @ lam0
    p = b.shape[0]
    k = a_z.shape[1]
    nrm = np.empty(p)
    nmax = 0.0
    for i in range(p):
        acc = 0.0
        for j in range(3):
            acc += a_F[i, j] * a_F[i, j]
        for j in range(k):
            acc += a_z[i, j] * a_z[i, j]
        nrm[i] = np.sqrt(acc)
        nmax = max(nmax, nrm[i])
    bmax = 0.0
    for i in range(p):
        bmax = max(bmax, abs(bb[i]))
    lim = 1e-9 * max(1.0, nmax)
    nk = 0
    for i in range(p):
        if nrm[i] > lim:
            nk += 1
        elif bb[i] < -1e-9 * max(1.0, bmax):
            consistent = False
    oF = np.empty((nk, 3))
    oz = np.empty((nk, k))
    ob = np.empty(nk)
    q = 0
    for i in range(p):
        if nrm[i] > lim:
            inv = 1.0 / nrm[i]
            for j in range(3):
                oF[q, j] = a_F[i, j] * inv
            for j in range(k):
                oz[q, j] = a_z[i, j] * inv
            ob[q] = bb[i] * inv
            q += 1
    return oF, oz, ob, consistent


#: Gap and feasibility tolerance of every backend. 1e-8 (not the 1e-9 used before) saves
#: about one interior-point iteration of ~13; the SUF then agrees with Clarabel at 1e-9 to
#: ≤ 3e-8 relative on the bench (``tools/bench_suf_conic.py``), far inside the 1e-6 the
#: tests ask.
TOLERANCE = 1e-8


def _settings() -> clarabel.DefaultSettings:
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.presolve_enable = False
    st.max_threads = 1
    st.tol_gap_abs = TOLERANCE
    st.tol_gap_rel = TOLERANCE
    st.tol_feas = TOLERANCE
    return st


def _ipm_settings() -> Settings:
    return Settings(tol_gap_abs=TOLERANCE, tol_gap_rel=TOLERANCE, tol_feas=TOLERANCE)


BACKENDS = ("nb", "ipm", "clarabel")


@dataclass
class _Sol:
    """One conic solve, whatever the backend: status, primal x, dual z (Clarabel layout)."""

    status: str
    x: FloatArray
    z: FloatArray
    iterations: int
    raw_status: str


@dataclass(frozen=True)
class _Pattern:
    """Constant part of a structured SUF program of one size (see ``_structured``).

    ``rest`` in CSR (indptr, indices, vals with the constant entries); ``af_pos`` the data
    positions of ``af_scale · a_F[i, j]`` (row-major over (i, j)); ``b_pos`` the rows holding
    ``b_i``; ``kind, S, cols`` the Kronecker part (:class:`suf.conic_nb.KronPart`, ``a = a_z``).
    """

    m: int
    n: int
    indptr: npt.NDArray[np.int64]
    indices: npt.NDArray[np.int64]
    vals: FloatArray
    af_pos: npt.NDArray[np.int64]
    af_scale: float
    b_pos: npt.NDArray[np.int64]
    kind: str
    S: FloatArray
    cols: npt.NDArray[np.int64]


def _csr(m: int, r: npt.NDArray[np.int64], c: npt.NDArray[np.int64], v: FloatArray
         ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray,
                    npt.NDArray[np.int64]]:
    """COO → CSR: (indptr, indices, data, pos) with data[pos[e]] = v[e] (entries in order)."""
    order = np.argsort(r, kind="stable")
    pos = np.empty(order.size, dtype=np.int64)
    pos[order] = np.arange(order.size)
    indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(np.bincount(r, minlength=m), out=indptr[1:])
    return indptr, c[order].astype(np.int64), v[order].astype(float), pos


def _objective(n: int) -> FloatArray:
    """Cost vector of every SUF conic program: maximise ρ = x[0], i.e. minimise −x[0]."""
    q = np.zeros(n)
    q[0] = -1.0
    return q


def _status(sol: clarabel.DefaultSolution) -> str:
    s = str(sol.status)
    if s in ("Solved", "AlmostSolved"):
        return "optimal"
    if s in ("PrimalInfeasible", "AlmostPrimalInfeasible"):
        return "infeasible"
    if s in ("DualInfeasible", "AlmostDualInfeasible"):
        return "unbounded"
    raise SolverError(f"Clarabel: status {s}")


class _ConicBase:
    """Shared driver: build (A, b, cones) for a problem, solve, read ρ and the worst u.

    Working set (exact constraint generation): the conic program is first solved on the
    ``n_work`` rows with the smallest normalised slack ``b_i`` at the least-squares λ0 (the
    rows that bind at the optimum were always among them on the bench), then every other row
    is checked at that solution (:meth:`_violated`); violated rows join the working set and the
    program is solved again. A relaxation whose optimum satisfies all rows is optimal for the
    full program, so the result equals the full solve (to the solver's tolerance). One Clarabel
    solver is kept per program size and reused with ``update(A=, b=)`` (same sparsity pattern:
    the pattern depends only on the number of rows and the null-space dimension).

    Args:
        min_working_rows: smallest working set; the default is max(24, 2 k + 4) rows, k the
            null-space dimension. ``0`` disables the working set (all rows at once).
        backend: ``"nb"`` (default, :mod:`suf.conic_nb`), ``"ipm"`` (:mod:`suf.conic_ipm`)
            — both with Clarabel as the fallback — or ``"clarabel"``.
    """

    method = ""

    def __init__(self, min_working_rows: int = 24, backend: str = "nb") -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {', '.join(BACKENDS)}, got "
                             f"{backend!r}")
        self.backend = backend
        self.settings = _settings()
        self.min_working_rows = int(min_working_rows)
        self._solvers: dict[tuple[int, int], clarabel.DefaultSolver] = {}
        self._ipms: dict[tuple[int, int], ConicIPM] = {}
        self._nbs: dict[tuple[int, int], ConicNB] = {}
        self._patterns: dict[tuple[int, int], _Pattern] = {}
        self.fallbacks = 0
        _warm_eliminate()
        if backend == "nb":
            warmup()

    def _cones(self, p: int) -> Cones:
        raise NotImplementedError

    def _assemble(self, rows: RobustRows, bound: float
                  ) -> tuple[sp.csc_matrix, FloatArray, list[object], int]:
        raise NotImplementedError

    def _violated(self, rows: RobustRows, x: FloatArray) -> npt.NDArray[np.bool_]:
        raise NotImplementedError

    def _pattern(self, p: int, k: int) -> _Pattern:
        raise NotImplementedError

    def _structured(self, rows: RobustRows, bound: float
                    ) -> tuple[FloatArray, SparseRows, KronPart, int]:
        """(b, rest, kron, n) of the program for :class:`ConicNB` (A = rest + kron)."""
        p, k = rows.a_z.shape
        key = (p, k)
        pat = self._patterns.get(key)
        if pat is None:
            pat = self._pattern(p, k)
            self._patterns[key] = pat
        vals = pat.vals.copy()
        vals[pat.af_pos] = (pat.af_scale * rows.a_F).reshape(-1)
        b = np.zeros(pat.m)
        b[1] = bound
        b[pat.b_pos] = rows.b
        rest = SparseRows(pat.indptr, pat.indices, vals)
        return b, rest, KronPart(pat.kind, pat.S, pat.cols, rows.a_z), pat.n

    def _solve_rows(self, rows: RobustRows, bound: float) -> _Sol:
        key = (rows.b.shape[0], rows.a_z.shape[1])
        p = rows.b.shape[0]
        if self.backend == "nb":
            bs, rest, kron, n = self._structured(rows, bound)
            nb = self._nbs.get(key)
            if nb is None:
                nb = self._nbs[key] = ConicNB(n, self._cones(p), _ipm_settings())
            out = self._final(nb.solve_structured(_objective(n), bs, rest, kron), "nb")
            if out is not None:
                return out
        A, b, cones, n = self._assemble(rows, bound)
        if self.backend == "ipm":
            ipm = self._ipms.get(key)
            if ipm is None:
                ipm = self._ipms[key] = ConicIPM(n, self._cones(p), _ipm_settings())
            out = self._final(ipm.solve(_objective(n), A.toarray(), b), "ipm")
            if out is not None:
                return out
        sol = self._clarabel(A, b, cones, n, key)
        return _Sol(_status(sol), np.asarray(sol.x), np.asarray(sol.z), int(sol.iterations),
                    str(sol.status))

    def _final(self, r: Solution, backend: str) -> _Sol | None:
        """The result of an IPM solve if its status is final, else None (count a fallback)."""
        if r.status in ("optimal", "infeasible", "unbounded"):
            return _Sol(r.status, r.x, r.z, r.iterations, f"{backend}:{r.status}")
        self.fallbacks += 1
        return None

    def _clarabel(self, A: sp.csc_matrix, b: FloatArray, cones: list[object], n: int,
                  key: tuple[int, int]) -> clarabel.DefaultSolution:
        solver = self._solvers.get(key)
        if solver is not None:
            try:
                solver.update(A=A, b=b)
            except Exception:
                solver = None
        if solver is None:
            solver = clarabel.DefaultSolver(sp.csc_matrix((n, n)), _objective(n), A, b, cones,
                                            self.settings)
            self._solvers[key] = solver
        return solver.solve()

    def solve(self, prob: SufProblem) -> SufResult:
        """SUF lower bound [N] from the optimal control law of this class."""
        t0 = time.perf_counter()
        rows = robust_rows(prob)
        if not rows.consistent:
            return SufResult(0.0, np.array([0.0, 0.0, -1.0]), self.method, "degenerate",
                             (time.perf_counter() - t0) * 1e3)
        p, k = rows.a_z.shape
        n_work = p if self.min_working_rows <= 0 else min(p, max(self.min_working_rows,
                                                                  2 * k + 4))
        work = np.sort(np.argsort(rows.b, kind="stable")[:n_work])
        iterations = 0
        rounds = 0
        fallbacks0 = self.fallbacks
        while True:
            sub = RobustRows(rows.a_F[work], rows.a_z[work], rows.b[work], True)
            sol = self._solve_rows(sub, prob.force_bound_N)
            rounds += 1
            iterations += sol.iterations
            status = sol.status
            if status != "optimal" or work.size == p:
                break
            out = np.ones(p, dtype=bool)
            out[work] = False
            bad = np.flatnonzero(out & self._violated(rows, sol.x))
            if bad.size == 0:
                break
            work = np.sort(np.concatenate([work, bad]))
        info = {"iterations": iterations, "solver_status": sol.raw_status,
                "backend": self.backend, "fallbacks": self.fallbacks - fallbacks0,
                "rounds": rounds, "working_rows": int(work.size), "rows": p}
        if status == "infeasible":
            return SufResult(0.0, np.array([0.0, 0.0, -1.0]), self.method, "infeasible",
                             (time.perf_counter() - t0) * 1e3, info=info)
        if status == "unbounded":
            raise SolverError(f"{self.backend}: the SUF program is unbounded (ρ is capped, so this "
                              "indicates a modelling error)")
        x = sol.x
        rho = max(0.0, float(x[0]))
        direction = self._worst_direction(sub, x, sol.z)
        return SufResult(rho, direction, self.method, "optimal" if rho > 0 else "degenerate",
                         (time.perf_counter() - t0) * 1e3, info=info)

    def _worst_direction(self, rows: RobustRows, x: FloatArray, z: FloatArray) -> FloatArray:
        raise NotImplementedError


def _row_tol(b: FloatArray) -> FloatArray:
    return 1e-7 * np.maximum(1.0, np.abs(b))


class AffineSolver(_ConicBase):
    """Affine control law SOCP (Sec. IV): variables (ρ, z0, Ṽ)."""

    method = "affine"

    def _cones(self, p: int) -> Cones:
        return Cones(nonneg=2, soc_dim=4, n_soc=p)

    def _assemble(self, rows: RobustRows, bound: float
                  ) -> tuple[sp.csc_matrix, FloatArray, list[object], int]:
        a_F, a_z, bb = rows.a_F, rows.a_z, rows.b
        p, k = a_z.shape
        n = 1 + k + 3 * k  # ρ, z0 (k), Ṽ (k×3 row-major: Ṽ[l, j] at 1 + k + 3 l + j)
        # Two bound rows (0 ≤ ρ ≤ bound), then p cones of dimension 4.
        r_idx, c_idx, vals = [np.array([0, 1])], [np.array([0, 0])], [np.array([-1.0, 1.0])]
        base = 2 + 4 * np.arange(p)
        # row base: a_z·z0
        r_idx.append(np.repeat(base, k))
        c_idx.append(np.tile(1 + np.arange(k), p))
        vals.append(a_z.reshape(-1))
        for j in range(3):
            # rows base+1+j: −(ρ a_Fij + Σ_l a_zil Ṽ[l, j])
            r_idx.append(base + 1 + j)
            c_idx.append(np.zeros(p, dtype=int))
            vals.append(-a_F[:, j])
            r_idx.append(np.repeat(base + 1 + j, k))
            c_idx.append(np.tile(1 + k + 3 * np.arange(k) + j, p))
            vals.append(-a_z.reshape(-1))
        m = 2 + 4 * p
        A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(r_idx),
                                                   np.concatenate(c_idx))), shape=(m, n))
        b = np.zeros(m)
        b[1] = bound
        b[base] = bb
        cones: list[object] = [clarabel.NonnegativeConeT(2)]
        cones += [clarabel.SecondOrderConeT(4)] * p
        return A, b, cones, n

    def _pattern(self, p: int, k: int) -> _Pattern:
        # rest: the bound rows on ρ and ρ's coefficient −a_Fij in rows base+1+j; Kronecker
        # part: a_z on z0 (row base) and −a_z on Ṽ[·, j] (row base+1+j).
        base = 2 + 4 * np.arange(p, dtype=np.int64)
        r = np.concatenate([[0, 1], (base[:, None] + 1 + np.arange(3)).reshape(-1)])
        v = np.concatenate([[-1.0, 1.0], np.zeros(3 * p)])
        m = 2 + 4 * p
        indptr, indices, vals, pos = _csr(m, r.astype(np.int64), np.zeros(r.size, np.int64), v)
        S = np.diag([1.0, -1.0, -1.0, -1.0])
        cols = np.empty((4, k), dtype=np.int64)
        cols[0] = 1 + np.arange(k)
        for j in range(3):
            cols[1 + j] = 1 + k + 3 * np.arange(k) + j
        return _Pattern(m, 1 + 4 * k, indptr, indices, vals, pos[2:], -1.0, base, "soc", S,
                        cols)

    def _violated(self, rows: RobustRows, x: FloatArray) -> npt.NDArray[np.bool_]:
        """Rows whose robust constraint fails at (ρ, z0, Ṽ) = x (exact test)."""
        k = rows.a_z.shape[1]
        z0 = x[1:1 + k]
        V = x[1 + k:1 + 4 * k].reshape(k, 3)
        c = x[0] * rows.a_F + rows.a_z @ V
        lhs = rows.a_z @ z0 + np.sqrt((c * c).sum(axis=1))
        return np.asarray(lhs - rows.b > _row_tol(rows.b))

    def _worst_direction(self, rows: RobustRows, x: FloatArray, z: FloatArray) -> FloatArray:
        # Cone i holds s = (b_i − a_zi·z0, c_i); its dual is ∝ (‖c_i‖, −c_i) when active, and
        # the worst u of row i is c_i/‖c_i‖. Take the active cone with the largest dual.
        p = rows.b.shape[0]
        zz = z[2:].reshape(p, 4)
        i = int(np.argmax(zz[:, 0]))
        v = -zz[i, 1:]
        nv = np.linalg.norm(v)
        return v / nv if nv > 0 else np.array([0.0, 0.0, -1.0])


# svec order of a 4×4 upper triangle, column-major: (0,0),(0,1),(1,1),(0,2),(1,2),(2,2),...
_SVEC4 = [(r, c) for c in range(4) for r in range(c + 1)]
_SVEC_POS = {rc: i for i, rc in enumerate(_SVEC4)}
# W_l symmetric 3×3 stored as 6 entries (r ≤ c): (0,0),(0,1),(1,1),(0,2),(1,2),(2,2)
_SYM3 = [(r, c) for c in range(3) for r in range(c + 1)]


class QuadraticSolver(_ConicBase):
    """Quadratic control law SDP (appendix): variables (ρ, z0, Ṽ, W, ξ), one 4×4 LMI per row."""

    method = "quadratic"

    def _cones(self, p: int) -> Cones:
        return Cones(nonneg=2 + p, psd_dim=4, n_psd=p)

    def _assemble(self, rows: RobustRows, bound: float
                  ) -> tuple[sp.csc_matrix, FloatArray, list[object], int]:
        a_F, a_z, bb = rows.a_F, rows.a_z, rows.b
        p, k = a_z.shape
        iz0 = 1
        iV = 1 + k             # Ṽ[l, j] at iV + 3 l + j
        iW = iV + 3 * k        # W_l entry e (of _SYM3) at iW + 6 l + e
        ixi = iW + 6 * k       # ξ_i at ixi + i
        n = ixi + p
        r_idx: list[npt.NDArray[np.int64]] = [np.array([0, 1])]
        c_idx: list[npt.NDArray[np.int64]] = [np.array([0, 0])]
        vals: list[FloatArray] = [np.array([-1.0, 1.0])]
        # ξ ≥ 0: rows 2..2+p
        r_idx.append(2 + np.arange(p))
        c_idx.append(ixi + np.arange(p))
        vals.append(-np.ones(p))
        base = 2 + p + 10 * np.arange(p)
        ar = np.arange(p)
        # The cone vector is s = b − A x = svec(M_i). Entry (0,0): b_i − a_zi·z0 − ξ_i.
        pos = base + _SVEC_POS[(0, 0)]
        r_idx.append(np.repeat(pos, k))
        c_idx.append(np.tile(iz0 + np.arange(k), p))
        vals.append(a_z.reshape(-1))
        r_idx.append(pos)
        c_idx.append(ixi + ar)
        vals.append(np.ones(p))
        # Entries (0, 1+j) = −c_ij/2, scaled by √2: s = −(√2/2) c_ij → A = +(√2/2)(∂c_ij).
        for j in range(3):
            pos = base + _SVEC_POS[(0, 1 + j)]
            r_idx.append(pos)
            c_idx.append(np.zeros(p, dtype=np.int64))
            vals.append(_SQRT2 / 2 * a_F[:, j])
            r_idx.append(np.repeat(pos, k))
            c_idx.append(np.tile(iV + 3 * np.arange(k) + j, p))
            vals.append(_SQRT2 / 2 * a_z.reshape(-1))
        # Entries (1+r, 1+c) = ξ δ_rc − Q_i[r, c] (off-diagonal scaled by √2).
        for e, (r, c) in enumerate(_SYM3):
            pos = base + _SVEC_POS[(1 + r, 1 + c)]
            sc = 1.0 if r == c else _SQRT2
            r_idx.append(np.repeat(pos, k))
            c_idx.append(np.tile(iW + 6 * np.arange(k) + e, p))
            vals.append(sc * a_z.reshape(-1))
            if r == c:
                r_idx.append(pos)
                c_idx.append(ixi + ar)
                vals.append(-np.ones(p))
        m = 2 + p + 10 * p
        A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(r_idx),
                                                   np.concatenate(c_idx))), shape=(m, n))
        b = np.zeros(m)
        b[1] = bound
        b[base + _SVEC_POS[(0, 0)]] = bb
        cones: list[object] = [clarabel.NonnegativeConeT(2 + p)]
        cones += [clarabel.PSDTriangleConeT(4)] * p
        return A, b, cones, n

    def _pattern(self, p: int, k: int) -> _Pattern:
        # rest: bound rows on ρ, ξ ≥ 0, and per LMI ξ_i on the diagonal (+1 at (0,0), −1 at
        # (1+r,1+r)) and ρ's coefficient (√2/2) a_Fij at (0,1+j); Kronecker part: a_z on z0,
        # (√2/2) a_z on Ṽ[·, j] and (1 or √2) a_z on W[·, e].
        iV = 1 + k
        iW = iV + 3 * k
        ixi = iW + 6 * k
        ar = np.arange(p, dtype=np.int64)
        base = 2 + p + 10 * ar
        P = _SVEC_POS
        r_l = [np.array([0, 1]), 2 + ar, base + P[(0, 0)]]
        c_l = [np.array([0, 0]), ixi + ar, ixi + ar]
        v_l = [np.array([-1.0, 1.0]), -np.ones(p), np.ones(p)]
        for d in range(3):
            r_l.append(base + P[(1 + d, 1 + d)])
            c_l.append(ixi + ar)
            v_l.append(-np.ones(p))
        n_const = sum(a.size for a in r_l)
        r_l.append((base[:, None] + np.array([P[(0, 1 + j)] for j in range(3)])).reshape(-1))
        c_l.append(np.zeros(3 * p, dtype=np.int64))
        v_l.append(np.zeros(3 * p))
        m = 2 + p + 10 * p
        indptr, indices, vals, pos = _csr(m, np.concatenate(r_l).astype(np.int64),
                                          np.concatenate(c_l).astype(np.int64),
                                          np.concatenate(v_l))
        S = np.zeros((10, 10))
        cols = np.empty((10, k), dtype=np.int64)
        S[P[(0, 0)], 0] = 1.0
        cols[0] = 1 + np.arange(k)
        for j in range(3):
            S[P[(0, 1 + j)], 1 + j] = _SQRT2 / 2
            cols[1 + j] = iV + 3 * np.arange(k) + j
        for e, (rr, cc) in enumerate(_SYM3):
            S[P[(1 + rr, 1 + cc)], 4 + e] = 1.0 if rr == cc else _SQRT2
            cols[4 + e] = iW + 6 * np.arange(k) + e
        return _Pattern(m, ixi + p, indptr, indices, vals, pos[n_const:], _SQRT2 / 2,
                        base + P[(0, 0)], "psd", S, cols)

    def _violated(self, rows: RobustRows, x: FloatArray) -> npt.NDArray[np.bool_]:
        """Rows that may fail at x: sufficient test ``a_z·z0 + ‖c‖ + max(0, λmax(Q)) ≤ b``.

        For ‖u‖ ≤ 1, ``c·u ≤ ‖c‖`` and ``uᵀQu ≤ max(0, λmax(Q))``; a row passing this test
        holds (the S-lemma LMI then has a solution ξ). Rows that fail it are added to the
        working set even if the exact test would pass: the result stays exact.
        """
        k = rows.a_z.shape[1]
        iV = 1 + k
        iW = iV + 3 * k
        z0 = x[1:1 + k]
        V = x[iV:iV + 3 * k].reshape(k, 3)
        Wv = x[iW:iW + 6 * k].reshape(k, 6)
        W = np.empty((k, 3, 3))
        for e, (r, cc) in enumerate(_SYM3):
            W[:, r, cc] = Wv[:, e]
            W[:, cc, r] = Wv[:, e]
        Q = np.einsum("il,lrc->irc", rows.a_z, W)
        lmax = np.linalg.eigvalsh(Q)[:, -1]
        c = x[0] * rows.a_F + rows.a_z @ V
        lhs = rows.a_z @ z0 + np.sqrt((c * c).sum(axis=1)) + np.maximum(0.0, lmax)
        return np.asarray(lhs - rows.b > _row_tol(rows.b))

    def _worst_direction(self, rows: RobustRows, x: FloatArray, z: FloatArray) -> FloatArray:
        # The most active LMI's dual Z = [[z00, y/2ᵀ], [...]] ⪰ 0 of rank 1 ≈ t [1; u][1; u]ᵀ:
        # u = Z[1:, 0] / Z[0, 0]; F = ρ u points along the worst direction.
        p = rows.b.shape[0]
        zz = z[2 + p:].reshape(p, 10)
        i = int(np.argmax(zz[:, 0]))
        col = np.array([zz[i, _SVEC_POS[(0, 1 + j)]] / _SQRT2 for j in range(3)])
        nv = np.linalg.norm(col)
        return col / nv if nv > 0 else np.array([0.0, 0.0, -1.0])
