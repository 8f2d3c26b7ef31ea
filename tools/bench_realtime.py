"""Realtime closed loop across two processes: the robot process and the sim bank over CAN.

``deploy/run_robot --sim --interface udp_multicast --sim-mode realtime`` inside a private
network namespace (created and deleted by run_robot; needs root): the whole-body controller
stands, lowers onto the prongs and holds, on a wall-clock schedule, for ``--duration`` s at
``--rate`` Hz. Prints the deadline misses (target < 0.5 % at 400 Hz over 60 s), tick times
per stage, CAN accounting and what the phase logic and the supervisor did. ``--json``: one
JSON object on the last line.

This is a benchmark, not a test: deadline misses depend on the machine and on what else runs.
``--probe`` runs the platform probe of ``tools/bench_jitter.py`` (a do-nothing loop at the same
rate, in its own process, SCHED_FIFO 90: above everything of the trial, so only the machine
itself can make it late) beside the trial for the same time. It prints the misses the machine
imposes on *any* loop at those moments next to the controller's, and it marks every moment
the probe woke more than ``PROBE_MARK_MS`` late. A controller overrun with such a mark within
``MATCH_WINDOW_S`` of it is *explained by the platform* (the whole VM stalled: the host took the
vCPUs away); the others are the controller's own (``overruns_own``), the figure to compare
between configurations on a machine whose stalls vary from minute to minute.

``--compare none,detached,viewer,stalled --rounds N`` runs those telemetry cases (each a run
of this script with ``--probe``) interleaved, ``N`` rounds, so that the machine's changing load
hits every case alike, and prints each case's own overruns per run and its verdicts against
``detached`` (the acceptance: a viewer or a stalled subscriber must not change the loop's
timing) and against ``none`` (what building and handing over the snapshot costs the loop)
(:func:`compare_counts`): the difference of the mean own-overrun rates against twice
its standard error, from the spread between runs (on a shared VM the run-to-run spread is far
wider than Poisson noise) and never below the Poisson error of the pooled counts.

Exit codes (docs/exit_codes.md): 0 done, 1 a run failed (run_robot's own code when it is
2, 3 or 4), 2 bad arguments or no network namespace (root and iproute2 needed), 5 the
stalled-subscriber helper received no telemetry.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import zenoh

from deploy.telemetry.schema import topic_key
from deploy.telemetry.zenoh_config import load_config
from hal.errors import HalError
from hal.exit_codes import (
    EXIT_NO_ANSWER,
    EXIT_NO_HARDWARE,
    EXIT_OK,
    EXIT_RUNTIME_FAULT,
    EXIT_SIM_DOWN,
    EXIT_USAGE,
)
from hal.netns import NetNamespace

REPO = Path(__file__).resolve().parents[1]
PROBE_PRIORITY = 90
"""SCHED_FIFO priority of the probe: above the loop (80) and the sim bank (70)."""
PROBE_MARK_MS = 0.5
"""A probe wake-up later than this [ms] marks a platform stall."""
MATCH_WINDOW_S = (-0.010, 0.005)
"""An overrun at t is explained by a probe mark in [t − 10 ms, t + 5 ms] (a stall ends at the
mark; the tick it hit ends up to a tick later)."""


def split_overruns(overrun_at_s: list[float], marks_s: list[float],
                   window_s: tuple[float, float] = MATCH_WINDOW_S) -> tuple[int, int]:
    """Count overruns (clock times [s]) with and without a probe mark in the window.

    Returns:
        ``(explained, own)``: overruns with a mark within ``window_s`` of them, and the rest.
    """
    marks = sorted(marks_s)
    explained = 0
    for t in overrun_at_s:
        i = bisect.bisect_left(marks, t + window_s[0])
        if i < len(marks) and marks[i] <= t + window_s[1]:
            explained += 1
    return explained, len(overrun_at_s) - explained


CASES = {"none": [], "detached": ["--telemetry"], "viewer": ["--viewer"],
         "stalled": ["--stalled"]}
"""Telemetry cases of ``--compare`` and the flags of each."""


def case_flags(case: str) -> list[str]:
    """The flags of a ``--compare`` case.

    Raises:
        ValueError: an unknown case.
    """
    if case not in CASES:
        raise ValueError(f"--compare case {case!r}: expected one of {', '.join(CASES)}")
    return list(CASES[case])


def compare_counts(case: list[tuple[int, int]], base: list[tuple[int, int]]) -> dict[str, Any]:
    """Compare own-overrun counts of a case with the baseline's.

    Args:
        case: ``(own overruns, ticks)`` per run of the case (at least one run).
        base: The same for the baseline.

    Returns:
        ``rate_percent`` and ``base_percent`` (pooled), ``diff_percent``, ``se_percent`` (the
        standard error of the difference of the mean per-run rates: between-run sample
        variance where there are two or more runs, never below the pooled Poisson error) and
        ``verdict``: ``"equal within noise"`` when |diff| ≤ 2·se, else ``"higher"`` or
        ``"lower"``.
    """

    def side(runs: list[tuple[int, int]]) -> tuple[float, float, float]:
        rates = [own / max(ticks, 1) for own, ticks in runs]
        own, ticks = sum(r[0] for r in runs), max(sum(r[1] for r in runs), 1)
        pooled = own / ticks
        var_between = statistics.variance(rates) / len(rates) if len(rates) > 1 else 0.0
        var_poisson = max(own, 1) / ticks**2
        return pooled, statistics.fmean(rates), max(var_between, var_poisson)

    if not case or not base:
        raise ValueError("compare_counts: need at least one run on each side")
    pc, mc, vc = side(case)
    pb, mb, vb = side(base)
    diff, se = mc - mb, math.sqrt(vc + vb)
    verdict = ("equal within noise" if abs(diff) <= 2.0 * se
               else "higher" if diff > 0 else "lower")
    return {"rate_percent": 100 * pc, "base_percent": 100 * pb, "diff_percent": 100 * diff,
            "se_percent": 100 * se, "verdict": verdict}


def _passed_on(args: argparse.Namespace) -> list[str]:
    """The options that go unchanged to run_robot (and to the runs of ``--compare``)."""
    out: list[str] = []
    for flag, value in (("--telemetry-priority", args.telemetry_priority),
                        ("--loop-cpu", args.loop_cpu)):
        if value is not None:
            out += [flag, str(value)]
    return out


class BenchError(Exception):
    """A run failed: the message for stderr and the exit code."""

    def __init__(self, message: str, code: int = EXIT_RUNTIME_FAULT) -> None:
        super().__init__(message)
        self.code = code


def compare_cases(spec: str) -> list[str]:
    """The ``--compare`` cases; ValueError names a bad one or a missing ``none``."""
    cases = [c.strip() for c in spec.split(",") if c.strip()]
    for c in cases:
        case_flags(c)
    if "none" not in cases:
        raise ValueError(f"--compare: the cases must include none; got {spec!r}")
    return cases


def compare(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``--compare`` cases interleaved for ``--rounds``; per-run figures and verdicts."""
    cases = compare_cases(args.compare)
    flags = {c: case_flags(c) for c in cases}
    common = ["--duration", str(args.duration), "--rate", str(args.rate), "--suf-rate",
              str(args.suf_rate), "--trial", args.trial, "--probe", "--json"]
    if args.fifo:
        common.append("--fifo")
    common += _passed_on(args)
    runs: dict[str, list[dict[str, Any]]] = {c: [] for c in cases}
    for rnd in range(args.rounds):
        for c in cases:
            proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), *common,
                                   *flags[c]], cwd=REPO, capture_output=True, text=True,
                                  timeout=args.duration * 6 + 300)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
            if proc.returncode != 0 or not lines:
                raise BenchError(f"{c} round {rnd + 1}: exit {proc.returncode}: "
                                 f"{_last_line(proc.stderr)}", _code_of(proc.returncode))
            r = json.loads(lines[-1])
            runs[c].append(r)
            if not args.json:
                pr = r.get("platform_probe") or {}
                print(f"round {rnd + 1} {c:9s} own overruns {r['overruns_own']:5d} of "
                      f"{r['ticks']} ({r['own_miss_percent']:.2f} %), all "
                      f"{r['deadline_miss_percent']:.2f} %, probe late "
                      f"{100 * pr.get('late_over_period_fraction', 0.0):.2f} %", flush=True)
    pairs = {c: [(int(r["overruns_own"]), int(r["ticks"])) for r in rs]
             for c, rs in runs.items()}
    verdicts = {c: compare_counts(pairs[c], pairs["none"]) for c in cases if c != "none"}
    # The acceptance: a subscriber (viewer, stalled) must not change the loop's timing
    # against telemetry with nobody subscribed; "none" shows what telemetry itself costs.
    vs_detached = ({c: compare_counts(pairs[c], pairs["detached"])
                    for c in cases if c not in ("none", "detached")}
                   if "detached" in cases else {})
    return {"cases": cases, "rounds": args.rounds, "duration_s": args.duration,
            "loop_cpu": args.loop_cpu,
            "own_overruns": {c: [p[0] for p in v] for c, v in pairs.items()},
            "ticks": {c: [p[1] for p in v] for c, v in pairs.items()},
            "probe_late_percent": {c: [100 * (r.get("platform_probe") or {}).get(
                "late_over_period_fraction", 0.0) for r in rs] for c, rs in runs.items()},
            "viewer_state_received_missed": [
                [(r.get("viewer") or {}).get("state_received"),
                 (r.get("viewer") or {}).get("state_missed")]
                for r in runs.get("viewer", [])],
            "vs_none": verdicts, "vs_detached": vs_detached,
            "subscribers_equal_within_noise": (
                all(v["verdict"] == "equal within noise" for v in vs_detached.values())
                if vs_detached else None)}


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
    p.add_argument("--telemetry-priority", type=int, default=None,
                   help="passed to run_robot: SCHED_FIFO priority of the telemetry packing "
                   "thread (0: normal scheduling; default run_robot's)")
    p.add_argument("--loop-cpu", type=int, default=None,
                   help="passed to run_robot: the loop's CPU, everything else on the others")
    p.add_argument("--telemetry", action="store_true",
                   help="publish telemetry with nobody subscribed (the detached baseline)")
    p.add_argument("--viewer", action="store_true",
                   help="publish telemetry and record it with the viewer child (--rrd in a "
                   "temporary directory): the loop's misses with the viewer attached")
    p.add_argument("--stalled", action="store_true",
                   help="publish telemetry to a subscriber that receives the first state "
                   "message and then freezes (SIGSTOP): the loop's misses with a stalled "
                   "subscriber (TCP back-pressure on the publisher)")
    p.add_argument("--_stalled-subscriber", dest="stalled_subscriber", default=None,
                   help=argparse.SUPPRESS)
    p.add_argument("--robot-name", default="anymal_b", help=argparse.SUPPRESS)
    p.add_argument("--probe", action="store_true",
                   help="run a do-nothing loop at the same rate beside it (the platform floor)")
    p.add_argument("--compare", default=None, metavar="CASES",
                   help=f"run telemetry cases interleaved and compare them with none "
                   f"(comma-separated from {', '.join(CASES)}; implies --probe)")
    p.add_argument("--rounds", type=int, default=3, help="with --compare: rounds")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error("--rounds must be >= 1")
    for name in ("duration", "rate", "telemetry_rate_hz"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            p.error(f"--{name.replace('_', '-')} {value}: must be > 0")
    for name in ("suf_rate", "gil_switch_us", "loop_cpu", "telemetry_priority"):
        value = getattr(args, name)
        if value is not None and not value >= 0:
            p.error(f"--{name.replace('_', '-')} {value}: must be >= 0")
    if args.compare is not None:
        try:
            compare_cases(args.compare)
        except ValueError as exc:
            p.error(str(exc))
    return args


def _last_line(text: str) -> str:
    """The last non-empty line of a child's stderr (its one-line error message)."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1][-500:] if lines else "(no message)"


def _code_of(child_code: int) -> int:
    """Pass a child's usage / hardware / simulator code on, anything else is a runtime fault."""
    return child_code if child_code in (EXIT_USAGE, EXIT_NO_HARDWARE, EXIT_SIM_DOWN) \
        else EXIT_RUNTIME_FAULT


def stalled_subscriber(endpoint: str, robot: str) -> int:
    """Subscribe to every telemetry topic of ``robot`` at ``endpoint``, then freeze.

    After the first message it stops itself (SIGSTOP), so that its socket stops reading; it
    runs until killed.
    """
    got = threading.Event()
    # peer: retries the connection until the robot listens; it listens on a free port itself
    session = zenoh.open(load_config(None, connect=[endpoint], listen=["tcp/127.0.0.1:0"]))
    sub = session.declare_subscriber(topic_key(robot, "*"), lambda _sample: got.set())
    if not got.wait(300.0):
        print("stalled subscriber: no telemetry within 300 s", file=sys.stderr)
        return EXIT_NO_ANSWER
    os.kill(os.getpid(), signal.SIGSTOP)
    sub.undeclare()  # only reached after SIGCONT
    session.close()
    return EXIT_OK


def _proc_state(pid: int) -> str:
    """The state letter of a process (``T``: stopped), ``gone`` if it exited."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return "gone"
    return stat[stat.rindex(")") + 2:].split()[0]


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the two-process realtime trial; return its figures."""
    with contextlib.ExitStack() as stack:
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> dict[str, Any]:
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
        elif args.telemetry or args.stalled:
            cmd.append("--telemetry")
        if args.telemetry_rate_hz is not None:
            cmd += ["--telemetry-rate-hz", str(args.telemetry_rate_hz)]
        if args.gil_switch_us is not None:
            cmd += ["--gil-switch-us", str(args.gil_switch_us)]
        cmd += _passed_on(args)
        probe = None
        if args.probe:
            probe = subprocess.Popen(
                [sys.executable, str(REPO / "tools" / "bench_jitter.py"), "--child", "fifo",
                 "--priority", str(PROBE_PRIORITY), "--mark-ms", str(PROBE_MARK_MS),
                 "--duration", str(args.duration + 60.0), "--rate", str(args.rate)],
                stdout=subprocess.PIPE, text=True)
        if args.stalled:
            # run_robot and the subscriber in one namespace made here (run_robot makes its
            # own otherwise), so that the subscriber reaches the robot's loopback endpoint
            ns = stack.enter_context(NetNamespace())
            endpoint = "tcp/127.0.0.1:7447"
            cmd = ns.command([*cmd, "--in-netns", "--listen", endpoint])
            sub = subprocess.Popen(
                ns.command([sys.executable, str(Path(__file__).resolve()),
                            "--_stalled-subscriber", endpoint, "--robot-name",
                            args.robot_name]), cwd=REPO, start_new_session=True)

            def _kill_subscriber() -> None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(sub.pid, signal.SIGKILL)
                sub.wait(30)

            stack.callback(_kill_subscriber)
        stalled_state: str | None = None
        try:
            proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                                  timeout=args.duration * 4 + 120)
            if args.stalled:
                stalled_state = _proc_state(sub.pid)
        finally:
            probe_out: dict[str, Any] | None = None
            if probe is not None:
                try:
                    probe.terminate()  # it prints what it measured so far
                    out, _ = probe.communicate(timeout=60)
                    probe_out = json.loads(out.strip().splitlines()[-1])
                except (subprocess.TimeoutExpired, ValueError, IndexError):
                    probe.kill()
                    probe.wait(timeout=10)
        if not summary.exists():
            raise BenchError(f"run_robot wrote no summary (exit {proc.returncode}): "
                             f"{_last_line(proc.stderr)}", _code_of(proc.returncode))
        s = json.loads(summary.read_text())
        rrd_bytes = (Path(tmp) / "run.rrd").stat().st_size if args.viewer and \
            (Path(tmp) / "run.rrd").exists() else None
    loop = s.get("loop", {})
    overrun_at = list(loop.pop("overrun_at_s", []) or [])
    own = None
    if probe_out is not None:
        marks = list(probe_out.pop("late_at_s", []))
        _explained, own = split_overruns(overrun_at, marks)
        probe_out["marks"] = len(marks)
    viewer = (s.get("telemetry") or {}).get("viewer") or {}
    topics = ((viewer.get("summary") or {}).get("topics") or {}).get("state") or {}
    return {
        "exit_code": proc.returncode, "exit_reason": s.get("exit_reason"),
        "duration_s": args.duration, "rate_hz": args.rate, "suf_rate_hz": args.suf_rate,
        "fifo": args.fifo,
        "telemetry": ("viewer" if args.viewer else "stalled" if args.stalled
                      else "detached" if args.telemetry else "none"),
        "telemetry_process_cpu_s": ((s.get("telemetry") or {}).get("publisher") or {}).get(
            "cpu_s"),
        "stalled_subscriber_frozen": stalled_state,
        "phases": [p["phase"] for p in s.get("phases", [])],
        "ticks": loop.get("ticks"), "overruns": loop.get("overruns"),
        "skipped": loop.get("skipped"),
        "deadline_miss_percent": 100.0 * float(loop.get("deadline_miss_fraction", 0.0)),
        "overruns_own": own,
        "own_miss_percent": (None if own is None
                             else 100.0 * own / max(int(loop.get("ticks") or 0), 1)),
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
    """Run and print; returns the exit code (one line on stderr for an expected error)."""
    args = parse_args(argv)
    if args.stalled_subscriber:
        return stalled_subscriber(args.stalled_subscriber, args.robot_name)
    try:
        return _main(args)
    except BenchError as exc:
        print(f"bench_realtime: {exc}", file=sys.stderr)
        return exc.code
    except HalError as exc:  # no network namespace (root, iproute2)
        print(f"bench_realtime: {exc}", file=sys.stderr)
        return EXIT_USAGE


def _main(args: argparse.Namespace) -> int:
    if args.compare:
        res = compare(args)
        if not args.json:
            print(f"own overruns ({res['rounds']} rounds of {res['duration_s']:.0f} s):")
            for key in ("vs_none", "vs_detached"):
                for c, v in res[key].items():
                    base = key[3:]
                    print(f"  {c:15s} vs {base:16s} {v['rate_percent']:.2f} % vs "
                          f"{v['base_percent']:.2f} %: diff {v['diff_percent']:+.2f} ± "
                          f"{2 * v['se_percent']:.2f} % (2 se) -> {v['verdict']}")
        print(json.dumps(res))
        return EXIT_OK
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
            print(f"platform probe (a do-nothing {args.rate:.0f} Hz loop beside it, FIFO "
                  f"{PROBE_PRIORITY}): woke later than a period "
                  f"{100 * pr['late_over_period_fraction']:.2f} %, max "
                  f"{pr['late_max_ms']:.1f} ms, >50 ms {pr['late_over_50ms']}; "
                  f"{pr['marks']} stall marks (> {PROBE_MARK_MS} ms late)")
            print(f"controller's own overruns (no stall mark within "
                  f"{-1e3 * MATCH_WINDOW_S[0]:.0f} ms before / {1e3 * MATCH_WINDOW_S[1]:.0f} ms "
                  f"after): {out['overruns_own']} = {out['own_miss_percent']:.2f} %")
    print(json.dumps(out))
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
