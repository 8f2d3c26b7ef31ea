"""Typed reading of configuration tables (TOML or JSON, already parsed) with precise errors.

One reader serves every configuration file of :mod:`hal`: the robot description
(:mod:`hal.description`), the sim bank's fault injection (:mod:`hal.sim.faults`) and the sim
bank's scenario and initial pose (``python -m hal.sim``). Every error names the dotted key
(``limits.KFE.tau_max_Nm``, ``faults.actuator[1].joint``) and, for numbers, the expected unit,
and is raised as the caller's exception type, so each module keeps its own error class::

    r = ConfigReader(DescriptionError, prefix="anymal_b.toml: ")
    lim = r.table(data, "limits.KFE", allowed={"tau_max_Nm"}, required={"tau_max_Nm"})
    tau = r.number(lim, "tau_max_Nm", "limits.KFE", "N·m", positive=True)

Message forms (``<where>.<key>: <what>``): ``unknown key (allowed: a, b)``, ``missing key``,
``missing (a number in N·m)``, ``expected a number in N·m, got 'x'``, ``must be finite``,
``must be > 0``, ``must be >= lo``, ``must be <= hi``, ``expected N numbers in m``,
``expected an integer``, ``expected a non-empty string``, ``expected true or false``,
``expected a table``, ``expected an array of tables``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

__all__ = ["ConfigReader"]


def _dotted(where: str, key: str) -> str:
    """``where.key``, or ``key`` alone at the top level (``where`` empty)."""
    return f"{where}.{key}" if where else key


def _in_unit(unit: str) -> str:
    """`` in <unit>`` for messages, empty for dimensionless values given without a unit."""
    return f" in {unit}" if unit else ""


class ConfigReader:
    """Checks of table keys and values; every error names the dotted key.

    Args:
        error: Exception type (or factory) raised with the full message.
        prefix: Text put before every message (e.g. the file name and ``": "``).
    """

    def __init__(self, error: Callable[[str], Exception], prefix: str = "") -> None:
        self.error = error
        self.prefix = prefix

    def fail(self, key: str, msg: str) -> Exception:
        """The exception for ``key`` (dotted) with ``msg``; the caller raises it."""
        return self.error(f"{self.prefix}{key}: {msg}")

    # ------------------------------------------------------------------ tables
    def check_keys(self, value: Any, where: str, allowed: set[str] | None = None,
                   required: set[str] | None = None) -> Mapping[str, Any]:
        """``value`` as a table whose keys are in ``allowed`` and include ``required``.

        Args:
            value: The table to check.
            where: Its dotted name (empty at the top level).
            allowed: Permitted keys (``None``: any).
            required: Keys that must be present (``None``: none).
        """
        if not isinstance(value, Mapping):
            raise self.fail(where or "(top level)",
                            f"expected a table, got {type(value).__name__}")
        if allowed is not None:
            unknown = sorted(set(value) - allowed)
            if unknown:
                raise self.fail(_dotted(where, str(unknown[0])),
                                f"unknown key (allowed: {', '.join(sorted(allowed))})")
        if required is not None:
            missing = sorted(required - set(value))
            if missing:
                raise self.fail(_dotted(where, missing[0]), "missing key")
        return value

    def table(self, data: Mapping[str, Any], key: str, allowed: set[str] | None = None,
              required: set[str] | None = None) -> Mapping[str, Any]:
        """The sub-table at dotted ``key`` of ``data``, its keys checked (see :meth:`check_keys`).

        A missing table is an error naming ``key``.
        """
        value: Any = data
        for part in key.split("."):
            if not isinstance(value, Mapping) or part not in value:
                raise self.fail(key, "missing table")
            value = value[part]
        return self.check_keys(value, key, allowed, required)

    def array(self, value: Any, where: str) -> list[Any]:
        """An array of tables (``[[where]]``); a single table counts as an array of one."""
        if isinstance(value, Mapping):
            return [value]
        if not isinstance(value, list):
            raise self.fail(where, f"expected an array of tables [[{where}]]")
        return value

    # ------------------------------------------------------------------ values
    def number(self, tbl: Mapping[str, Any], key: str, where: str, unit: str = "", *,
               lo: float | None = None, hi: float | None = None, positive: bool = False,
               allow_inf: bool = False) -> float:
        """A number [``unit``] within the given bounds.

        Args:
            tbl: The table holding it.
            key: Its key in ``tbl``.
            where: Dotted name of ``tbl``.
            unit: Unit named in messages (``"N·m"``; empty for a pure number).
            lo: Smallest allowed value, inclusive.
            hi: Largest allowed value, inclusive.
            positive: The value must be > 0.
            allow_inf: ``+inf`` / ``-inf`` are allowed (e.g. "forever"); NaN never is.
        """
        full = _dotted(where, key)
        if key not in tbl:
            raise self.fail(full, f"missing (a number{_in_unit(unit)})")
        v = tbl[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(full, f"expected a number{_in_unit(unit)}, got {v!r}")
        v = float(v)
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise self.fail(full, f"must be finite{f' ({unit})' if unit else ''}, got {v!r}")
        u = f" {unit}" if unit else ""
        if positive and v <= 0.0:
            raise self.fail(full, f"must be > 0{u}, got {v!r}")
        if lo is not None and v < lo:
            raise self.fail(full, f"must be >= {lo}{u}, got {v!r}")
        if hi is not None and v > hi:
            raise self.fail(full, f"must be <= {hi}{u}, got {v!r}")
        return v

    def integer(self, tbl: Mapping[str, Any], key: str, where: str, *, lo: int | None = None,
                hi: int | None = None) -> int:
        """An integer in ``[lo, hi]`` (either bound optional)."""
        full = _dotted(where, key)
        if key not in tbl:
            raise self.fail(full, "missing (an integer)")
        v = tbl[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(full, f"expected an integer, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            lo_s = "-∞" if lo is None else str(lo)
            hi_s = "∞" if hi is None else str(hi)
            raise self.fail(full, f"must be in [{lo_s}, {hi_s}], got {v!r}")
        return v

    def string(self, tbl: Mapping[str, Any], key: str, where: str) -> str:
        """A non-empty string."""
        full = _dotted(where, key)
        if key not in tbl:
            raise self.fail(full, "missing (a string)")
        v = tbl[key]
        if not isinstance(v, str) or not v:
            raise self.fail(full, f"expected a non-empty string, got {v!r}")
        return v

    def boolean(self, tbl: Mapping[str, Any], key: str, where: str) -> bool:
        """``true`` or ``false`` (numbers are not accepted)."""
        full = _dotted(where, key)
        if key not in tbl:
            raise self.fail(full, "missing (true or false)")
        v = tbl[key]
        if not isinstance(v, bool):
            raise self.fail(full, f"expected true or false, got {v!r}")
        return v

    def vector(self, tbl: Mapping[str, Any], key: str, where: str, n: int,
               unit: str = "") -> FloatArray:
        """Exactly ``n`` finite numbers [``unit``] as a float array."""
        full = _dotted(where, key)
        if key not in tbl:
            raise self.fail(full, f"missing ({n} numbers{_in_unit(unit)})")
        v = tbl[key]
        if (not isinstance(v, Sequence) or isinstance(v, str) or len(v) != n
                or any(isinstance(x, bool) or not isinstance(x, int | float) for x in v)):
            raise self.fail(full, f"expected {n} numbers{_in_unit(unit)}, got {v!r}")
        arr = np.array(v, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise self.fail(full, f"must be finite{f' ({unit})' if unit else ''}, got {v!r}")
        return arr

    def choice(self, tbl: Mapping[str, Any], key: str, where: str,
               options: Sequence[str]) -> str:
        """A string that is one of ``options``."""
        full = _dotted(where, key)
        if key not in tbl:
            raise self.fail(full, f"missing (one of {', '.join(repr(o) for o in options)})")
        v = tbl[key]
        if v not in options:
            raise self.fail(full, f"expected one of {', '.join(repr(o) for o in options)}, "
                            f"got {v!r}")
        return str(v)
