"""``magwarp fit-adhesion``: fit the gap law to bench data (docs/differentiable.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("fit-adhesion")(fit_adhesion_cmd)


def fit_adhesion_cmd(
    data: Annotated[
        Path,
        typer.Argument(help="Bench measurements: header gap_mm,force_n[,tilt_deg]."),
    ],
    law: Annotated[
        str, typer.Option(metavar="LAW", help="Gap law: reluctance or exponential.")
    ] = "reluctance",
    out: Annotated[
        Path | None,
        typer.Option(
            metavar="PATH",
            help="Write the fitted parameters as TOML (for --set adhesion.file=PATH).",
        ),
    ] = None,
    plot: Annotated[
        Path | None, typer.Option(metavar="PATH", help="Save a plot of data and fit (PNG).")
    ] = None,
    steps: Annotated[int, typer.Option(help="Adam steps.")] = 600,
) -> None:
    """Fit F0 and g0 (or lambda), and the face radius when tilted rows exist, by gradient
    descent through the Warp adhesion kernels; print the values and the residual RMS."""
    import contextlib

    import warp as wp

    with contextlib.suppress(AttributeError):  # Warp >= 1.10 prints its banner at INFO
        wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    from magwarp.fit_adhesion import (
        fit_adhesion,
        law_index,
        plot_fit,
        read_bench_csv,
        summary_lines,
        write_params_toml,
    )

    law_index(law)  # a bad --law fails before the data is read
    bench = read_bench_csv(data)
    result = fit_adhesion(bench, law=law, steps=steps)
    for line in summary_lines(bench, result, data.name):
        typer.echo(line)
    if out is not None:
        write_params_toml(result, out, source=data.name)
        typer.echo(f"wrote {out} (use: --set adhesion.file={out})")
    if plot is not None:
        plot_fit(bench, result, plot)
        typer.echo(f"wrote {plot}")
