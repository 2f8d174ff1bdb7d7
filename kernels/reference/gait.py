"""NumPy twin of :mod:`magwarp.kernels.gait`: the gait time with a failed foot's swing first."""

from __future__ import annotations

import numpy as np

from .observations import GAIT_PERIOD, N_LEGS, clock_fraction_f32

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
    wait_touchdown: bool = False,
) -> np.ndarray:
    """Twin of :func:`magwarp.kernels.gait.advance_gait_time`: (W,) float32 new gait time."""
    if failed_first:
        t = advance_gait_time_failed(gait_time, dt, failed_draw(draw_ok, armed), period)
    else:
        t = np.asarray(gait_time, dtype=np.float32) + np.float32(dt)
    if wait_touchdown:
        t = hold_for_touchdown(gait_time, t, np.asarray(armed) != 0, period)
    return t


def hold_for_touchdown(
    gait_time: np.ndarray, advanced: np.ndarray, airborne: np.ndarray, period: float = GAIT_PERIOD
) -> np.ndarray:
    """The touchdown wait (``env.sim.swing_waits_for_touchdown``): where the advance from
    ``gait_time`` to ``advanced`` (W,) opens a new swing window while a foot other than the
    window's own is ``airborne`` (W, 4) bool (lifted off, not yet touched down), the gait
    time stays at ``gait_time``. An episode's start (0) never waits. (W,) float32."""
    f32 = np.float32
    t_old = np.asarray(gait_time, dtype=f32)
    t = np.asarray(advanced, dtype=f32)
    k = swing_window_f32(t, period)
    opens = (k != swing_window_f32(t_old, period)) & (t_old != f32(0.0))
    others = np.arange(N_LEGS)[None, :] != ((3 - k) % 4)[:, None]
    waiting = opens & (np.asarray(airborne, dtype=bool) & others).any(axis=1)
    return np.where(waiting, t_old, t).astype(f32)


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


def lift_profile_ref(frac: np.ndarray, height: float, press: float = 0.0) -> np.ndarray:
    """The swing lift's ankle offset along the surface normal [m] at the clock fraction
    ``frac`` (phase / 2 pi, in [0, 1)): the bump in the swing window (0, 1/4), less the
    touchdown press over the window's second half and the stance's first quarter-cycle."""
    frac = np.asarray(frac, dtype=np.float64)
    u = frac * 4.0
    swing = (frac > 0.0) & (frac < 0.25)
    z = np.where(swing, height * np.sin(np.pi * u), 0.0)
    if press > 0.0:
        late = swing & (u > 0.5)
        z = z - np.where(late, press * np.sin(np.pi * (u - 0.5)) ** 2, 0.0)
        early = (frac >= 0.25) & (frac < 0.5)
        z = z - np.where(early, press * np.cos(0.5 * np.pi * (u - 1.0)) ** 2, 0.0)
    return z


def swing_lift_targets_ref(
    gait_time: np.ndarray,
    command: np.ndarray,
    ep_time: np.ndarray,
    settle_time: float,
    lift_dq: np.ndarray,
    height: float,
    target: np.ndarray,
    period: float = GAIT_PERIOD,
    press: float = 0.0,
) -> np.ndarray:
    """Twin of :func:`magwarp.kernels.gait.swing_lift_targets`: (W, 12) float32 targets."""
    f32 = np.float32
    frac = clock_fraction_f32(gait_time, period)
    moving = np.any(np.asarray(command) != 0.0, axis=1)
    live = moving & (np.asarray(ep_time, dtype=f32) >= f32(settle_time))
    z = np.where(live[:, None], lift_profile_ref(frac, height, press), 0.0)  # (W, 4)
    dq = np.asarray(lift_dq, dtype=np.float64).reshape(N_LEGS, 3)
    out = np.asarray(target, dtype=np.float64) + (z[:, :, None] * dq).reshape(-1, 12)
    return out.astype(f32)


# a stance lasts three of the cycle's four quarters (one leg swings at a time)
STANCE_FRACTION = 0.75


def leg_ik(
    p: np.ndarray,
    hip: np.ndarray,
    side: np.ndarray,
    offset: float,
    thigh: float,
    shank: float,
    knee_sign: float,
) -> np.ndarray:
    """Closed-form inverse kinematics of the legs: (..., 4, 3) joint angles (abduction,
    flexion, knee) that put the ankles at ``p`` (..., 4, 3) in the base frame.

    ``hip`` (4, 3) are the abduction joints, ``side`` (4,) +1 left / -1 right, ``offset``
    the abduction-to-flexion distance outward, ``knee_sign`` the knee's branch. An
    unreachable point is projected onto the workspace (the leg straightens towards it);
    no joint limits are applied.
    """
    d = np.asarray(p, dtype=np.float64) - hip
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    yd = side * offset
    z2 = -np.sqrt(np.maximum(y * y + z * z - yd * yd, 1e-8))
    a = np.arctan2(z, y) - np.arctan2(z2, yd)
    a = (a + np.pi) % (2.0 * np.pi) - np.pi
    c = (x * x + z2 * z2 - thigh * thigh - shank * shank) / (2.0 * thigh * shank)
    k = knee_sign * np.arccos(np.clip(c, -1.0, 1.0))
    f = np.arctan2(-x, -z2) - np.arctan2(shank * np.sin(k), thigh + shank * np.cos(k))
    return np.stack([a, f, k], axis=-1)


def stride_offset_ref(
    gait_time: np.ndarray,
    command: np.ndarray,
    ep_time: np.ndarray,
    settle_time: float,
    foot: np.ndarray,
    half_stride: float,
    period: float = GAIT_PERIOD,
) -> np.ndarray:
    """(W, 4, 2) the stride prior's ankle offset in the base's xy plane [m] (see
    :func:`magwarp.kernels.gait.stride_targets`)."""
    f32 = np.float32
    cmd = np.asarray(command, dtype=np.float64).reshape(-1, 3)
    t_ep = np.asarray(ep_time, dtype=f32)
    frac = clock_fraction_f32(gait_time, period).astype(np.float64)
    foot = np.asarray(foot, dtype=np.float64)
    # the base's velocity at each nominal ankle, v + wz x r
    vel = np.stack([cmd[:, None, 0] - cmd[:, None, 2] * foot[None, :, 1],
                    cmd[:, None, 1] + cmd[:, None, 2] * foot[None, :, 0]], axis=-1)  # fmt: skip
    a = vel * (0.5 * STANCE_FRACTION * period)
    norm = np.linalg.norm(a, axis=-1, keepdims=True)
    a = a * np.minimum(1.0, half_stride / np.maximum(norm, 1e-12))
    ramp = np.clip((t_ep.astype(np.float64) - settle_time) / period, 0.0, 1.0)
    live = np.any(cmd != 0.0, axis=1) & (t_ep >= f32(settle_time))
    swing = (frac > 0.0) & (frac < 0.25)
    s = np.where(frac >= 0.25, (frac - 0.25) / STANCE_FRACTION, 1.0)
    c = np.where(swing, -np.cos(np.pi * frac * 4.0), 1.0 - 2.0 * s)  # -1 -> +1 -> -1
    return a * (c * np.where(live, ramp, 0.0)[:, None])[..., None]


def stride_targets_ref(
    gait_time: np.ndarray,
    command: np.ndarray,
    ep_time: np.ndarray,
    settle_time: float,
    hip: np.ndarray,
    foot: np.ndarray,
    side: np.ndarray,
    dims: tuple[float, float, float, float],
    half_stride: float,
    target: np.ndarray,
    period: float = GAIT_PERIOD,
) -> np.ndarray:
    """Twin of :func:`magwarp.kernels.gait.stride_targets`: (W, 12) float32 targets.
    ``dims`` = (offset, thigh, shank, knee_sign)."""
    off = stride_offset_ref(gait_time, command, ep_time, settle_time, foot, half_stride, period)
    dq = stride_joint_offsets_ref(off, hip, foot, side, dims)
    return (np.asarray(target, dtype=np.float64) + dq).astype(np.float32)


def stride_joint_offsets_ref(
    offset: np.ndarray,
    hip: np.ndarray,
    foot: np.ndarray,
    side: np.ndarray,
    dims: tuple[float, float, float, float],
) -> np.ndarray:
    """(W, 12) float64 joint offsets that move the nominal ankles ``foot`` (4, 3) by the
    stride's ``offset`` (W, 4, 2) in the base's xy plane (inverse kinematics of the moved
    ankle less that of the nominal one)."""
    foot = np.asarray(foot, dtype=np.float64)
    p = foot[None].repeat(offset.shape[0], axis=0)
    p[..., :2] += offset
    dq = leg_ik(p, hip, side, *dims) - leg_ik(foot, hip, side, *dims)[None]
    dq[..., 0] = (dq[..., 0] + np.pi) % (2.0 * np.pi) - np.pi
    return dq.reshape(-1, 12)
