"""The realtime benchmark's bookkeeping: overrun times, probe marks, and their matching."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tools.bench_realtime import MATCH_WINDOW_S, split_overruns
from wbc.loop import ControlLoop

REPO = Path(__file__).resolve().parents[2]


class _Clock:
    """A clock the handler advances: each tick takes what the script says [s]."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class _Bus:
    def receive(self, timeout_s: float = 0.0):
        return None, None

    def send(self, cmd) -> None:
        pass


def test_the_loop_records_the_time_of_each_overrun(monkeypatch):
    clock = _Clock()
    period = 1.0 / 400.0
    slow = {3, 7, 8}

    slow_ends: list[float] = []

    def handler(tick, t_s, state, imu, timer):
        clock.t += 3 * period if tick in slow else 0.2 * period
        if tick in slow:
            slow_ends.append(clock.t)

    def fake_sleep_until(deadline, clk):  # the fake clock jumps to the deadline
        clock.t = max(clock.t, deadline)

    monkeypatch.setattr("wbc.loop.sleep_until", fake_sleep_until)
    loop = ControlLoop(_Bus(), handler, 400.0, pacing="realtime", clock=clock)
    loop.run(duration_s=12 * period)
    # one time per overrun, on the loop's clock, in order; every slow tick is among them
    # (a tick right after a slow one may overrun too: the schedule catches up)
    assert loop.stats.overruns == len(loop.stats.overrun_at_s) >= len(slow)
    assert loop.stats.overrun_at_s == sorted(loop.stats.overrun_at_s)
    assert set(slow_ends) <= set(loop.stats.overrun_at_s)
    assert loop.stats.as_dict()["overrun_at_s"] == loop.stats.overrun_at_s


def test_split_overruns_matches_marks_in_the_window():
    lo, hi = MATCH_WINDOW_S
    overruns = [10.0, 20.0, 30.0, 40.0]
    marks = [10.0 + lo + 1e-4,   # just inside before 10.0
             20.0 + hi + 1e-3,   # just after the window of 20.0
             29.99,              # inside for 30.0
             1.0]
    explained, own = split_overruns(overruns, marks)
    assert (explained, own) == (2, 2)
    assert split_overruns(overruns, []) == (0, 4)
    assert split_overruns([], marks) == (0, 0)


def test_probe_marks_late_wakeups_and_stops_early_on_sigterm():
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "tools" / "bench_jitter.py"), "--child", "plain",
         "--duration", "120", "--rate", "400", "--mark-ms", "0"],
        stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        time.sleep(1.5)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)  # it would run 120 s without the early stop
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    r = json.loads(out.strip().splitlines()[-1])
    assert 0 < r["wakeups"] < 120 * 400  # ended early, with what it had measured
    # mark 0 ms: every wake-up after its deadline is marked, at the monotonic clock
    assert 0 < len(r["late_at_s"]) <= r["wakeups"]
    assert all(t <= time.monotonic() for t in r["late_at_s"])


def test_compare_counts_uses_the_spread_between_runs_and_a_poisson_floor():
    from tools.bench_realtime import compare_counts

    base = [(100, 24000), (110, 24000), (90, 24000)]
    # the same rates: equal
    assert compare_counts(base, base)["verdict"] == "equal within noise"
    # twice as many in every run: higher, far outside the spread
    v = compare_counts([(200, 24000), (210, 24000), (190, 24000)], base)
    assert v["verdict"] == "higher" and v["diff_percent"] > 0.3
    # widely spread runs whose mean is a little higher: the spread makes it noise
    spread = [(60, 24000), (180, 24000), (120, 24000)]
    assert compare_counts(spread, base)["verdict"] == "equal within noise"
    # one run each: the Poisson floor decides (20 vs 10 of 24000 is within 2 se; 60 is not)
    assert compare_counts([(20, 24000)], [(10, 24000)])["verdict"] == "equal within noise"
    assert compare_counts([(60, 24000)], [(10, 24000)])["verdict"] == "higher"
    assert compare_counts([(0, 24000)], [(60, 24000)])["verdict"] == "lower"


def test_compare_cases_are_the_known_ones_or_refused():
    from tools.bench_realtime import CASES, case_flags

    assert case_flags("none") == []
    assert case_flags("viewer") == ["--viewer"]
    assert case_flags("stalled") == ["--stalled"]
    case_flags("detached").append("--changed")  # a copy: the table stays as it is
    assert CASES["detached"] == ["--telemetry"]
    for bad in ("viewers", "viewer@direct", "detached@thread", ""):
        with pytest.raises(ValueError, match="--compare case"):
            case_flags(bad)


@pytest.mark.parametrize("argv", [["--compare", "viewers,none"], ["--compare", "viewer"],
                                  ["--duration", "0"], ["--rate", "-400"],
                                  ["--suf-rate", "-1"], ["--rounds", "0"]])
def test_bad_values_are_usage_errors(argv, capsys):
    from hal.exit_codes import EXIT_USAGE
    from tools.bench_realtime import parse_args

    with pytest.raises(SystemExit) as exc:
        parse_args(argv)
    assert exc.value.code == EXIT_USAGE
    assert "Traceback" not in capsys.readouterr().err


def test_a_failed_child_passes_its_table_code_on():
    from hal.exit_codes import EXIT_NO_HARDWARE, EXIT_RUNTIME_FAULT, EXIT_USAGE
    from tools.bench_realtime import _code_of, _last_line

    assert _code_of(EXIT_USAGE) == EXIT_USAGE
    assert _code_of(EXIT_NO_HARDWARE) == EXIT_NO_HARDWARE
    assert _code_of(-9) == EXIT_RUNTIME_FAULT and _code_of(1) == EXIT_RUNTIME_FAULT
    assert _last_line("a\nrun_robot: bad --rate\n\n") == "run_robot: bad --rate"
