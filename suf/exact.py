"""Exact SUF by incremental projection of the RFP with support-function LPs.

The inner approximation is the convex hull of support points (each the F of an optimal LP
``max c·F``, so each lies on the RFP boundary). Repeatedly take the hull facet nearest the
origin and solve the LP along its outward normal ``n``:

* if ``h(n) ≤ offset + tol`` the facet's plane supports the RFP: the ball of radius ``offset``
  lies inside the hull ⊂ RFP, and the plane bounds the RFP at that distance, so the SUF equals
  ``offset`` exactly (up to ``tol``) and ``n`` is the worst direction;
* otherwise the new support point is added to the hull and the loop repeats.

Facets whose offset is negative (origin outside the current hull) are handled by the same rule,
so no assumption on the starting hull is needed. With ``complete=True`` the loop goes on
until every facet is certified and returns the whole polytope (vertices and facets).

**Warm start** (consecutive control ticks, :class:`WarmStart`). The cold start is the hull of
the six support points along ``±e_x, ±e_y, ±e_z``. A warm start replaces it by the support
points *at this problem* along the directions that gave the previous solve's final hull
vertices (the previous points themselves are not reused: they need not lie in this RFP), each
LP starting from that direction's DAQP active set of the previous solve; the loop LPs start
from the active set of the nearest known direction (the previous worst direction among them).
When the RFP has barely changed, the new hull is the previous final hull moved with it and its
nearest facet is certified by the first loop LP. The certificate is the same as cold, so the
answer is exact either way; only the number and cost of the LPs change. A warm start from a
problem of another shape (contact set) is ignored, and one whose points span no volume falls
back to the cold start. The returned warm start drops, a few per solve, the hull vertices the
SUF's ball does not need (:class:`ExactSolver`, ``prune_trials``): on the torso push of
ANYmal B a warm tick then takes ≈ 10-13 LPs instead of 17-24 (``tools/bench_suf_monitor.py``).
Dropping too much cannot change the answer either: a facet that comes nearer than the SUF is
not certified, its support point is added and the loop goes on.

Unbounded RFPs are cut by the box ``|F_i| ≤ force_bound_N`` of the problem; a SUF equal to the
bound means "at least the bound".
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from suf.dense_lp import SupportDaqp
from suf.problem import SufProblem
from suf.result import Polytope, SufResult

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_START_DIRECTIONS = np.array([
    [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
    [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
])

#: A loop LP starts from the active set of a known direction at least this close (cosine).
_NEAR_COS = 0.98


@dataclass
class WarmStart:
    """What :meth:`ExactSolver.solve` carries from one problem to the next, nearby one.

    Attributes:
        shape: ``(n_lambda, n_rows)`` of the problem it came from; a problem of another shape
            (another contact set or robot) is solved cold.
        directions: (k, 3) support directions (world) whose support points were the vertices
            of the final hull.
        active: (k, 3 + n_rows) DAQP active inequality rows of each of those LPs (all False:
            none known).
        worst: (3,) the worst direction (normal of the certified facet), world.
        worst_active: (3 + n_rows,) the active rows of its certifying LP (all False: none).
        needed: (k,) True for a direction whose point could not be dropped from the hull
            (pruning, see :class:`ExactSolver`); None: all False.
    """

    shape: tuple[int, int]
    directions: FloatArray
    active: BoolArray
    worst: FloatArray
    worst_active: BoolArray
    needed: BoolArray | None = None


def _degenerate(method: str, t0: float, lp_count: int, status: str) -> SufResult:
    return SufResult(0.0, np.array([0.0, 0.0, -1.0]), method, status,
                     (time.perf_counter() - t0) * 1e3, lp_count)


def _hull(points: FloatArray) -> ConvexHull | None:
    """Incremental hull of ``points``, or None if they span no volume."""
    try:
        return ConvexHull(points, incremental=True)
    except QhullError:
        return None


class ExactSolver:
    """Exact SUF (and optionally the whole RFP) by incremental projection.

    The support LPs are solved by :class:`suf.dense_lp.SupportDaqp` (DAQP, certified, HiGHS
    fallback).

    Pruning of the warm start: the final hull usually has more vertices than it takes to keep
    every facet at least as far from the origin as the SUF. After each (not ``complete``)
    solve, up to ``prune_trials`` vertices, farthest from the origin first, are tried: a vertex
    is dropped from the returned :class:`WarmStart` if the hull of the others still has no
    facet nearer than the SUF, else marked ``needed`` (tried again only after the hull gained
    a point). Each trial is one hull of about 20 points (≈ 40 µs); each dropped vertex saves
    one LP at every later warm tick.

    Args:
        rel_tol: certification tolerance relative to max(1 N, facet offset).
        max_lps: safety cap on the number of LPs.
        prune_trials: vertices tried for dropping per solve (0: no pruning).
    """

    def __init__(self, rel_tol: float = 1e-7, max_lps: int = 5000,
                 prune_trials: int = 2) -> None:
        if prune_trials < 0:
            raise ValueError(f"prune_trials: expected >= 0, got {prune_trials}")
        self.lp = SupportDaqp()
        self.rel_tol = rel_tol
        self.max_lps = max_lps
        self.prune_trials = int(prune_trials)

    def solve(self, prob: SufProblem, complete: bool = False,
              warm: WarmStart | None = None) -> SufResult:
        """SUF [N] of ``prob``; with ``complete`` also the RFP as a :class:`Polytope`.

        Args:
            prob: the problem.
            complete: certify every facet and return the polytope.
            warm: the ``info["warm_start"]`` of a previous result on a nearby problem of the
                same structure (see the module docstring), or None for the cold start. It
                changes the LPs solved, never the (certified) answer.

        Returns:
            The result; ``info["warm_start"]`` is the :class:`WarmStart` for the next call
            and ``info["warm"]`` says whether ``warm`` was used.
        """
        t0 = time.perf_counter()
        lp = self.lp
        lp.load(prob)
        n0 = lp.lp_count
        n_act = lp.n_ineq
        shape = (prob.n_lambda, prob.n_rows)
        usable = (warm is not None and warm.shape == shape and warm.directions.shape[0] >= 4
                  and warm.active.shape == (warm.directions.shape[0], n_act)
                  and warm.worst_active.shape == (n_act,))
        dirs = np.zeros((0, 3))
        acts = np.zeros((0, n_act), dtype=bool)
        pts = np.zeros((0, 3))
        needed = np.zeros(0, dtype=bool)
        hull = None
        if usable:
            assert warm is not None
            batch = lp.support_many(warm.directions, warm.active)
            if batch.status == "infeasible":
                return _degenerate("exact", t0, lp.lp_count - n0, "infeasible")
            dirs, acts, pts = warm.directions, batch.active, batch.F
            k = dirs.shape[0]
            needed = (np.zeros(k, dtype=bool) if warm.needed is None
                      or warm.needed.shape != (k,) else warm.needed.copy())
            hull = _hull(pts)
        used_warm = hull is not None
        if hull is None:
            batch = lp.support_many(_START_DIRECTIONS)
            if batch.status == "infeasible":
                return _degenerate("exact", t0, lp.lp_count - n0, "infeasible")
            dirs = np.vstack([dirs, _START_DIRECTIONS])
            acts = np.vstack([acts, batch.active])
            pts = np.vstack([pts, batch.F])
            needed = np.zeros(dirs.shape[0], dtype=bool)
            hull = _hull(pts)
            if hull is None:
                # All support points are (nearly) coplanar: the RFP has no volume.
                return _degenerate("exact", t0, lp.lp_count - n0, "degenerate")
        # Known directions and active sets for the loop LPs' warm starts.
        known = dirs
        known_act = acts
        if usable:
            assert warm is not None
            known = np.vstack([dirs, warm.worst[None, :]])
            known_act = np.vstack([acts, warm.worst_active[None, :]])
        certified = np.zeros((0, 4))
        suf = None
        direction = np.array([0.0, 0.0, -1.0])
        worst_active = np.zeros(n_act, dtype=bool)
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
            cos = known @ n
            j = int(np.argmax(cos))
            start = known_act[j] if cos[j] >= _NEAR_COS and known_act[j].any() else None
            out = lp.support(n, start)
            act = lp.last_active
            act = np.zeros(n_act, dtype=bool) if act is None else act
            tol = self.rel_tol * max(1.0, abs(off[i]))
            if out.value <= off[i] + tol:
                if suf is None:
                    suf = float(off[i])
                    direction = n.copy()
                    worst_active = act
                    if not complete:
                        break
                certified = np.vstack([certified, np.append(n, out.value)])
            else:
                dirs = np.vstack([dirs, n[None, :]])
                acts = np.vstack([acts, act[None, :]])
                # The hull grew: a vertex needed before may no longer be.
                needed = np.zeros(dirs.shape[0], dtype=bool)
                known = np.vstack([known, n[None, :]])
                known_act = np.vstack([known_act, act[None, :]])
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
        verts = np.sort(hull.vertices)
        if not complete and status == "optimal" and self.prune_trials:
            verts = self._prune(hull.points, verts, needed, suf)
        nxt = WarmStart(shape, dirs[verts].copy(), acts[verts].copy(), direction.copy(),
                        worst_active.copy(), needed[verts].copy())
        hull.close()
        return SufResult(suf, direction, "exact", status, (time.perf_counter() - t0) * 1e3,
                         lp.lp_count - n0, polytope,
                         {"force_bound_N": prob.force_bound_N,
                          "at_force_bound": bool(suf >= prob.force_bound_N * (1 - 1e-9)),
                          "warm": used_warm, "warm_start": nxt})

    def _prune(self, points: FloatArray, verts: npt.NDArray[np.intp],
               needed: BoolArray, suf: float) -> npt.NDArray[np.intp]:
        """Drop up to ``prune_trials`` hull vertices the SUF's ball does not need.

        ``needed`` (per point) is updated in place for the vertices that were tried and kept.
        """
        cand = verts[~needed[verts]]
        if cand.size == 0 or verts.size <= 4:
            return verts
        order = cand[np.argsort(-np.einsum("ij,ij->i", points[cand], points[cand]))]
        keep = np.ones(points.shape[0], dtype=bool)
        floor = suf * (1.0 - 1e-10)
        for v in order[:self.prune_trials].tolist():
            keep[v] = False
            trial = verts[keep[verts]]
            ok = False
            if trial.size >= 4:
                try:
                    eq = ConvexHull(points[trial]).equations
                    ok = bool((-eq[:, 3]).min() >= floor)
                except QhullError:
                    ok = False
            if not ok:
                keep[v] = True
                needed[v] = True
        return verts[keep[verts]]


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
