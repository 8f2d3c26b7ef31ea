"""The command queryable of the telemetry process, with rate limiting and clear refusals.

:class:`CommandServer` declares ``prong/<robot>/cmd/*`` and serves queries on its own thread
(never in Zenoh's callback): it parses the request, applies a token bucket per operator
(``estop`` is exempt: it works at any time), calls the handler (in the telemetry process:
the forwarder to the robot process's handler, :mod:`deploy.telemetry.link_process`), and replies
``{accepted, reason}``. Malformed payloads, unknown commands, a rate-limited operator and a
handler that raises all get a refusal with the reason. Authentication and authorisation
happen in Zenoh (ACL) before a query gets here; the ``operator`` field of the payload is the
operator's claimed name, used for rate limiting and logs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from deploy.telemetry.operator_protocol import (
    CommandError,
    CommandReply,
    CommandRequest,
    command_key,
)

log = logging.getLogger(__name__)

CommandHandler = Callable[[str, dict[str, Any], str], tuple[bool, str]]
"""``handler(command, args, operator) -> (accepted, reason)``; must be thread-safe."""


@dataclass
class _Bucket:
    tokens: float
    stamp: float


class CommandServer:
    """Serves operator commands for one robot.

    Args:
        session: Open Zenoh session (the telemetry process's; owned by the caller).
        robot: Robot name in ``prong/<robot>/cmd/<command>``.
        handler: Decides each command (phase logic / supervisor), see :data:`CommandHandler`.
        rate_per_s: Sustained commands per second per operator (``estop`` exempt).
        burst: Commands an operator may send at once.
        clock: Monotonic clock [s] (injected for tests).
    """

    def __init__(self, session: zenoh.Session, robot: str, handler: CommandHandler, *,
                 rate_per_s: float = 2.0, burst: int = 3,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if rate_per_s <= 0 or burst < 1:
            raise ValueError("rate_per_s must be > 0 and burst >= 1")
        self.robot = robot
        self._handler = handler
        self._rate = rate_per_s
        self._burst = float(burst)
        self._clock = clock
        self._buckets: dict[str, _Bucket] = {}
        self._prefix = command_key(robot, "")
        self._queryable = session.declare_queryable(command_key(robot, "*"),
                                                    zenoh.handlers.FifoChannel(64))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"commands-{robot}", daemon=True)
        self.served = 0
        self.refused = 0
        self._closed = False

    def start(self) -> None:
        """Start serving on the server thread."""
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and undeclare the queryable (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        try:
            self._queryable.undeclare()
        except zenoh.ZError as exc:
            log.debug("undeclare: %s", exc)

    def __enter__(self) -> CommandServer:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            query = self._queryable.try_recv()
            if query is None:
                time.sleep(0.005)
                continue
            try:
                self.serve(query)
            except Exception:  # a bad query must never end the server
                log.exception("command server: unexpected error")

    def serve(self, query: zenoh.Query) -> CommandReply:
        """Answer one query (the server thread calls this)."""
        key = str(query.key_expr)
        command = key[len(self._prefix):] if key.startswith(self._prefix) else key
        payload = query.payload.to_bytes() if query.payload is not None else b""
        reply = self.decide(command, payload)
        try:
            query.reply(key, reply.encode())
        except zenoh.ZError:  # a wildcard query key cannot carry a reply sample
            query.reply_err(reply.encode())
        self.served += 1
        if not reply.accepted:
            self.refused += 1
        log.info("command %s: %s (%s)", command,
                 "accepted" if reply.accepted else "refused", reply.reason)
        return reply

    def decide(self, command: str, payload: bytes) -> CommandReply:
        """Parse, rate-limit and hand one command to the handler."""
        try:
            req = CommandRequest.decode(command, payload)
        except CommandError as exc:
            return CommandReply(command, False, f"malformed request: {exc}")
        if req.command != "estop" and not self._take_token(req.operator):
            return CommandReply(command, False,
                                f"rate limited: at most {self._rate:g} commands/s per operator "
                                f"(burst {int(self._burst)}); estop is never limited")
        try:
            accepted, reason = self._handler(req.command, req.args, req.operator)
        except Exception as exc:
            log.exception("command handler raised on %s", req.command)
            return CommandReply(command, False, f"handler error: {exc}")
        return CommandReply(command, bool(accepted), str(reason))

    def _take_token(self, operator: str) -> bool:
        now = self._clock()
        b = self._buckets.get(operator)
        if b is None:
            b = self._buckets[operator] = _Bucket(self._burst, now)
        b.tokens = min(self._burst, b.tokens + (now - b.stamp) * self._rate)
        b.stamp = now
        if b.tokens >= 1.0:
            b.tokens -= 1.0
            return True
        return False
