"""Acceptance (hal): driver and sim bank in two processes over udp_multicast, in a private
network namespace that the test creates and deletes (never the root namespace).

* the robot stands 10 s with joint PD (lockstep), base height within 5 mm;
* killing the driver process trips every actuator's watchdog (they go to damping).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hal.netns import NetNamespace, netns_unavailable_reason

REPO = Path(__file__).resolve().parents[2]
REASON = netns_unavailable_reason()
pytestmark = [pytest.mark.slow, pytest.mark.netns,
              pytest.mark.skipif(REASON is not None, reason=f"udp_multicast needs a private "
                                 f"network namespace: {REASON}")]


@pytest.fixture
def netns() -> Iterator[NetNamespace]:
    ns = NetNamespace()
    try:
        yield ns
    finally:
        ns.delete()


def _stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_stand_across_processes_over_udp_multicast(tmp_path: Path, netns: NetNamespace) -> None:
    summary = tmp_path / "summary.json"
    proc = subprocess.Popen(netns.command([
        sys.executable, str(REPO / "deploy" / "run_robot.py"), "--sim", "--interface",
        "udp_multicast", "--in-netns", "--controller", "pd", "--duration", "10",
        "--summary", str(summary)]), cwd=REPO)
    try:
        assert proc.wait(180) == 0
    finally:
        _stop(proc)
    s = json.loads(summary.read_text())
    assert s["exit_reason"] == "duration reached"
    assert s["ticks"] == 4000
    sim = s["sim"]
    assert sim["base_height_max_m"] - sim["base_height_min_m"] < 0.005
    assert s["can"]["lost"] == 0
    assert s["can"]["malformed"] == 0
    assert s["can"]["rx_own_echo"] > 0  # udp_multicast delivers our own frames: ignored


def test_actuator_watchdog_trips_when_the_driver_is_killed(tmp_path: Path,
                                                           netns: NetNamespace) -> None:
    ready = tmp_path / "ready"
    sim_summary = tmp_path / "sim.json"
    bank = subprocess.Popen(netns.command([
        sys.executable, "-m", "hal.sim", "--interface", "udp_multicast", "--mode", "realtime",
        "--ready-file", str(ready), "--summary", str(sim_summary)]), cwd=REPO)
    driver = None
    try:
        deadline = time.monotonic() + 60
        while not ready.exists():
            assert bank.poll() is None, "sim bank exited early"
            assert time.monotonic() < deadline, "sim bank not ready"
            time.sleep(0.05)
        driver = subprocess.Popen(netns.command([
            sys.executable, str(REPO / "deploy" / "run_robot.py"), "--interface",
            "udp_multicast", "--in-netns"]), cwd=REPO)
        time.sleep(6.0)  # enable and stand
        assert driver.poll() is None, "driver exited early"
        driver.kill()  # no stop burst, no disable: only the actuators' watchdog can react
        driver.wait(10)
        time.sleep(1.0)
    finally:
        if driver is not None:
            _stop(driver, signal.SIGKILL)
        _stop(bank)
    s = json.loads(sim_summary.read_text())
    assert all(n >= 1 for n in s["actuators"]["watchdog_trips"]), s["actuators"]
    assert all(st == 3 for st in s["actuators"]["nmt_states"])  # WATCHDOG_DAMPING

