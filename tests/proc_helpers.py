"""Helpers for tests that check that a child process does not outlive its killed parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[1]


@contextmanager
def parent_with_child(script: str, *args: str) -> Iterator[tuple[subprocess.Popen[str], int]]:
    """Run ``script`` (it starts a child and prints the child's pid first); yield both.

    Both processes are killed and reaped at the end, also when the test fails.
    """
    parent = subprocess.Popen([sys.executable, "-c", script, *args], cwd=REPO,
                              stdout=subprocess.PIPE, text=True)
    child_pid: int | None = None
    try:
        child_pid = int(parent.stdout.readline().strip())  # type: ignore[union-attr]
        yield parent, child_pid
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=10)
        if child_pid is not None and psutil.pid_exists(child_pid):
            try:
                psutil.Process(child_pid).kill()
            except psutil.NoSuchProcess:
                pass


def sigkill_parent_expect_child_exit(parent: subprocess.Popen[str], child_pid: int, what: str,
                                     timeout_s: float) -> None:
    """SIGKILL ``parent``; fail unless the child ``what`` exits within ``timeout_s`` [s]."""
    child = psutil.Process(child_pid)
    assert child.is_running()
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait(timeout=10)
    try:
        child.wait(timeout=timeout_s)
    except psutil.TimeoutExpired:
        pytest.fail(f"{what} outlived its SIGKILLed parent")
