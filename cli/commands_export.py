"""``magwarp export`` (policy -> ONNX / TorchScript) and ``magwarp scene`` (USD stage).

See docs/export.md and docs/usd.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("export")(export)
    app.command("scene")(scene)


def export(
    policy: Annotated[
        str,
        typer.Option(
            metavar="CKPT|pretrained",
            help="A magwarp train checkpoint (.pt), or pretrained for the shipped Full policy.",
        ),
    ],
    out: Annotated[Path, typer.Option(metavar="PATH", help="Output file.")],
    format_: Annotated[
        str, typer.Option("--format", metavar="onnx|torchscript", help="Output format.")
    ] = "onnx",
    verify: Annotated[
        bool,
        typer.Option(
            "--verify",
            help="Check the written file against the torch policy on random observations "
            "and time the deploy runtime's step (ONNX).",
        ),
    ] = False,
) -> None:
    """Export the actor, its observation normalizer and the estimator as one graph:
    input obs (batch, P) float32, outputs actions (batch, 16), lin_vel, foot_height,
    contact_prob; the observation layout, leg order, action scale and control rate as
    metadata."""
    from magwarp.export import OPSET, export_policy

    path, meta = export_policy(policy, format_, out)
    what = f"onnx opset {OPSET}" if format_ == "onnx" else "torchscript"
    typer.echo(
        f"wrote {path} ({what}; obs {meta['obs_size']} -> actions 16 + estimator 11; "
        f"layout {meta['obs_layout_hash']}, {float(meta['control_rate_hz']):g} Hz)"
    )
    if verify:
        from magwarp.export import verify_export

        r = verify_export(path, format_, policy)
        line = (f"verified: max |{format_} - torch| = {r['max_abs_diff']:.2e} over "
                f"{r['samples']:.0f} random observations")  # fmt: skip
        if "runtime_step_ms" in r:
            line += (f"; deploy runtime step {r['runtime_step_ms']:.3f} ms median "
                     f"(batch 1, 1 thread, {r['runtime_steps']:.0f} steps)")  # fmt: skip
        typer.echo(line)


def scene(
    out: Annotated[
        Path, typer.Option(metavar="PATH", help="Output stage: .usda (text), .usd or .usdc.")
    ],
    theta: Annotated[
        float,
        typer.Option(
            metavar="DEG",
            help="Surface inclination: 0 floor, 90 wall, 180 "
            "ceiling (sets the physics scene's gravity).",
        ),
    ] = 90.0,
    patches: Annotated[
        str,
        typer.Option(metavar="SPEC", help="Non-ferromagnetic rectangles x0:y0:x1:y1[,...] [m]."),
    ] = "",
) -> None:
    """Write the climbing scene as a USD stage: steel plate (z = 0), patches, the robot at
    its nominal pose (one Xform per body), a physics scene with gravity for theta."""
    from magwarp.evaluation.runner import check_patches
    from magwarp.usd import write_scene

    path = write_scene(out, theta, check_patches(patches))
    typer.echo(f"wrote {path}")
