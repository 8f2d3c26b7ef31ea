"""Wire format of operator commands (JSON, versioned) and the key expressions.

Query on ``prong/<robot>/cmd/<command>`` with payload
``{"v": 1, "operator": "<name>", "args": {...}}``; the reply payload is
``{"v": 1, "command": "<command>", "accepted": true|false, "reason": "<text>"}``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

COMMAND_VERSION = 1
COMMANDS: Mapping[str, str] = MappingProxyType({
    "lower": "lower the body onto the prongs (from STAND, at rest)",
    "rise": "rise off the prongs back to STAND (from ON_PRONGS, all four feet down)",
    "free-front-legs": "lift both front legs; the prongs and the hind legs carry the body "
                       "(from ON_PRONGS, prongs loaded)",
    "lean-lift-left": "lean right onto the prongs and lift both left legs (from ON_PRONGS, "
                      "prongs loaded)",
    "place-feet": "put the freed legs back down on their lift-off footprints (before rise)",
    "damping": "latch damping: every actuator only damps until reset",
    "estop": "emergency stop: latch damping at once (never rate-limited)",
    "reset": "clear a latched e-stop, damping or resettable safety fault",
    "status": "report the phase, the controller fault and what is latched",
})
"""The operator commands, name -> what the robot does on it, in the order the CLI and
docs/telemetry.md list them: the one list of commands (the CLI's choices and help, the
server's check of a request, the documentation test)."""


class CommandError(ValueError):
    """A command request or reply is malformed (the message says which field)."""


def command_key(robot: str, command: str = "*") -> str:
    """Key expression of a command: ``prong/<robot>/cmd/<command>``."""
    if not robot or "/" in robot or "*" in robot:
        raise CommandError(f"robot: expected a plain name, got {robot!r}")
    return f"prong/{robot}/cmd/{command}"


@dataclass(frozen=True)
class CommandRequest:
    """One command as sent by an operator."""

    command: str
    operator: str
    args: dict[str, Any] = field(default_factory=dict)

    def encode(self) -> bytes:
        """JSON payload of the query."""
        return json.dumps({"v": COMMAND_VERSION, "operator": self.operator,
                           "args": self.args}).encode()

    @staticmethod
    def decode(command: str, payload: bytes) -> CommandRequest:
        """Parse a query payload for ``command``; raises :class:`CommandError` naming the field."""
        if command not in COMMANDS:
            raise CommandError(f"command: unknown {command!r} (known: {', '.join(COMMANDS)})")
        try:
            obj = json.loads(payload.decode("utf-8")) if payload else None
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CommandError(f"payload: not JSON ({exc})") from None
        if not isinstance(obj, dict):
            raise CommandError("payload: expected a JSON object {v, operator, args}")
        if obj.get("v") != COMMAND_VERSION:
            raise CommandError(f"v: expected {COMMAND_VERSION}, got {obj.get('v')!r}")
        operator = obj.get("operator")
        if not isinstance(operator, str) or not operator or len(operator) > 64:
            raise CommandError("operator: expected a non-empty string (<= 64 characters)")
        args = obj.get("args", {})
        if not isinstance(args, dict):
            raise CommandError(f"args: expected an object, got {type(args).__name__}")
        return CommandRequest(command, operator, args)


@dataclass(frozen=True)
class CommandReply:
    """The robot's answer: accepted or refused, with the reason."""

    command: str
    accepted: bool
    reason: str

    def encode(self) -> bytes:
        """JSON payload of the reply."""
        return json.dumps({"v": COMMAND_VERSION, "command": self.command,
                           "accepted": self.accepted, "reason": self.reason}).encode()

    @staticmethod
    def decode(payload: bytes) -> CommandReply:
        """Parse a reply payload; raises :class:`CommandError`."""
        try:
            obj = json.loads(payload.decode("utf-8"))
            if obj.get("v") != COMMAND_VERSION:
                raise CommandError(f"v: expected {COMMAND_VERSION}, got {obj.get('v')!r}")
            return CommandReply(str(obj["command"]), bool(obj["accepted"]), str(obj["reason"]))
        except (UnicodeDecodeError, json.JSONDecodeError, KeyError, AttributeError) as exc:
            raise CommandError(f"reply: malformed ({exc})") from None
