"""Helpers the benchmarks share: duration statistics, CPU time, tables, JSON lines, a yardstick.

* :func:`stats_ms` / :func:`percentile` / :func:`by_group`: median, p99 and max of durations
  given in seconds, reported in milliseconds (``None`` when there are no samples, so a JSON
  consumer sees an empty group rather than a fake zero).
* :func:`process_cpu_s`, :func:`thread_cpu_s`, :func:`cpu_by_thread`: CPU time (user +
  system) of a process and of the threads of this one, from psutil.
* :func:`format_table`: a plain-text table with aligned columns; :func:`fmt_stats` renders one
  ``median/p99/max`` cell.
* :func:`write_json_line`: one JSON object per line, on stdout or appended to a file, so that
  the runs of different days accumulate in one file.
* :func:`check_robot` / :func:`check_out_dir`: refuse a bad robot description or an output
  folder that cannot be made at argument time (argparse's usage error, exit 2: the exit-code
  table of docs/exit_codes.md), before any run starts.
* :func:`yardstick`: the time of a fixed pure-Python loop, measured in the same run as the
  figures. Absolute times of this shared machine change with its load and with the host;
  the yardstick changes with them, so figures of different days compare through it
  (``figure / yardstick``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "out"
"""Where benchmarks write files unless ``--out`` says otherwise."""

Samples = Sequence[float] | npt.NDArray[np.float64]


def check_robot(p: argparse.ArgumentParser, name: str) -> None:
    """``p.error`` (exit 2) unless ``name`` is a loadable robot description."""
    from hal.description import load_description
    from hal.errors import DescriptionError

    try:
        load_description(name)
    except DescriptionError as exc:
        p.error(f"--robot: {exc}")


def check_out_dir(p: argparse.ArgumentParser, folder: Path, flag: str = "--out") -> None:
    """``p.error`` (exit 2) unless ``folder`` exists or can be made."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        p.error(f"{flag} {folder}: cannot make the folder: {exc}")

# ---------------------------------------------------------------------------------------------
# Statistics


def percentile(samples: Samples, q: float) -> float | None:
    """The ``q``-th percentile (0..100, linear interpolation) of ``samples``; None if empty."""
    a = np.asarray(samples, dtype=float)
    return float(np.percentile(a, q)) if a.size else None


def stats_ms(samples_s: Samples, *, mean: bool = False, p: float = 99.0
             ) -> dict[str, float | int | None]:
    """``n``, ``median_ms``, ``p<p>_ms`` and ``max_ms`` of durations given in seconds.

    ``mean`` adds ``mean_ms``. With no samples every figure is None (``n`` is 0).
    """
    a = np.asarray(samples_s, dtype=float) * 1e3
    pkey = f"p{p:g}_ms"
    if a.size == 0:
        out: dict[str, float | int | None] = {"n": 0, "median_ms": None, pkey: None,
                                              "max_ms": None}
        if mean:
            out["mean_ms"] = None
        return out
    out = {"n": int(a.size), "median_ms": float(np.median(a)),
           pkey: float(np.percentile(a, p)), "max_ms": float(a.max())}
    if mean:
        out["mean_ms"] = float(a.mean())
    return out


def by_group(groups: Sequence[str], columns: Mapping[str, Samples], order: Iterable[str]
             ) -> dict[str, dict[str, Any]]:
    """Per-sample durations [s] grouped by label: ``{group: {"ticks": n, column: stats_ms}}``.

    ``groups[i]`` labels sample ``i`` of every column; ``order`` lists the groups to report
    (a group without samples reports ``ticks`` 0 and None figures).
    """
    g = np.asarray(groups)
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    for k, a in cols.items():
        if a.size != g.size:
            raise ValueError(f"column {k!r}: {a.size} samples for {g.size} labels")
    out: dict[str, dict[str, Any]] = {}
    for name in order:
        sel = g == name
        entry: dict[str, Any] = {"ticks": int(sel.sum())}
        for k, a in cols.items():
            entry[k] = stats_ms(a[sel])
        out[name] = entry
    return out


# ---------------------------------------------------------------------------------------------
# CPU time


def process_cpu_s(pid: int | None = None) -> float:
    """CPU time [s] (user + system, all threads) used so far by process ``pid`` (None: this).

    This process's comes from ``time.process_time`` (ns resolution); another's from psutil
    (clock-tick resolution, 10 ms).
    """
    if pid is None or pid == os.getpid():
        return time.process_time()
    import psutil

    ct = psutil.Process(pid).cpu_times()
    return float(ct.user + ct.system)


def thread_cpu_s(th: threading.Thread) -> float:
    """CPU time [s] (user + system) used so far by thread ``th`` of this process."""
    import psutil

    for t in psutil.Process().threads():
        if t.id == th.native_id:
            return float(t.user_time + t.system_time)
    raise RuntimeError(f"thread {th.name} not found")


def cpu_by_thread() -> dict[str, float]:
    """CPU time [s] used so far by each thread of this process, by thread name.

    Threads Python does not know (native libraries') are named ``native-<id>``; threads that
    share a name are summed.
    """
    import psutil

    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[str, float] = {}
    for t in psutil.Process().threads():
        name = names.get(t.id, f"native-{t.id}")
        out[name] = out.get(name, 0.0) + float(t.user_time + t.system_time)
    return out


def cpu_delta(before: Mapping[str, float], after: Mapping[str, float]) -> dict[str, float]:
    """``after - before`` per key (a key new in ``after`` counts from 0), rounded to 1 µs."""
    return {k: round(v - before.get(k, 0.0), 6) for k, v in after.items()
            if v - before.get(k, 0.0) > 0.0}


def loadavg() -> list[float]:
    """The 1, 5 and 15 minute load averages, rounded to 0.01 (empty where the OS has none)."""
    try:
        return [round(float(x), 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover - not on Linux
        return []


# ---------------------------------------------------------------------------------------------
# Output


def fmt_stats(s: Mapping[str, Any] | None, p: str = "p99_ms") -> str:
    """``median/p99/max`` [ms] of a :func:`stats_ms` dict (``-`` when it has no samples)."""
    if not s or s.get("median_ms") is None:
        return "-"
    return f"{s['median_ms']:.3f}/{s[p]:.3f}/{s['max_ms']:.2f}"


def format_table(header: Sequence[str], rows: Iterable[Sequence[Any]],
                 align: str | None = None) -> str:
    """Rows as aligned text columns under ``header``.

    ``align`` has one character per column, ``<`` (left) or ``>`` (right); default: the
    first column left, the others right. Cells are ``str()``-ed.
    """
    body = [[str(c) for c in r] for r in rows]
    ncol = len(header)
    al = align or "<" + ">" * (ncol - 1)
    if len(al) != ncol or any(len(r) != ncol for r in body):
        raise ValueError(f"table of {ncol} columns: align {al!r}, rows "
                         f"{sorted({len(r) for r in body})}")
    widths = [max([len(header[i])] + [len(r[i]) for r in body]) for i in range(ncol)]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(f"{c:{a}{w}}" for c, a, w in zip(cells, al, widths, strict=True)
                         ).rstrip()

    return "\n".join([line(list(header)), *(line(r) for r in body)])


def write_json_line(obj: Any, out: IO[str] | Path | None = None,
                    default: Callable[[Any], Any] | None = None) -> None:
    """Write ``obj`` as one JSON object on one line.

    ``out``: a text stream (default stdout), or a path the line is appended to (its directory
    is created), so that a file collects one line per run.
    """
    text = json.dumps(obj, default=default) + "\n"
    if isinstance(out, Path):
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("a", encoding="utf-8") as f:
            f.write(text)
        return
    stream = out if out is not None else sys.stdout
    stream.write(text)
    stream.flush()


# ---------------------------------------------------------------------------------------------
# Yardstick

YARDSTICK_N = 200_000
"""Iterations of the yardstick's loop."""


def _yardstick_loop(n: int) -> int:
    """The fixed workload: integer arithmetic in a pure-Python loop (interpreter speed)."""
    acc = 0
    for i in range(n):
        acc = (acc + i * i) % 1_000_003
    return acc


def yardstick(repeats: int = 7, n: int = YARDSTICK_N) -> dict[str, Any]:
    """Time ``repeats`` runs of a fixed pure-Python loop of ``n`` iterations [ms].

    The minimum is the machine's speed with the least interference; the median shows the load
    at that moment; ``cpu_min_ms`` (this thread's CPU time) excludes preemption. Divide a
    figure by ``min_ms`` to compare runs of different days or machines.
    """
    if repeats < 1 or n < 1:
        raise ValueError("yardstick: repeats and n must be >= 1")
    wall: list[float] = []
    cpu: list[float] = []
    for _ in range(repeats):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        _yardstick_loop(n)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return {"loop": f"pure-Python integer loop, {n} iterations", "repeats": repeats,
            "min_ms": min(wall), "median_ms": statistics.median(wall),
            "cpu_min_ms": min(cpu), "loadavg": loadavg()}


def fmt_yardstick(y: Mapping[str, Any]) -> str:
    """One line describing a :func:`yardstick` result."""
    load = y.get("loadavg") or [math.nan]
    return (f"yardstick ({y['loop']}): min {y['min_ms']:.2f} ms, median {y['median_ms']:.2f} "
            f"ms, CPU min {y['cpu_min_ms']:.2f} ms (load {load[0]:.2f})")
