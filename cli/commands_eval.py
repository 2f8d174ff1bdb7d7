"""``magwarp eval``: the paper's evaluation metrics for a controller (docs/evaluation.md)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("eval")(evaluate)


def evaluate(
    policy: Annotated[
        str | None,
        typer.Option(
            metavar="PATH",
            help="Policy to evaluate: a magwarp train checkpoint (.pt), a magwarp export "
            ".onnx (run through the deploy runtime), or pretrained.",
        ),
    ] = None,
    controller: Annotated[
        str | None,
        typer.Option(
            metavar="NAME",
            help="Built-in controller: hold (nominal pose, magnets ON, standing command), "
            "gait (the swing lift and stride priors without a policy, magnets on the clock) "
            "or mpc (docs/mpc.md).",
        ),
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes per condition (N).")] = 100,
    horizon: Annotated[float, typer.Option(help="Episode horizon T_hor [s].")] = 10.0,
    p_attach: Annotated[
        str, typer.Option(metavar="P[,P...]", help="Prob_attach values in [0, 1], comma-separated.")
    ] = "1.0,0.85",
    theta: Annotated[
        str,
        typer.Option(
            metavar="DEG[,DEG...]",
            help="Surface inclination [deg]: 0 floor, 90 wall, 180 ceiling; comma-separated.",
        ),
    ] = "90",
    patches: Annotated[
        str,
        typer.Option(
            metavar="SPEC", help="Non-ferromagnetic rectangles x0:y0:x1:y1[,...] [m] (no force)."
        ),
    ] = "",
    device: Annotated[str, typer.Option(help="cpu or cuda.")] = "cpu",
    worlds: Annotated[
        int | None, typer.Option(help="Parallel worlds (default: min(episodes, 64)).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the env's random streams.")] = 0,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="Override an env config field (see `magwarp config`).",
        ),
    ] = None,
    label: Annotated[
        str | None,
        typer.Option(help="Row name in the tables (default: the checkpoint's ablation or hold)."),
    ] = None,
    json_: Annotated[
        Path | None, typer.Option("--json", metavar="PATH", help="Write the results as JSON.")
    ] = None,
    markdown: Annotated[
        Path | None,
        typer.Option(metavar="PATH", help="Write a markdown table in the layout of Table I."),
    ] = None,
    trace: Annotated[
        Path | None,
        typer.Option(
            metavar="PATH",
            help="Write per-leg traces (magnet command, contact, EPM state) of the first "
            "episode of world 0 of the first condition: CSV, or .npz if PATH ends in .npz.",
        ),
    ] = None,
    record: Annotated[
        Path | None,
        typer.Option(
            metavar="PATH.usd",
            help="Write the same episode as an animated USD stage (.usd, .usda or .usdc): "
            "body transforms and each foot's EPM state as time samples.",
        ),
    ] = None,
    magnets: Annotated[
        str,
        typer.Option(
            metavar="SOURCE",
            help="Who commands the magnets: controller (its own outputs) or clock (OFF in "
            "each leg's swing window of the gait clock, ON otherwise; a diagnostic).",
        ),
    ] = "controller",
    actions: Annotated[
        str,
        typer.Option(
            metavar="MODE",
            help="A policy's actions: mean (the evaluation), sampled (drawn from its "
            "training distribution, seeded by --seed) or sampled-magnets (only the magnet "
            "commands drawn); the last two are diagnostics.",
        ),
    ] = "mean",
    joint_noise: Annotated[
        float,
        typer.Option(
            metavar="STD",
            help="Std of white noise added to the controller's joint actions each step "
            "(action units, seeded by --seed; a diagnostic of noise tolerance). 0: none.",
        ),
    ] = 0.0,
) -> None:
    """Evaluate a controller: velocity RMSE, early termination, walking time, retention and
    recovery rate (dT = 1.2, 2.4, 3.6 s) over N episodes, with the realistic adhesion model.
    """
    from rich.console import Console

    from magwarp.evaluation import report
    from magwarp.evaluation.runner import EvalOptions, evaluate, parse_float_list

    opts = EvalOptions(
        episodes=episodes, horizon_s=horizon,
        p_attach=parse_float_list(p_attach, "--p-attach", 0.0, 1.0),
        theta_deg=parse_float_list(theta, "--theta", 0.0, 180.0),
        patches=patches, device=device, worlds=worlds, seed=seed,
        overrides=tuple(set_ or ()), label=label, controller=controller, policy=policy,
        trace=None if trace is None else str(trace),
        record=None if record is None else str(record), magnets=magnets,
        actions=actions, joint_noise=joint_noise,
    )  # fmt: skip
    err = Console(stderr=True, highlight=False)
    doc = evaluate(opts, note=lambda msg: err.print(f"magwarp: {msg}", soft_wrap=True))
    report.print_table(doc, Console(highlight=False, width=None if sys.stdout.isatty() else 160))
    if json_ is not None:
        typer.echo(f"wrote {report.write_json(doc, json_)}")
    if markdown is not None:
        typer.echo(f"wrote {report.write_markdown([doc], markdown)}")
