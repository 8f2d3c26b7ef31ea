"""Exact SUF by incremental projection of the RFP with support-function LPs.

The inner approximation is the convex hull of support points (each the F of an optimal LP
``max c·F``, so each lies on the RFP boundary). Repeatedly take the hull facet nearest the
origin and solve the LP along its outward normal ``n``:

* if ``h(n) ≤ offset + tol`` the facet's plane supports the RFP: the ball of radius ``offset``
  lies inside the hull ⊂ RFP, and the plane bounds the RFP at that distance, so the SUF equals
  ``offset`` exactly (up to ``tol``) and ``n`` is the worst direction;
* otherwise the new support point is added to the hull and the loop repeats.

Facets whose offset is negative (origin outside the current hull) are handled by the same rule,
so no assumption on the starting octahedron is needed. With ``complete=True`` the loop goes on
until every facet is certified and returns the whole polytope (vertices and facets).

Unbounded RFPs are cut by the box ``|F_i| ≤ force_bound_N`` of the problem; a SUF equal to the
bound means "at least the bound".
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from suf.dense_lp import SupportDaqp
from suf.problem import SufProblem
from suf.result import Polytope, SufResult

FloatArray = npt.NDArray[np.float64]

_START_DIRECTIONS = np.array([
    [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
    [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
])


def _degenerate(method: str, t0: float, lp_count: int, status: str) -> SufResult:
    return SufResult(0.0, np.array([0.0, 0.0, -1.0]), method, status,
                     (time.perf_counter() - t0) * 1e3, lp_count)


class ExactSolver:
    """Exact SUF (and optionally the whole RFP) by incremental projection.

    The support LPs are solved by :class:`suf.dense_lp.SupportDaqp` (DAQP, certified, HiGHS
    fallback).

    Args:
        rel_tol: certification tolerance relative to max(1 N, facet offset).
        max_lps: safety cap on the number of LPs.
    """

    def __init__(self, rel_tol: float = 1e-7, max_lps: int = 5000) -> None:
        self.lp = SupportDaqp()
        self.rel_tol = rel_tol
        self.max_lps = max_lps

    def solve(self, prob: SufProblem, complete: bool = False) -> SufResult:
        """SUF [N] of ``prob``; with ``complete`` also the RFP as a :class:`Polytope`."""
        t0 = time.perf_counter()
        lp = self.lp
        lp.load(prob)
        n0 = lp.lp_count
        pts = np.empty((6, 3))
        for i, c in enumerate(_START_DIRECTIONS):
            out = lp.support(c)
            if out.status == "infeasible":
                return _degenerate("exact", t0, lp.lp_count - n0, "infeasible")
            pts[i] = out.F
        try:
            hull = ConvexHull(pts, incremental=True)
        except QhullError:
            # All six support points are (nearly) coplanar: the RFP has no volume.
            return _degenerate("exact", t0, lp.lp_count - n0, "degenerate")
        certified = np.zeros((0, 4))
        suf = None
        direction = np.array([0.0, 0.0, -1.0])
        while lp.lp_count - n0 < self.max_lps:
            eq = hull.equations
            off = -eq[:, 3]
            nrm = eq[:, :3]
            if complete:
                todo = np.ones(len(eq), dtype=bool)
                if certified.shape[0]:
                    # A facet is done if its plane matches a certified supporting plane.
                    dn = np.abs(nrm[:, None, :] - certified[None, :, :3]).max(axis=2)
                    do = np.abs(off[:, None] - certified[None, :, 3])
                    tol = self.rel_tol * np.maximum(1.0, np.abs(off))[:, None]
                    todo = ~np.any((dn < 1e-7) & (do <= 10 * tol), axis=1)
                if not np.any(todo):
                    break
                cand = np.flatnonzero(todo)
                i = int(cand[np.argmin(off[cand])])
            else:
                i = int(np.argmin(off))
            n = nrm[i]
            out = lp.support(n)
            tol = self.rel_tol * max(1.0, abs(off[i]))
            if out.value <= off[i] + tol:
                if suf is None:
                    suf = float(off[i])
                    direction = n.copy()
                    if not complete:
                        break
                certified = np.vstack([certified, np.append(n, out.value)])
            else:
                try:
                    hull.add_points(out.F[None, :])
                except QhullError:
                    # A point within round-off of the hull: rebuild allowing wide merges
                    # (qhull "Q12") instead of failing the whole computation.
                    pts_all = np.vstack([hull.points, out.F[None, :]])
                    hull.close()
                    hull = ConvexHull(pts_all, incremental=True, qhull_options="Q12")
        if suf is None:
            # LP cap reached: report the current inner bound (still a valid lower bound).
            eq = hull.equations
            i = int(np.argmin(-eq[:, 3]))
            suf, direction = float(-eq[i, 3]), eq[i, :3].copy()
        status = "optimal"
        if suf <= 0.0:
            suf, status = 0.0, "degenerate"
        polytope = _polytope(hull) if complete else None
        hull.close()
        return SufResult(suf, direction, "exact", status, (time.perf_counter() - t0) * 1e3,
                         lp.lp_count - n0, polytope,
                         {"force_bound_N": prob.force_bound_N,
                          "at_force_bound": bool(suf >= prob.force_bound_N * (1 - 1e-9))})


def _polytope(hull: ConvexHull) -> Polytope:
    """Vertices, triangles and merged (coplanar) facets of a 3-D hull."""
    used = np.unique(hull.simplices)
    remap = -np.ones(hull.points.shape[0], dtype=np.int64)
    remap[used] = np.arange(used.size)
    verts = hull.points[used].copy()
    tris = remap[hull.simplices].astype(np.int64)
    eq = hull.equations
    # Orient triangles outward.
    for k, tri in enumerate(tris):
        a, b, c = verts[tri]
        if np.dot(np.cross(b - a, c - a), eq[k, :3]) < 0:
            tris[k] = tri[[0, 2, 1]]
    keys = np.round(eq / np.maximum(1.0, np.abs(eq[:, 3:4])), 6)
    _, first = np.unique(keys, axis=0, return_index=True)
    first = np.sort(first)
    return Polytope(vertices=verts, triangles=tris, normals=eq[first, :3].copy(),
                    offsets=-eq[first, 3].copy())
