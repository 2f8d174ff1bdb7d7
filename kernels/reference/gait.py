"""NumPy twin of :mod:`magwarp.kernels.gait`: the gait time with a failed foot's swing first."""

from __future__ import annotations

import numpy as np

from .observations import GAIT_PERIOD, N_LEGS

# a jump that float rounding lands just before its window's start is moved this far in
EDGE_NUDGE = 1.0e-4  # of the period


def swing_window_f32(t: np.ndarray, period: float = GAIT_PERIOD) -> np.ndarray:
    """(W,) int32 index k of the quarter of the cycle at gait time ``t`` (float32 ops).

    Window k holds leg 3 - k's swing (k = 0: FL, 1: RL, 2: FR, 3: RR, in the order RR, FR,
    RL, FL of the legs' indices 0..3).
    """
    f32 = np.float32
    frac = np.asarray(t, dtype=f32) / f32(period)
    frac = frac - np.floor(frac)
    return np.minimum((frac * f32(4.0)).astype(np.int32), 3)


def failed_draw(draw_ok: np.ndarray, armed: np.ndarray) -> np.ndarray:
    """(W, 4) bool: the foot's last draw failed and it has not lifted off since."""
    return (np.asarray(draw_ok) == 0) & (np.asarray(armed) == 0)


def advance_gait_time_ref(
    gait_time: np.ndarray,
    dt: float,
    draw_ok: np.ndarray,
    armed: np.ndarray,
    failed_first: bool,
    period: float = GAIT_PERIOD,
) -> np.ndarray:
    """Twin of :func:`magwarp.kernels.gait.advance_gait_time`: (W,) float32 new gait time."""
    if not failed_first:
        return np.asarray(gait_time, dtype=np.float32) + np.float32(dt)
    return advance_gait_time_failed(gait_time, dt, failed_draw(draw_ok, armed), period)


def advance_gait_time_failed(
    gait_time: np.ndarray, dt: float, failed: np.ndarray, period: float = GAIT_PERIOD
) -> np.ndarray:
    """The rule's advance from the failed feet themselves, (W, 4) bool (the adhesion
    state's :func:`failed_draw`, or a robot's hold sensors): (W,) float32 new gait time."""
    f32 = np.float32
    t_old = np.asarray(gait_time, dtype=f32)
    t = t_old + f32(dt)
    k_old = swing_window_f32(t_old, period)
    k = swing_window_f32(t, period)
    boundary = (k != k_old) | (t_old == f32(0.0))
    failed = np.asarray(failed, dtype=bool)
    legs = np.arange(N_LEGS)
    # windows from the current one to each leg's own (leg l swings in window 3 - l)
    ahead = (3 - legs[None, :] - k[:, None]) % 4
    ahead = np.where(failed, ahead, 4)
    best = ahead.min(axis=1)
    jump = boundary & (best > 0) & (best < 4)
    t_jump = t + best.astype(f32) * (f32(0.25) * f32(period))
    target = (k + best) % 4
    short = swing_window_f32(t_jump, period) != target
    t_jump = np.where(short, t_jump + f32(EDGE_NUDGE) * f32(period), t_jump)
    return np.where(jump, t_jump, t).astype(f32)


def swing_lift_targets_ref(
    gait_time: np.ndarray,
    command: np.ndarray,
    ep_time: np.ndarray,
    settle_time: float,
    lift_dq: np.ndarray,
    height: float,
    target: np.ndarray,
    period: float = GAIT_PERIOD,
) -> np.ndarray:
    """Twin of :func:`magwarp.kernels.gait.swing_lift_targets`: (W, 12) float32 targets."""
    f32 = np.float32
    legs = np.arange(N_LEGS)
    frac = np.asarray(gait_time, dtype=f32)[:, None] / f32(period) + (legs + 1).astype(f32) * f32(
        0.25
    )
    frac = frac - np.floor(frac)
    swing = (frac > 0.0) & (frac < 0.25)
    moving = np.any(np.asarray(command) != 0.0, axis=1)
    live = moving & (np.asarray(ep_time, dtype=f32) >= f32(settle_time))
    bump = np.where(swing & live[:, None], np.sin(np.pi * frac * 4.0), 0.0)  # (W, 4)
    dq = np.asarray(lift_dq, dtype=np.float64).reshape(N_LEGS, 3)
    out = np.asarray(target, dtype=np.float64) + height * (bump[:, :, None] * dq).reshape(-1, 12)
    return out.astype(f32)
