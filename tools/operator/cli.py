"""``python -m tools.operator <command>``: send one command, print the reply.

Exit codes: 0 accepted, 1 refused, 2 no answer (robot unreachable, or not authorised: access
control drops the query), 3 bad arguments or configuration.
"""

from __future__ import annotations

import argparse
import getpass
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from deploy.telemetry.operator_protocol import COMMANDS

EXIT_ACCEPTED, EXIT_REFUSED, EXIT_NO_ANSWER, EXIT_USAGE = 0, 1, 2, 3


def build_parser() -> argparse.ArgumentParser:
    """Command-line arguments of the operator CLI."""
    p = argparse.ArgumentParser(prog="python -m tools.operator", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=COMMANDS)
    p.add_argument("--robot", default="anymal_b")
    p.add_argument("--config", default=None,
                   help="Zenoh JSON5 (default deploy/zenoh/sim.json5; production: "
                   "deploy/zenoh/operator.json5)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT")
    p.add_argument("--user", default=None, help="Zenoh usrpwd username")
    p.add_argument("--password-file", default=None, help="file holding the password")
    p.add_argument("--operator", default=None, help="name recorded with the command "
                   "(default: --user or the login name)")
    p.add_argument("--arg", action="append", default=[], metavar="KEY=VALUE",
                   help="command argument (VALUE parsed as JSON when it can be)")
    p.add_argument("--timeout", type=float, default=2.0, help="[s]")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    import zenoh

    from deploy.telemetry.zenoh_config import ZenohConfigError, load_config
    from tools.operator.client import send_command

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
    password = Path(a.password_file).read_text().strip() if a.password_file else None
    if a.user is not None and password is None:
        print("--user needs --password-file", file=sys.stderr)
        return EXIT_USAGE
    try:
        conf = load_config(a.config, mode="client", connect=a.connect, listen=[], user=a.user,
                           password=password)
    except ZenohConfigError as exc:
        print(f"configuration: {exc}", file=sys.stderr)
        return EXIT_USAGE
    operator = a.operator or a.user or getpass.getuser()
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"cannot open a Zenoh session to {a.connect}: {exc} (robot running? "
              "credentials right?)", file=sys.stderr)
        return EXIT_NO_ANSWER
    with session:
        reply = send_command(session, a.robot, a.command, operator, args, a.timeout)
    if reply is None:
        print(f"{a.command}: no answer within {a.timeout} s (robot unreachable or this "
              "operator is not authorised)", file=sys.stderr)
        return EXIT_NO_ANSWER
    print(json.dumps({"command": reply.command, "accepted": reply.accepted,
                      "reason": reply.reason}))
    return EXIT_ACCEPTED if reply.accepted else EXIT_REFUSED
