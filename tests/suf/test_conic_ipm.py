from __future__ import annotations

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from suf import ExactSolver
from suf.conic_ipm import Cones, ConicIPM, _svec_indices
from suf.models import load_model
from suf.problem import ProblemBuilder
from suf.robust import AffineSolver, QuadraticSolver, RobustRows, robust_rows


def _clarabel(c, A, b, cones: Cones):
    cl = []
    if cones.nonneg:
        cl.append(clarabel.NonnegativeConeT(cones.nonneg))
    cl += [clarabel.SecondOrderConeT(cones.soc_dim)] * cones.n_soc
    cl += [clarabel.PSDTriangleConeT(cones.psd_dim)] * cones.n_psd
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-9
    n = c.shape[0]
    return clarabel.DefaultSolver(sp.csc_matrix((n, n)), c, sp.csc_matrix(A), b, cl,
                                  st).solve()


def _interior(cones: Cones, rng) -> np.ndarray:
    parts = [rng.random(cones.nonneg) + 0.1]
    for _ in range(cones.n_soc):
        u = rng.standard_normal(cones.soc_dim - 1)
        parts.append(np.r_[np.linalg.norm(u) + rng.random() + 0.1, u])
    if cones.n_psd:
        r, c, _ = _svec_indices(cones.psd_dim)
        for _ in range(cones.n_psd):
            X = rng.standard_normal((cones.psd_dim, cones.psd_dim))
            X = X @ X.T + 0.1 * np.eye(cones.psd_dim)
            parts.append(X[r, c] * np.where(r == c, 1.0, np.sqrt(2.0)))
    return np.concatenate(parts)


def _random_cones(rng) -> Cones:
    return Cones(nonneg=int(rng.integers(0, 6)), soc_dim=int(rng.integers(2, 6)),
                 n_soc=int(rng.integers(0, 8)), psd_dim=int(rng.integers(1, 5)),
                 n_psd=int(rng.integers(0, 5)))


def random_feasible_programs(seed: int, count: int):
    """``count`` random (cones, c, A, b) with strictly feasible primal and dual."""
    rng = np.random.default_rng(seed)
    done = 0
    while done < count:
        cones = _random_cones(rng)
        m = cones.m
        if m < 2:
            continue
        n = int(rng.integers(1, max(2, m // 2)))
        A = rng.standard_normal((m, n))
        # strictly feasible primal and dual: b = A x0 + s0, c = −Aᵀ z0
        b = A @ rng.standard_normal(n) + _interior(cones, rng)
        c = -A.T @ _interior(cones, rng)
        yield cones, c, A, b
        done += 1


def test_random_feasible_programs_match_clarabel():
    for cones, c, A, b in random_feasible_programs(3, 25):
        n = A.shape[1]
        sol = ConicIPM(n, cones).solve(c, A, b)
        ref = _clarabel(c, A, b, cones)
        assert str(ref.status) == "Solved"
        assert sol.status == "optimal", cones
        assert sol.obj == pytest.approx(ref.obj_val, rel=1e-6, abs=1e-7), cones
        # the returned point is feasible and the duality gap closes
        assert np.allclose(A @ sol.x + sol.s, b, atol=1e-6 * (1 + np.abs(b).max()))
        assert np.allclose(A.T @ sol.z + c, 0.0, atol=1e-6 * (1 + np.abs(c).max()))
        assert sol.obj == pytest.approx(-b @ sol.z, rel=1e-6, abs=1e-7)


def test_infeasible_program_is_detected():
    # x ≥ 1 and x ≤ −1 (nonneg rows), plus an SOC that does not bind
    A = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 0.0], [0.0, 0.0]])
    b = np.array([-1.0, -1.0, 1.0, 0.0, 0.0])
    cones = Cones(nonneg=2, soc_dim=3, n_soc=1)
    sol = ConicIPM(2, cones).solve(np.array([1.0, 1.0]), A, b)
    assert sol.status == "infeasible"
    assert str(_clarabel(np.array([1.0, 1.0]), A, b, cones).status) == "PrimalInfeasible"
    # the certificate: z ∈ K, Aᵀz ≈ 0, bᵀz < 0
    assert b @ sol.z < 0
    assert np.abs(A.T @ sol.z).max() <= 1e-6 * abs(b @ sol.z)


def test_unbounded_program_is_detected():
    # min −t s.t. ‖(x1, x2)‖ ≤ t − x0 with x0 free below: t unbounded above
    A = -np.eye(3)
    A[0, 1] = 1.0  # s0 = t − x0 … written as s = b − A x on (x0, t, x2)
    b = np.zeros(3)
    c = np.array([0.0, -1.0, 0.0])
    cones = Cones(soc_dim=3, n_soc=1)
    sol = ConicIPM(3, cones).solve(c, A, b)
    assert str(_clarabel(c, A, b, cones).status) == "DualInfeasible"
    assert sol.status == "unbounded"
    assert c @ sol.x < 0


def test_psd_program_matches_a_known_value():
    # max ⟨J, X⟩ s.t. tr X = 1, X ⪰ 0 (d = 3): the largest eigenvalue of J = ones, 3
    d = 3
    r, cc, _ = _svec_indices(d)
    scale = np.where(r == cc, 1.0, np.sqrt(2.0))
    t = r.size
    # variables x = svec(X); s = svec(X) = −(−I) x; equality tr X = 1 as two nonneg rows
    tr = np.where(r == cc, 1.0, 0.0)
    A = np.vstack([tr, -tr, -np.eye(t)])
    b = np.r_[1.0, -1.0, np.zeros(t)]
    c = -scale * np.ones(t)  # ⟨J, X⟩ = Σ_ij X_ij = svec(J)·svec(X), svec(J) = scale
    sol = ConicIPM(t, Cones(nonneg=2, psd_dim=d, n_psd=1)).solve(c, A, b)
    assert sol.status == "optimal"
    assert -sol.obj == pytest.approx(3.0, rel=1e-8)


def test_bad_shapes_and_cones_raise():
    with pytest.raises(ValueError, match="soc_dim"):
        Cones(soc_dim=1, n_soc=2)
    with pytest.raises(ValueError, match="n_psd"):
        Cones(n_psd=-1)
    ipm = ConicIPM(2, Cones(nonneg=3))
    with pytest.raises(ValueError, match="A, b, c"):
        ipm.solve(np.zeros(2), np.zeros((2, 2)), np.zeros(2))


def test_suf_programs_match_clarabel(scenario_problems):
    """Every bench case (tele/manip, with/without prongs): the IPM equals Clarabel."""
    for name, _, _, prob in scenario_problems:
        for cls in (AffineSolver, QuadraticSolver):
            ipm = cls(backend="ipm").solve(prob)
            ref = cls(backend="clarabel").solve(prob)
            assert ipm.status == ref.status == "optimal", name
            assert ipm.suf_N == pytest.approx(ref.suf_N, rel=1e-6), (name, cls.method)
            assert ipm.info["backend"] == "ipm" and ref.info["backend"] == "clarabel"
            assert ipm.info["fallbacks"] == 0, (name, cls.method)
            assert float(ipm.direction @ ref.direction) > 0.99, (name, cls.method)


def test_suf_full_programs_match_clarabel(scenario_problems):
    """Without the working set (all rows): same optimum, straight from the conic programs."""
    _, _, _, prob = scenario_problems[-1]
    rows = robust_rows(prob)
    for cls in (AffineSolver, QuadraticSolver):
        sub = RobustRows(rows.a_F, rows.a_z, rows.b, True)
        a = cls(backend="ipm")._solve_rows(sub, prob.force_bound_N)
        r = cls(backend="clarabel")._solve_rows(sub, prob.force_bound_N)
        assert a.status == r.status == "optimal"
        assert a.x[0] == pytest.approx(r.x[0], rel=1e-6)


def test_suf_orderings_with_the_ipm(scenario_problems):
    ex = ExactSolver()
    af, qu = AffineSolver(backend="ipm"), QuadraticSolver(backend="ipm")
    for name, _, _, prob in scenario_problems:
        e = ex.solve(prob).suf_N
        a = af.solve(prob).suf_N
        q = qu.solve(prob).suf_N
        assert 0.0 < a <= q * (1 + 1e-6), name
        assert q <= e * (1 + 1e-6), name


@pytest.mark.parametrize("backend", ["ipm", "nb"])
def test_suf_infeasible_with_the_ipm(scenario_problems, backend):
    _, s, _, _ = scenario_problems[-1]
    model = load_model(s.urdf)
    b = ProblemBuilder(model, s.contacts, s.end_effector, 0.7,
                       tau_max=np.full(model.nv - 6, 0.5))
    prob = b.build(s.q)
    for cls in (AffineSolver, QuadraticSolver):
        res = cls(backend=backend).solve(prob)
        assert res.status == "infeasible"
        assert res.suf_N == 0.0
        assert res.info["fallbacks"] == 0


def test_backend_name_is_checked():
    with pytest.raises(ValueError, match="backend"):
        AffineSolver(backend="mosek")
