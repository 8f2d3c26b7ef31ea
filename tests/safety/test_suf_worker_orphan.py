"""The SUF worker process does not outlive a robot process that is SIGKILLed."""

from __future__ import annotations

import psutil

from tests.proc_helpers import parent_with_child, sigkill_parent_expect_child_exit

PARENT = """
import sys, time
from safety.suf_worker import SufProcessWorker
from deploy.suf_host import suf_monitor
w = SufProcessWorker("anymal_b", suf_monitor, rate_hz=20.0)
w.start()
print(w._proc.pid, flush=True)
time.sleep(120)
"""


def test_suf_child_exits_when_the_parent_is_killed() -> None:
    with parent_with_child(PARENT) as (parent, child_pid):
        sigkill_parent_expect_child_exit(parent, child_pid, "the SUF worker", 15.0)
    assert not psutil.pid_exists(child_pid) or psutil.Process(child_pid).status() == "zombie"
