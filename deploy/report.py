"""What a run did, from its tick records: running statistics and the typed JSON summary.

:class:`RunStats` keeps running figures only (no per-tick history): the largest torque against
its limit, the level-status counts of the HQP, the estimated base height. :func:`json_ready`
turns a summary into plain JSON types (numbers stay numbers, non-finite floats become null).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from deploy.tick import TickRecord


class RunStats:
    """Running figures of a run, fed one :class:`TickRecord` per tick.

    Args:
        tau_max_Nm: Torque limits per joint [N·m].
    """

    def __init__(self, tau_max_Nm: npt.ArrayLike) -> None:
        self.tau_max = np.asarray(tau_max_Nm, dtype=float)
        self.ticks = 0
        self.safe_path_ticks = 0
        self.max_abs_tau_ratio = 0.0
        self.max_abs_tau_cmd_Nm = np.zeros(self.tau_max.shape[0])
        self.level_status_counts: dict[str, int] = {}
        self.height_min_m = math.inf
        self.height_max_m = -math.inf
        self.height_last_m = math.nan
        self.lower_requests = 0
        self.suf_min_N = math.inf
        self.ext_max_N = 0.0
        self.ext_max_at_s = math.nan
        self.ext_std_max_N = 0.0
        self.relaxed_ticks: dict[str, int] = {}
        self.first_relaxed_s = math.nan

    def add(self, rec: TickRecord) -> None:
        """Account for one tick."""
        self.ticks += 1
        if rec.suf is not None and rec.suf.suf_N < self.suf_min_N:
            self.suf_min_N = float(rec.suf.suf_N)
        if rec.lower_requested:
            self.lower_requests += 1
        ext = rec.ext
        if ext is not None and ext.valid:
            f = ext.force_norm_N
            if f > self.ext_max_N:
                self.ext_max_N, self.ext_max_at_s = f, rec.t_s
            self.ext_std_max_N = max(self.ext_std_max_N, float(ext.force_std_N.max()))
        if rec.safe_path:
            self.safe_path_ticks += 1
            return
        out = rec.wbc
        if out is not None:
            tau = np.abs(out.tau_Nm)
            self.max_abs_tau_ratio = max(self.max_abs_tau_ratio,
                                         float((tau / self.tau_max).max()))
            np.maximum(self.max_abs_tau_cmd_Nm, tau, out=self.max_abs_tau_cmd_Nm)
            for s in out.level_status:
                self.level_status_counts[s] = self.level_status_counts.get(s, 0) + 1
            if out.relaxed is not None:
                self.relaxed_ticks[out.relaxed] = self.relaxed_ticks.get(out.relaxed, 0) + 1
                if math.isnan(self.first_relaxed_s):
                    self.first_relaxed_s = rec.t_s
        else:  # a controller without a torque output (joint PD): the measured torques
            self.max_abs_tau_ratio = max(
                self.max_abs_tau_ratio, float((np.abs(rec.state.tau) / self.tau_max).max()))
        z = float(rec.q[2])
        self.height_last_m = z
        self.height_min_m = min(self.height_min_m, z)
        self.height_max_m = max(self.height_max_m, z)

    def as_dict(self) -> dict[str, Any]:
        """The figures for the summary."""
        return {
            "max_abs_tau_ratio": self.max_abs_tau_ratio,
            "max_abs_tau_cmd_Nm": self.max_abs_tau_cmd_Nm.tolist(),
            "level_status_counts": dict(self.level_status_counts),
            "safe_path_ticks": self.safe_path_ticks,
            "lower_requests": self.lower_requests,
            "suf_min_N": finite_or_none(self.suf_min_N),
            "external_force": {"max_N": self.ext_max_N,
                               "max_at_s": finite_or_none(self.ext_max_at_s),
                               "noise_std_max_N": self.ext_std_max_N},
            "relaxed_ticks": dict(self.relaxed_ticks),
            "first_relaxed_s": finite_or_none(self.first_relaxed_s),
            "base_height_est_m": {"min": finite_or_none(self.height_min_m),
                                  "max": finite_or_none(self.height_max_m),
                                  "last": finite_or_none(self.height_last_m)},
        }


def finite_or_none(x: float) -> float | None:
    """``x``, or None when it is not finite (JSON has no infinities)."""
    return x if math.isfinite(x) else None


def json_ready(x: Any) -> Any:
    """``x`` with plain JSON types.

    numpy scalars and arrays become numbers and lists, paths and enums strings, dataclasses
    dicts, NaN and infinities None.
    """
    if isinstance(x, bool | str) or x is None:
        return x
    if isinstance(x, enum.Enum):
        return x.value if isinstance(x.value, str | int) else x.name
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return finite_or_none(float(x))
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return [json_ready(v) for v in x.tolist()]
    if isinstance(x, Path):
        return str(x)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: json_ready(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, Mapping):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple | set | frozenset):
        return [json_ready(v) for v in x]
    return str(x)
