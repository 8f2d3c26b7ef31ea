"""Waiting for a deadline: the one ``sleep_until`` of the project."""

from __future__ import annotations

import time
from collections.abc import Callable


def sleep_until(deadline: float, clock: Callable[[], float] = time.monotonic) -> None:
    """Sleep until ``deadline`` on ``clock`` [s]: coarse sleep, then a short spin (< 200 µs).

    The coarse sleep wakes 200 µs early (a sleeping thread wakes late by the scheduler's
    latency); the rest is spun, so the return is within microseconds of the deadline.
    """
    while True:
        rem = deadline - clock()
        if rem <= 0.0:
            return
        if rem > 3e-4:
            time.sleep(rem - 2e-4)
