"""Private network namespaces for udp_multicast CAN across processes (tests, CI, benchmarks).

Multicast from the root namespace leaves the machine, so cross-process CAN over UDP runs only in
a namespace made here: loopback up with multicast on and the multicast routes on ``lo``. Needs
root (``ip netns``). Every namespace made is deleted by :meth:`NetNamespace.delete` (also on
errors, when used as a context manager).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from collections.abc import Sequence
from types import TracebackType

from hal.errors import HalError


def netns_unavailable_reason() -> str | None:
    """Why namespaces cannot be made here, or ``None`` if they can."""
    if os.geteuid() != 0:
        return "creating a network namespace needs root"
    if shutil.which("ip") is None:
        return "iproute2's `ip` command is not installed"
    return None


class NetNamespace:
    """A private network namespace with loopback multicast, deleted on :meth:`delete`."""

    def __init__(self, name: str | None = None) -> None:
        reason = netns_unavailable_reason()
        if reason:
            raise HalError(reason)
        self.name = name or f"prong-{uuid.uuid4().hex[:8]}"
        self._alive = False
        _ip("netns", "add", self.name)
        self._alive = True
        try:
            for cmd in (["link", "set", "lo", "up"], ["link", "set", "lo", "multicast", "on"],
                        ["route", "add", "224.0.0.0/4", "dev", "lo"],
                        ["-6", "route", "add", "local", "ff00::/8", "dev", "lo", "table",
                         "local"]):
                _ip("-n", self.name, *cmd)
        except Exception:
            self.delete()
            raise

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` prefixed to run inside this namespace."""
        return ["ip", "netns", "exec", self.name, *argv]

    def delete(self) -> None:
        """Delete the namespace (idempotent)."""
        if self._alive:
            subprocess.run(["ip", "netns", "delete", self.name], check=False,
                           capture_output=True, timeout=10)
            self._alive = False

    def __enter__(self) -> NetNamespace:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.delete()


def _ip(*args: str) -> None:
    res = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=False)
    if res.returncode != 0:
        raise HalError(f"`ip {' '.join(args)}` failed: {res.stderr.strip()}")
