"""Send one operator command and wait for the robot's answer."""

from __future__ import annotations

import logging
from typing import Any

import zenoh

from deploy.telemetry.operator_protocol import (
    CommandError,
    CommandReply,
    CommandRequest,
    command_key,
)

log = logging.getLogger(__name__)


def send_command(session: zenoh.Session, robot: str, command: str, operator: str,
                 args: dict[str, Any] | None = None, timeout_s: float = 2.0) -> CommandReply | None:
    """Query ``prong/<robot>/cmd/<command>``.

    Returns:
        The reply, or ``None`` when nothing answered within ``timeout_s`` [s] (robot not
        reachable, or access control dropped the query: an unauthorised operator sees exactly
        this).

    Raises:
        CommandError: when the robot answered with something that is not a command reply.
    """
    req = CommandRequest(command, operator, dict(args or {}))
    replies = session.get(command_key(robot, command), payload=req.encode(), timeout=timeout_s)
    for reply in replies:
        if reply.ok is not None:
            return CommandReply.decode(reply.ok.payload.to_bytes())
        if reply.err is not None:
            try:
                return CommandReply.decode(reply.err.payload.to_bytes())
            except CommandError:
                log.warning("error reply: %s", reply.err.payload.to_bytes()[:200])
                return CommandReply(command, False, "error reply from the robot")
    return None
