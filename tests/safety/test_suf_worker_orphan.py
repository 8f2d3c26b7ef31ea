"""The SUF worker process does not outlive a robot process that is SIGKILLed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]

PARENT = """
import sys, time
from safety.suf_worker import SufProcessWorker
w = SufProcessWorker("anymal_b", rate_hz=20.0)
w.start()
print(w._proc.pid, flush=True)
time.sleep(120)
"""


def test_suf_child_exits_when_the_parent_is_killed() -> None:
    parent = subprocess.Popen([sys.executable, "-c", PARENT], cwd=REPO, stdout=subprocess.PIPE,
                              text=True)
    child_pid = None
    try:
        line = parent.stdout.readline()  # type: ignore[union-attr]
        child_pid = int(line.strip())
        child = psutil.Process(child_pid)
        assert child.is_running()
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        try:
            child.wait(timeout=15)
        except psutil.TimeoutExpired:
            pytest.fail("the SUF worker outlived its SIGKILLed parent")
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=10)
        if child_pid is not None and psutil.pid_exists(child_pid):
            try:
                psutil.Process(child_pid).kill()
            except psutil.NoSuchProcess:
                pass
    assert not psutil.pid_exists(child_pid) or psutil.Process(child_pid).status() == "zombie"
