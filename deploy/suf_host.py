"""What the SUF worker process builds: the monitor of a robot description.

:class:`safety.suf_worker.SufProcessWorker` pickles this function into its child, which calls
it once: the child builds its own pinocchio model (wbc's builder, prong frames included) and
the SUF monitor on it.
"""

from __future__ import annotations

from hal.description import load_description
from suf.monitor import SufMonitor
from wbc.model import build_model


def suf_monitor(robot: str) -> SufMonitor:
    """The SUF monitor of ``robot`` (a description name or TOML path)."""
    return SufMonitor(build_model(load_description(robot)))
