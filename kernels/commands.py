"""Velocity-command sampling on device (twin: ``magwarp.kernels.reference.commands``)."""

from __future__ import annotations

import warp as wp

from .reference.commands import COMMAND_UNIFORMS, CommandRanges


@wp.kernel
def _sample_commands_kernel(
    uniforms: wp.array2d(dtype=wp.float32),
    mask: wp.array(dtype=wp.int32),
    vx_lo: float,
    vx_hi: float,
    vy_lo: float,
    vy_hi: float,
    wz_lo: float,
    wz_hi: float,
    standing_fraction: float,
    command: wp.array(dtype=wp.vec3),
):
    w = wp.tid()
    if mask[w] == 0:
        return
    if uniforms[w, 0] < standing_fraction:
        command[w] = wp.vec3(0.0)
        return
    command[w] = wp.vec3(
        vx_lo + uniforms[w, 1] * (vx_hi - vx_lo),
        vy_lo + uniforms[w, 2] * (vy_hi - vy_lo),
        wz_lo + uniforms[w, 3] * (wz_hi - wz_lo),
    )


def sample_commands(
    uniforms: wp.array, mask: wp.array, ranges: CommandRanges, command: wp.array
) -> None:
    """Draw new velocity commands for the masked worlds (others untouched).

    Args:
        uniforms: (W, >= 4) float32 uniforms in [0, 1): standing draw, vx, vy, wz.
        mask: (W,) int32, nonzero = new command for this world.
        ranges: ranges (vx, vy m/s; wz rad/s) and standing_fraction (probability of the
            exact command (0, 0, 0)); fixed configuration (launch constants).
        command: (W,) vec3 (vx, vy, wz), modified in place.
    """
    if uniforms.shape[1] < COMMAND_UNIFORMS:
        raise ValueError(f"uniforms needs {COMMAND_UNIFORMS} columns")
    r = ranges
    wp.launch(
        _sample_commands_kernel,
        dim=uniforms.shape[0],
        inputs=[
            uniforms,
            mask,
            *(float(v) for v in r.vx),
            *(float(v) for v in r.vy),
            *(float(v) for v in r.wz),
            float(r.standing_fraction),
        ],
        outputs=[command],
        device=uniforms.device,
    )
