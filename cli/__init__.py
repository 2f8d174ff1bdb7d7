"""The ``magwarp`` command-line interface (typer)."""
