"""``magwarp`` commands that need no learner: config, asset, rollout."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from magwarp.errors import ConfigError

SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a config field: key=value (see `magwarp config`)."),
]


def register(app: typer.Typer) -> None:
    app.command("version")(version)
    app.command("config")(config)
    app.command("asset")(asset)
    app.command("rollout")(rollout)


def version() -> None:
    """Print the magwarp version."""
    from magwarp import __version__

    typer.echo(__version__)


def config(
    markdown: Annotated[bool, typer.Option(help="Print the table as markdown.")] = False,
) -> None:
    """Print every config key, its default and meaning (the `--set` keys).

    `magwarp train --set` takes these keys as printed; `rollout` and `eval` configure only
    the env, so they take the `env.` keys without that prefix (e.g. `sim.physics_dt=0.002`).
    """
    from magwarp.config import describe
    from magwarp.train import TrainConfig

    rows = describe(TrainConfig)
    if markdown:
        typer.echo("| key | type | default | meaning |\n|---|---|---|---|")
        for key, tname, default, doc in rows:
            typer.echo(f"| `{key}` | {tname} | `{default}` | {doc} |")
        return
    width = max(len(r[0]) for r in rows)
    for key, _, default, doc in rows:
        typer.echo(f"{key:<{width}}  {default:<18} {doc}")


def asset(
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default: the package's assets).")
    ] = None,
) -> None:
    """Regenerate the robot model files (marvel.xml, foot.obj) from assets/robot.toml."""
    from magwarp.robot import write_assets

    written = write_assets(out)
    for path in written or []:
        typer.echo(str(path))


def rollout(
    controller: Annotated[
        str, typer.Option(help="hold (nominal pose, magnets ON) or off (magnets OFF).")
    ] = "hold",
    theta: Annotated[
        float, typer.Option(help="Gravity rotation [deg]: 0 floor, 90 wall, 180 ceiling.")
    ] = 90.0,
    p_attach: Annotated[float, typer.Option(help="Prob_attach in [0, 1].")] = 1.0,
    worlds: Annotated[int, typer.Option(help="Parallel worlds.")] = 16,
    seconds: Annotated[float, typer.Option(help="Simulated time [s].")] = 3.0,
    device: Annotated[str, typer.Option(help="cpu or cuda.")] = "cpu",
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    set_: SetOption = None,
) -> None:
    """Run a fixed controller in the env; print what happened and the step throughput."""
    import time

    import torch

    from magwarp.config import CommandSettings, EnvConfig, apply_overrides
    from magwarp.env import ClimbEnv

    if controller not in ("hold", "off"):
        raise ConfigError(f"unknown controller {controller!r} (use hold or off)")
    if worlds < 1:
        raise ConfigError(f"--worlds must be >= 1, got {worlds}")
    if not 0.0 <= p_attach <= 1.0:
        raise ConfigError(f"--p-attach must be in [0, 1], got {p_attach}")
    if seconds <= 0:
        raise ConfigError(f"--seconds must be > 0, got {seconds}")
    cfg = EnvConfig(
        num_worlds=worlds, device=device, seed=seed, theta_deg=theta, p_attach=p_attach,
        commands=CommandSettings(standing_fraction=1.0),
    )  # fmt: skip
    cfg = apply_overrides(cfg, set_ or [])
    t0 = time.perf_counter()
    env = ClimbEnv(cfg)
    build_s = time.perf_counter() - t0
    actions = torch.zeros(env.num_worlds, 16, device=env.actions.device)
    if controller == "hold":
        actions[:, 12:] = 1.0
    steps = max(1, round(seconds / env.control_dt))
    start = env.buf.meas["base_pos"].numpy().copy()
    ended = torch.zeros(env.num_worlds, dtype=torch.bool, device=env.actions.device)
    env.step(actions)  # first step compiles kernels / captures the graph
    t0 = time.perf_counter()
    for _ in range(steps - 1):
        env.step(actions)
        ended |= (env.done != 0) & (env.time_out == 0)
    wp_sync(env)
    elapsed = time.perf_counter() - t0
    end = env.buf.meas["base_pos"].numpy()
    moved = ((end - start) ** 2).sum(-1) ** 0.5
    rate = (steps - 1) * env.num_worlds / max(elapsed, 1e-9)
    force = env.adhesion.force_n.numpy()
    gap = env.adhesion.min_gap.numpy()
    typer.echo(
        f"controller={controller} theta={theta:g} deg p_attach={p_attach:g} worlds={worlds} "
        f"sim={steps * env.control_dt:.2f} s device={env.device}"
    )
    typer.echo(
        f"episodes ended early: {int(ended.sum())}/{env.num_worlds}; base displacement "
        f"mean {moved.mean() * 100:.2f} cm, max {moved.max() * 100:.2f} cm (worlds still running)"
    )
    typer.echo(
        f"adhesion at the end: {int(env.adhesion.attached.numpy().sum())}/{force.size} feet "
        f"attached, force per foot mean {force.mean():.1f} N, lowest face point "
        f"{gap.min() * 1e3:+.3f} mm (negative = penetration)"
    )
    typer.echo(
        f"throughput: {rate:,.0f} env steps/s = {rate * env.decimation:,.0f} physics "
        f"world-steps/s (dt {env.physics_dt * 1e3:g} ms x {env.decimation}); build {build_s:.1f} s"
    )


def wp_sync(env) -> None:
    import warp as wp

    wp.synchronize_device(env.device)
