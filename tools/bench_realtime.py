"""Realtime closed loop across two processes: the robot process and the sim bank over CAN.

``deploy/run_robot --sim --interface udp_multicast --sim-mode realtime`` inside a private
network namespace (created and deleted by run_robot; needs root): the whole-body controller
stands, lowers onto the prongs and holds, on a wall-clock schedule, for ``--duration`` s at
``--rate`` Hz. Prints the deadline misses (target < 0.5 % at 400 Hz over 60 s), tick times
per stage, CAN accounting and what the phase logic and the supervisor did. ``--json``: one
JSON object on the last line.

This is a benchmark, not a test: deadline misses depend on the machine and on what else runs.
``--probe`` runs the platform probe of ``tools/bench_jitter.py`` (a do-nothing loop at the same
rate, in its own process) beside the trial for the same time, so that the misses the machine
imposes on *any* loop at those moments are printed next to the controller's.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="[s]")
    p.add_argument("--rate", type=float, default=400.0, help="[Hz]")
    p.add_argument("--suf-rate", type=float, default=20.0, help="SUF worker [Hz], 0: off")
    p.add_argument("--trial", default="prongs", choices=("stand", "prongs", "full"))
    p.add_argument("--fifo", action="store_true",
                   help="--realtime-setup: SCHED_FIFO and mlockall for the robot process, "
                   "SCHED_FIFO for the sim bank")
    p.add_argument("--gil-switch-us", type=float, default=None,
                   help="passed to run_robot (with --fifo): GIL switch interval [µs], 0: Python's")
    p.add_argument("--telemetry-rate-hz", type=float, default=None,
                   help="passed to run_robot: rate of the state and timing topics [Hz]")
    p.add_argument("--telemetry", action="store_true",
                   help="publish telemetry with nobody subscribed (the detached baseline)")
    p.add_argument("--viewer", action="store_true",
                   help="publish telemetry and record it with the viewer child (--rrd in a "
                   "temporary directory): the loop's misses with the viewer attached")
    p.add_argument("--probe", action="store_true",
                   help="run a do-nothing loop at the same rate beside it (the platform floor)")
    p.add_argument("--json", action="store_true")
    return p.parse_args(argv)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the two-process realtime trial; return its figures."""
    with tempfile.TemporaryDirectory(prefix="prong-bench-rt-") as tmp:
        summary = Path(tmp) / "summary.json"
        cmd = [sys.executable, str(REPO / "deploy" / "run_robot.py"), "--sim", "--interface",
               "udp_multicast", "--sim-mode", "realtime", "--trial", args.trial,
               "--rate", str(args.rate), "--duration", str(args.duration),
               "--suf-rate", str(args.suf_rate), "--summary", str(summary)]
        if args.fifo:
            cmd.append("--realtime-setup")
        if args.viewer:
            cmd += ["--rrd", str(Path(tmp) / "run.rrd")]
        elif args.telemetry:
            cmd.append("--telemetry")
        if args.telemetry_rate_hz is not None:
            cmd += ["--telemetry-rate-hz", str(args.telemetry_rate_hz)]
        if args.gil_switch_us is not None:
            cmd += ["--gil-switch-us", str(args.gil_switch_us)]
        probe = None
        if args.probe:
            probe = subprocess.Popen(
                [sys.executable, str(REPO / "tools" / "bench_jitter.py"), "--child", "plain",
                 "--duration", str(args.duration + 5.0), "--rate", str(args.rate)],
                stdout=subprocess.PIPE, text=True)
        try:
            proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                                  timeout=args.duration * 4 + 120)
        finally:
            probe_out: dict[str, Any] | None = None
            if probe is not None:
                try:
                    out, _ = probe.communicate(timeout=args.duration + 60)
                    probe_out = json.loads(out.strip().splitlines()[-1])
                except (subprocess.TimeoutExpired, ValueError, IndexError):
                    probe.kill()
                    probe.wait(timeout=10)
        if not summary.exists():
            raise RuntimeError(f"run_robot wrote no summary (exit {proc.returncode}): "
                               f"{proc.stderr[-2000:]}")
        s = json.loads(summary.read_text())
        rrd_bytes = (Path(tmp) / "run.rrd").stat().st_size if args.viewer and \
            (Path(tmp) / "run.rrd").exists() else None
    loop = s.get("loop", {})
    viewer = (s.get("telemetry") or {}).get("viewer") or {}
    topics = ((viewer.get("summary") or {}).get("topics") or {}).get("state") or {}
    return {
        "exit_code": proc.returncode, "exit_reason": s.get("exit_reason"),
        "duration_s": args.duration, "rate_hz": args.rate, "suf_rate_hz": args.suf_rate,
        "fifo": args.fifo,
        "phases": [p["phase"] for p in s.get("phases", [])],
        "ticks": loop.get("ticks"), "overruns": loop.get("overruns"),
        "skipped": loop.get("skipped"),
        "deadline_miss_percent": 100.0 * float(loop.get("deadline_miss_fraction", 0.0)),
        "min_slack_ms": loop.get("min_slack_ms"),
        "stage_time_ms": s.get("stage_time_ms"),
        "can": {k: s.get("can", {}).get(k) for k in ("lost", "late", "duplicated", "malformed")},
        "sim_late_periods": s.get("sim", {}).get("counters", {}).get("late_periods"),
        "sim_skipped_periods": s.get("sim", {}).get("counters", {}).get("skipped_periods"),
        "controller_fault": s.get("controller_fault"),
        "safety_latched": s.get("safety_latched"),
        "platform_probe": probe_out,
        "viewer": ({"exit_code": viewer.get("exit_code"), "state_received": topics.get("received"),
                    "state_missed": topics.get("missed"), "rrd_bytes": rrd_bytes}
                   if args.viewer else None),
    }


def main(argv: list[str] | None = None) -> int:
    """Run and print."""
    args = parse_args(argv)
    out = run(args)
    if not args.json:
        print(f"realtime {args.duration:.0f} s at {args.rate:.0f} Hz: deadline misses "
              f"{out['deadline_miss_percent']:.2f} % ({out['overruns']} of {out['ticks']}), "
              f"skipped {out['skipped']}, exit: {out['exit_reason']}")
        for stage, v in (out["stage_time_ms"] or {}).items():
            print(f"  {stage:10s} median {v['median_ms']:.3f} ms  p99 {v['p99_ms']:.3f} ms  "
                  f"max {v['max_ms']:.1f} ms")
        pr = out["platform_probe"]
        if pr:
            print(f"platform probe (a do-nothing {args.rate:.0f} Hz loop beside it): woke later "
                  f"than a period {100 * pr['late_over_period_fraction']:.2f} %, max "
                  f"{pr['late_max_ms']:.1f} ms, >50 ms {pr['late_over_50ms']}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
