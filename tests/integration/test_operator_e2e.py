"""Acceptance (tools + wbc): operator commands reach the running robot process over Zenoh.

run_robot runs the sim (lockstep, in-process virtual CAN) with telemetry on a loopback port
off); the operator CLI, a separate process, asks for the lowering, reads the status, and
e-stops. The robot's summary shows what the phase logic and the supervisor did.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _operator(cmd: str, endpoint: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tools.operator", cmd, "--connect", endpoint,
                           "--operator", "test", "--timeout", "5"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.slow
def test_operator_lowers_then_estops_the_robot(tmp_path: Path) -> None:
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("--loop-cpu needs two CPUs")
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    summary = tmp_path / "summary.json"
    robot = subprocess.Popen([sys.executable, str(REPO / "deploy" / "run_robot.py"), "--sim",
                              "--trial", "stand", "--telemetry", "--listen", endpoint,
                              "--suf-rate", "0", "--duration", "300",
                              "--telemetry-rate-hz", "100",  # the per-tick topics decimated
                              "--loop-cpu", "0",  # the loop alone on CPU 0, the rest on 1..
                              "--summary", str(summary)], cwd=REPO)
    try:
        deadline = time.monotonic() + 60
        status = _operator("status", endpoint)
        while status.returncode != 0 and time.monotonic() < deadline:
            assert robot.poll() is None, "robot process exited early"
            time.sleep(0.5)
            status = _operator("status", endpoint)
        assert status.returncode == 0, status.stdout + status.stderr
        assert "STAND" in status.stdout
        # the commands came through the telemetry process, which runs off the loop's CPU;
        # the loop thread (the main thread) alone is on CPU 0
        proc = psutil.Process(robot.pid)
        link = [c for c in proc.children(recursive=True)
                if "deploy.telemetry.link_process" in " ".join(c.cmdline())]
        assert len(link) == 1 and 0 not in link[0].cpu_affinity()
        assert os.sched_getaffinity(robot.pid) == {0}
        # refused: legs are freed only from ON_PRONGS
        refused = _operator("free-front-legs", endpoint)
        assert refused.returncode == 1 and "ON_PRONGS" in refused.stdout + refused.stderr
        assert _operator("lower", endpoint).returncode == 0
        deadline = time.monotonic() + 60
        while "ON_PRONGS" not in _operator("status", endpoint).stdout:
            assert time.monotonic() < deadline, "never reached ON_PRONGS"
            time.sleep(0.5)
        est = _operator("estop", endpoint)
        assert est.returncode == 0, est.stdout + est.stderr
        time.sleep(0.5)
        assert "estop" in _operator("status", endpoint).stdout
    finally:
        robot.terminate()
        try:
            robot.wait(60)
        except subprocess.TimeoutExpired:
            robot.kill()
            robot.wait(10)
    s = json.loads(summary.read_text())
    assert [p["phase"] for p in s["phases"]][:3] == ["STAND", "LOWER_TO_PRONGS", "ON_PRONGS"]
    assert "estop" in (s["safety_latched"] or "")
    assert any(e["source"] == "estop" for e in s["safety_events"])
    assert s["telemetry"]["commands"]["served"] >= 5
    assert s["affinity"]["loop"] == [0] and 0 not in s["affinity"]["others"]


def test_run_robot_refuses_a_loop_cpu_it_cannot_have() -> None:
    out = subprocess.run([sys.executable, str(REPO / "deploy" / "run_robot.py"), "--sim",
                          "--loop-cpu", str(os.cpu_count() or 1)], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--loop-cpu" in out.stderr


def test_run_robot_refuses_a_bad_telemetry_rate() -> None:
    out = subprocess.run([sys.executable, str(REPO / "deploy" / "run_robot.py"), "--sim",
                          "--telemetry-rate-hz", "0"], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and "--telemetry-rate-hz must be > 0" in out.stderr
