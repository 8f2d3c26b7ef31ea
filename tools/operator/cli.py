"""``python -m tools.operator <command>``: send one command, print the reply.

Exit codes (docs/exit_codes.md): 0 accepted, 1 refused (the reply names the reason),
2 bad arguments or configuration, 5 no answer (robot unreachable, or not authorised: access
control drops the query).
"""

from __future__ import annotations

import argparse
import getpass
import json
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path

import zenoh

from deploy.telemetry.operator_protocol import COMMANDS
from deploy.telemetry.zenoh_config import (
    DEFAULT_ROBOT_ENDPOINT,
    ZenohConfigError,
    endpoints,
    load_client_config,
)
from hal.exit_codes import EXIT_NO_ANSWER, EXIT_OK, EXIT_RUNTIME_FAULT, EXIT_USAGE
from hal.help_format import DefaultsHelpFormatter
from tools.operator.client import send_command

EXIT_ACCEPTED = EXIT_OK
EXIT_REFUSED = EXIT_RUNTIME_FAULT
"""A refused command: the robot answered and said no (the reply's reason says why)."""


def commands_help(line_width: int = 88) -> str:
    """The ``commands:`` section of ``--help``: each entry of ``COMMANDS``, wrapped."""
    width = max(len(c) for c in COMMANDS)
    indent = " " * (width + 4)
    return "commands:\n" + "\n".join(
        textwrap.fill(what, line_width, initial_indent=f"  {name:<{width}}  ",
                      subsequent_indent=indent) for name, what in COMMANDS.items())


def build_parser() -> argparse.ArgumentParser:
    """Command-line arguments of the operator CLI (``--help`` lists the commands)."""
    p = argparse.ArgumentParser(prog="python -m tools.operator", description=__doc__,
                                epilog=commands_help(), formatter_class=DefaultsHelpFormatter)
    p.add_argument("command", choices=tuple(COMMANDS), metavar="COMMAND",
                   help="the command to send (see the list below)")
    p.add_argument("--robot", default="anymal_b", help="robot name in the key expressions")
    p.add_argument("--config", default=None,
                   help="Zenoh JSON5 (default: deploy/zenoh/sim.json5; production: "
                   "deploy/zenoh/operator.json5)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint of the robot, repeatable (default: the --config "
                   f"file's connect endpoints, or {DEFAULT_ROBOT_ENDPOINT}, the robot's "
                   "default listen endpoint, when it has none)")
    p.add_argument("--user", default=None,
                   help="Zenoh usrpwd username (default: none, no usrpwd)")
    p.add_argument("--password-file", default=None,
                   help="file holding the password of --user (default: none)")
    p.add_argument("--operator", default=None, help="name recorded with the command "
                   "(default: --user or the login name)")
    p.add_argument("--arg", action="append", default=[], metavar="KEY=VALUE",
                   help="command argument, repeatable; VALUE parsed as JSON when it can be "
                   "(default: no arguments)")
    p.add_argument("--timeout", type=float, default=2.0,
                   help="longest wait for the robot's answer [s]")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    a = build_parser().parse_args(argv)
    args: dict[str, object] = {}
    for item in a.arg:
        key, sep, value = item.partition("=")
        if not sep or not key:
            print(f"--arg {item!r}: expected KEY=VALUE", file=sys.stderr)
            return EXIT_USAGE
        try:
            args[key] = json.loads(value)
        except json.JSONDecodeError:
            args[key] = value
    if a.timeout <= 0:
        print(f"--timeout {a.timeout}: must be > 0 [s]", file=sys.stderr)
        return EXIT_USAGE
    try:
        password = Path(a.password_file).read_text().strip() if a.password_file else None
    except OSError as exc:
        print(f"--password-file: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if a.user is not None and password is None:
        print("--user needs --password-file", file=sys.stderr)
        return EXIT_USAGE
    try:
        conf = load_client_config(a.config, connect=a.connect, user=a.user, password=password)
    except ZenohConfigError as exc:
        print(f"configuration: {exc}", file=sys.stderr)
        return EXIT_USAGE
    where = ", ".join(endpoints(conf, "connect"))
    operator = a.operator or a.user or getpass.getuser()
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        reason = str(exc).split("  at ")[0]  # without the Rust source location
        print(f"cannot open a Zenoh session to {where}: {reason} (robot running? "
              "credentials right?)", file=sys.stderr)
        return EXIT_NO_ANSWER
    with session:
        reply = send_command(session, a.robot, a.command, operator, args, a.timeout)
    if reply is None:
        print(f"{a.command}: no answer from {where} within {a.timeout} s (robot unreachable "
              "or this operator is not authorised)", file=sys.stderr)
        return EXIT_NO_ANSWER
    print(json.dumps({"command": reply.command, "accepted": reply.accepted,
                      "reason": reply.reason}))
    return EXIT_ACCEPTED if reply.accepted else EXIT_REFUSED
