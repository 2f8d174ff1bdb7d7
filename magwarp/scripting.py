"""What the programs under ``scripts/`` share: bad input is one line on stderr and exit
code 2, never argparse's usage block or a traceback; reports are written as JSON."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

__all__ = [
    "OneLineParser",
    "error_exit_code",
    "parse_or_exit_code",
    "report_or_exit_code",
    "write_report",
]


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


def error_exit_code(prog: str, error: Exception) -> int:
    """Print ``PROG: error: MESSAGE`` on stderr; the exit code of bad input, 2."""
    print(f"{prog}: error: {error}", file=sys.stderr)
    return 2


def write_report(path: str | None, report: dict) -> str:
    """The report as indented JSON text, also written to ``path`` when one is given."""
    text = json.dumps(report, indent=2)
    if path:
        with open(path, "w") as f:
            f.write(text + "\n")
    return text


def report_or_exit_code(
    prog: str,
    work: Callable[[], dict],
    json_path: str | None,
    summary: Callable[[dict], str] | None = None,
) -> int:
    """Run ``work`` (which validates its input and returns a report). Bad input
    (``MagwarpError`` or ``ValueError``): the one-line error, exit code 2. Otherwise the
    report is written to ``json_path`` when given, ``summary(report)`` is printed (the JSON
    text when there is no summary) and the exit code is 0."""
    from magwarp.errors import MagwarpError

    try:
        report = work()
    except (MagwarpError, ValueError) as e:
        return error_exit_code(prog, e)
    text = write_report(json_path, report)
    print(summary(report) if summary is not None else text)
    return 0
