"""NumPy twin of :mod:`magwarp.kernels.magnets` (forced release, held target)."""

from __future__ import annotations

import numpy as np

from .observations import GAIT_PERIOD, clock_fraction_f32
from .rewards import HALF_PI, wrap_phase


def clock_swing_f32(t: np.ndarray, period: float = GAIT_PERIOD) -> np.ndarray:
    """(W, 4) bool swing flags of the env's float32 clock at times ``t`` (W,) [s].

    The device's operations in float32: ``frac = t / T + (i + 1) / 4``, wrapped with
    ``floor``, ``phi = 2 pi frac``, swing iff ``0 < phi < pi / 2``.
    """
    f32 = np.float32
    phase = f32(2.0 * np.pi) * clock_fraction_f32(t, period)
    return (phase > f32(0.0)) & (phase < f32(0.5 * np.pi))


def forced_release_ref(
    magnet: np.ndarray,
    ep_time: np.ndarray,
    lead: float,
    command: np.ndarray,
    forced: np.ndarray,
    period: float = GAIT_PERIOD,
) -> np.ndarray:
    """Twin of :func:`magwarp.kernels.magnets.forced_release`: (W, 4) applied commands."""
    t = np.asarray(ep_time, dtype=np.float32) + np.float32(lead)
    swing = clock_swing_f32(t, period)
    standing = np.all(np.asarray(command) == 0.0, axis=1)
    off = swing & (np.asarray(forced) != 0)[:, None] & ~standing[:, None]
    return np.where(off, 0.0, magnet).astype(np.float32)


def hold_for_support_ref(
    target: np.ndarray, support: np.ndarray, min_support: int = 3
) -> np.ndarray:
    """Twin of :func:`magwarp.kernels.magnets.hold_for_support`: (W, 4) held target."""
    target = np.asarray(target, dtype=np.float32)
    attached = (np.asarray(support) != 0).astype(np.int64)
    others = attached.sum(axis=1, keepdims=True) - attached
    return np.where((target < 0.5) & (others < min_support), 1.0, target).astype(np.float32)


def hold_swing_for_support_ref(
    phase: np.ndarray, support: np.ndarray, min_support: int = 3
) -> np.ndarray:
    """Twin of :func:`magwarp.kernels.magnets.hold_swing_for_support`: (W, 4) float32 phase."""
    phase = np.asarray(phase, dtype=np.float32)
    m = wrap_phase(phase)
    swing = (m > 0.0) & (m < HALF_PI)
    attached = (np.asarray(support) != 0).astype(np.int64)
    others = attached.sum(axis=1, keepdims=True) - attached
    moved = phase + np.float32(3.14159265358979)
    return np.where(swing & (others < min_support), moved, phase).astype(np.float32)
