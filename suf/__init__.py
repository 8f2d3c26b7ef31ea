"""Smallest Unrejectable Force (SUF) and the Rejectable Force Polytope (RFP).

Conventions (used everywhere in this package):

* ``F`` is the force [N] applied BY the environment ON the robot at the end-effector frame,
  expressed in world-aligned axes (pinocchio ``LOCAL_WORLD_ALIGNED``). It enters the dynamics as
  ``M q̈ + h = B τ + J_cᵀ λ + J_eᵀ F`` (Eq. 1 of the paper).
* Contact forces ``λ`` [N] are applied by the ground on the robot, world-aligned, 3 per point
  contact; the friction pyramid ``|λ_t| ≤ (√2/2) μ λ_n`` uses each contact's surface normal.
* Torques ``τ`` [N·m] are the actuated joints in pinocchio's order, ``|τ| ≤ τ̄``.
* RFP = {F : some τ, λ satisfy the above with q̈ = q̈_d}; SUF = radius of the largest ball
  centred at F = 0 inside the RFP; the worst direction is the unit normal of the RFP facet
  nearest the origin.

Methods: ``exact`` (incremental projection), ``fibonacci`` (inner hull of ray LPs), ``affine``
(SOCP), ``quadratic`` (SDP), ``single`` (one ray, default straight down: F = −f e_z).
Ordering: affine ≤ quadratic ≤ exact, fibonacci ≤ exact ≤ single.
"""

from suf.case import Case, load_case, parse_case
from suf.directions import FibonacciSolver, SingleSolver, fibonacci_sphere
from suf.errors import SolverError, SufError, SufInputError
from suf.exact import ExactSolver
from suf.methods import METHODS, compute_suf, make_solver
from suf.problem import ContactPoint, ProblemBuilder, SufProblem
from suf.result import Polytope, SufResult
from suf.robust import AffineSolver, QuadraticSolver

__all__ = [
    "METHODS",
    "AffineSolver",
    "Case",
    "ContactPoint",
    "ExactSolver",
    "FibonacciSolver",
    "Polytope",
    "ProblemBuilder",
    "QuadraticSolver",
    "SingleSolver",
    "SolverError",
    "SufError",
    "SufInputError",
    "SufProblem",
    "SufResult",
    "compute_suf",
    "fibonacci_sphere",
    "load_case",
    "make_solver",
    "parse_case",
]
