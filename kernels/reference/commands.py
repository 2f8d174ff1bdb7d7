"""Velocity-command sampling (NumPy twin of ``magwarp.kernels.commands``).

Uniform columns of ``uniforms`` (W, COMMAND_UNIFORMS): 0 standing draw, 1 vx, 2 vy, 3 wz.
A masked world stands (command exactly (0, 0, 0)) iff u0 < standing_fraction; otherwise
each component is lo + u * (hi - lo).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COMMAND_UNIFORMS = 4


@dataclass(frozen=True)
class CommandRanges:
    """Command ranges (vx, vy in m/s, wz in rad/s) and the standing-command probability.

    Training uses standing_fraction = 0.1; evaluation uses
    ``dataclasses.replace(ranges, standing_fraction=0.0)`` (DESIGN §6).
    """

    vx: tuple[float, float] = (-0.5, 0.5)
    vy: tuple[float, float] = (-0.3, 0.3)
    wz: tuple[float, float] = (-0.5, 0.5)
    standing_fraction: float = 0.1

    def __post_init__(self) -> None:
        for name in ("vx", "vy", "wz"):
            lo, hi = getattr(self, name)
            if hi < lo:
                raise ValueError(f"{name}: hi < lo")
        if not 0.0 <= self.standing_fraction <= 1.0:
            raise ValueError("standing_fraction must be in [0, 1]")


def sample_commands(
    uniforms: np.ndarray, mask: np.ndarray, ranges: CommandRanges, current: np.ndarray
) -> np.ndarray:
    """New (W, 3) float32 commands: masked worlds redrawn, the others copied from ``current``.

    Args:
        uniforms: (W, 4) uniforms in [0, 1).
        mask: (W,) int, nonzero = new command for this world.
        ranges: command ranges and standing fraction.
        current: (W, 3) commands before the draw (not modified).
    """
    u = np.asarray(uniforms, dtype=np.float32)
    m = np.asarray(mask) != 0
    out = np.array(current, dtype=np.float32, copy=True)
    cmd = np.empty((u.shape[0], 3), dtype=np.float32)
    for c, (lo, hi) in enumerate((ranges.vx, ranges.vy, ranges.wz)):
        lo32, hi32 = np.float32(lo), np.float32(hi)
        cmd[:, c] = lo32 + u[:, 1 + c] * (hi32 - lo32)
    cmd[u[:, 0] < np.float32(ranges.standing_fraction)] = 0.0
    out[m] = cmd[m]
    return out
