"""Operator requests handed to the control tick: thread-safe, never blocking the tick.

Another thread (the telemetry process's command relay, a test, a tool) calls
:meth:`Mailbox.request` and waits for the answer; the tick takes what is pending with
:meth:`Mailbox.take` at its pre-check stage and answers each request with :meth:`Pending.answer`
in the stage that owns it (the supervisor's commands at the pre-check, phase requests at the
phase stage).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from enum import StrEnum

from wbc.phases import Request


class SafetyCommand(StrEnum):
    """Operator commands the supervisor answers."""

    ESTOP = "estop"
    DAMPING = "damping"
    RESET = "reset"
    STATUS = "status"


OPERATOR_COMMANDS: tuple[str, ...] = (*(c.value for c in SafetyCommand),
                                      *(r.value for r in Request))
"""Every command the tick understands: the supervisor's, then the phase logic's."""


def parse_command(what: str) -> SafetyCommand | Request | None:
    """The typed command for ``what`` (None: not a command the tick knows)."""
    for kind in (SafetyCommand, Request):
        try:
            return kind(what)
        except ValueError:
            continue
    return None


@dataclass
class Pending:
    """One request waiting for the tick's answer."""

    text: str
    command: SafetyCommand | Request | None
    done: threading.Event | None
    reply: list[object] = field(default_factory=list)

    def answer(self, accepted: bool, reason: str) -> None:
        """Give the answer to the waiting caller (once)."""
        if not self.reply:
            self.reply.extend((bool(accepted), str(reason)))
        if self.done is not None:
            self.done.set()


class Mailbox:
    """Requests from other threads to the control tick."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: list[Pending] = []

    def request(self, what: str, timeout_s: float = 1.0) -> tuple[bool, str]:
        """Queue ``what`` for the tick and wait up to ``timeout_s`` [s] for its answer."""
        done = threading.Event()
        p = Pending(what, parse_command(what), done)
        with self._lock:
            self._pending.append(p)
        if not done.wait(timeout_s):
            return False, "the control loop did not answer in time"
        return bool(p.reply[0]), str(p.reply[1])

    def post(self, what: str) -> None:
        """Queue ``what`` without waiting for the answer."""
        with self._lock:
            self._pending.append(Pending(what, parse_command(what), None))

    def take(self) -> list[Pending]:
        """Everything pending, oldest first (the tick's side; one lock, no waiting)."""
        if not self._pending:  # the common tick: nothing to take, no lock
            return []
        with self._lock:
            out, self._pending = self._pending, []
        return out
