"""``magwarp bench``: physics vs env vs env + policy throughput (docs/performance.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)


def bench(
    device: Annotated[str, typer.Option(help="cpu or cuda.")] = "cpu",
    worlds: Annotated[
        str, typer.Option(metavar="N[,N...]", help="World counts, comma-separated.")
    ] = "16,64",
    steps: Annotated[
        int | None,
        typer.Option(help="Timed control steps per loop (default: 200 on CUDA, 40 on CPU)."),
    ] = None,
    warmup: Annotated[int, typer.Option(help="Untimed steps first (graph capture).")] = 3,
    theta: Annotated[
        float, typer.Option(help="Gravity rotation [deg] (0: the robot stands on the floor).")
    ] = 0.0,
    seed: Annotated[int, typer.Option(help="Env seed.")] = 0,
    json_path: Annotated[
        Path | None, typer.Option("--json", metavar="PATH", help="Also write the figures as JSON.")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", metavar="KEY=VALUE", help="Override an env config field."),
    ] = None,
    explore: Annotated[
        bool,
        typer.Option(help="(c) samples the policy's Gaussian actions, the load of training."),
    ] = False,
    policy: Annotated[
        str | None,
        typer.Option(
            metavar="PATH",
            help="(c) runs this checkpoint (.pt) or pretrained, in the env it was trained in, "
            "instead of a fresh policy.",
        ),
    ] = None,
) -> None:
    """Time bare physics, the full env step and env step + policy inference.

    For each world count, on one model: (a) solver.step x decimation with fixed targets
    in a captured graph, (b) env.step with fixed actions, (c) env.step fed by a fresh
    policy's act_inference (or --policy). Rates are world-steps/s (control steps x worlds) for all
    three; ratio = env / physics. On CUDA a host-synchronisation check of one step is
    printed too.
    """
    from magwarp.bench import check_json_path, parse_worlds, run_bench, write_json

    counts = parse_worlds(worlds)
    if steps is not None and steps < 1:
        from magwarp.errors import ConfigError

        raise ConfigError(f"--steps must be >= 1, got {steps}")
    if json_path is not None:
        check_json_path(json_path)
    header = (
        f"{'worlds':>7} {'physics/s':>12} {'substeps/s':>12} {'env/s':>12} "
        f"{'env+policy/s':>13} {'env/physics':>11} {'policy ms':>9}"
    )
    printed = {"header": False}

    def show(r) -> None:
        if not printed["header"]:
            typer.echo(header)
            printed["header"] = True
        typer.echo(
            f"{r.worlds:>7} {r.physics_steps_per_s:>12,.0f} {r.physics_substeps_per_s:>12,.0f} "
            f"{r.env_steps_per_s:>12,.0f} {r.env_policy_steps_per_s:>13,.0f} {r.ratio:>11.3f} "
            f"{r.policy_ms_per_step:>9.2f}"
        )
        it, top = r.solver_iterations, r.solver_iterations_max
        if it:
            typer.echo(
                "        solver iterations at the last substep, mean / max over worlds: "
                + ", ".join(f"{k} {it[k]:.1f} / {top[k]:.0f}" for k in it)
            )
        load = r.solver_load
        if load:
            typer.echo(
                f"        env + policy over {r.steps} more steps: the slowest world's iterations "
                f"{load['slowest_mean']:.1f} on average, at the cap of {load['cap']:.0f} in "
                f"{100 * load['capped_fraction']:.0f} % of the substeps"
            )
        if r.sync is not None:
            s = r.sync
            typer.echo(
                f"        sync check: graph {'yes' if s['graph'] else 'NO'}, torch sync warnings "
                f"{s['torch_sync_warnings']}, host blocked {'YES' if s['host_blocked'] else 'no'} "
                f"(step returned in {s['host_step_ms']:.2f} ms behind a {s['spin_ms']:.0f} ms spin)"
            )

    doc = run_bench(
        device,
        counts,
        steps,
        warmup,
        theta,
        seed,
        tuple(set_ or ()),
        on_result=show,
        explore=explore,
        policy=policy,
    )
    typer.echo(
        f"device {doc['device']} ({doc['card']}); rates are world-steps/s = control steps x "
        f"worlds, {doc['steps']} timed steps per loop, theta {theta:g} deg"
        + (f", policy {policy}" if policy else "")
    )
    if json_path is not None:
        write_json(json_path, doc)
        typer.echo(f"wrote {json_path}")
