"""Scheduling of the telemetry threads that share the control loop's interpreter lock."""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


def fifo_this_thread(priority: int | None, who: str) -> str:
    """Put the calling thread (only) under SCHED_FIFO ``priority``; returns what it runs under.

    Args:
        priority: 1..99, or ``None`` to leave normal scheduling.
        who: Name in the warning logged when the priority is not permitted.

    Returns:
        ``"normal"``, ``"SCHED_FIFO <priority>"``, or ``"normal (SCHED_FIFO <p> not
        permitted: <reason>)"`` (never raises).
    """
    if priority is None:
        return "normal"
    try:  # pid 0: this thread only (Linux)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        out = f"normal (SCHED_FIFO {priority} not permitted: {exc})"
        log.warning("%s: %s", who, out)
        return out
    return f"SCHED_FIFO {priority}"
