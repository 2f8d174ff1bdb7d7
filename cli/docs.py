"""docs/cli.md: every ``magwarp`` command and its options, generated from the typer app.

Regenerate with ``python -c "from magwarp.cli.docs import write_cli_doc; write_cli_doc()"``;
``tests/test_docs.py`` fails when the file differs from :func:`cli_markdown`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer
import typer.main
from magwarp.cli.app import _register, app

_HEADER = [
    "# Command-line reference",
    "",
    "Generated from the typer app (`magwarp.cli.app`) by `magwarp.cli.docs.write_cli_doc()`;",
    "`tests/test_docs.py` fails when this page is stale. Regenerate with",
    '`python -c "from magwarp.cli.docs import write_cli_doc; write_cli_doc()"`.',
    "",
    "Every command takes `--help`. Bad input (unknown option, bad value, missing file,",
    "unavailable device) prints one line `magwarp: error: ...` on stderr and exits with",
    "code 2, without a traceback.",
    "",
]


def _escape(text: str) -> str:
    """Escape brackets outside code spans: help texts say "[m]", which is no link."""
    parts = text.split("`")
    for i in range(0, len(parts), 2):
        parts[i] = parts[i].replace("[", "\\[").replace("]", "\\]")
    return "`".join(parts)


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _split_extra(help_text: str) -> tuple[str, str]:
    """Split click's ``"help  [default: x; required]"`` into the help and a default cell."""
    text = " ".join(help_text.split())
    if not (text.endswith("]") and "[" in text):
        return text, ""
    head, _, extra = text.rpartition("[")
    cells = []
    for item in extra[:-1].split(";"):
        item = item.strip()
        if item.startswith("default:"):
            cells.append(f"`{item.removeprefix('default:').strip()}`")
        elif item == "required":
            cells.append("required")
        else:  # not click's extra: part of the help itself
            return text, ""
    return head.rstrip(), ", ".join(cells)


def _root(typer_app: typer.Typer | None) -> tuple[Any, Any]:
    if typer_app is None:
        _register()
        typer_app = app
    group = typer.main.get_command(typer_app)
    return group, group.context_class(group, info_name="magwarp")


def _walk(group: Any, ctx: Any) -> Iterator[tuple[Any, Any]]:
    """(command, context) for every visible leaf command, depth first, in listing order."""
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        if cmd is None or cmd.hidden:
            continue
        sub_ctx = cmd.context_class(cmd, info_name=name, parent=ctx)
        if hasattr(cmd, "list_commands"):
            yield from _walk(cmd, sub_ctx)
        else:
            yield cmd, sub_ctx


def _full_name(ctx: Any) -> str:
    return ctx.command_path


def _summary(cmd: Any) -> str:
    help_text = (cmd.help or "").strip()
    return _escape(_cell(help_text.split("\n\n", 1)[0])) if help_text else ""


def _command_section(cmd: Any, ctx: Any) -> list[str]:
    lines = [f"## `{_full_name(ctx)}`", ""]
    help_text = (cmd.help or "").strip()
    if help_text:
        lines += [_escape(help_text), ""]
    lines += ["```text", cmd.get_usage(ctx).strip(), "```", ""]
    rows = []
    for param in cmd.get_params(ctx):
        record = param.get_help_record(ctx)
        if record is None or getattr(param, "hidden", False) or record[0] == "--help":
            continue
        decl, help_part = record
        text, extra = _split_extra(help_part)
        rows.append(f"| `{_cell(decl)}` | {_escape(_cell(text))} | {_cell(extra)} |")
    if rows:
        lines += ["| option | meaning | default |", "|---|---|---|", *rows, ""]
    return lines


def cli_markdown(typer_app: typer.Typer | None = None) -> str:
    """The text of docs/cli.md: every visible command of ``typer_app`` (default: magwarp's)."""
    group, ctx = _root(typer_app)
    commands = list(_walk(group, ctx)) if hasattr(group, "list_commands") else [(group, ctx)]
    lines = list(_HEADER)
    lines += ["| command | what it does |", "|---|---|"]
    for cmd, sub_ctx in commands:
        name = _full_name(sub_ctx)
        anchor = name.replace(" ", "-")
        lines.append(f"| [`{name}`](#{anchor}) | {_summary(cmd)} |")
    lines.append("")
    for cmd, sub_ctx in commands:
        lines += _command_section(cmd, sub_ctx)
    return "\n".join(lines).rstrip("\n") + "\n"


def cli_doc_path() -> Path:
    return Path(__file__).resolve().parent.parent / "docs" / "cli.md"


def write_cli_doc(path: str | os.PathLike | None = None) -> Path:
    """Write :func:`cli_markdown` to ``path`` (default: the repository's docs/cli.md)."""
    path = Path(path) if path is not None else cli_doc_path()
    path.write_text(cli_markdown())
    return path


__all__ = ["cli_doc_path", "cli_markdown", "write_cli_doc"]
