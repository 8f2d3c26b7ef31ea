"""Exception tree of :mod:`suf`.

::

    SufError (Exception)
     +-- SufInputError (SufError, ValueError)   a bad case file, model, contact or limit
     +-- SolverError (SufError, RuntimeError)   an LP/SOCP/SDP solver failed unexpectedly
"""

from __future__ import annotations


class SufError(Exception):
    """Base class of every error raised by :mod:`suf`."""


class SufInputError(SufError, ValueError):
    """Invalid input; the message names the offending field."""


class SolverError(SufError, RuntimeError):
    """A solver returned an unexpected status (not optimal, infeasible or unbounded)."""
