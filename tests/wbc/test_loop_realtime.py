"""The realtime set-up helpers: they report what they did and never raise."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import wbc.loop as loop


def test_hold_cpu_latency_writes_the_request_and_keeps_the_file_open(tmp_path, monkeypatch):
    monkeypatch.setattr(loop, "_PM_QOS_FD", None)
    target = tmp_path / "cpu_dma_latency"
    target.write_bytes(b"")
    assert loop.hold_cpu_latency(0, str(target)) == 0
    fd = loop._PM_QOS_FD
    assert fd is not None
    try:
        assert target.read_bytes() == (0).to_bytes(4, "little", signed=True)
        os.fstat(fd)  # still open: closing it would withdraw the request
        assert loop.hold_cpu_latency(0, str(target)) == 0  # held once per process
    finally:
        os.close(fd)


def test_hold_cpu_latency_reports_a_missing_device(tmp_path, monkeypatch):
    monkeypatch.setattr(loop, "_PM_QOS_FD", None)
    out = loop.hold_cpu_latency(0, str(tmp_path / "missing"))
    assert isinstance(out, str) and out.startswith("unavailable")
    assert loop._PM_QOS_FD is None


def _json_from_child(code: str) -> dict:
    """Run ``code`` in a fresh interpreter (mlockall, FIFO and the latency request last for the
    whole process, so never in the test runner); return the JSON of its last line."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True, cwd=Path(__file__).resolve().parents[2])
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_setup_realtime_reports_every_item():
    report = _json_from_child("import json, wbc.loop as l; "
                              "print(json.dumps(l.setup_realtime(priority=1), default=str))")
    assert set(report) >= {"sched_fifo", "mlockall", "cpu_dma_latency_us", "gil_switch_interval_us"}


CHILDREN = """
import json, os, subprocess, sys, threading
import wbc.loop as l
rep = l.setup_realtime(priority=1)
box = {}
t = threading.Thread(target=lambda: box.update(thread=os.sched_getscheduler(0)))
t.start(); t.join(10)
child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                       capture_output=True, text=True, timeout=60, check=True)
print(json.dumps({"report": rep, "main": os.sched_getscheduler(0) & 0xff,
                  "thread": box["thread"] & 0xff, "child": int(child.stdout) & 0xff},
                 default=str))
"""


def test_threads_and_processes_started_after_setup_do_not_inherit_fifo():
    """The loop thread runs FIFO; what it starts afterwards runs under normal scheduling."""
    r = _json_from_child(CHILDREN)
    if r["report"]["sched_fifo"] != 1:
        pytest.skip(f"SCHED_FIFO not permitted here: {r['report']['sched_fifo']}")
    assert r["main"] == os.SCHED_FIFO
    assert r["thread"] == os.SCHED_OTHER
    assert r["child"] == os.SCHED_OTHER
