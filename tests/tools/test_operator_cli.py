"""The operator commands are listed once (COMMANDS): the CLI's help and the docs show that list."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.telemetry.operator_protocol import COMMANDS, CommandError, CommandRequest
from deploy.telemetry.zenoh_config import free_tcp_port, tcp_endpoint
from hal.exit_codes import EXIT_NO_ANSWER, EXIT_USAGE
from tests.tools.help_checks import assert_help_shows_defaults
from tools.operator.cli import build_parser, main

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "telemetry.md"


def _section(text: str, heading: str) -> str:
    """The body of the ``## heading`` section of a markdown text."""
    start = text.index(f"\n## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else len(text)]


def test_help_lists_every_command_with_what_it_does():
    out = subprocess.run([sys.executable, "-m", "tools.operator", "--help"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    listed = out.stdout.split("\ncommands:\n", 1)[1]
    names = [line.split()[0] for line in listed.splitlines() if line.startswith("  ")
             and not line.startswith("   ")]
    assert names == list(COMMANDS)
    flat = " ".join(listed.split())
    for what in COMMANDS.values():
        assert what in flat


def test_docs_list_exactly_the_commands():
    text = DOC.read_text()
    section = _section(text, "Operator")
    rows = re.findall(r"^\| `([^`]+)` \| (.+?) \|$", section, flags=re.MULTILINE)
    assert [name for name, _ in rows] == list(COMMANDS)
    assert dict(rows) == dict(COMMANDS)
    # every command line of the operator CLI anywhere in the file names known commands only
    for used in re.findall(r"python -m tools\.operator ([\w|-]+)", text):
        for name in used.split("|"):
            assert name == "COMMAND" or name in COMMANDS, used


def test_help_shows_every_default():
    assert_help_shows_defaults(build_parser())
    assert "(default: 2.0)" in " ".join(build_parser().format_help().split())


def test_an_unknown_command_is_refused_by_the_cli_and_the_server():
    with pytest.raises(SystemExit) as exc:
        main(["fly"])
    assert exc.value.code == 2  # argparse's usage error
    assert main(["status", "--arg", "no-equals-sign"]) == EXIT_USAGE
    with pytest.raises(CommandError, match="unknown 'fly'"):
        CommandRequest.decode("fly", b'{"v": 1, "operator": "a"}')
    assert CommandRequest.decode("estop", b'{"v": 1, "operator": "a"}').command == "estop"


def test_exit_codes_follow_the_table(tmp_path, capsys):
    """Usage and configuration errors exit 2, a silent robot 5 (docs/exit_codes.md)."""
    assert main(["status", "--user", "a", "--password-file", str(tmp_path / "none")]) \
        == EXIT_USAGE
    assert main(["status", "--timeout", "0"]) == EXIT_USAGE
    assert main(["status", "--config", str(tmp_path / "missing.json5")]) == EXIT_USAGE
    capsys.readouterr()
    nobody = tcp_endpoint(free_tcp_port())
    assert main(["status", "--connect", nobody, "--timeout", "0.5"]) == EXIT_NO_ANSWER
    err = capsys.readouterr().err.strip()
    assert nobody in err and "\n" not in err and "Traceback" not in err
