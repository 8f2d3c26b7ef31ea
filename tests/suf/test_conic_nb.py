from __future__ import annotations

import numpy as np
import pytest
from test_conic_ipm import _clarabel, random_feasible_programs

from suf import conic_nb
from suf.conic_ipm import Cones, ConicIPM, _svec_indices
from suf.conic_nb import ConicNB, KronPart, SparseRows
from suf.robust import (
    AffineSolver,
    QuadraticSolver,
    RobustRows,
    robust_rows,
    robust_rows_reference,
)


def test_warmup_compiles_once():
    assert conic_nb.warmup() >= 0.0
    assert conic_nb.warmup() == 0.0


def test_random_programs_match_the_numpy_ipm_and_clarabel():
    for cones, c, A, b in random_feasible_programs(11, 30):
        n = A.shape[1]
        nb = ConicNB(n, cones).solve(c, A, b)
        ref = ConicIPM(n, cones).solve(c, A, b)
        cl = _clarabel(c, A, b, cones)
        assert nb.status == ref.status == "optimal", cones
        assert nb.obj == pytest.approx(ref.obj, rel=1e-7, abs=1e-8), cones
        assert nb.obj == pytest.approx(cl.obj_val, rel=1e-6, abs=1e-7), cones
        assert np.allclose(A @ nb.x + nb.s, b, atol=1e-6 * (1 + np.abs(b).max()))
        assert np.allclose(A.T @ nb.z + c, 0.0, atol=1e-6 * (1 + np.abs(c).max()))


def test_infeasible_and_unbounded_are_detected():
    A = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 0.0], [0.0, 0.0]])
    b = np.array([-1.0, -1.0, 1.0, 0.0, 0.0])
    sol = ConicNB(2, Cones(nonneg=2, soc_dim=3, n_soc=1)).solve(np.array([1.0, 1.0]), A, b)
    assert sol.status == "infeasible"
    assert b @ sol.z < 0
    assert np.abs(A.T @ sol.z).max() <= 1e-6 * abs(b @ sol.z)
    A = -np.eye(3)
    A[0, 1] = 1.0
    c = np.array([0.0, -1.0, 0.0])
    sol = ConicNB(3, Cones(soc_dim=3, n_soc=1)).solve(c, A, np.zeros(3))
    assert sol.status == "unbounded"
    assert c @ sol.x < 0


def test_psd_program_matches_a_known_value():
    d = 3
    r, cc, _ = _svec_indices(d)
    t = r.size
    tr = np.where(r == cc, 1.0, 0.0)
    A = np.vstack([tr, -tr, -np.eye(t)])
    b = np.r_[1.0, -1.0, np.zeros(t)]
    c = -np.where(r == cc, 1.0, np.sqrt(2.0))
    sol = ConicNB(t, Cones(nonneg=2, psd_dim=d, n_psd=1)).solve(c, A, b)
    assert sol.status == "optimal"
    assert -sol.obj == pytest.approx(3.0, rel=1e-8)


def test_structured_data_equals_the_dense_matrix(scenario_problems):
    """rest + Kronecker part of the SUF programs is the matrix Clarabel gets."""
    _, _, _, prob = scenario_problems[-1]
    rows = robust_rows(prob)
    sub = RobustRows(rows.a_F[:20], rows.a_z[:20], rows.b[:20], True)
    for cls in (AffineSolver, QuadraticSolver):
        solver = cls(backend="nb")
        A, b, _, n = solver._assemble(sub, prob.force_bound_N)
        bs, rest, kron, n2 = solver._structured(sub, prob.force_bound_N)
        assert n2 == n
        assert np.array_equal(bs, b)
        Ad = A.toarray()
        cones = solver._cones(20)
        assert np.allclose(conic_nb.dense_matrix(cones, n, rest, kron), Ad, rtol=1e-14, atol=0)
        q = np.zeros(n)
        q[0] = -1.0
        nb = ConicNB(n, cones)
        s1 = nb.solve_structured(q, bs, rest, kron)
        s2 = nb.solve(q, Ad, b)
        assert s1.status == s2.status == "optimal"
        assert s1.obj == pytest.approx(s2.obj, rel=1e-8)
        # x comes back in the caller's column order (the kernel permutes internally)
        scale = 1.0 + np.abs(s2.x).max()
        assert np.abs(s1.x - s2.x).max() <= 1e-5 * scale
        assert np.abs(Ad @ s1.x + s1.s - b).max() <= 1e-7 * (1.0 + np.abs(b).max())


def test_suf_programs_match_clarabel(scenario_problems):
    for name, _, _, prob in scenario_problems:
        for cls in (AffineSolver, QuadraticSolver):
            nb = cls().solve(prob)
            ref = cls(backend="clarabel").solve(prob)
            assert nb.info["backend"] == "nb"
            assert nb.status == ref.status == "optimal", name
            assert nb.suf_N == pytest.approx(ref.suf_N, rel=1e-6), (name, cls.method)
            assert nb.info["fallbacks"] == 0, (name, cls.method)
            assert float(nb.direction @ ref.direction) > 0.99, (name, cls.method)


def test_suf_full_programs_match_clarabel(scenario_problems):
    _, _, _, prob = scenario_problems[-1]
    rows = robust_rows(prob)
    sub = RobustRows(rows.a_F, rows.a_z, rows.b, True)
    for cls in (AffineSolver, QuadraticSolver):
        a = cls(backend="nb")._solve_rows(sub, prob.force_bound_N)
        r = cls(backend="clarabel")._solve_rows(sub, prob.force_bound_N)
        assert a.status == r.status == "optimal"
        assert a.x[0] == pytest.approx(r.x[0], rel=1e-6)


def test_bad_structure_raises():
    nb = ConicNB(2, Cones(nonneg=1, soc_dim=3, n_soc=1))
    rest = SparseRows.from_dense(np.ones((4, 2)))
    with pytest.raises(ValueError, match="kron"):
        nb.solve_structured(np.zeros(2), np.zeros(4), rest,
                            KronPart("psd", np.ones((3, 1)), np.zeros((1, 1), np.int64),
                                     np.ones((1, 1))))
    with pytest.raises(ValueError, match="distinct"):
        nb.solve_structured(np.zeros(2), np.zeros(4), rest,
                            KronPart("soc", np.ones((3, 2)), np.zeros((2, 1), np.int64),
                                     np.ones((1, 1))))
    with pytest.raises(ValueError, match="c, b, rest"):
        nb.solve_structured(np.zeros(3), np.zeros(4), rest)
    with pytest.raises(ValueError, match="A, b, c"):
        nb.solve(np.zeros(2), np.zeros((3, 2)), np.zeros(3))


def test_compiled_elimination_matches_the_numpy_reference(scenario_problems):
    for name, _, _, prob in scenario_problems:
        a = robust_rows(prob)
        r = robust_rows_reference(prob)
        assert a.consistent == r.consistent, name
        assert a.b.shape == r.b.shape and a.a_z.shape == r.a_z.shape, name
        assert np.allclose(a.a_F, r.a_F, rtol=0, atol=1e-10), name
        assert np.allclose(a.b, r.b, rtol=0, atol=1e-10 * (1 + np.abs(r.b).max())), name
        # the null-space basis is unique up to an orthogonal map: compare a_z a_zᵀ
        assert np.allclose(a.a_z @ a.a_z.T, r.a_z @ r.a_z.T, rtol=0, atol=1e-10), name
