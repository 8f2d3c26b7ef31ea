"""Strict lexicographic hierarchical QP (HQP) solver for the whole-body controller.

Scheme:

1. Level 0's equalities (floating-base EoM, contact accelerations; feet and prongs together are
   linearly dependent) are solved once with a rank-revealing QR: a particular solution ``x0``
   (least squares, minimum norm) and an orthonormal basis ``Z`` of the remaining freedom.
2. Each lower level is a small dense problem in ``x = x0 + Z z``:
   ``min ‖w ∘ (A (x0 + Z z) − b)‖² (+ ‖s‖²)`` subject to EVERY level-0 inequality (friction,
   unilateral / bounded normal forces, torque bounds) as a hard inequality, the fixed slacks
   of higher levels' inequalities, and the level's own inequalities relaxed by slacks s.
   First the unconstrained least-squares optimum is tried (it is exact when it satisfies the
   hard constraints and the level's inequalities); otherwise the QP backend (proxsuite or
   DAQP) solves it, warm-started from the previous tick.
3. After a level its achieved values are fixed: ``x0 ← x0 + Z z*``, ``Z ← Z N`` with N a basis
   of the null space of ``A Z``, and its slacks become fixed bounds. The achieved task value
   and slacks of a convex level are unique, so this is exactly the optimal set.
4. A level whose task cannot move in the remaining freedom (``‖A Z‖ ≈ 0``, e.g. torso linear
   acceleration with both prongs down) is skipped with status ``no_freedom``.

Every QP status is checked and the final x is verified against level 0 (finite, inequalities
within tolerance); on failure a :class:`~wbc.errors.SolverError` carrying the failing level's QP
is raised, never a partial solution. NaN/inf inputs raise :class:`~wbc.errors.NonFiniteInput`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

from wbc.errors import (
    FailedQp,
    InfeasibleProblem,
    NonFiniteInput,
    SolveContext,
    SolverError,
)
from wbc.formulation import Level, WbcProblem

FloatArray = npt.NDArray[np.float64]
Backend = Literal["proxsuite", "daqp"]

_geqp3 = lapack.dgeqp3
_orgqr = lapack.dorgqr
_trtrs = lapack.dtrtrs
_posv = lapack.dposv
_perf = time.perf_counter


# --------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True)
class LevelReport:
    """Outcome of one level.

    Attributes:
        name: Level name.
        status: ``"solved_ls"`` (least-squares optimum was feasible), ``"solved_qp"`` (QP
            backend), ``"no_freedom"`` (task cannot move in the remaining freedom; skipped),
            ``"empty"`` (no rows), ``"equalities"`` (level 0's equality solve), ``"dropped"``
            (not solved: :meth:`HqpSolver.solve` was asked for fewer levels; its residual and
            violation are reported at the final x, which leaves it unoptimised).
        n_free: Dimension of the freedom left when the level started.
        rank: Rank of the level's equality rows in that freedom.
        residual: ``‖w ∘ (A x − b)‖`` at the final x (task units).
        violation: Largest violation of the level's inequalities at the final x (≥ 0).
        time_s: Wall time spent on the level [s].
        iterations: QP iterations (0 without a QP).
    """

    name: str
    status: str
    n_free: int
    rank: int
    residual: float
    violation: float
    time_s: float
    iterations: int


@dataclass(frozen=True)
class HqpSolution:
    """Solution of a hierarchy.

    Attributes:
        x: Decision vector (q̈, λ).
        qdd: Generalised acceleration (nv,) [m/s², rad/s²] (base part in the base frame).
        forces: Contact forces (k × 3), world frame [N], in contact order.
        tau: Joint torques (na,) [N·m] (empty when solved from bare levels).
        levels: One :class:`LevelReport` per level.
        solve_time_s: Total wall time of :meth:`HqpSolver.solve` [s].
        backend: QP backend used for levels that needed a QP.
    """

    x: FloatArray
    qdd: FloatArray
    forces: FloatArray
    tau: FloatArray
    levels: tuple[LevelReport, ...]
    solve_time_s: float
    backend: str

    def dropped_levels(self) -> tuple[int, ...]:
        """Return the indices of the levels left out of the solve (``n_levels``)."""
        return tuple(i for i, r in enumerate(self.levels) if r.status == "dropped")

    def no_freedom_levels(self) -> tuple[int, ...]:
        """Return the indices of the levels skipped because no freedom was left."""
        return tuple(i for i, r in enumerate(self.levels) if r.status == "no_freedom")


# --------------------------------------------------------------------------------------------
# Linear algebra


_TRIU_MASKS: dict[tuple[int, int], FloatArray] = {}


def _triu_mask(rows: int, cols: int) -> FloatArray:
    """1.0 on and above the diagonal of a (rows × cols) array, else 0.0 (cached)."""
    mask = _TRIU_MASKS.get((rows, cols))
    if mask is None:
        mask = np.triu(np.ones((rows, cols)))
        mask.flags.writeable = False
        if len(_TRIU_MASKS) > 256:
            _TRIU_MASKS.clear()
        _TRIU_MASKS[(rows, cols)] = mask
    return mask


def ls_nullspace(M: FloatArray, r: FloatArray, rtol: float) -> tuple[FloatArray, FloatArray, int]:
    """Minimum-norm least-squares solution of ``M z ≈ r`` and a null-space basis of M.

    Rank-revealing QR with column pivoting of Mᵀ (LAPACK dgeqp3): ``Mᵀ Π = Q R``; the rank is
    the number of ``|R_ii| > rtol · |R_00|``.

    Returns:
        z: (n,) minimum-norm least-squares solution.
        N: (n × (n − rank)) orthonormal basis of the null space of M.
        rank: Numerical rank of M.
    """
    m, n = M.shape
    if m == 0 or n == 0:
        return np.zeros(n), np.eye(n), 0
    qr, jpvt, tau, _, info = _geqp3(M.T)
    if info != 0:
        raise FloatingPointError(f"dgeqp3 failed (info {info})")
    d = np.abs(qr.diagonal())
    dmax = float(d[0])
    if not math.isfinite(dmax):
        raise FloatingPointError("non-finite matrix in the null-space computation")
    # |R_ii| is non-increasing with column pivoting: the rank is the first index below tol.
    rank = int(np.count_nonzero(d > rtol * dmax)) if dmax > 0.0 else 0
    if m >= n:
        a = qr[:, :n]
    else:
        a = np.zeros((n, n), order="F")
        a[:, :m] = qr
    Q, _, info = _orgqr(a, tau)
    if info != 0:
        raise FloatingPointError(f"dorgqr failed (info {info})")
    if rank == 0:
        return np.zeros(n), Q, 0
    c = r[jpvt - 1]
    if rank == m:
        # Full row rank: R^T y = c (R upper triangular m × m).
        y, info = _trtrs(qr[:m, :m], c, lower=0, trans=1)
    else:
        Rk = qr[:rank] * _triu_mask(rank, m)
        _, y, info = _posv(Rk @ Rk.T, Rk @ c, lower=0)
    if info != 0:
        raise FloatingPointError(f"least-squares solve failed (info {info})")
    return Q[:, :rank] @ y, Q[:, rank:], rank


# --------------------------------------------------------------------------------------------
# QP backends


@dataclass(frozen=True)
class QpResult:
    """Result of one backend solve: primal z, status, success, infeasibility, iterations, duals.

    ``dual`` holds one multiplier per row of C (non-zero where the row is active).
    """

    z: FloatArray
    status: str
    ok: bool
    infeasible: bool
    iterations: int
    dual: FloatArray | None = None


class QpBackend(Protocol):
    """A dense QP solver ``min ½zᵀHz + gᵀz s.t. lb ≤ Cz ≤ ub`` reused across ticks by key.

    A backend may set ``uses_primal_guess = False`` (class attribute) when it ignores
    ``z_guess``; the solver then skips computing it. Without the attribute a guess is passed.
    """

    name: str

    def solve(
        self,
        key: tuple[int, int, int],
        H: FloatArray,
        g: FloatArray,
        C: FloatArray,
        lb: FloatArray,
        ub: FloatArray,
        z_guess: FloatArray | None,
        first: bool = False,
    ) -> QpResult:
        """Solve; ``key`` = (level, n, rows) selects the preallocated workspace.

        ``first`` marks the first QP of a hierarchy, the only one that can be infeasible.
        """
        ...


class ProxsuiteBackend:
    """proxsuite dense QPs, one allocated per (level, size) and warm-started every tick.

    Args:
        max_iter: Iteration cap per solve.
        eps_abs: Absolute tolerance.
        update_preconditioner: Recompute the preconditioner on every update (170–250 µs
            more per tick; off by default, computed at first init only).
    """

    name = "proxsuite"
    uses_primal_guess = True

    def __init__(
        self, max_iter: int = 300, eps_abs: float = 1e-10, update_preconditioner: bool = False
    ) -> None:
        from proxsuite import proxqp

        self._proxqp = proxqp
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
        self._infeasible = proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE
        self.max_iter = int(max_iter)
        self.eps_abs = float(eps_abs)
        self.update_preconditioner = bool(update_preconditioner)
        self._qps: dict[tuple[int, int, int], object] = {}
        self._duals: dict[tuple[int, int, int], FloatArray] = {}
        self._no_eq = np.zeros(0)

    def solve(
        self,
        key: tuple[int, int, int],
        H: FloatArray,
        g: FloatArray,
        C: FloatArray,
        lb: FloatArray,
        ub: FloatArray,
        z_guess: FloatArray | None,
        first: bool = False,
    ) -> QpResult:
        """Solve one level's QP (see :class:`QpBackend`)."""
        qp = self._qps.get(key)
        n, p = H.shape[0], C.shape[0]
        if qp is None:
            qp = self._proxqp.dense.QP(n, 0, p)
            s = qp.settings
            s.eps_abs = self.eps_abs
            s.eps_rel = 0.0
            s.max_iter = self.max_iter
            s.verbose = False
            s.initial_guess = self._proxqp.InitialGuess.WARM_START
            qp.init(H, g, None, None, C, lb, ub, compute_preconditioner=True)
            self._qps[key] = qp
        else:
            qp.update(H, g, None, None, C, lb, ub,  # type: ignore[attr-defined]
                      update_preconditioner=self.update_preconditioner)
        # proxsuite's default infeasibility threshold (1e-4) flags the thin but feasible sets
        # of the lower levels; only the first QP of a hierarchy can really be infeasible.
        qp.settings.eps_primal_inf = 1e-4 if first else 1e-9  # type: ignore[attr-defined]
        x_guess = z_guess if z_guess is not None else np.zeros(n)
        dual = self._duals.get(key)
        qp.solve(x_guess, self._no_eq, dual if dual is not None else np.zeros(p))  # type: ignore[attr-defined]
        res = qp.results  # type: ignore[attr-defined]
        status = res.info.status
        z = np.array(res.x)
        ok = status == self._solved and math.isfinite(float(z.sum()))
        if ok:
            self._duals[key] = np.array(res.z)
        else:
            self._duals.pop(key, None)
        return QpResult(z, str(status).split(".")[-1], ok, status == self._infeasible,
                        int(res.info.iter), np.array(res.z) if ok else None)


class DaqpBackend:
    """DAQP (dual active set) with one workspace per (level, size), reusing its active set.

    Args:
        iter_limit: Iteration cap per solve (bounds the work of a solve deterministically).
        time_limit_s: Wall-time cap per solve [s] (0, the default, disables it). DAQP measures
            wall time, so on a loaded machine a preempted solve hit a 5 ms cap and failed
            (exit flag -7) although it needed a few µs of work; the loop's deadline accounting
            is the place for wall time, the iteration cap bounds the solve.
        primal_tol: Primal feasibility tolerance.
        eps_prox: Proximal-point regularisation (exact for semi-definite Hessians).
        retry_primal_tol: Primal tolerance of the one cold retry after a failed solve.
    """

    name = "daqp"
    uses_primal_guess = False
    """DAQP warm-starts from its own working set, not from a primal guess."""
    _INF = 1e30

    def __init__(
        self,
        iter_limit: int = 1000,
        time_limit_s: float = 0.0,
        primal_tol: float = 1e-9,
        eps_prox: float = 1e-6,
        retry_primal_tol: float = 1e-7,
    ) -> None:
        import daqp

        self._daqp = daqp
        self.settings = {
            "iter_limit": int(iter_limit),
            "time_limit": float(time_limit_s),
            "primal_tol": float(primal_tol),
            # The reduced Hessians are only positive semi-definite (a task has fewer rows than
            # the freedom left): DAQP's proximal-point iterations solve them exactly, where a
            # tiny Tikhonov term made it report false infeasibility (cond ~1e10).
            "eps_prox": float(eps_prox),
        }
        self._models: dict[tuple[int, int, int], object] = {}
        self._retry_settings = {**self.settings,
                                "primal_tol": max(float(primal_tol), float(retry_primal_tol))}
        self.retries = 0
        """Failed solves retried cold with ``retry_primal_tol``."""

    def _cold_model(self, key: tuple[int, int, int], H: FloatArray, g: FloatArray,
                    C: FloatArray, lo: FloatArray, up: FloatArray) -> object:
        model = self._daqp.Model()
        model.setup(H, g, C, up, lo)
        model.settings = self.settings
        self._models[key] = model
        return model

    def solve(
        self,
        key: tuple[int, int, int],
        H: FloatArray,
        g: FloatArray,
        C: FloatArray,
        lb: FloatArray,
        ub: FloatArray,
        z_guess: FloatArray | None,
        first: bool = False,
    ) -> QpResult:
        """Solve one level's QP (see :class:`QpBackend`)."""
        inf = self._INF
        lo = np.maximum(lb, -inf)
        up = np.minimum(ub, inf)
        Cc = np.ascontiguousarray(C)
        model = self._models.get(key)
        warm = False
        if model is not None:
            flag = model.update(H=H, f=g, A=Cc, bupper=up, blower=lo)  # type: ignore[attr-defined]
            warm = flag >= 0
        if not warm:
            model = self._cold_model(key, H, g, Cc, lo, up)
        z, _fval, exitflag, info = model.solve()  # type: ignore[attr-defined]
        z = np.array(z)
        ok = exitflag in (1, 2) and math.isfinite(float(z.sum()))
        if not ok:
            # DAQP cycled (exit flag -2) twice in 10 minutes of the repeated prong trial: once
            # from the working set kept from the previous tick (a cold start solved that QP in
            # 8 iterations), once from a cold start on a degenerate QP with rows active at the
            # 1e-8 margin (solved in 20 iterations with primal_tol 1e-7, violation 2e-14).
            # Retry once cold with the looser primal tolerance; the HQP still verifies the final
            # x against feas_tol. The retry's workspace is not kept.
            self.retries += 1
            model = self._daqp.Model()
            model.setup(H, g, Cc, up, lo)
            model.settings = self._retry_settings
            z, _fval, exitflag, info = model.solve()
            z = np.array(z)
            ok = exitflag in (1, 2) and math.isfinite(float(z.sum()))
            self._models.pop(key, None)
        if not ok:
            self._models.pop(key, None)  # drop a possibly bad working set
        lam = info.get("lam")
        return QpResult(z, f"DAQP_EXITFLAG_{exitflag}", ok, exitflag == -1,
                        int(info.get("iterations", 0)),
                        np.array(lam) if ok and lam is not None else None)


# --------------------------------------------------------------------------------------------
# The solver


def _first_non_finite(levels: Sequence[Level]) -> str | None:
    """Name the first NaN/inf field of the levels (NaN only for the bounds lb, ub)."""
    for i, lv in enumerate(levels):
        for fname in ("A", "b", "w", "C"):
            arr = getattr(lv, fname)
            if arr.size and not np.isfinite(arr).all():
                return f"level {i} ({lv.name}).{fname}{_task_of(lv, fname, arr)}"
        for fname in ("lb", "ub"):
            arr = getattr(lv, fname)
            if arr.size and np.isnan(arr).any():
                return f"level {i} ({lv.name}).{fname}{_task_of(lv, fname, arr)}"
        if lv.lb.size and ((lv.lb == math.inf).any() or (lv.ub == -math.inf).any()):
            return f"level {i} ({lv.name}).lb/ub (infinite bound of the wrong sign)"
    return None


def _task_of(lv: Level, fname: str, arr: FloatArray) -> str:
    bad = np.isnan(arr) if fname in ("lb", "ub") else ~np.isfinite(arr)
    rows = np.flatnonzero(bad.any(axis=1) if arr.ndim == 2 else bad)
    if rows.size == 0:
        return ""
    row = int(rows[0])
    spans = lv.in_rows if fname in ("C", "lb", "ub") else lv.eq_rows
    for name, (a, b) in zip(lv.task_names, spans, strict=False):
        if a <= row < b:
            return f" (task {name!r}, row {row - a})"
    return f" (row {row})"


class HqpSolver:
    """Strict lexicographic HQP over :class:`~wbc.formulation.Level` s (see module docstring).

    Args:
        backend: ``"proxsuite"`` or ``"daqp"`` (or a :class:`QpBackend` instance).
        rank_rtol: Relative rank tolerance of the rank-revealing QR.
        freedom_atol: A level is skipped when ``max |A Z| ≤ freedom_atol`` (no freedom).
        feas_tol: Absolute tolerance on hard inequalities [N, N·m] when verifying solutions.
        regularisation: Relative Tikhonov term added to each reduced Hessian (0 by default:
            both backends handle semi-definite Hessians; a term biases the level's optimum).
        ls_first: Try the least-squares optimum before calling the QP backend.
        qp_margin: Relaxation of every QP bound [N, N·m] (well inside feas_tol), against false
            infeasibility when the previous levels left constraints exactly active.
        dual_rtol: Relative multiplier above which an active hard row is frozen as an
            equality for the lower levels.
        slack_margin: Widening of a soft inequality row fixed at a non-zero violation
            [N, N·m] (the row's own units; well below any physical resolution).
    """

    def __init__(
        self,
        backend: Backend | QpBackend = "proxsuite",
        *,
        rank_rtol: float = 1e-9,
        freedom_atol: float = 1e-9,
        feas_tol: float = 1e-6,
        regularisation: float = 0.0,
        ls_first: bool = True,
        qp_margin: float = 1e-8,
        dual_rtol: float = 1e-7,
        slack_margin: float = 1e-6,
    ) -> None:
        if isinstance(backend, str):
            if backend == "proxsuite":
                self.backend: QpBackend = ProxsuiteBackend()
            elif backend == "daqp":
                self.backend = DaqpBackend()
            else:
                raise ValueError(f"backend must be 'proxsuite' or 'daqp', got {backend!r}")
        else:
            self.backend = backend
        self.rank_rtol = float(rank_rtol)
        self.freedom_atol = float(freedom_atol)
        self.feas_tol = float(feas_tol)
        self.regularisation = float(regularisation)
        self.ls_first = bool(ls_first)
        self.qp_margin = float(qp_margin)
        self.dual_rtol = float(dual_rtol)
        self.slack_margin = float(slack_margin)
        self._x_prev: dict[int, FloatArray] = {}

    # ----------------------------------------------------------------------------------------

    def solve(self, problem: WbcProblem | Sequence[Level],
              n_levels: int | None = None) -> HqpSolution:
        """Solve the hierarchy; raises instead of returning anything from a failed solve.

        ``n_levels`` solves only the first ``n_levels`` levels (at least 1); the others are
        reported as ``"dropped"``. The result is then the optimum of the truncated hierarchy,
        verified against level 0 like any other (the controller's degraded path when a
        low-priority level cannot be solved).

        Raises:
            NonFiniteInput: a level contains NaN/inf (NaN for bounds).
            InfeasibleProblem: level 0's inequalities cannot hold.
            SolverError: a QP failed or the result does not satisfy level 0.
        """
        t_start = _perf()
        if isinstance(problem, WbcProblem):
            levels = problem.levels
        else:
            levels = tuple(problem)
        if not levels:
            raise ValueError("solve needs at least one level")
        if n_levels is not None and not 1 <= n_levels <= len(levels):
            raise ValueError(f"n_levels must be in 1..{len(levels)}, got {n_levels}")
        try:
            x, reports = self._solve_levels(levels, problem, n_levels or len(levels))
        except SolverError:
            raise
        except (FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:
            self._raise_non_finite(levels, problem)
            raise SolverError(
                f"numerical failure: {exc}", level_index=-1, level_name="?", status="LINALG",
                context=_context(problem),
            ) from exc
        total = _perf() - t_start
        if isinstance(problem, WbcProblem):
            lay = problem.layout
            qdd = x[: lay.nv]
            forces = x[lay.nv :].reshape(lay.n_contacts, 3)
            tau = problem.torque_map @ x + problem.torque_offset
        else:
            qdd, forces, tau = x, np.zeros((0, 3)), np.zeros(0)
        return HqpSolution(x, qdd, forces, tau, reports, total, self.backend.name)

    def _raise_non_finite(self, levels: Sequence[Level], problem: object) -> None:
        bad = _first_non_finite(levels)
        if bad is not None:
            raise NonFiniteInput(bad)

    def _solve_levels(
        self, levels: Sequence[Level], problem: WbcProblem | Sequence[Level],
        n_solve: int,
    ) -> tuple[FloatArray, tuple[LevelReport, ...]]:
        perf = _perf
        L0 = levels[0]
        n = L0.A.shape[1]
        tol = self.feas_tol
        rtol = self.rank_rtol
        atol = self.freedom_atol
        t0 = perf()
        # Level 0 equalities: particular solution and basis of the freedom.
        if L0.A.shape[0]:
            w0 = L0.w
            x0, Z, rank0 = ls_nullspace(L0.A * w0[:, None], w0 * L0.b, rtol)
        else:
            x0, Z, rank0 = np.zeros(n), np.eye(n), 0
        # Hard inequalities, kept in reduced form: lo ≤ CZ z + cx ≤ up. Rows frozen as
        # equalities (strongly active at a level's optimum) leave this set; C_ver keeps every
        # row for the final verification. lo_t/up_t: the bounds widened by the tolerance.
        C_ver, lo_ver, up_ver = L0.C, L0.lb, L0.ub
        lo, up = L0.lb, L0.ub
        lo_t, up_t = lo - tol, up + tol
        CZ = L0.C @ Z
        cx = L0.C @ x0
        established = L0.C.shape[0] == 0
        times = [perf() - t0]
        statuses = ["equalities"]
        n_free = [n]
        ranks = [rank0]
        iters = [0]
        n_levels = n_solve
        for k in range(1, n_levels):
            t0 = perf()
            L = levels[k]
            r = Z.shape[1]
            n_free.append(r)
            it = 0
            has_eq = L.A.shape[0] > 0
            has_in = L.C.shape[0] > 0
            if r == 0:
                statuses.append("no_freedom" if (has_eq or has_in) else "empty")
                ranks.append(0)
                iters.append(0)
                times.append(perf() - t0)
                continue
            if has_eq:
                AZ = L.A @ Z
                no_move = not float(np.abs(AZ).max()) > atol
            else:
                no_move = True
            if no_move and not has_in:
                statuses.append("no_freedom" if has_eq else "empty")
                ranks.append(0)
                iters.append(0)
                times.append(perf() - t0)
                continue
            if has_eq and not no_move:
                w = L.w
                wAZ = AZ * w[:, None]
                res = w * (L.b - L.A @ x0)
                z_ls, Nk, rank = ls_nullspace(wAZ, res, rtol)
            else:
                wAZ = np.zeros((0, r))
                res = np.zeros(0)
                z_ls, Nk, rank = np.zeros(r), np.eye(r), 0
            if has_in:
                CkZ = L.C @ Z
                ck = L.C @ x0
                lk = L.lb - ck
                uk = L.ub - ck
            ok = False
            dual = None
            if self.ls_first:
                c_new = cx + CZ @ z_ls
                ok = bool((c_new >= lo_t).all()) and bool((c_new <= up_t).all())
                if ok and has_in:
                    vk = CkZ @ z_ls
                    ok = bool(((vk >= lk - tol) & (vk <= uk + tol)).all())
            last = k == n_levels - 1
            if ok:
                z = z_ls
                status = "solved_ls"
                cx = c_new
            else:
                lo_r = lo - cx
                up_r = up - cx
                z, it, dual = self._qp_level(k, L, problem, x0, Z, wAZ, res, CZ, lo_r, up_r,
                                             CkZ if has_in else None, lk if has_in else None,
                                             uk if has_in else None, established)
                status = "solved_qp"
                vh = CZ @ z
                cx = cx + vh
                if dual is not None and not last and CZ.shape[0]:
                    # Hard rows with a positive multiplier stay active on the whole optimal
                    # set (the gradient is the same at every optimum): freeze them as
                    # equalities. This removes the degenerate, thin feasible sets that made
                    # the backends report false infeasibility at the next levels.
                    d = np.abs(dual[: CZ.shape[0]])
                    act = (d > self.dual_rtol * max(1.0, float(d.max()))) & (
                        (np.abs(vh - lo_r) <= tol) | (np.abs(vh - up_r) <= tol))
                    if act.any():
                        Mx = np.concatenate([wAZ, CZ[act]]) if rank > 0 else CZ[act]
                        _, Nk, rank_act = ls_nullspace(Mx, np.zeros(Mx.shape[0]), rtol)
                        rank = max(rank, rank_act)  # now "rank > 0" triggers the update below
                        keep = ~act
                        CZ, cx, lo, up = CZ[keep], cx[keep], lo[keep], up[keep]
                        lo_t, up_t = lo - tol, up + tol
            established = True
            # Fix the level's achieved values.
            x0 = x0 + Z @ z
            if has_in:
                vk = CkZ @ z
                s = np.maximum(0.0, np.maximum(vk - uk, lk - vk))
                # a row fixed at its violation is exactly active: widen it by slack_margin so
                # that the levels below see a set with an interior (a thin one made the
                # backends report false infeasibility after a relaxed level)
                s[s > 0.0] += self.slack_margin
                C_ver = np.concatenate([C_ver, L.C])
                lo_ver = np.concatenate([lo_ver, L.lb - s])
                up_ver = np.concatenate([up_ver, L.ub + s])
                lo = np.concatenate([lo, L.lb - s])
                up = np.concatenate([up, L.ub + s])
                lo_t, up_t = lo - tol, up + tol
                CZ = np.concatenate([CZ, CkZ])
                cx = np.concatenate([cx, ck + vk])
            if not last and Nk.shape[1] < r:
                Z = Z @ Nk
                CZ = CZ @ Nk
            statuses.append(status)
            ranks.append(rank)
            iters.append(it)
            times.append(perf() - t0)
        for _ in range(n_levels, len(levels)):
            statuses.append("dropped")
            n_free.append(Z.shape[1])
            ranks.append(0)
            iters.append(0)
            times.append(0.0)
        x = x0
        # Verify against level 0 (and the fixed slacks).
        if not math.isfinite(float(x.sum())):
            raise FloatingPointError("non-finite solution")
        vx = C_ver @ x
        viol = np.maximum(lo_ver - vx, vx - up_ver)
        if viol.size and not bool((viol <= tol * 10.0).all()):
            worst = float(np.nanmax(viol)) if not np.isnan(viol).all() else math.nan
            self._raise_non_finite(levels, problem)
            cls = SolverError if established else InfeasibleProblem
            raise cls(
                f"solution violates level-0 inequalities by {worst:.3g}", level_index=0,
                level_name=L0.name, status="VERIFY_FAILED", context=_context(problem),
            )
        resid = self._residuals(levels, problem, x)
        p0 = L0.C.shape[0]
        reports = []
        for k, L in enumerate(levels):
            if k == 0:
                violation = float(max(0.0, viol[:p0].max())) if p0 else 0.0
            elif L.C.shape[0]:
                vk = L.C @ x
                violation = float(max(0.0, np.max(np.maximum(L.lb - vk, vk - L.ub))))
            else:
                violation = 0.0
            rk = resid[k]
            if not (math.isfinite(rk) and math.isfinite(violation)):
                # A NaN in a weight, target or bound can leave x finite; never hide it.
                self._raise_non_finite(levels, problem)
                raise FloatingPointError(f"non-finite residual at level {k} ({L.name})")
            reports.append(LevelReport(L.name, statuses[k], n_free[k], ranks[k], rk,
                                       violation, times[k], iters[k]))
        return x, tuple(reports)

    @staticmethod
    def _residuals(levels: Sequence[Level], problem: WbcProblem | Sequence[Level],
                   x: FloatArray) -> list[float]:
        """``‖w ∘ (A x − b)‖`` of every level (one product when the rows are stacked)."""
        st = problem.stacked if isinstance(problem, WbcProblem) else None
        if st is not None and len(st.starts) == len(levels) + 1:
            e = st.w * (st.A @ x - st.b)
            e *= e
            starts = st.starts
            nonempty = [i for i in range(len(levels)) if starts[i + 1] > starts[i]]
            out = [0.0] * len(levels)
            if nonempty:
                sums = np.add.reduceat(e, [starts[i] for i in nonempty]).tolist()
                for i, v in zip(nonempty, sums, strict=True):
                    out[i] = math.sqrt(v) if v >= 0.0 else math.nan
            return out
        return [float(np.linalg.norm(L.w * (L.A @ x - L.b))) if L.A.shape[0] else 0.0
                for L in levels]

    def _qp_level(
        self,
        k: int,
        L: Level,
        problem: WbcProblem | Sequence[Level],
        x0: FloatArray,
        Z: FloatArray,
        wAZ: FloatArray,
        res: FloatArray,
        CZ: FloatArray,
        lo_r: FloatArray,
        up_r: FloatArray,
        CkZ: FloatArray | None,
        lk: FloatArray | None,
        uk: FloatArray | None,
        established: bool,
    ) -> tuple[FloatArray, int, FloatArray | None]:
        """Solve level k's reduced QP; returns (z, iterations, multipliers of the hard rows)."""
        r = Z.shape[1]
        H = wAZ.T @ wAZ if wAZ.shape[0] else np.zeros((r, r))
        g = -(wAZ.T @ res) if wAZ.shape[0] else np.zeros(r)
        if self.regularisation > 0.0:
            scale = max(1.0, float(np.trace(H)) / r)
            H[np.diag_indices(r)] += self.regularisation * scale
        if CkZ is not None and lk is not None and uk is not None:
            p = CkZ.shape[0]
            Hs = np.zeros((r + p, r + p))
            Hs[:r, :r] = H
            Hs[r:, r:] = np.eye(p)
            gs = np.concatenate([g, np.zeros(p)])
            nh = CZ.shape[0]
            Cs = np.zeros((nh + 2 * p, r + p))
            Cs[:nh, :r] = CZ
            Cs[nh : nh + p, :r] = CkZ
            Cs[nh : nh + p, r:] = -np.eye(p)
            Cs[nh + p :, :r] = CkZ
            Cs[nh + p :, r:] = np.eye(p)
            inf = np.full(p, math.inf)
            ls = np.concatenate([lo_r, -inf, lk])
            us = np.concatenate([up_r, uk, inf])
            H, g, C, lq, uq = Hs, gs, Cs, ls, us
        else:
            C, lq, uq = CZ, lo_r, up_r
        nz = H.shape[0]
        wants_guess = getattr(self.backend, "uses_primal_guess", True)
        x_prev = self._x_prev.get(k) if wants_guess else None
        z_guess = None
        if x_prev is not None and x_prev.shape == x0.shape:
            z_guess = np.zeros(nz)
            z_guess[:r] = Z.T @ (x_prev - x0)
        key = (k, nz, C.shape[0])
        # The point reached by the higher levels (z = 0) is feasible, but only up to their solve
        # tolerance, with constraints exactly active: relax the hard rows so that z = 0 is
        # strictly feasible by qp_margin (else proxsuite reports false infeasibility).
        margin = self.qp_margin
        nh = CZ.shape[0]
        lq = lq.copy()
        uq = uq.copy()
        if established:
            np.minimum(lq[:nh], -margin, out=lq[:nh])
            np.maximum(uq[:nh], margin, out=uq[:nh])
        else:
            lq[:nh] -= margin
            uq[:nh] += margin
        result = self.backend.solve(key, H, g, C, lq, uq, z_guess, not established)
        if not result.ok:
            self._x_prev.pop(k, None)
            self._raise_non_finite(
                problem.levels if isinstance(problem, WbcProblem) else tuple(problem), problem
            )
            failed = FailedQp(H.copy(), g.copy(), C.copy(), lq.copy(), uq.copy(), x0.copy(),
                              Z.copy())
            if not established and not result.infeasible and _certified_infeasible(
                CZ, lq[:nh], uq[:nh]
            ):
                result = QpResult(result.z, result.status + "+DAQP_INFEASIBLE_CERTIFICATE",
                                  False, True, result.iterations)
            if result.infeasible and not established:
                raise InfeasibleProblem(
                    "level-0 inequalities (friction, normal-force bounds, torque bounds) are "
                    "infeasible", level_index=k, level_name=L.name, status=result.status,
                    qp=failed, context=_context(problem),
                )
            raise SolverError("QP not solved", level_index=k, level_name=L.name,
                              status=result.status, qp=failed, context=_context(problem))
        z = result.z[:r]
        if wants_guess:
            self._x_prev[k] = x0 + Z @ z
        return z, result.iterations, result.dual[:nh] if result.dual is not None else None


def _certified_infeasible(C: FloatArray, lb: FloatArray, ub: FloatArray) -> bool:
    """Return True if DAQP proves ``lb ≤ C z ≤ ub`` empty (error path only, not timed)."""
    import daqp

    n = C.shape[1]
    _, _, exitflag, _ = daqp.solve(np.eye(n), np.zeros(n), np.ascontiguousarray(C),
                                   np.minimum(ub, 1e30), np.maximum(lb, -1e30))
    return bool(exitflag == -1)


def _context(problem: WbcProblem | Sequence[Level]) -> SolveContext:
    if isinstance(problem, WbcProblem):
        return SolveContext(problem.q.copy(), problem.v.copy(), problem.levels)
    return SolveContext(None, None, tuple(problem))
