#!/usr/bin/env python3
"""The platform's timing floor: how late a do-nothing periodic loop wakes up (cyclictest-like).

Before blaming the controller for deadline misses, measure what the machine gives a loop that
does no work at all: each configuration runs in its own child process (a CPU-latency request
lasts as long as its process) and sleeps to an absolute deadline schedule at ``--rate`` on the
monotonic clock, recording how late it woke up. A wake-up later than one period is a deadline
miss no controller could avoid. A second probe spins on the clock and records every gap longer
than 1 ms: time the vCPU was taken away while runnable.

Configurations: ``plain`` (normal scheduling), ``fifo`` (SCHED_FIFO 80), ``qos`` (a 0 µs
/dev/cpu_dma_latency request: no deep idle states), ``fifo+qos`` (what ``--realtime-setup``
does), ``spin``.

Usage::

    .venv/bin/python tools/bench_jitter.py --duration 30 [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hal.exit_codes import EXIT_RUNTIME_FAULT
from hal.timing import sleep_until
from tools.bench_common import loadavg, percentile, write_json_line
from wbc.loop import hold_cpu_latency

CONFIGS = ("plain", "fifo", "qos", "fifo+qos", "spin")


def _sleeping_probe(duration_s: float, rate_hz: float,
                    mark_ms: float | None = None) -> dict[str, object]:
    period = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    late = np.empty(n)
    clock = time.monotonic
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.append(signum))  # end early
    t0 = clock()
    for k in range(n):
        deadline = t0 + (k + 1) * period
        sleep_until(deadline, clock)
        late[k] = clock() - deadline
        if stop:
            n = k + 1
            late = late[:n]
            break
    late_ms = late * 1e3
    period_ms = period * 1e3
    return {
        "wakeups": n,
        "late_p50_ms": percentile(late_ms, 50),
        "late_p99_ms": percentile(late_ms, 99),
        "late_max_ms": float(late_ms.max()),
        "late_over_period_fraction": float((late_ms > period_ms).mean()),
        "late_over_10ms": int((late_ms > 10).sum()),
        "late_over_50ms": int((late_ms > 50).sum()),
        # clock time [s] of each wake-up later than mark_ms (default: a period), i.e. the
        # deadline plus the lateness: bench_realtime matches the controller's overruns
        # against these
        "late_at_s": [float(t0 + (k + 1) * period + late[k]) for k in
                      np.flatnonzero(late_ms > (period_ms if mark_ms is None else mark_ms))],
    }


def _spinning_probe(duration_s: float) -> dict[str, float]:
    clock = time.monotonic
    gaps: list[float] = []
    t0 = last = clock()
    while last - t0 < duration_s:
        t = clock()
        if t - last > 1e-3:
            gaps.append(t - last)
        last = t
    g = np.array(gaps) * 1e3
    return {
        "gaps_over_1ms": int(g.size),
        "gaps_over_2_5ms": int((g > 2.5).sum()),
        "gaps_over_10ms": int((g > 10).sum()),
        "gap_max_ms": float(g.max()) if g.size else 0.0,
        "time_lost_fraction": float(g.sum() / 1e3 / duration_s),
    }


def child(config: str, duration_s: float, rate_hz: float, priority: int = 80,
          mark_ms: float | None = None) -> dict[str, object]:
    """Run one configuration in this process; returns its figures.

    ``priority``: SCHED_FIFO priority of the ``fifo`` configurations; ``mark_ms``: record the
    times of wake-ups later than this [ms] (default: one period).
    """
    out: dict[str, object] = {"config": config}
    if "fifo" in config:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            out["fifo"] = f"not permitted: {exc}"
    if "qos" in config:
        out["cpu_dma_latency_us"] = hold_cpu_latency(0)
    if config == "spin":
        out.update(_spinning_probe(duration_s))
    else:
        out.update(_sleeping_probe(duration_s, rate_hz, mark_ms))
    return out


def main(argv: list[str] | None = None) -> int:
    """Run every configuration in turn, each in a child process; print a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="per configuration [s]")
    ap.add_argument("--rate", type=float, default=400.0, help="loop rate [Hz]")
    ap.add_argument("--configs", default=",".join(CONFIGS),
                    help=f"comma-separated subset of {','.join(CONFIGS)}")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority (fifo*)")
    ap.add_argument("--mark-ms", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if not (args.duration > 0 and args.rate > 0):
        ap.error("--duration and --rate must be > 0")
    if not 1 <= args.priority <= 99:
        ap.error(f"--priority {args.priority}: SCHED_FIFO priorities are 1..99")
    if args.child:
        write_json_line(child(args.child, args.duration, args.rate, args.priority,
                              args.mark_ms))
        return 0
    configs = [c for c in args.configs.split(",") if c]
    unknown = sorted(set(configs) - set(CONFIGS))
    if unknown:
        ap.error(f"--configs: unknown {unknown}; expected a subset of {CONFIGS}")
    results: dict[str, object] = {"rate_hz": args.rate, "duration_s": args.duration,
                                  "cpus": os.cpu_count(),
                                  "loadavg_start": loadavg()[0], "configs": {}}
    for c in configs:
        proc = subprocess.run([sys.executable, __file__, "--child", c, "--duration",
                               str(args.duration), "--rate", str(args.rate),
                               "--priority", str(args.priority)],
                              capture_output=True, text=True, timeout=args.duration * 3 + 60)
        if proc.returncode != 0:
            last = [ln for ln in proc.stderr.splitlines() if ln.strip()][-1:] or ["no message"]
            print(f"bench_jitter: configuration {c} failed (exit {proc.returncode}): "
                  f"{last[0][-300:]}", file=sys.stderr)
            return EXIT_RUNTIME_FAULT
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        r.pop("late_at_s", None)  # per-event times: only bench_realtime's probe needs them
        results["configs"][c] = r  # type: ignore[index]
        if c == "spin":
            print(f"{c:9s} gaps >1 ms {r['gaps_over_1ms']:5d}, >2.5 ms {r['gaps_over_2_5ms']:4d}, "
                  f">10 ms {r['gaps_over_10ms']:4d}, max {r['gap_max_ms']:6.1f} ms, "
                  f"time lost {100 * r['time_lost_fraction']:.2f} %", flush=True)
        else:
            print(f"{c:9s} late p50 {r['late_p50_ms']:6.3f} p99 {r['late_p99_ms']:7.2f} "
                  f"max {r['late_max_ms']:6.1f} ms; later than a period "
                  f"{100 * r['late_over_period_fraction']:5.2f} %, >10 ms {r['late_over_10ms']}, "
                  f">50 ms {r['late_over_50ms']}", flush=True)
    results["loadavg_end"] = loadavg()[0]
    if args.json:
        write_json_line(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
