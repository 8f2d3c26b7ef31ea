"""The ``--help`` format of the command-line tools: every option's default is shown."""

from __future__ import annotations

import argparse


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter,
                            argparse.RawDescriptionHelpFormatter):
    """``--help`` with ``(default: X)`` after each option; description and epilog as written.

    An option whose default is ``None`` or ``False`` (absent, or a flag), or whose help text
    already says ``default``, keeps its help text as it is: that text says in words what
    happens without the option.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or action.default is False or "default" in text:
            return action.help
        return super()._get_help_string(action)
