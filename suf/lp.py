"""The support-function LP of the RFP, with HiGHS (dual simplex, warm-started).

``h(c) = max c·F`` over ``(F, λ)`` subject to the constraints of :class:`~suf.problem.SufProblem`
and ``|F_i| ≤ force_bound_N``. One :class:`SupportLP` holds one HiGHS instance; calling
:meth:`SupportLP.load` for a new configuration replaces the constraint matrix, and
:meth:`SupportLP.support` changes only the three objective coefficients, so each further LP
starts from the previous optimal basis.

Optionally two equality rows pin F to a ray ``F = f·d̂`` (``ray=True``): then
:meth:`SupportLP.ray` changes only the six coefficients of those rows and the objective.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from highspy import _core as hcore

from suf.errors import SolverError
from suf.problem import SufProblem

FloatArray = npt.NDArray[np.float64]

_INF = hcore.kHighsInf
_F_COLS = np.arange(3, dtype=np.int32)


@dataclass
class LpOutcome:
    """Outcome of one LP.

    Attributes:
        status: "optimal" or "infeasible".
        value: max c·F (or max f along a ray) [N].
        F: (3,) optimal end-effector force, world [N].
        lam: (m,) contact forces at the optimum, world [N].
    """

    status: str
    value: float
    F: FloatArray
    lam: FloatArray


class SupportLP:
    """Warm-started support-function LPs on the RFP of one configuration at a time.

    Args:
        ray: add the two equality rows that pin F to a direction (for :meth:`ray`).
        iteration_limit: simplex iteration cap per LP.
        reuse_basis: start each new configuration from the previous configuration's last
            basis (same dimensions); consecutive control ticks then need few iterations.
    """

    def __init__(self, ray: bool = False, iteration_limit: int = 100_000,
                 reuse_basis: bool = True) -> None:
        self._h = hcore._Highs()
        h = self._h
        h.setOptionValue("output_flag", False)
        h.setOptionValue("presolve", "off")
        h.setOptionValue("solver", "simplex")
        # Primal simplex: a changed objective keeps the previous basis primal feasible.
        h.setOptionValue("simplex_strategy", 4)
        h.setOptionValue("simplex_scale_strategy", 0)
        # HiGHS' time_limit counts the instance's whole lifetime, so bound iterations instead.
        h.setOptionValue("simplex_iteration_limit", int(iteration_limit))
        self._ray = ray
        self._n_cols = 0
        self._n_rows = 0
        self._cost = np.zeros(3)
        self.lp_count = 0
        self.reuse_basis = reuse_basis

    def load(self, prob: SufProblem) -> None:
        """Pass the constraints of ``prob`` (rows: 6 equalities, [2 ray rows], inequalities)."""
        m = prob.n_lambda
        p = prob.n_rows
        n_cols = 3 + m
        n_eq = 6 + (2 if self._ray else 0)
        n_rows = n_eq + p
        A = np.zeros((n_rows, n_cols))
        A[:6, :3] = prob.H
        A[:6, 3:] = prob.G
        if self._ray:
            A[6, 0] = 1.0  # placeholders; set by ray()
            A[7, 1] = 1.0
        A[n_eq:, :3] = prob.A_F
        A[n_eq:, 3:] = prob.A_lam
        lower = np.empty(n_rows)
        upper = np.empty(n_rows)
        lower[:6] = prob.g
        upper[:6] = prob.g
        lower[6:n_eq] = 0.0
        upper[6:n_eq] = 0.0
        lower[n_eq:] = -_INF
        upper[n_eq:] = prob.b
        # Column-wise dense storage (the ray rows must exist for changeCoeff).
        a_start = (np.arange(n_cols, dtype=np.int32) * n_rows)
        a_index = np.tile(np.arange(n_rows, dtype=np.int32), n_cols)
        a_value = A.T.reshape(-1).copy()
        col_lower = np.full(n_cols, -_INF)
        col_upper = np.full(n_cols, _INF)
        col_lower[:3] = -prob.force_bound_N
        col_upper[:3] = prob.force_bound_N
        cost = np.zeros(n_cols)
        # Same dimensions as the previous configuration: start from its last basis.
        basis = None
        if self.reuse_basis and (n_cols, n_rows) == (self._n_cols, self._n_rows):
            basis = self._h.getBasis()
        st = self._h.passModel(
            n_cols, n_rows, a_value.size, 1, -1, 0.0, cost, col_lower, col_upper,
            lower, upper, a_start, a_index, a_value, np.zeros(n_cols, dtype=np.int32))
        if st == hcore.HighsStatus.kError:
            raise SolverError("HiGHS rejected the LP model")
        if basis is not None and basis.valid:
            self._h.setBasis(basis)
        self._n_cols = n_cols
        self._n_rows = n_rows
        self._cost[:] = 0.0

    def _solve(self, m: int) -> LpOutcome:
        h = self._h
        h.run()
        self.lp_count += 1
        ms = h.getModelStatus()
        if ms == hcore.HighsModelStatus.kOptimal:
            sol = h.getSolution()
            x = np.asarray(sol.col_value)
            return LpOutcome("optimal", float(h.getInfo().objective_function_value),
                             x[:3].copy(), x[3:].copy())
        if ms == hcore.HighsModelStatus.kInfeasible:
            return LpOutcome("infeasible", -np.inf, np.zeros(3), np.zeros(m))
        raise SolverError(f"HiGHS: unexpected model status {h.modelStatusToString(ms)}")

    def support(self, c: FloatArray) -> LpOutcome:
        """Solve ``max c·F`` (c need not be unit; the value is then c·F_opt) [N]."""
        self._h.changeColsCost(3, _F_COLS, np.asarray(c, dtype=float))
        return self._solve(self._n_cols - 3)

    def ray(self, direction: FloatArray) -> LpOutcome:
        """Solve ``max f`` with ``F = f·d̂`` (d̂ = unit ``direction``); value = f [N].

        Implemented as ``max d̂·F`` with ``e1·F = e2·F = 0`` for two unit vectors ⟂ d̂.
        """
        if not self._ray:
            raise SolverError("SupportLP was built without ray rows (ray=True)")
        d = np.asarray(direction, dtype=float)
        d = d / np.linalg.norm(d)
        ref = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(d, ref)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        h = self._h
        for j in range(3):
            h.changeCoeff(6, j, float(e1[j]))
            h.changeCoeff(7, j, float(e2[j]))
        h.changeColsCost(3, _F_COLS, d)
        return self._solve(self._n_cols - 3)
