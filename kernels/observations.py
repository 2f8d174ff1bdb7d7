"""Observation assembly on device: gait clock, noise, low-pass filter and histories.

Twin: ``magwarp.kernels.reference.observations`` (same layout object, same semantics).
Every per-step wrapper only launches kernels on preallocated arrays (CUDA-graph capturable).
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from .reference.observations import (
    BLOCK_ANG_VEL,
    BLOCK_CLOCK,
    BLOCK_COMMAND,
    BLOCK_FOOT_POS,
    BLOCK_GRAVITY,
    BLOCK_Q,
    BLOCK_Q_HIST,
    BLOCK_QD,
    BLOCK_QD_HIST,
    BLOCK_TARGET_HIST,
    GAIT_PERIOD,
    ObservationLayout,
)

_B_Q = wp.constant(BLOCK_Q)
_B_QD = wp.constant(BLOCK_QD)
_B_TARGET_HIST = wp.constant(BLOCK_TARGET_HIST)
_B_Q_HIST = wp.constant(BLOCK_Q_HIST)
_B_QD_HIST = wp.constant(BLOCK_QD_HIST)
_B_GRAVITY = wp.constant(BLOCK_GRAVITY)
_B_ANG_VEL = wp.constant(BLOCK_ANG_VEL)
_B_FOOT_POS = wp.constant(BLOCK_FOOT_POS)
_B_CLOCK = wp.constant(BLOCK_CLOCK)
_B_COMMAND = wp.constant(BLOCK_COMMAND)


@dataclass
class ObservationConstants:
    """Per-element tables of a layout's proprio vector, on one device (built once)."""

    layout: ObservationLayout
    block: wp.array
    index: wp.array
    noise_col: wp.array
    amp: wp.array
    filtered: wp.array

    @classmethod
    def create(
        cls, layout: ObservationLayout, device: wp.DeviceLike = None
    ) -> ObservationConstants:
        t = layout.proprio.element_table()
        return cls(
            layout=layout,
            block=wp.array(t["block"], dtype=wp.int32, device=device),
            index=wp.array(t["index"], dtype=wp.int32, device=device),
            noise_col=wp.array(t["noise_col"], dtype=wp.int32, device=device),
            amp=wp.array(t["amp"], dtype=wp.float32, device=device),
            filtered=wp.array(t["filtered"], dtype=wp.int32, device=device),
        )


# --------------------------------------------------------------------------------------
# Gait clock
# --------------------------------------------------------------------------------------


@wp.func
def _leg_phase(t: float, period: float, leg: int) -> float:
    # wrap t/T + i/4 to [0, 1) before scaling: sin/cos of a large float32 angle lose precision
    frac = t / period + float(leg + 1) * 0.25
    frac = frac - wp.floor(frac)
    return 2.0 * wp.pi * frac


@wp.func
def _in_swing_window(ph: float) -> int:
    # the open interval (0, pi/2) of the wrapped phase
    if ph > 0.0 and ph < 0.5 * wp.pi:
        return 1
    return 0


@wp.kernel
def _gait_clock_kernel(
    ep_time: wp.array(dtype=wp.float32),
    period: float,
    phase_out: wp.array2d(dtype=wp.float32),
    swing_out: wp.array2d(dtype=wp.int32),
):
    w, leg = wp.tid()
    ph = _leg_phase(ep_time[w], period, leg)
    phase_out[w, leg] = ph
    swing_out[w, leg] = _in_swing_window(ph)


def gait_clock(
    ep_time: wp.array,
    phase_out: wp.array,
    swing_out: wp.array,
    period: float = GAIT_PERIOD,
) -> None:
    """Gait phases wrapped to [0, 2 pi) and the swing flag, per leg (RR, FR, RL, FL).

    Args:
        ep_time: (W,) float32 episode time in s.
        phase_out: (W, 4) float32, phi_i mod 2 pi in rad (output).
        swing_out: (W, 4) int32, 1 while phi_i mod 2 pi is in (0, pi/2) (output).
        period: gait period T in s (fixed configuration).
    """
    wp.launch(
        _gait_clock_kernel,
        dim=(ep_time.shape[0], 4),
        inputs=[ep_time, float(period)],
        outputs=[phase_out, swing_out],
        device=ep_time.device,
    )


# --------------------------------------------------------------------------------------
# Histories
# --------------------------------------------------------------------------------------


@wp.kernel
def _push_history_kernel(buf: wp.array3d(dtype=wp.float32), value: wp.array2d(dtype=wp.float32)):
    w, c = wp.tid()
    # each thread owns one (world, channel) column, so the in-place shift is race-free
    for j in range(buf.shape[1] - 1, 0, -1):
        buf[w, j, c] = buf[w, j - 1, c]
    buf[w, 0, c] = value[w, c]


def push_history(buf: wp.array, new: wp.array) -> None:
    """Shift a history in place: slot j <- slot j-1 (the oldest is dropped), slot 0 <- new.

    Args:
        buf: (W, h, C) float32 history, slot 0 the newest (e.g. q at t-1 ... t-h).
        new: (W, C) float32 values to push.
    """
    wp.launch(
        _push_history_kernel, dim=(buf.shape[0], buf.shape[2]), inputs=[buf, new], device=buf.device
    )


@wp.kernel
def _reset_history_kernel(
    mask: wp.array(dtype=wp.int32),
    buf: wp.array3d(dtype=wp.float32),
    value: wp.array2d(dtype=wp.float32),
):
    w, c = wp.tid()
    if mask[w] != 0:
        for j in range(buf.shape[1]):
            buf[w, j, c] = value[w, c]


def reset_history(mask: wp.array, buf: wp.array, value: wp.array) -> None:
    """Fill every slot of the masked worlds' history with the current value.

    Args:
        mask: (W,) int32, nonzero = reset this world.
        buf: (W, h, C) float32 history (modified in place).
        value: (W, C) float32 current values.
    """
    wp.launch(
        _reset_history_kernel,
        dim=(buf.shape[0], buf.shape[2]),
        inputs=[mask, buf, value],
        device=buf.device,
    )


# --------------------------------------------------------------------------------------
# Assembly
# --------------------------------------------------------------------------------------


@wp.kernel
def _assemble_observations_kernel(
    elem_block: wp.array(dtype=wp.int32),
    elem_index: wp.array(dtype=wp.int32),
    elem_noise: wp.array(dtype=wp.int32),
    elem_amp: wp.array(dtype=wp.float32),
    elem_filtered: wp.array(dtype=wp.int32),
    alpha: float,
    period: float,
    q: wp.array2d(dtype=wp.float32),
    qd: wp.array2d(dtype=wp.float32),
    target_hist: wp.array3d(dtype=wp.float32),
    q_hist: wp.array3d(dtype=wp.float32),
    qd_hist: wp.array3d(dtype=wp.float32),
    gravity_b: wp.array(dtype=wp.vec3),
    ang_vel_b: wp.array(dtype=wp.vec3),
    foot_pos_b: wp.array2d(dtype=wp.vec3),
    ep_time: wp.array(dtype=wp.float32),
    command: wp.array(dtype=wp.vec3),
    noise_u: wp.array2d(dtype=wp.float32),
    noise_scale: wp.array(dtype=wp.float32),
    ori_bias: wp.array(dtype=wp.vec3),
    reset: wp.array(dtype=wp.int32),
    filt_state: wp.array2d(dtype=wp.float32),
    obs_out: wp.array2d(dtype=wp.float32),
):
    w, k = wp.tid()
    b = elem_block[k]
    i = elem_index[k]
    x = wp.float32(0.0)
    if b == _B_Q:
        x = q[w, i]
    elif b == _B_QD:
        x = qd[w, i]
    elif b == _B_TARGET_HIST:
        x = target_hist[w, i // 12, i % 12]
    elif b == _B_Q_HIST:
        x = q_hist[w, i // 12, i % 12]
    elif b == _B_QD_HIST:
        x = qd_hist[w, i // 12, i % 12]
    elif b == _B_ANG_VEL:
        x = ang_vel_b[w][i]
    elif b == _B_FOOT_POS:
        x = foot_pos_b[w, i // 3][i % 3]
    elif b == _B_CLOCK:
        ph = _leg_phase(ep_time[w], period, i // 2)
        x = wp.sin(ph) if i % 2 == 0 else wp.cos(ph)
    elif b == _B_COMMAND:
        x = command[w][i]

    scale = noise_scale[w]
    if b == _B_GRAVITY:
        # the three gravity elements are contiguous; each thread rebuilds the whole vector
        k0 = k - i
        n = wp.vec3(0.0)
        for c in range(3):
            n[c] = elem_amp[k0 + c] * scale * (2.0 * noise_u[w, elem_noise[k0 + c]] - 1.0)
        g = gravity_b[w] + ori_bias[w] + n
        g = g / wp.max(wp.length(g), 1.0e-6)
        x = g[i]
    else:
        col = elem_noise[k]
        if col >= 0:
            x = x + elem_amp[k] * scale * (2.0 * noise_u[w, col] - 1.0)

    y = x
    if elem_filtered[k] != 0 and reset[w] == 0:
        y = (1.0 - alpha) * filt_state[w, k] + alpha * x
    filt_state[w, k] = y
    obs_out[w, k] = y


def _as_vec3_2d(a: wp.array) -> wp.array:
    if a.dtype == wp.vec3:
        return a
    # (W, 12) float32 -> (W, 4) vec3 view of the same memory
    return a.reshape((a.shape[0], a.shape[1] // 3, 3)).view(wp.vec3)


def assemble_observations(
    consts: ObservationConstants,
    q: wp.array,
    qd: wp.array,
    target_hist: wp.array,
    q_hist: wp.array,
    qd_hist: wp.array,
    gravity_b: wp.array,
    ang_vel_b: wp.array,
    foot_pos_b: wp.array,
    ep_time: wp.array,
    command: wp.array,
    noise_u: wp.array,
    noise_scale: wp.array,
    ori_bias: wp.array,
    filt_state: wp.array,
    reset: wp.array,
    obs_out: wp.array,
) -> None:
    """Build the noisy, low-pass-filtered proprioceptive observation (layout ``consts.layout``).

    Raw value per element, then noise ``amp * noise_scale * (2u - 1)`` on noisy blocks (the
    gravity direction is ``normalize(g + ori_bias + noise)``), then on filtered blocks
    ``obs_f = (1 - alpha) obs_f_old + alpha raw`` (raw where ``reset``); unfiltered blocks
    (clock, command) are written raw.

    Args:
        consts: element tables of the layout (``ObservationConstants.create``).
        q, qd: (W, 12) float32 measured joint positions (rad) and velocities (rad/s).
        target_hist: (W, 2, 12) float32 joint position targets at t-1, t-2 (rad).
        q_hist, qd_hist: (W, h, 12) float32 measured q, qd at t-1 ... t-h (newest first).
        gravity_b: (W,) vec3 unit gravity direction in the base frame.
        ang_vel_b: (W,) vec3 base angular velocity, base frame (rad/s).
        foot_pos_b: (W, 4) vec3 or (W, 12) float32 foot positions in the base frame (m).
        ep_time: (W,) float32 episode time (s) for the clock.
        command: (W,) vec3 velocity command (vx m/s, vy m/s, wz rad/s).
        noise_u: (W, >= layout.n_noise) float32 uniforms in [0, 1).
        noise_scale: (W,) float32 noise multiplier (1 nominal, 0 disables).
        ori_bias: (W,) vec3 per-episode gravity-direction bias (added before renormalising).
        filt_state: (W, P) float32 filter state (read, then overwritten with the new value).
        reset: (W,) int32, nonzero = first step of an episode (filter set to the raw value).
        obs_out: (W, P) float32 output (may be the same array as ``filt_state``).
    """
    layout = consts.layout
    w = q.shape[0]
    p = layout.proprio_size
    if q_hist.shape[1] != layout.history or qd_hist.shape[1] != layout.history:
        raise ValueError(f"history buffers must have {layout.history} steps")
    if obs_out.shape != (w, p) or filt_state.shape != (w, p):
        raise ValueError(f"obs_out and filt_state must be ({w}, {p})")
    if noise_u.shape[1] < layout.n_noise:
        raise ValueError(f"noise_u needs {layout.n_noise} columns")
    wp.launch(
        _assemble_observations_kernel,
        dim=(w, p),
        inputs=[
            consts.block,
            consts.index,
            consts.noise_col,
            consts.amp,
            consts.filtered,
            float(layout.alpha),
            float(layout.clock_period),
            q,
            qd,
            target_hist,
            q_hist,
            qd_hist,
            gravity_b,
            ang_vel_b,
            _as_vec3_2d(foot_pos_b),
            ep_time,
            command,
            noise_u,
            noise_scale,
            ori_bias,
            reset,
        ],
        outputs=[filt_state, obs_out],
        device=q.device,
    )
