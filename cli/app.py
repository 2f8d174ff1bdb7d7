"""Typer application behind the ``magwarp`` command.

Every expected error (bad option, unknown config key, missing file, unavailable device)
is printed as one line on stderr with exit code 2: no traceback, no boxed usage panel.
"""

from __future__ import annotations

import sys

import typer

try:  # typer >= 0.17 vendors click
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - older typer uses click itself
    from click import exceptions as _click_exc

from magwarp.errors import MagwarpError

app = typer.Typer(
    name="magwarp",
    help="Train, evaluate and export RL controllers for magnetic climbing quadrupeds.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,
)


@app.callback()
def _root() -> None:
    """magwarp: wall-climbing quadrupeds with electropermanent-magnet feet."""


def _register() -> None:
    from magwarp.cli import (
        commands_bench,
        commands_eval,
        commands_export,
        commands_fit,
        commands_report,
        commands_sim,
        commands_train,
    )

    # rebuilt each time, in this order: a command registered earlier on its own (a test,
    # a plugin) neither reorders the CLI nor appears twice
    app.registered_commands.clear()
    commands_sim.register(app)
    commands_train.register(app)
    commands_eval.register(app)
    commands_report.register(app)
    commands_bench.register(app)
    commands_fit.register(app)
    commands_export.register(app)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    _register()
    try:
        app(args=argv, standalone_mode=False)
    except MagwarpError as exc:
        _fail(str(exc))
    except _click_exc.NoArgsIsHelpError as exc:
        print(exc.format_message())
    except _click_exc.UsageError as exc:
        _fail(exc.format_message().splitlines()[0] if exc.format_message() else str(exc))
    except _click_exc.ClickException as exc:
        _fail(exc.format_message())
    except KeyboardInterrupt:
        _fail("interrupted")


def _fail(message: str) -> None:
    message = " ".join(message.split())
    print(f"magwarp: error: {message}", file=sys.stderr)
    raise SystemExit(2)
