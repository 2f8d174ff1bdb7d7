"""Reward terms of the paper's Table II on device (twin: ``magwarp.kernels.reference.rewards``).

One kernel (dim = W) evaluates all sixteen terms per world, stores each in ``terms`` (for
logging) in :data:`REWARD_TERMS` order, and forms the multiplicative total
``R = P * exp(-0.2 * sum(penalties))``. Coefficients come from a :class:`RewardParams`
(fixed configuration, passed as a Warp struct); the schedule values kappa and the
smoothing switch come in as device arrays so a captured CUDA graph sees them change.
See docs/rewards.md for the terms, both variants and the chosen scales.
"""

from __future__ import annotations

import functools

import warp as wp

from .reference.rewards import (
    NUM_TERMS,
    PENALTY_TERMS,
    POSITIVE_TERMS,
    REWARD_TERMS,
    TERM_INDEX,
    RewardParams,
)

__all__ = [
    "NUM_TERMS",
    "PENALTY_TERMS",
    "POSITIVE_TERMS",
    "REWARD_TERMS",
    "TERM_INDEX",
    "RewardParams",
    "compute_rewards",
]

_TWO_PI = wp.constant(6.2831855)  # float32(2 pi), as in the twin
_HALF_PI = wp.constant(1.5707964)  # float32(pi / 2)


@wp.struct
class _RewardCoeffs:
    literal: wp.int32
    lv_scale: wp.float32
    lv_k: wp.float32
    av_scale: wp.float32
    av_k: wp.float32
    sc_scale: wp.float32
    g_scale: wp.float32
    fh_scale: wp.float32
    fh_k: wp.float32
    swing_height: wp.float32
    fs_scale: wp.float32
    fc_scale: wp.float32
    fc_power: wp.float32
    o_scale: wp.float32
    tau_scale: wp.float32
    jp_standing: wp.float32
    jp_moving: wp.float32
    js_scale: wp.float32
    ja_scale: wp.float32
    as1_scale: wp.float32
    as2_scale: wp.float32
    bm_scale: wp.float32
    bm_w_k: wp.float32
    bm_v_k: wp.float32
    am_scale: wp.float32
    penalty_k: wp.float32
    kappa_track_a: wp.float32
    kappa_track_b: wp.float32
    kappa_reg_a: wp.float32
    kappa_reg_b: wp.float32


@functools.lru_cache(maxsize=32)
def _coeffs(params: RewardParams) -> _RewardCoeffs:
    c = _RewardCoeffs()
    for name in _RewardCoeffs.vars:
        if name == "literal":
            c.literal = 1 if params.literal_reading else 0
        else:
            setattr(c, name, float(getattr(params, name)))
    return c


@wp.func
def _is_standing(cmd: wp.vec3) -> wp.int32:
    if cmd[0] == 0.0 and cmd[1] == 0.0 and cmd[2] == 0.0:
        return 1
    return 0


@wp.func
def _in_swing(phi: wp.float32, standing: wp.int32, c: _RewardCoeffs) -> wp.int32:
    m = wp.mod(phi, _TWO_PI)
    if m < 0.0:
        m = m + _TWO_PI
    if c.literal == 0 and standing != 0:
        return 0
    if m > 0.0 and m < _HALF_PI:
        return 1
    return 0


@wp.func
def _r_lin_vel(v: wp.vec3, cmd: wp.vec3, track: wp.float32, c: _RewardCoeffs) -> wp.float32:
    ex = cmd[0] - v[0]
    ey = cmd[1] - v[1]
    return track * c.lv_scale * wp.exp(-c.lv_k * (ex * ex + ey * ey))


@wp.func
def _r_ang_vel(w: wp.vec3, cmd: wp.vec3, track: wp.float32, c: _RewardCoeffs) -> wp.float32:
    e = cmd[2] - w[2]
    return track * c.av_scale * wp.exp(-c.av_k * e * e)


@wp.func
def _sc_foot(contact: wp.int32, standing: wp.int32, c: _RewardCoeffs) -> wp.float32:
    if c.literal != 0:
        if contact != 0 and standing != 0:
            return 1.0
        return -1.0
    if standing == 0:
        return 0.0
    if contact != 0:
        return 1.0
    return -1.0


@wp.func
def _g_foot(swing: wp.int32, contact: wp.int32) -> wp.float32:
    if swing != 0:
        if contact == 0:
            return 1.0
        return -1.0
    if contact != 0:
        return 1.0
    return -1.0


@wp.func
def _tilt_angle(up: wp.vec3) -> wp.float32:
    return wp.atan2(wp.sqrt(up[0] * up[0] + up[1] * up[1]), up[2])


@wp.func
def _r_base_motion(v: wp.vec3, w: wp.vec3, c: _RewardCoeffs) -> wp.float32:
    w2 = w[0] * w[0] + w[1] * w[1]
    vz = wp.abs(v[2])
    if c.literal != 0:
        return c.bm_scale * wp.exp(-c.bm_w_k * w2 + c.bm_v_k * vz)
    return c.bm_scale * (1.0 - wp.exp(-(c.bm_w_k * w2 + c.bm_v_k * vz)))


@wp.kernel
def _rewards_kernel(
    c: _RewardCoeffs,
    base_lin_vel: wp.array(dtype=wp.vec3),
    base_ang_vel: wp.array(dtype=wp.vec3),
    base_up: wp.array(dtype=wp.vec3),
    command: wp.array(dtype=wp.vec3),
    phase: wp.array2d(dtype=wp.float32),
    foot_z: wp.array2d(dtype=wp.float32),
    foot_vel: wp.array2d(dtype=wp.vec3),
    contact: wp.array2d(dtype=wp.int32),
    q: wp.array2d(dtype=wp.float32),
    q_nominal: wp.array(dtype=wp.float32),
    qd: wp.array2d(dtype=wp.float32),
    qdd: wp.array2d(dtype=wp.float32),
    tau: wp.array2d(dtype=wp.float32),
    act: wp.array2d(dtype=wp.float32),
    act_prev: wp.array2d(dtype=wp.float32),
    act_prev2: wp.array2d(dtype=wp.float32),
    magnet_act: wp.array2d(dtype=wp.float32),
    kappa: wp.array(dtype=wp.float32),
    smooth_on: wp.array(dtype=wp.int32),
    terms: wp.array2d(dtype=wp.float32),
    factor: wp.array(dtype=wp.float32),
    total: wp.array(dtype=wp.float32),
):
    w = wp.tid()
    v = base_lin_vel[w]
    om = base_ang_vel[w]
    cmd = command[w]
    k = kappa[0]
    track = c.kappa_track_a + c.kappa_track_b * k
    reg = c.kappa_reg_a + c.kappa_reg_b * k
    standing = _is_standing(cmd)

    # per-foot terms
    sc = wp.float32(0.0)
    g = wp.float32(0.0)
    fh_sum = wp.float32(0.0)
    fs = wp.float32(0.0)
    fc = wp.float32(0.0)
    am = wp.float32(0.0)
    for i in range(4):
        ci = contact[w, i]
        swing = _in_swing(phase[w, i], standing, c)
        pz = foot_z[w, i]
        fv = foot_vel[w, i]
        pdes = wp.float32(0.0)
        if swing != 0:
            pdes = c.swing_height
            fh_sum += (pdes - pz) * (pdes - pz)
        sc += _sc_foot(ci, standing, c)
        g += _g_foot(swing, ci)
        cf = wp.float32(0.0)
        if ci != 0:
            cf = 1.0
            fs += fv[0] * fv[0] + fv[1] * fv[1]
        else:
            fc += (pdes - pz) * (pdes - pz) * wp.pow(wp.abs(fv[2]), c.fc_power)
        dm = cf - magnet_act[w, i]
        am += dm * dm

    # per-joint terms
    jp = wp.float32(0.0)
    js = wp.float32(0.0)
    ja = wp.float32(0.0)
    tq = wp.float32(0.0)
    s1 = wp.float32(0.0)
    s2 = wp.float32(0.0)
    for j in range(q.shape[1]):
        dq = q[w, j] - q_nominal[j]
        jp += dq * dq
        js += qd[w, j] * qd[w, j]
        ja += qdd[w, j] * qdd[w, j]
        tq += tau[w, j] * tau[w, j]
        d1 = act[w, j] - act_prev[w, j]
        d2 = act[w, j] - 2.0 * act_prev[w, j] + act_prev2[w, j]
        s1 += d1 * d1
        s2 += d2 * d2

    alpha_jp = c.jp_moving
    if standing != 0:
        alpha_jp = c.jp_standing
    on = wp.float32(0.0)
    if smooth_on[0] != 0:
        on = 1.0

    r_lv = _r_lin_vel(v, cmd, track, c)
    r_av = _r_ang_vel(om, cmd, track, c)
    r_sc = c.sc_scale * sc
    r_g = c.g_scale * g
    r_fh = c.fh_scale * wp.exp(-c.fh_k * fh_sum)
    r_fs = reg * c.fs_scale * fs
    r_fc = c.fc_scale * fc
    r_o = c.o_scale * _tilt_angle(base_up[w])
    r_tau = reg * c.tau_scale * tq
    r_jp = alpha_jp * jp
    r_js = c.js_scale * js
    r_ja = c.ja_scale * ja
    r_as1 = on * c.as1_scale * s1
    r_as2 = on * c.as2_scale * s2
    r_bm = _r_base_motion(v, om, c)
    r_am = c.am_scale * am

    # column order = REWARD_TERMS
    terms[w, 0] = r_lv
    terms[w, 1] = r_av
    terms[w, 2] = r_sc
    terms[w, 3] = r_g
    terms[w, 4] = r_fh
    terms[w, 5] = r_fs
    terms[w, 6] = r_fc
    terms[w, 7] = r_o
    terms[w, 8] = r_tau
    terms[w, 9] = r_jp
    terms[w, 10] = r_js
    terms[w, 11] = r_ja
    terms[w, 12] = r_as1
    terms[w, 13] = r_as2
    terms[w, 14] = r_bm
    terms[w, 15] = r_am

    pos = r_lv + r_av + r_g + r_fh + r_sc
    if c.literal == 0:
        pos = wp.max(pos, 0.0)
    pen = r_fs + r_fc + r_o + r_tau + r_jp + r_js + r_ja + r_as1 + r_as2 + r_bm + r_am
    f = wp.exp(-c.penalty_k * pen)
    factor[w] = f
    total[w] = pos * f


def compute_rewards(
    params: RewardParams,
    base_lin_vel: wp.array,
    base_ang_vel: wp.array,
    base_up: wp.array,
    command: wp.array,
    phase: wp.array,
    foot_z: wp.array,
    foot_vel: wp.array,
    contact: wp.array,
    q: wp.array,
    q_nominal: wp.array,
    qd: wp.array,
    qdd: wp.array,
    tau: wp.array,
    act: wp.array,
    act_prev: wp.array,
    act_prev2: wp.array,
    magnet_act: wp.array,
    kappa: wp.array,
    smooth_on: wp.array,
    terms: wp.array,
    factor: wp.array,
    total: wp.array,
) -> None:
    """Evaluate every Table II term and the total for all W worlds (one launch, dim = W).

    Args:
        params: coefficients and variant (fixed configuration).
        base_lin_vel: (W,) vec3 base linear velocity in the heading frame [m/s]
            (x forward along the surface, z = surface normal).
        base_ang_vel: (W,) vec3 base angular velocity in the heading frame [rad/s]
            (x, y roll/pitch rates, z yaw rate about the normal).
        base_up: (W,) vec3 base body z-axis in world (R_o: its angle to +z).
        command: (W,) vec3 (vx, vy [m/s], wz [rad/s]); (0, 0, 0) exactly = standing.
        phase: (W, 4) float32 gait phase phi_i [rad], any real (wrapped mod 2 pi).
        foot_z: (W, 4) float32 foot height above the surface [m].
        foot_vel: (W, 4) vec3 foot velocity in world [m/s] (xy tangential, z normal).
        contact: (W, 4) int32 simulator contact flag (nonzero = touching).
        q, qd, qdd, tau: (W, 12) float32 joint position [rad], velocity [rad/s],
            acceleration [rad/s^2], torque [N m].
        q_nominal: (12,) float32 nominal joint pose [rad].
        act, act_prev, act_prev2: (W, 12) float32 raw joint-target actions at t, t-1, t-2.
        magnet_act: (W, 4) float32 raw magnet commands a_magnet.
        kappa: (1,) float32 schedule factor kappa (device array).
        smooth_on: (1,) int32, 0 = action-smoothness terms off (device array).
        terms: (W, 16) float32 output, columns in ``REWARD_TERMS`` order.
        factor: (W,) float32 output, exp(-0.2 * sum of penalties).
        total: (W,) float32 output, P * factor.
    """
    if terms.shape[1] != NUM_TERMS:
        raise ValueError(f"terms must have {NUM_TERMS} columns, got {terms.shape[1]}")
    wp.launch(
        _rewards_kernel,
        dim=base_lin_vel.shape[0],
        inputs=[
            _coeffs(params),
            base_lin_vel,
            base_ang_vel,
            base_up,
            command,
            phase,
            foot_z,
            foot_vel,
            contact,
            q,
            q_nominal,
            qd,
            qdd,
            tau,
            act,
            act_prev,
            act_prev2,
            magnet_act,
            kappa,
            smooth_on,
        ],
        outputs=[terms, factor, total],
        device=base_lin_vel.device,
    )
