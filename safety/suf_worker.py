"""The SUF worker: computes the Smallest Unrejectable Force beside the control loop.

The control tick hands the latest estimate to :meth:`SufWorker.submit` (never blocks: a single
slot, the newest wins) and reads :meth:`SufWorker.latest` (the last finished result and its
time). The worker thread runs at most ``rate_hz`` and is owned by the entry point
(:meth:`start` / :meth:`stop`). A failing computation is reported as a value (status and
message), never raised into the loop.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SufSample:
    """One finished SUF computation.

    Attributes:
        suf_N: SUF [N] (0 if the robot cannot hold even F = 0; NaN if it failed).
        direction: Worst force direction, world (unit; zeros if unknown).
        status: Solver status, or ``error: ...``.
        t_s: Controller time of the state it was computed at [s].
        contacts: The stance it was computed for.
        compute_ms: Time the computation took [ms].
        support_N: The largest force the stance rejects along ``support_direction`` [N]
            (NaN: not asked for, or failed).
        support_direction: The direction it was asked for (world, unit; zeros: none).
    """

    suf_N: float
    direction: FloatArray
    status: str
    t_s: float
    contacts: tuple[str, ...]
    compute_ms: float
    support_N: float = math.nan
    support_direction: FloatArray = field(default_factory=lambda: np.zeros(3))

    def age_s(self, now_s: float) -> float:
        """Age relative to controller time ``now_s`` [s]."""
        return now_s - self.t_s


@dataclass
class SufWorkerStats:
    """Counters of the worker."""

    submitted: int = 0
    computed: int = 0
    errors: int = 0
    superseded: int = 0
    compute_ms: list[float] = field(default_factory=list)


class SufWorker:
    """Background SUF computation with a latest-value slot.

    Args:
        monitor: A :class:`suf.monitor.SufMonitor` (anything with ``compute(q, contacts)``
            returning an object with ``suf_N``, ``direction``, ``status``).
        rate_hz: Upper bound of the computation rate [Hz].
    """

    def __init__(self, monitor: Any, rate_hz: float = 50.0) -> None:
        self.monitor = monitor
        self.period_s = 1.0 / rate_hz
        self.stats = SufWorkerStats()
        self._slot: tuple[FloatArray, tuple[str, ...], float, FloatArray | None] | None = None
        self._latest: SufSample | None = None
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the worker thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="suf-worker", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop and join the worker thread (idempotent)."""
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def submit(self, q: npt.ArrayLike, contacts: Sequence[str], t_s: float,
               direction: npt.ArrayLike | None = None) -> None:
        """Offer the latest state (copied); never blocks the caller.

        ``direction``: also compute the stance's support along it (world; e.g. the
        estimated push's direction), see :attr:`SufSample.support_N`.
        """
        item = (np.array(q, dtype=float), tuple(contacts), float(t_s), _unit(direction))
        with self._cv:
            if self._slot is not None:
                self.stats.superseded += 1
            self._slot = item
            self.stats.submitted += 1
            self._cv.notify()

    def latest(self) -> SufSample | None:
        """The last finished computation, or None."""
        return self._latest

    def compute_now(self, q: npt.ArrayLike, contacts: Sequence[str], t_s: float,
                    direction: npt.ArrayLike | None = None) -> SufSample:
        """Compute synchronously (tests, tools); also updates :meth:`latest`."""
        return self._compute(np.asarray(q, dtype=float), tuple(contacts), t_s,
                             _unit(direction))

    def _compute(self, q: FloatArray, contacts: tuple[str, ...], t_s: float,
                 direction: FloatArray | None = None) -> SufSample:
        t0 = time.perf_counter()
        try:
            if direction is None:
                res = self.monitor.compute(q, contacts)
            else:
                res = self.monitor.compute(q, contacts, support_direction=direction)
            sample = SufSample(float(res.suf_N), np.asarray(res.direction, dtype=float),
                               str(res.status), t_s, contacts,
                               1e3 * (time.perf_counter() - t0),
                               float(res.info.get("support_N", math.nan)),
                               np.zeros(3) if direction is None else direction.copy())
            self.stats.computed += 1
        except Exception as exc:  # reported as a value: the supervisor treats it as unknown
            self.stats.errors += 1
            if self.stats.errors <= 5:
                log.warning("SUF computation failed: %s", exc)
            sample = SufSample(math.nan, np.zeros(3), f"error: {exc}", t_s, contacts,
                               1e3 * (time.perf_counter() - t0))
        self.stats.compute_ms.append(sample.compute_ms)
        del self.stats.compute_ms[:-1000]
        self._latest = sample
        return sample

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._cv:
                while self._slot is None and not self._stop.is_set():
                    self._cv.wait(0.1)
                item, self._slot = self._slot, None
            if item is None:
                continue
            self._compute(*item)
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()


def _suf_process_main(robot: str, monitor_factory: Callable[[str], Any], requests: Any,
                      results: Any, parent_pid: int | None = None) -> None:
    """Entry point of the SUF process: build the monitor, answer requests until ``None``.

    ``monitor_factory(robot)`` builds the :class:`suf.monitor.SufMonitor` in the child (a
    module-level function, so that it pickles under ``spawn``).

    Exits by itself when the parent process is gone (``parent_pid``: checked every second).
    """
    import os
    import queue

    from hal.proc import die_with_parent

    die_with_parent()  # a SIGKILLed robot process leaves no orphan (also: the check below)
    worker = SufWorker(monitor_factory(robot))
    while True:
        try:
            item = requests.get(timeout=1.0)
        except queue.Empty:
            if parent_pid is not None and os.getppid() != parent_pid:
                return
            continue
        if item is None:
            return
        q, contacts, t_s, direction = item
        s = worker.compute_now(q, contacts, t_s, direction)
        results.put((s.suf_N, s.direction.tolist(), s.status, s.t_s, s.contacts, s.compute_ms,
                     s.support_N, s.support_direction.tolist()))


class SufProcessWorker:
    """The SUF worker in its own process (same API as :class:`SufWorker`).

    The computation never holds the control process's interpreter lock: the loop only
    enqueues the state (a one-slot queue: a request that finds it full is superseded) and
    picks finished results up without waiting.

    Args:
        robot: Robot description name or TOML path (the child builds its own model).
        monitor_factory: ``monitor_factory(robot)`` builds the SUF monitor in the child: a
            module-level function (it is pickled), e.g. :func:`deploy.suf_host.suf_monitor`
            (the composition root knows how the model is built; safety does not).
        rate_hz: Upper bound of the submission rate [Hz].
    """

    def __init__(self, robot: str, monitor_factory: Callable[[str], Any],
                 rate_hz: float = 50.0) -> None:
        import multiprocessing as mp

        self.robot = robot
        self.monitor_factory = monitor_factory
        self.period_s = 1.0 / rate_hz
        self.stats = SufWorkerStats()
        self._ctx = mp.get_context("spawn")
        self._req: Any = self._ctx.Queue(maxsize=1)
        self._res: Any = self._ctx.Queue()
        self._proc: Any = None
        self._latest: SufSample | None = None
        self._last_submit = -math.inf

    def start(self) -> None:
        """Start the SUF process (idempotent)."""
        if self._proc is None:
            self._proc = self._ctx.Process(target=_suf_process_main, name="suf-worker",
                                           args=(self.robot, self.monitor_factory,
                                                 self._req, self._res, os.getpid()),
                                           daemon=True)
            self._proc.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the SUF process (idempotent, never raises)."""
        if self._proc is None:
            return
        import queue

        try:
            while True:
                self._req.get_nowait()
        except queue.Empty:
            pass
        try:
            self._req.put(None, timeout=1.0)
        except queue.Full:
            pass
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(2.0)
        self._proc = None
        self._collect()

    def submit(self, q: npt.ArrayLike, contacts: Sequence[str], t_s: float,
               direction: npt.ArrayLike | None = None) -> None:
        """Offer the latest state; never blocks (dropped if the process is still busy)."""
        import queue

        if t_s - self._last_submit < self.period_s:
            return
        self._last_submit = t_s
        try:
            self._req.put_nowait((np.array(q, dtype=float), tuple(contacts), float(t_s),
                                  _unit(direction)))
            self.stats.submitted += 1
        except queue.Full:
            self.stats.superseded += 1

    def _collect(self) -> None:
        import queue

        while True:
            try:
                (suf_n, direction, status, t_s, contacts, ms, support,
                 support_dir) = self._res.get_nowait()
            except (queue.Empty, OSError, EOFError):
                return
            self._latest = SufSample(float(suf_n), np.asarray(direction, dtype=float),
                                     str(status), float(t_s), tuple(contacts), float(ms),
                                     float(support), np.asarray(support_dir, dtype=float))
            self.stats.computed += 1
            if str(status).startswith("error"):
                self.stats.errors += 1
            self.stats.compute_ms.append(float(ms))
            del self.stats.compute_ms[:-1000]

    def latest(self) -> SufSample | None:
        """The last finished computation (picked up without waiting), or None."""
        self._collect()
        return self._latest


def _unit(direction: npt.ArrayLike | None) -> FloatArray | None:
    """``direction`` as a unit world vector, or None (none given, zero or not finite)."""
    if direction is None:
        return None
    d = np.array(direction, dtype=float).reshape(3)
    n = float(np.linalg.norm(d))
    return d / n if math.isfinite(n) and n > 1e-9 else None
