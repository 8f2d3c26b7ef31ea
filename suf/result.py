"""Result types shared by every SUF method."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Status values: the SUF is valid ("optimal"); the robot cannot hold F = 0 ("infeasible",
#: SUF 0); the RFP has no interior around the origin ("degenerate", SUF 0).
STATUSES = ("optimal", "infeasible", "degenerate")


@dataclass
class Polytope:
    """A 3-D polytope of forces [N], world-aligned.

    Attributes:
        vertices: (nv, 3) vertices [N].
        triangles: (nt, 3) vertex indices of a triangulation of the boundary (outward order).
        normals: (nf, 3) unit outward facet normals.
        offsets: (nf,) facet offsets [N]: the polytope is {F : normals @ F <= offsets}.
    """

    vertices: FloatArray
    triangles: IntArray
    normals: FloatArray
    offsets: FloatArray

    def contains(self, F: FloatArray, tol: float = 1e-6) -> bool:
        """Whether F [N] satisfies every facet inequality within ``tol`` [N]."""
        return bool(np.all(self.normals @ F <= self.offsets + tol))


@dataclass
class SufResult:
    """Outcome of one SUF computation.

    Attributes:
        suf_N: Smallest Unrejectable Force [N] (a lower bound for fibonacci/affine/quadratic,
            an upper bound for single, exact for exact).
        direction: (3,) unit worst direction of F, world-aligned (F applied by the environment
            on the robot at the end-effector).
        method: "exact", "fibonacci", "affine", "quadratic" or "single".
        status: one of :data:`STATUSES`.
        time_ms: wall time of the solve, matrices given [ms].
        lp_count: number of LPs solved (LP methods).
        polytope: the RFP (exact with ``complete=True``) or its inner approximation (fibonacci).
        info: method-specific extras (solver iterations, ...).
    """

    suf_N: float
    direction: FloatArray
    method: str
    status: str
    time_ms: float
    lp_count: int = 0
    polytope: Polytope | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The CLI's JSON object: suf [N], direction, method, status, time_ms."""
        return {
            "suf": float(self.suf_N),
            "direction": [float(x) for x in self.direction],
            "method": self.method,
            "status": self.status,
            "time_ms": float(self.time_ms),
        }
