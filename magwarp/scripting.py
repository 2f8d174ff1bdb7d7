"""Argument parsing shared by the programs under ``scripts/``: bad input is one line on
stderr and exit code 2, never argparse's usage block or a traceback."""

from __future__ import annotations

import argparse
import sys

__all__ = ["OneLineParser", "parse_or_exit_code"]


class OneLineParser(argparse.ArgumentParser):
    """``ArgumentParser`` whose errors print ``PROG: error: MESSAGE`` and exit 2."""

    def error(self, message: str):  # one line, not argparse's usage block
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def parse_or_exit_code(ap: argparse.ArgumentParser, argv: list[str] | None):
    """The parsed namespace, or the exit code argparse asked for (``--help``: 0, a bad
    option: 2, its message already printed)."""
    try:
        return ap.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
