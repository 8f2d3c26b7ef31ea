"""Process helpers shared by the entry points that start child processes."""

from __future__ import annotations

import signal


def die_with_parent(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies.

    Linux ``prctl(PR_SET_PDEATHSIG)``: a parent killed with SIGKILL runs no exit handlers, so
    its children would be orphaned; with this they get ``sig`` (SIGTERM: they stop cleanly)
    instead. Returns False where it is not available (not Linux); never raises.
    """
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        return int(libc.prctl(pr_set_pdeathsig, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False
