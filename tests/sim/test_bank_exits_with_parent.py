"""``python -m hal.sim --exit-with-parent`` stops when the process that started it is killed."""

from __future__ import annotations

import time
from pathlib import Path

from tests.proc_helpers import parent_with_child, sigkill_parent_expect_child_exit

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
    with parent_with_child(PARENT, str(ready), str(summary)) as (parent, bank_pid):
        for _ in range(300):  # the bank opens its buses (≤ 30 s)
            if ready.exists():
                break
            time.sleep(0.1)
        assert ready.exists(), "the bank never became ready"
        sigkill_parent_expect_child_exit(parent, bank_pid, "the sim bank", 20.0)
        assert summary.exists()  # it stopped as on SIGTERM: the summary was written
