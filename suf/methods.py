"""One entry point for every SUF method."""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from suf.directions import DOWN, FibonacciSolver, SingleSolver
from suf.exact import ExactSolver
from suf.problem import SufProblem
from suf.result import SufResult
from suf.robust import AffineSolver, QuadraticSolver

FloatArray = npt.NDArray[np.float64]

METHODS = ("exact", "fibonacci", "affine", "quadratic", "single")


class SufSolver(Protocol):
    """Anything with ``solve(problem) -> SufResult``; solvers keep preallocated state."""

    def solve(self, prob: SufProblem) -> SufResult:
        """SUF of one configuration."""
        ...


def make_solver(method: str, n_directions: int = 1024,
                direction: FloatArray = DOWN) -> SufSolver:
    """A reusable solver for ``method`` (one of :data:`METHODS`).

    Args:
        method: "exact", "fibonacci", "affine", "quadratic" or "single".
        n_directions: Fibonacci-sphere size (fibonacci only).
        direction: force direction, world (single only; default straight down).
    """
    if method == "exact":
        return ExactSolver()
    if method == "fibonacci":
        return FibonacciSolver(n_directions)
    if method == "affine":
        return AffineSolver()
    if method == "quadratic":
        return QuadraticSolver()
    if method == "single":
        return SingleSolver(direction)
    raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")


def compute_suf(prob: SufProblem, method: str = "exact", n_directions: int = 1024,
                direction: FloatArray = DOWN) -> SufResult:
    """SUF [N] of ``prob`` with ``method`` (creates a solver; reuse one in loops)."""
    return make_solver(method, n_directions, direction).solve(prob)
