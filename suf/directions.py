"""Fibonacci-sphere and single-direction SUF (ray LPs ``max f s.t. F = f·d̂``).

Both solve their ray LPs with :class:`suf.dense_lp.RayLP` (DAQP, warm-started along the
spiral and across configurations, every answer certified, HiGHS as the fallback).
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from suf.dense_lp import RayLP
from suf.problem import SufProblem
from suf.result import Polytope, SufResult

FloatArray = npt.NDArray[np.float64]

#: "Straight down": a force pointing down in world (−e_z), F applied on the robot.
DOWN = np.array([0.0, 0.0, -1.0])


def fibonacci_sphere(n: int) -> FloatArray:
    """``n`` approximately uniform unit vectors (golden-angle spiral from z = +1 to z = −1)."""
    if n < 4:
        raise ValueError(f"n_directions: need at least 4, got {n}")
    i = np.arange(n, dtype=float)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _local_order(dirs: FloatArray) -> FloatArray:
    """Reorder directions so consecutive ones are close (a better LP warm start).

    Bands of constant z are walked in alternating azimuth order (a boustrophedon).
    """
    n = dirs.shape[0]
    n_bands = max(1, round(np.sqrt(n / 2)))
    band = np.minimum((1.0 - dirs[:, 2]) / 2.0 * n_bands, n_bands - 1).astype(int)
    az = np.arctan2(dirs[:, 1], dirs[:, 0])
    key = np.where(band % 2 == 0, az, -az)
    return dirs[np.lexsort((key, band))]


class FibonacciSolver:
    """Inner approximation of the RFP from ``n_directions`` ray LPs; SUF = nearest facet.

    Args:
        n_directions: number of Fibonacci-sphere directions (paper: 1024).
    """

    def __init__(self, n_directions: int = 1024) -> None:
        self.directions = _local_order(fibonacci_sphere(n_directions))
        self.lp = RayLP()

    def solve(self, prob: SufProblem) -> SufResult:
        """Fibonacci SUF [N] (≤ exact); ``polytope`` holds the inner approximation."""
        t0 = time.perf_counter()
        lp = self.lp
        lp.load(prob)
        n0, fb0 = lp.lp_count, lp.fallbacks
        dirs = self.directions
        f, feasible = lp.rays(dirs)
        if not feasible or f.min() < 0.0:
            k = f.shape[0] if not feasible else int(np.argmin(f))
            return SufResult(0.0, dirs[min(k, dirs.shape[0] - 1)].copy(), "fibonacci",
                             "infeasible", (time.perf_counter() - t0) * 1e3, lp.lp_count - n0)
        pts = dirs * f[:, None]
        try:
            hull = ConvexHull(pts)
        except QhullError:
            return SufResult(0.0, DOWN.copy(), "fibonacci", "degenerate",
                             (time.perf_counter() - t0) * 1e3, lp.lp_count - n0)
        off = -hull.equations[:, 3]
        i = int(np.argmin(off))
        suf = max(0.0, float(off[i]))
        poly = Polytope(vertices=pts, triangles=hull.simplices.astype(np.int64),
                        normals=hull.equations[:, :3].copy(), offsets=off.copy())
        return SufResult(suf, hull.equations[i, :3].copy(), "fibonacci",
                         "optimal" if suf > 0 else "degenerate",
                         (time.perf_counter() - t0) * 1e3, lp.lp_count - n0, poly,
                         {"ray_min_N": float(f.min()), "highs_fallbacks": lp.fallbacks - fb0})


class SingleSolver:
    """The single-direction metric: max f with F = f·d̂ (an upper bound of the SUF).

    Args:
        direction: direction of F (world, applied on the robot); default straight down.
    """

    def __init__(self, direction: FloatArray = DOWN) -> None:
        d = np.asarray(direction, dtype=float)
        if d.shape != (3,) or not np.linalg.norm(d) > 0:
            raise ValueError("direction: expected a non-zero 3-vector")
        self.direction = d / np.linalg.norm(d)
        self.lp = RayLP()

    def solve(self, prob: SufProblem) -> SufResult:
        """Largest rejectable force [N] along the direction (≥ the exact SUF)."""
        t0 = time.perf_counter()
        self.lp.load(prob)
        out = self.lp.ray(self.direction)
        ok = out.status == "optimal" and out.value >= 0.0
        return SufResult(out.value if ok else 0.0, self.direction.copy(), "single",
                         "optimal" if ok else "infeasible",
                         (time.perf_counter() - t0) * 1e3, 1,
                         info={"certified": out.certified})
