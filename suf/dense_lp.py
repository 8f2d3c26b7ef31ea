"""Ray LPs of the RFP with DAQP (a dense active-set solver), each answer certified.

The ray LP for a unit direction ``d̂`` is, in ``x = (f, λ)`` (f [N], λ [N], world)::

    max f   s.t.   (H d̂) f + G λ = g                  (6 base rows)
                   (A_F d̂) f + A_λ λ ≤ b               (friction and torque rows)
                   f ≤ force_bound_N / ‖d̂‖∞           (the box |F_i| ≤ bound along the ray)

Only the first column of the constraint matrix depends on ``d̂``; the rest is loaded once per
configuration. DAQP solves the LP through proximal-point iterations of its dual active-set QP
method (``H = 0``, automatic proximal regularisation) in about 10-20 µs here, against about
40 µs of fixed overhead per ``run()`` for HiGHS. Consecutive rays start from the previous ray's
active set (DAQP ``sense = 1``), which halves the iterations along the Fibonacci spiral.

Exactness: DAQP stops on its own tolerances, so every answer is checked with an LP optimality
certificate from its primal ``x`` and multipliers ``y`` (``min cᵀx``, ``c = −e_f``): primal
feasibility, stationarity ``c + Aᵀy = 0``, the multipliers' signs, and a zero duality gap,
each to :data:`CERT_TOL` relative. A ray that fails (or that DAQP does not solve) is re-solved
with HiGHS (:class:`suf.lp.SupportLP`); ``fallbacks`` counts them. A support LP
(:class:`SupportDaqp`) that fails is first re-solved once by DAQP with tight tolerances
(``primal_tol`` 1e-9, ``dual_tol`` 1e-14) from the failed answer's working set, which passed
the certificate on every failure of the torso-push bench (≈ 0.5 per tick), at a twentieth of a
HiGHS solve; HiGHS stays the last resort.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np
import numpy.typing as npt

from suf.lp import LpOutcome, SupportLP
from suf.problem import SufProblem

FloatArray = npt.NDArray[np.float64]

#: Relative tolerance of the optimality certificate (scaled by max(1, |row data|)).
CERT_TOL = 1e-9

#: DAQP tolerances of the one retry of a support LP whose answer failed the certificate
#: (DAQP's defaults: 1e-6 and 1e-12); tight enough to pass where the default answer fails.
_RETRY_PRIMAL_TOL = 1e-9
_RETRY_DUAL_TOL = 1e-14
#: Iteration cap of that retry: most need < 30 iterations (≈ 10 µs), a few need hundreds
#: (≈ 0.5 ms); past the cap HiGHS (≈ 0.25 ms) answers instead.
_RETRY_ITER_LIMIT = 150

_EQ = 5        # DAQP sense: equality
_ACTIVE = 1    # DAQP sense: inequality in the initial working set
_INF = 1e30


@dataclass
class RayOutcome:
    """One ray LP.

    Attributes:
        status: "optimal" or "infeasible" (no (F, λ) with F on the ray, not even F = 0).
        value: the largest f [N] with f·d̂ in the RFP (negative: the origin is outside).
        lam: (m,) contact forces at the optimum, world [N].
        certified: True if the DAQP answer passed the certificate (else HiGHS answered).
    """

    status: str
    value: float
    lam: FloatArray
    certified: bool


class RayLP:
    """Certified ray LPs ``max f, f·d̂ ∈ RFP`` on one configuration at a time (DAQP, dense).

    Args:
        warm_start: start each LP from the previous LP's active set (across rays and across
            configurations of the same size).
    """

    def __init__(self, warm_start: bool = True) -> None:
        self.warm_start = warm_start
        self.fallbacks = 0
        self.lp_count = 0
        self._fallback_lp: SupportLP | None = None
        self._shape: tuple[int, int] = (0, 0)
        self._sense = np.zeros(0, dtype=np.int32)

    # ------------------------------------------------------------------------------------
    def load(self, prob: SufProblem) -> None:
        """Load the constraints of ``prob`` (column 0, the ray column, is set per ray)."""
        m = prob.n_lambda
        p = prob.n_rows
        nr = 6 + p + 1
        A = np.zeros((nr, 1 + m))
        A[:6, 1:] = prob.G
        A[6:6 + p, 1:] = prob.A_lam
        A[-1, 0] = 1.0
        self._A = A
        self._C = np.vstack([prob.H, prob.A_F])          # (6 + p, 3): column 0 = C d̂
        self._bu = np.concatenate([prob.g, prob.b, [prob.force_bound_N]])
        self._bl = np.concatenate([prob.g, np.full(p, -_INF), [-_INF]])
        self._scale = 1.0 + np.abs(np.hstack([self._C, A[:-1, 1:]])).max(axis=1)
        self._scale = np.append(self._scale * (1.0 + np.abs(self._bu[:-1])), 1.0)
        if (nr, m) != self._shape or not self.warm_start:
            self._sense = np.zeros(nr, dtype=np.int32)
            self._sense[:6] = _EQ
        self._shape = (nr, m)
        self._H = np.zeros((1 + m, 1 + m))
        self._c = np.zeros(1 + m)
        self._c[0] = -1.0
        self._bound = prob.force_bound_N
        self._prob = prob

    def _column(self, d: FloatArray) -> FloatArray:
        col = np.empty(self._A.shape[0])
        col[:-1] = self._C @ d
        col[-1] = float(np.abs(d).max())
        return col

    def ray(self, direction: FloatArray) -> RayOutcome:
        """Solve the ray LP along ``direction`` (world, need not be unit; value per unit)."""
        d = np.asarray(direction, dtype=float)
        d = d / np.linalg.norm(d)
        return self._solve(d, self._column(d))

    def _solve(self, d: FloatArray, col: FloatArray) -> RayOutcome:
        A = self._A
        A[:, 0] = col
        self.lp_count += 1
        x, _, flag, info = daqp.solve(self._H, self._c, A, self._bu, self._bl, self._sense)
        if flag == 1:
            y = np.asarray(info["lam"])
            if self._certified(A, x, y):
                if self.warm_start:
                    s = self._sense
                    s[6:] = 0
                    s[6:][y[6:] != 0.0] = _ACTIVE
                return RayOutcome("optimal", float(x[0]), np.asarray(x[1:]).copy(), True)
        # Reset the working set: the last one did not lead to a certified optimum.
        self._sense[6:] = 0
        return self._highs(d)

    def _certified(self, A: FloatArray, x: FloatArray, y: FloatArray) -> bool:
        tol = CERT_TOL
        r = A @ x
        sc = self._scale
        if np.any(r - self._bu > tol * sc) or np.any(self._bl - r > tol * sc):
            return False
        # min cᵀx: c + Aᵀ y = 0 with y ≥ 0 on rows at the upper bound, ≤ 0 at the lower.
        if np.abs(self._c + A.T @ y).max() > tol * (1.0 + np.abs(y).max()):
            return False
        ineq = y[6:]
        up = ineq > 0.0
        lo = ineq < 0.0
        bu = self._bu[6:]
        if np.any(lo & (self._bl[6:] <= -_INF)):
            return False
        dual = -(y[:6] @ self._bu[:6]) - ineq[up] @ bu[up] - ineq[lo] @ self._bl[6:][lo]
        return bool(abs(-x[0] - dual) <= tol * max(1.0, abs(x[0])) * (1.0 + np.abs(y).max()))

    def _highs(self, d: FloatArray) -> RayOutcome:
        self.fallbacks += 1
        if self._fallback_lp is None:
            self._fallback_lp = SupportLP(ray=True)
        lp = self._fallback_lp
        lp.load(self._prob)
        out = lp.ray(d)
        if out.status != "optimal":
            return RayOutcome("infeasible", -np.inf, out.lam, False)
        return RayOutcome("optimal", out.value, out.lam, False)

    def rays(self, directions: FloatArray) -> tuple[FloatArray, bool]:
        """Ray lengths [N] along each row of ``directions`` (unit); stops at an infeasible ray.

        The certificate is checked for all rays at once after the DAQP loop; rays that fail
        are re-solved with HiGHS.

        Returns:
            (values, feasible): ``values[k]`` is the ray LP value along ``directions[k]``;
            ``feasible`` is False if some ray LP is infeasible (then values are incomplete).
        """
        A = self._A
        n = directions.shape[0]
        nr = A.shape[0]
        cols = np.empty((n, nr))
        cols[:, :-1] = directions @ self._C.T
        cols[:, -1] = np.abs(directions).max(axis=1)
        X = np.zeros((n, A.shape[1]))
        Y = np.zeros((n, nr))
        ok = np.zeros(n, dtype=bool)
        H, c, bu, bl, sense = self._H, self._c, self._bu, self._bl, self._sense
        warm = self.warm_start
        for k in range(n):
            A[:, 0] = cols[k]
            x, _, flag, info = daqp.solve(H, c, A, bu, bl, sense)
            if flag == 1:
                X[k] = x
                y = info["lam"]
                Y[k] = y
                ok[k] = True
                if warm:
                    sense[6:] = 0
                    sense[6:][y[6:] != 0.0] = _ACTIVE
            else:
                sense[6:] = 0
        self.lp_count += n
        ok &= self._certified_many(cols, X, Y)
        out = X[:, 0].copy()
        for k in np.flatnonzero(~ok).tolist():
            r = self._highs(directions[k])
            if r.status != "optimal":
                return out[:k], False
            out[k] = r.value
        return out, True

    def _certified_many(self, cols: FloatArray, X: FloatArray, Y: FloatArray
                        ) -> npt.NDArray[np.bool_]:
        """The certificate of :meth:`_certified` for many rays at once (rows of X, Y)."""
        tol = CERT_TOL
        rest = self._A[:, 1:]
        r = X[:, 1:] @ rest.T + cols * X[:, :1]
        sc = self._scale
        ok = np.all(r - self._bu <= tol * sc, axis=1) & np.all(self._bl - r <= tol * sc, axis=1)
        ymax = 1.0 + np.abs(Y).max(axis=1)
        stat0 = np.abs(np.einsum("ij,ij->i", cols, Y) - 1.0)
        stat = np.maximum(stat0, np.abs(Y @ rest).max(axis=1))
        ok &= stat <= tol * ymax
        ineq = Y[:, 6:]
        up = np.maximum(ineq, 0.0)
        lo = np.minimum(ineq, 0.0)
        free_lo = self._bl[6:] <= -_INF
        ok &= ~np.any((lo < 0.0) & free_lo, axis=1)
        bl = np.where(free_lo, 0.0, self._bl[6:])
        dual = -(Y[:, :6] @ self._bu[:6]) - up @ self._bu[6:] - lo @ bl
        ok &= np.abs(-X[:, 0] - dual) <= tol * np.maximum(1.0, np.abs(X[:, 0])) * ymax
        return ok


@dataclass
class SupportBatch:
    """Support LPs along several directions (:meth:`SupportDaqp.support_many`).

    Attributes:
        status: "optimal", or "infeasible" if some LP was infeasible (the RFP is empty; the
            other fields then hold only the LPs before it).
        values: (k,) ``c_k·F_k`` at each optimum [N].
        F: (k, 3) optimal forces, world [N] (each a point of the RFP).
        active: (k, 3 + p) DAQP's active inequality rows (box rows, then friction and torque
            rows) at each optimum, the warm start for the same direction next time; all False
            for an answer that came from the HiGHS fallback.
    """

    status: str
    values: FloatArray
    F: FloatArray
    active: npt.NDArray[np.bool_]


class SupportDaqp:
    """Support-function LPs ``h(c) = max c·F`` over the RFP with DAQP, each answer certified.

    Same interface as :class:`suf.lp.SupportLP` (``load``, ``support``, ``lp_count``) and
    the same LP: variables ``(F, λ)``, the 6 base equalities, the friction and torque rows and
    the box ``|F_i| ≤ force_bound_N``. The constraint matrix is fixed per configuration, only
    the cost changes, and each LP starts from the previous LP's active set, or from an active
    set given by the caller (``active``: e.g. the same direction's active set at the previous
    control tick, see :attr:`last_active`). Every DAQP answer passes the certificate of
    :class:`RayLP` (primal feasibility, stationarity, multiplier signs, zero duality gap,
    relative :data:`CERT_TOL`), or is re-solved once by DAQP with tight tolerances from the
    failed answer's working set (``retries``; the certificate again), or by HiGHS
    (``fallbacks``): a warm start changes how fast an answer comes, never which answer is
    accepted.
    """

    def __init__(self) -> None:
        self.lp_count = 0
        self.fallbacks = 0
        self.retries = 0
        self._highs: SupportLP | None = None
        self._highs_loaded = False
        self._shape: tuple[int, int] = (0, 0)
        self._sense = np.zeros(0, dtype=np.int32)
        #: Active inequality rows (3 + p,) of the last :meth:`support` answer (None: HiGHS).
        self.last_active: npt.NDArray[np.bool_] | None = None

    @property
    def n_ineq(self) -> int:
        """Number of inequality rows of the loaded problem (3 box rows + friction + torque)."""
        return self._A.shape[0] - 6

    def load(self, prob: SufProblem) -> None:
        """Load the constraints of ``prob`` (rows: 6 equalities, 3 box rows, inequalities)."""
        m = prob.n_lambda
        p = prob.n_rows
        nr = 6 + 3 + p
        A = np.zeros((nr, 3 + m))
        A[:6, :3] = prob.H
        A[:6, 3:] = prob.G
        A[6:9, :3] = np.eye(3)
        A[9:, :3] = prob.A_F
        A[9:, 3:] = prob.A_lam
        B = prob.force_bound_N
        self._A = A
        self._bu = np.concatenate([prob.g, [B, B, B], prob.b])
        self._bl = np.concatenate([prob.g, [-B, -B, -B], np.full(p, -_INF)])
        self._scale = (1.0 + np.abs(A).max(axis=1)) * (1.0 + np.minimum(np.abs(self._bu), 1e3))
        if (nr, m) != self._shape:
            self._sense = np.zeros(nr, dtype=np.int32)
            self._sense[:6] = _EQ
        self._shape = (nr, m)
        self._H = np.zeros((3 + m, 3 + m))
        self._c = np.zeros(3 + m)
        self._prob = prob
        self._highs_loaded = False

    def _check_active(self, active: npt.NDArray[np.bool_]) -> None:
        if active.shape[-1] != self.n_ineq:
            raise ValueError(f"active: expected {self.n_ineq} inequality rows, "
                             f"got {active.shape[-1]}")

    def support(self, c: FloatArray, active: npt.NDArray[np.bool_] | None = None
                ) -> LpOutcome:
        """Solve ``max c·F`` (c need not be unit; the value is then c·F_opt) [N].

        Args:
            c: (3,) cost direction, world.
            active: optional (3 + p,) initial working set of inequality rows (None: the
                previous LP's active set).
        """
        cost = self._c
        cost[:3] = -np.asarray(c, dtype=float)
        cost[3:] = 0.0
        self.lp_count += 1
        A = self._A
        s = self._sense
        if active is not None:
            self._check_active(active)
            s[6:] = active
        x, _, flag, info = daqp.solve(self._H, cost, A, self._bu, self._bl, s)
        y = np.asarray(info["lam"])
        ok = flag == 1 and _certificate(A, self._bu, self._bl, cost, x, y, self._scale)
        if not ok:
            s[6:] = (y[6:] != 0.0) if flag == 1 else 0
            xy = self._retry(cost)
            if xy is not None:
                x, y = xy
                ok = True
        if ok:
            act = y[6:] != 0.0
            s[6:] = act
            self.last_active = act
            return LpOutcome("optimal", float(-(cost @ x)), np.asarray(x[:3]).copy(),
                             np.asarray(x[3:]).copy())
        s[6:] = 0
        self.last_active = None
        return self._fallback(c)

    def _retry(self, cost: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """Re-solve an LP whose answer failed the certificate with DAQP's tight tolerances.

        Starts from the working set in ``self._sense``. Returns (x, y) if the new answer
        passes the certificate, else None (then HiGHS answers).
        """
        self.retries += 1
        x, _, flag, info = daqp.solve(self._H, cost, self._A, self._bu, self._bl, self._sense,
                                      primal_tol=_RETRY_PRIMAL_TOL, dual_tol=_RETRY_DUAL_TOL,
                                      iter_limit=_RETRY_ITER_LIMIT)
        if flag != 1:
            return None
        y = np.asarray(info["lam"])
        if not _certificate(self._A, self._bu, self._bl, cost, x, y, self._scale):
            return None
        return np.asarray(x), y

    def _fallback(self, c: FloatArray) -> LpOutcome:
        self.fallbacks += 1
        if self._highs is None:
            self._highs = SupportLP()
        if not self._highs_loaded:
            self._highs.load(self._prob)
            self._highs_loaded = True
        return self._highs.support(c)

    def support_many(self, C: FloatArray, active: npt.NDArray[np.bool_] | None = None
                     ) -> SupportBatch:
        """``max c_k·F`` for each row of ``C`` (k, 3), certified all at once after DAQP.

        Args:
            C: (k, 3) cost directions, world.
            active: optional (k, 3 + p) initial working set of each LP (a row of all False:
                start from the previous LP's active set, as without ``active``).

        Answers that fail the certificate (or that DAQP does not solve) are re-solved with
        HiGHS. Stops at the first infeasible LP (``status == "infeasible"``).
        """
        C = np.asarray(C, dtype=float)
        k = C.shape[0]
        A, bu, bl, H, s = self._A, self._bu, self._bl, self._H, self._sense
        nx = A.shape[1]
        nr = A.shape[0]
        if active is not None:
            self._check_active(active)
            given = np.asarray(active.any(axis=1), dtype=bool)
        costs = np.zeros((k, nx))
        costs[:, :3] = -C
        X = np.zeros((k, nx))
        Y = np.zeros((k, nr))
        ok = np.zeros(k, dtype=bool)
        for j in range(k):
            if active is not None and given[j]:
                s[6:] = active[j]
            x, _, flag, info = daqp.solve(H, costs[j], A, bu, bl, s)
            if flag == 1:
                X[j] = x
                y = info["lam"]
                Y[j] = y
                ok[j] = True
                s[6:] = y[6:] != 0.0
            else:
                s[6:] = 0
        self.lp_count += k
        ok &= _certificates(A, bu, bl, costs, X, Y, self._scale)
        values = np.einsum("ij,ij->i", C, X[:, :3])
        F = X[:, :3].copy()
        act = Y[:, 6:] != 0.0
        for j in np.flatnonzero(~ok).tolist():
            s[6:] = act[j]
            xy = self._retry(costs[j])
            if xy is not None:
                x, y = xy
                values[j] = float(C[j] @ x[:3])
                F[j] = x[:3]
                act[j] = y[6:] != 0.0
                ok[j] = True
                continue
            out = self._fallback(C[j])
            act[j] = False
            if out.status != "optimal":
                return SupportBatch("infeasible", values[:j], F[:j], act[:j])
            values[j] = out.value
            F[j] = out.F
        self.last_active = act[-1] if k and ok[-1] else None
        return SupportBatch("optimal", values, F, act)


def _certificate(A: FloatArray, bu: FloatArray, bl: FloatArray, c: FloatArray,
                 x: FloatArray, y: FloatArray, scale: FloatArray) -> bool:
    """LP optimality of x for ``min cᵀx, bl ≤ Ax ≤ bu`` with multipliers y (DAQP's signs)."""
    tol = CERT_TOL
    r = A @ x
    if np.any(r - bu > tol * scale) or np.any(bl - r > tol * scale):
        return False
    ymax = 1.0 + float(np.abs(y).max())
    if np.abs(c + A.T @ y).max() > tol * ymax * (1.0 + float(np.abs(c).max())):
        return False
    up = y > 0.0
    lo = y < 0.0
    if np.any(up & (bu >= _INF)) or np.any(lo & (bl <= -_INF)):
        return False
    dual = -(y[up] @ bu[up]) - (y[lo] @ bl[lo])
    primal = float(c @ x)
    return bool(abs(primal - dual) <= tol * max(1.0, abs(primal)) * ymax)


def _certificates(A: FloatArray, bu: FloatArray, bl: FloatArray, C: FloatArray,
                  X: FloatArray, Y: FloatArray, scale: FloatArray) -> npt.NDArray[np.bool_]:
    """:func:`_certificate` for many LPs at once (rows of the costs C, X and Y)."""
    tol = CERT_TOL
    R = X @ A.T
    ok = np.all(R - bu <= tol * scale, axis=1) & np.all(bl - R <= tol * scale, axis=1)
    ymax = 1.0 + np.abs(Y).max(axis=1)
    stat = np.abs(C + Y @ A).max(axis=1)
    ok &= stat <= tol * ymax * (1.0 + np.abs(C).max(axis=1))
    up = Y > 0.0
    lo = Y < 0.0
    ok &= ~np.any((up & (bu >= _INF)) | (lo & (bl <= -_INF)), axis=1)
    dual = -(np.where(up, Y, 0.0) @ np.where(bu >= _INF, 0.0, bu)) \
        - (np.where(lo, Y, 0.0) @ np.where(bl <= -_INF, 0.0, bl))
    primal = np.einsum("ij,ij->i", C, X)
    ok &= np.abs(primal - dual) <= tol * np.maximum(1.0, np.abs(primal)) * ymax
    return ok
