"""Exceptions of the whole-body controller.

The tree follows pink's ``NoSolutionFound``: a failed solve raises an exception that carries
the problem it failed on, so the safe path (damping) takes over and the failure can be replayed
offline. Nothing derived from a failed solve is ever returned.

- :class:`WbcError`: base class.
- :class:`SolverError`: a QP of the hierarchy failed (status not solved, non-finite or
  constraint-violating result). Carries the QP of the failing level.
- :class:`InfeasibleProblem`: the hard constraints (dynamic feasibility, level 1) have no
  solution, e.g. torque bounds that cannot hold the robot's weight.
- :class:`NonFiniteInput`: a NaN or inf in the state, a task or a level.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class WbcError(Exception):
    """Base class of every whole-body-controller error."""


@dataclass(frozen=True)
class FailedQp:
    """The dense QP of one hierarchy level, in its reduced coordinates, as given to the solver.

    ``minimize ½ zᵀ H z + gᵀ z  s.t.  lb ≤ C z ≤ ub``, with the decision vector of the full
    problem ``x = x0 + Z z`` (the level's slack variables, if any, are the last entries of z).
    Arrays are copies, safe to keep.
    """

    H: FloatArray
    g: FloatArray
    C: FloatArray
    lb: FloatArray
    ub: FloatArray
    x0: FloatArray
    Z: FloatArray


@dataclass(frozen=True)
class SolveContext:
    """Input state that produced a failed problem (copies): pinocchio q, v and the levels."""

    q: FloatArray | None = None
    v: FloatArray | None = None
    levels: tuple[Any, ...] = field(default_factory=tuple)


class SolverError(WbcError):
    """A level of the hierarchical QP could not be solved.

    Attributes:
        level_index: Index of the failing level (0 = dynamic feasibility).
        level_name: Name of the failing level.
        status: Solver status (backend-specific text, e.g. ``"PROXQP_MAX_ITER_REACHED"``).
        qp: The failing level's QP (:class:`FailedQp`), or None if it failed before a QP.
        context: The input state and levels (:class:`SolveContext`).
    """

    def __init__(
        self,
        message: str,
        *,
        level_index: int,
        level_name: str,
        status: str,
        qp: FailedQp | None = None,
        context: SolveContext | None = None,
    ) -> None:
        self.level_index = level_index
        self.level_name = level_name
        self.status = status
        self.qp = qp
        self.context = context if context is not None else SolveContext()
        super().__init__(f"level {level_index} ({level_name}): {message} [status {status}]")


class InfeasibleProblem(SolverError):
    """The hard constraints of level 1 (EoM, contacts, friction, torque bounds) have no solution."""


class NonFiniteInput(WbcError, ValueError):
    """An input (state, task, level matrix) contains NaN or inf.

    Attributes:
        field_name: Which input was not finite (e.g. ``"q"``, ``"level 2 (base_angular).b"``).
    """

    def __init__(self, field_name: str, detail: str = "") -> None:
        self.field_name = field_name
        msg = f"{field_name} is not finite"
        super().__init__(f"{msg}: {detail}" if detail else msg)
