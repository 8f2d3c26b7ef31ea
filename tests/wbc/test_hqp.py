"""The HQP solver on small random problems against a brute-force lexicographic oracle."""

from __future__ import annotations

import math

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from wbc.errors import InfeasibleProblem, NonFiniteInput, SolverError
from wbc.formulation import Level
from wbc.hqp import DaqpBackend, HqpSolver, ProxsuiteBackend, ls_nullspace

BACKENDS = ["proxsuite", "daqp"]
INF = math.inf


def level(name, A=None, b=None, w=None, C=None, lb=None, ub=None, n=None):
    n = n if n is not None else (A if A is not None else C).shape[1]
    A = np.zeros((0, n)) if A is None else np.asarray(A, float)
    b = np.zeros(A.shape[0]) if b is None else np.asarray(b, float)
    w = np.ones(A.shape[0]) if w is None else np.asarray(w, float)
    C = np.zeros((0, n)) if C is None else np.asarray(C, float)
    lb = np.full(C.shape[0], -INF) if lb is None else np.asarray(lb, float)
    ub = np.full(C.shape[0], INF) if ub is None else np.asarray(ub, float)
    return Level(name, A, b, w, C, lb, ub)


def random_levels(seed: int, n: int = 10, soft: bool = False) -> list[Level]:
    rng = np.random.default_rng(seed)
    x_feas = rng.normal(size=n)
    A0 = rng.normal(size=(3, n))
    C0 = rng.normal(size=(8, n))
    c = C0 @ x_feas
    lb0 = c - rng.uniform(0.05, 0.5, 8)
    ub0 = c + rng.uniform(0.05, 0.5, 8)
    lb0[::3] = -INF
    ub0[1::4] = INF
    levels = [level("L0", A0, A0 @ x_feas, C=C0, lb=lb0, ub=ub0)]
    levels.append(level("L1", rng.normal(size=(2, n)), 5.0 * rng.normal(size=2),
                        w=rng.uniform(0.5, 2.0, 2)))
    if soft:
        C2 = rng.normal(size=(3, n))
        c2 = C2 @ x_feas
        levels.append(level("L2", rng.normal(size=(3, n)), 3.0 * rng.normal(size=3),
                            C=C2, lb=c2 + 2.0, ub=np.full(3, INF)))
    else:
        levels.append(level("L2", rng.normal(size=(3, n)), 3.0 * rng.normal(size=3)))
    levels.append(level("L3", np.eye(n), rng.normal(size=n), w=np.full(n, 0.1)))
    return levels


def clarabel_qp(P, q, A_eq, b_eq, C, lb, ub):
    """min ½xᵀPx + qᵀx s.t. A_eq x = b_eq, lb ≤ C x ≤ ub (independent interior-point solver)."""
    rows, rhs = [A_eq], [b_eq]
    fin_u = np.isfinite(ub)
    fin_l = np.isfinite(lb)
    rows += [C[fin_u], -C[fin_l]]
    rhs += [ub[fin_u], -lb[fin_l]]
    A = sp.csc_matrix(np.vstack(rows))
    b = np.concatenate(rhs)
    cones = [clarabel.ZeroConeT(A_eq.shape[0]), clarabel.NonnegativeConeT(int(fin_u.sum() +
                                                                             fin_l.sum()))]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-11
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(P)), q, A, b, cones, settings).solve()
    assert str(sol.status) == "Solved", sol.status
    return np.array(sol.x)


def lexicographic_oracle(levels: list[Level]) -> tuple[np.ndarray, list[float]]:
    """Solve level by level in the full space with the previous optima as constraints."""
    L0 = levels[0]
    n = L0.A.shape[1]
    E, e = L0.A, L0.b
    C, lb, ub = L0.C, L0.lb, L0.ub
    x = None
    costs = []
    for L in levels[1:]:
        p = L.n_in
        WA = L.w[:, None] * L.A
        P = np.zeros((n + p, n + p))
        P[:n, :n] = WA.T @ WA
        P[n:, n:] = np.eye(p)
        q = np.concatenate([-WA.T @ (L.w * L.b), np.zeros(p)])
        Ea = np.hstack([E, np.zeros((E.shape[0], p))])
        Ca = np.vstack([np.hstack([C, np.zeros((C.shape[0], p))]),
                        np.hstack([L.C, -np.eye(p)]), np.hstack([L.C, np.eye(p)])])
        lba = np.concatenate([lb, np.full(p, -INF), L.lb])
        uba = np.concatenate([ub, L.ub, np.full(p, INF)])
        xs = clarabel_qp(P, q, Ea, e, Ca, lba, uba)
        x, s = xs[:n], xs[n:]
        costs.append(level_cost(L, x))
        E = np.vstack([E, L.A])
        e = np.concatenate([e, L.A @ x])
        C = np.vstack([C, L.C])
        lb = np.concatenate([lb, L.lb - s])
        ub = np.concatenate([ub, L.ub + s])
    return x, costs


def level_cost(L: Level, x: np.ndarray) -> float:
    r = L.w * (L.A @ x - L.b)
    v = L.C @ x
    s = np.maximum(0.0, np.maximum(L.lb - v, v - L.ub)) if L.n_in else np.zeros(0)
    return float(r @ r + s @ s)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("soft", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_matches_bruteforce_lexicographic_solution(backend, soft, seed):
    levels = random_levels(seed, soft=soft)
    x_ref, costs_ref = lexicographic_oracle(levels)
    for ls_first in (True, False):
        sol = HqpSolver(backend, ls_first=ls_first).solve(levels)
        costs = [level_cost(L, sol.x) for L in levels[1:]]
        np.testing.assert_allclose(costs, costs_ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(sol.x, x_ref, atol=1e-5)
        L0 = levels[0]
        np.testing.assert_allclose(L0.A @ sol.x, L0.b, atol=1e-9)
        v = L0.C @ sol.x
        assert np.all(v >= L0.lb - 1e-6) and np.all(v <= L0.ub + 1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", range(10, 16))
def test_lower_levels_never_degrade_higher_ones(backend, seed):
    levels = random_levels(seed, soft=seed % 2 == 0)
    solver = HqpSolver(backend)
    full = solver.solve(levels)
    for k in range(1, len(levels)):
        truncated = HqpSolver(backend).solve(levels[: k + 1])
        best = level_cost(levels[k], truncated.x)
        assert level_cost(levels[k], full.x) <= best + 1e-6


def test_same_answer_on_repeated_warm_started_solves():
    solver = HqpSolver("proxsuite", ls_first=False)
    levels = random_levels(3, soft=True)
    first = solver.solve(levels).x
    for seed in (3, 4, 3):
        x = solver.solve(random_levels(seed, soft=True)).x
        np.testing.assert_allclose(x, HqpSolver("daqp").solve(random_levels(seed, soft=True)).x,
                                   atol=1e-5)
    np.testing.assert_allclose(x, first, atol=1e-7)


def test_level_without_freedom_is_skipped():
    rng = np.random.default_rng(0)
    n = 6
    A0 = rng.normal(size=(4, n))
    levels = [
        level("L0", A0, A0 @ np.ones(n)),
        level("L1", rng.normal(size=(2, n)), rng.normal(size=2)),
        level("L2", A0[:2] + 0.0, rng.normal(size=2)),  # already fixed by L0
        level("L3", np.eye(n), np.zeros(n)),
    ]
    sol = HqpSolver("daqp").solve(levels)
    assert sol.no_freedom_levels() == (2, 3)
    assert [r.n_free for r in sol.levels] == [n, 2, 0, 0]
    np.testing.assert_allclose(levels[1].A @ sol.x, levels[1].b, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("ls_first", [True, False])
def test_infeasible_level0_raises(backend, ls_first):
    n = 4
    C = np.zeros((2, n))
    C[:, 0] = 1.0
    levels = [
        level("L0", np.ones((1, n)), [1.0], C=C, lb=[-INF, 1.0], ub=[-1.0, INF]),
        level("L1", np.eye(n), np.zeros(n)),
    ]
    with pytest.raises(InfeasibleProblem) as info:
        HqpSolver(backend, ls_first=ls_first).solve(levels)
    assert info.value.qp is not None
    assert info.value.qp.C.shape[1] == 3  # the reduced space of level 1
    assert info.value.context.levels[0] is levels[0]


def test_infeasible_without_any_freedom_raises():
    n = 3
    levels = [level("L0", np.eye(n), np.zeros(n), C=np.eye(n), lb=np.ones(n)),
              level("L1", np.eye(n), np.ones(n))]
    with pytest.raises(InfeasibleProblem):
        HqpSolver("daqp").solve(levels)


@pytest.mark.parametrize(
    "backend", [ProxsuiteBackend(max_iter=1), DaqpBackend(iter_limit=1)], ids=["prox", "daqp"]
)
def test_failed_qp_raises_solver_error_with_the_problem(backend):
    levels = random_levels(1, soft=True)
    solver = HqpSolver(backend, ls_first=False)
    with pytest.raises(SolverError) as info:
        solver.solve(levels)
    err = info.value
    assert not isinstance(err, InfeasibleProblem)
    assert err.level_index >= 1 and err.qp is not None
    assert err.qp.H.shape[0] == err.qp.C.shape[1] == err.qp.g.shape[0]
    assert err.status and "level" in str(err)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    ("lvl", "field", "value"),
    [(1, "b", math.nan), (2, "A", math.inf), (0, "C", math.nan), (0, "lb", math.nan),
     (0, "b", math.inf), (3, "w", math.nan)],
)
def test_non_finite_inputs_raise(backend, lvl, field, value):
    levels = random_levels(2, soft=True)
    arr = getattr(levels[lvl], field)
    arr.flat[1] = value
    with pytest.raises(NonFiniteInput, match=rf"level {lvl} .*\.{field}"):
        HqpSolver(backend).solve(levels)


@pytest.mark.parametrize("seed", range(4))
def test_ls_nullspace_against_svd(seed):
    rng = np.random.default_rng(seed)
    m, n, rank = [(5, 9, 3), (9, 5, 4), (6, 6, 6), (24, 36, 23)][seed]
    M = rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n))
    r = rng.normal(size=m)
    z, N, k = ls_nullspace(M, r, 1e-9)
    assert k == rank
    assert N.shape == (n, n - rank)
    np.testing.assert_allclose(M @ N, 0.0, atol=1e-10)
    np.testing.assert_allclose(N.T @ N, np.eye(n - rank), atol=1e-12)
    z_ref = np.linalg.lstsq(M, r, rcond=1e-9)[0]
    np.testing.assert_allclose(z, z_ref, atol=1e-9)


def test_daqp_retries_a_failed_solve_cold():
    """A working set kept from the previous solve can be a bad start (DAQP cycled in the
    trial); the backend then solves the same QP again from an empty working set."""
    n = 10
    H = np.eye(n)
    C = np.eye(n)
    lb, ub = -np.ones(n), np.ones(n)
    bk = DaqpBackend()
    r1 = bk.solve((1, n, n), H, -10.0 * np.ones(n), C, lb, ub, None)
    assert r1.ok and np.allclose(r1.z, 1.0)  # every upper bound active
    # the second solve, from the kept workspace, may take at most 2 iterations: leaving 10 active
    # rows from a cold start needs more
    for model in bk._models.values():
        model.settings = {**bk.settings, "iter_limit": 2}
    r2 = bk.solve((1, n, n), H, np.zeros(n), C, lb, ub, None)
    assert r2.ok, r2.status
    assert bk.retries == 1
    np.testing.assert_allclose(r2.z, 0.0, atol=1e-9)
