"""Checks of the command-line tools' ``--help`` shared by their tests."""

from __future__ import annotations

import argparse

from hal.help_format import DefaultsHelpFormatter


def assert_help_shows_defaults(parser: argparse.ArgumentParser) -> None:
    """Every option's help names its default (in the formatter's words or its own).

    Exempt: positionals, ``--help``, flags (off unless given) and the members of a required
    mutually exclusive group (one of them is always given).
    """
    in_required_group = {id(a) for g in parser._mutually_exclusive_groups if g.required
                         for a in g._group_actions}
    formatter = DefaultsHelpFormatter(parser.prog)
    for action in parser._actions:
        if (not action.option_strings or isinstance(action, argparse._HelpAction)
                or action.default is False or id(action) in in_required_group):
            continue
        text = formatter._get_help_string(action) or ""
        assert "default" in text, f"{action.option_strings[0]}: {text!r}"
