"""``python -m hal.sim --exit-with-parent`` stops when the process that started it is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]

PARENT = """
import subprocess, sys, time
from pathlib import Path
ready = Path(sys.argv[1])
p = subprocess.Popen([sys.executable, "-m", "hal.sim", "--interface", "virtual", "--mode",
                      "realtime", "--ready-file", str(ready), "--summary", sys.argv[2],
                      "--exit-with-parent"])
print(p.pid, flush=True)
time.sleep(120)
"""


def test_bank_stops_cleanly_when_its_parent_is_killed(tmp_path: Path) -> None:
    ready, summary = tmp_path / "ready", tmp_path / "summary.json"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(ready), str(summary)],
                              cwd=REPO, stdout=subprocess.PIPE, text=True)
    bank_pid = None
    try:
        bank_pid = int(parent.stdout.readline().strip())  # type: ignore[union-attr]
        bank = psutil.Process(bank_pid)
        for _ in range(300):  # the bank opens its buses (≤ 30 s)
            if ready.exists():
                break
            time.sleep(0.1)
        assert ready.exists(), "the bank never became ready"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        try:
            bank.wait(timeout=20)
        except psutil.TimeoutExpired:
            pytest.fail("the sim bank outlived its SIGKILLed parent")
        assert summary.exists()  # it stopped as on SIGTERM: the summary was written
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=10)
        if bank_pid is not None and psutil.pid_exists(bank_pid):
            try:
                psutil.Process(bank_pid).kill()
            except psutil.NoSuchProcess:
                pass
