"""``magwarp train``: PPO with the concurrent estimator and the curriculum (docs/training.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

EXIT_INTERRUPTED = 130


def register(app: typer.Typer) -> None:
    app.command("train")(train)


def train(
    preset: Annotated[
        str | None,
        typer.Option(
            metavar="NAME",
            help="paper, gpu, cpu or smoke (default: paper; with --resume: the checkpoint's).",
        ),
    ] = None,
    device: Annotated[str | None, typer.Option(help="cpu or cuda (default: the preset's).")] = None,
    worlds: Annotated[int | None, typer.Option(help="Parallel worlds (env.num_worlds).")] = None,
    iterations: Annotated[
        int | None,
        typer.Option(help="Absolute iteration to stop at; resuming at k runs N - k more."),
    ] = None,
    seed: Annotated[
        int | None, typer.Option(help="Seed of the learner and the env (run.seed, env.seed).")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Output folder (default: runs/PRESET-TIME; with --resume: the checkpoint's run)."
        ),
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option(help="Checkpoint to continue from (learner, RNG, iteration, config)."),
    ] = None,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(help="Write checkpoints/iter_XXXXXX.pt every K iterations (0: at the end)."),
    ] = None,
    no_curriculum: Annotated[
        bool,
        typer.Option("--no-curriculum", help="Ablation: wall and adhesion from t = 0."),
    ] = False,
    no_probabilistic: Annotated[
        bool,
        typer.Option("--no-probabilistic", help="Ablation: Prob_attach = 1 throughout."),
    ] = False,
    no_modeling: Annotated[
        bool,
        typer.Option("--no-modeling", help="Ablation: ideal adhesion, Prob_attach = 1."),
    ] = False,
    distributed: Annotated[
        bool,
        typer.Option(
            "--distributed",
            help="Data-parallel run under torchrun (gloo on cpu, NCCL on cuda); --worlds is "
            "per rank (docs/distributed.md).",
        ),
    ] = False,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="Override any config field, key=value with dotted names (docs/config.md).",
        ),
    ] = None,
) -> None:
    """Train a climbing policy with PPO; writes config, metrics, events and checkpoints.

    A checkpoint is written every --checkpoint-every iterations, at the end and on
    Ctrl-C (the first one finishes the iteration, saves and exits with code 130).
    Several GPUs: torchrun --nproc_per_node=K -m magwarp.cli train --distributed ...
    """
    from magwarp.train import TrainOptions
    from magwarp.train import train as run_training

    opts = TrainOptions(
        preset=preset, device=device, worlds=worlds, iterations=iterations, seed=seed,
        checkpoint_every=checkpoint_every, no_curriculum=no_curriculum,
        no_probabilistic=no_probabilistic, no_modeling=no_modeling,
        overrides=tuple(set_ or ()), out=out, resume=resume, distributed=distributed,
    )  # fmt: skip
    result = run_training(opts)
    state = "interrupted at" if result.interrupted else "stopped at"
    if result.rank == 0:
        typer.echo(f"{state} iteration {result.iteration}; checkpoint {result.checkpoint}")
    if result.interrupted:
        raise SystemExit(EXIT_INTERRUPTED)
