"""Reward terms of the paper's Table II on device (twin: ``magwarp.kernels.reference.rewards``).

One kernel (dim = W) evaluates all sixteen terms per world, stores each in ``terms`` (for
logging) in :data:`REWARD_TERMS` order, and forms the multiplicative total
``R = P * exp(-0.2 * sum(penalties))``. Coefficients come from a :class:`RewardParams`
(fixed configuration, passed by value as one vector of :data:`COEFF_NAMES`) or, for
gradients w.r.t. them, from a device array made by :func:`reward_coeffs`; the schedule
values kappa and the smoothing switch come in as device arrays so a captured CUDA graph
sees them change. See docs/rewards.md for the terms, both variants and the chosen scales.

The kernel is generic over the float type: float32 (the env) or float64 (gradient checks),
chosen by the dtype of the input arrays. Under ``wp.Tape`` it is differentiable w.r.t. every
float input and coefficient; the discrete pieces (standing command, swing window from the
phase, contact flags, the smoothing switch) have zero gradient by design
(docs/differentiable.md).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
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
    "COEFF_NAMES",
    "NUM_JOINTS",
    "NUM_TERMS",
    "PENALTY_TERMS",
    "POSITIVE_TERMS",
    "REWARD_TERMS",
    "TERM_INDEX",
    "RewardParams",
    "compute_rewards",
    "reward_coeffs",
    "swing_clearance_contact",
]

COEFF_NAMES: tuple[str, ...] = (
    "lv_scale",
    "lv_k",
    "av_scale",
    "av_k",
    "sc_scale",
    "g_scale",
    "fh_scale",
    "fh_k",
    "swing_height",
    "fs_scale",
    "fc_scale",
    "fc_power",
    "o_scale",
    "tau_scale",
    "jp_standing",
    "jp_moving",
    "js_scale",
    "ja_scale",
    "as1_scale",
    "as2_scale",
    "bm_scale",
    "bm_w_k",
    "bm_v_k",
    "am_scale",
    "penalty_k",
    "kappa_track_a",
    "kappa_track_b",
    "kappa_reg_a",
    "kappa_reg_b",
)
"""The RewardParams fields the kernel reads, in the order of the coefficient vector."""

(
    _LV_SCALE,
    _LV_K,
    _AV_SCALE,
    _AV_K,
    _SC_SCALE,
    _G_SCALE,
    _FH_SCALE,
    _FH_K,
    _SWING_HEIGHT,
    _FS_SCALE,
    _FC_SCALE,
    _FC_POWER,
    _O_SCALE,
    _TAU_SCALE,
    _JP_STANDING,
    _JP_MOVING,
    _JS_SCALE,
    _JA_SCALE,
    _AS1_SCALE,
    _AS2_SCALE,
    _BM_SCALE,
    _BM_W_K,
    _BM_V_K,
    _AM_SCALE,
    _PENALTY_K,
    _KAPPA_TRACK_A,
    _KAPPA_TRACK_B,
    _KAPPA_REG_A,
    _KAPPA_REG_B,
) = range(len(COEFF_NAMES))

_NUM_COEFFS = len(COEFF_NAMES)
NUM_JOINTS = 12
"""Joint count of the per-joint inputs (W, 12): fixed at compile time, see the kernel."""
_FLOATS = (wp.float32, wp.float64)
_VEC3 = {wp.float32: wp.vec3f, wp.float64: wp.vec3d}
_COEFF_VEC = {s: wp.types.vector(length=_NUM_COEFFS, dtype=s) for s in _FLOATS}
# float32(2 pi) and float32(pi / 2), as in the twin, in either float type
_TWO_PI = float(np.float32(2.0 * np.pi))
_HALF_PI = float(np.float32(0.5 * np.pi))


def _coeff_values(params: RewardParams) -> list[float]:
    return [float(getattr(params, name)) for name in COEFF_NAMES]


@functools.lru_cache(maxsize=64)
def _coeff_vector(params: RewardParams, scalar: type) -> Any:
    return _COEFF_VEC[scalar](*_coeff_values(params))


def reward_coeffs(
    params: RewardParams,
    dtype: type = wp.float32,
    device=None,
    requires_grad: bool = True,
) -> wp.array:
    """A fresh device array (1,) holding the coefficient vector of ``params``.

    Pass it as ``coeffs=`` to :func:`compute_rewards` to get ``d(outputs)/d(coefficient)``
    from a ``wp.Tape``: ``coeffs.grad.numpy()[0][COEFF_NAMES.index(name)]``. ``dtype`` is
    wp.float32 or wp.float64 (it must match the other inputs).
    """
    vec = _COEFF_VEC[dtype]
    return wp.array(
        [vec(*_coeff_values(params))], dtype=vec, device=device, requires_grad=requires_grad
    )


@wp.func
def _coeff_select(cv: Any, ca: wp.array(dtype=Any), use_array: int):
    if use_array != 0:
        return ca[0]
    return cv


@wp.func
def _is_standing(cmd: Any) -> wp.int32:
    zero = type(cmd[0])(0.0)
    if cmd[0] == zero and cmd[1] == zero and cmd[2] == zero:
        return 1
    return 0


@wp.func
def _in_swing(phi: Any, standing: wp.int32, literal: wp.int32) -> wp.int32:
    two_pi = type(phi)(_TWO_PI)
    zero = type(phi)(0.0)
    m = wp.mod(phi, two_pi)
    if m < zero:
        m = m + two_pi
    if literal == 0 and standing != 0:
        return 0
    if m > zero and m < type(phi)(_HALF_PI):
        return 1
    return 0


@wp.func
def _r_lin_vel(v: Any, cmd: Any, track: Any, c: Any):
    ex = cmd[0] - v[0]
    ey = cmd[1] - v[1]
    return track * c[_LV_SCALE] * wp.exp(-c[_LV_K] * (ex * ex + ey * ey))


@wp.func
def _r_ang_vel(w: Any, cmd: Any, track: Any, c: Any):
    e = cmd[2] - w[2]
    return track * c[_AV_SCALE] * wp.exp(-c[_AV_K] * e * e)


@wp.func
def _sc_foot(contact: wp.int32, standing: wp.int32, literal: wp.int32) -> wp.int32:
    if literal != 0:
        if contact != 0 and standing != 0:
            return 1
        return -1
    if standing == 0:
        return 0
    if contact != 0:
        return 1
    return -1


@wp.func
def _g_foot(swing: wp.int32, contact: wp.int32) -> wp.int32:
    if swing != 0:
        if contact == 0:
            return 1
        return -1
    if contact != 0:
        return 1
    return -1


@wp.func
def _tilt_angle(up: Any):
    zero = type(up[0])(0.0)
    s2 = up[0] * up[0] + up[1] * up[1]
    # branch: at exactly upright sqrt' is infinite; the angle's (sub)gradient there is 0
    if s2 > zero:
        return wp.atan2(wp.sqrt(s2), up[2])
    if up[2] < zero:
        return type(up[0])(wp.pi)
    return zero


@wp.func
def _abs_pow(x: Any, p: Any):
    """|x|^p with 0^p = 0 (p > 0) / 1 (p = 0) and zero gradient at x = 0 (a cusp for p < 1)."""
    ax = wp.abs(x)
    zero = type(x)(0.0)
    if ax > zero:
        return wp.pow(ax, p)
    if p == zero:
        return type(x)(1.0)
    return zero


@wp.func
def _r_base_motion(v: Any, w: Any, literal: wp.int32, c: Any):
    w2 = w[0] * w[0] + w[1] * w[1]
    vz = wp.abs(v[2])
    if literal != 0:
        return c[_BM_SCALE] * wp.exp(-c[_BM_W_K] * w2 + c[_BM_V_K] * vz)
    return c[_BM_SCALE] * (type(vz)(1.0) - wp.exp(-(c[_BM_W_K] * w2 + c[_BM_V_K] * vz)))


@wp.kernel
def _rewards_kernel(
    coeff_value: Any,
    coeff_array: wp.array(dtype=Any),
    use_coeff_array: int,
    literal: int,
    magnet_clock: int,
    base_lin_vel: wp.array(dtype=Any),
    base_ang_vel: wp.array(dtype=Any),
    base_up: wp.array(dtype=Any),
    command: wp.array(dtype=Any),
    phase: wp.array2d(dtype=Any),
    foot_z: wp.array2d(dtype=Any),
    foot_vel: wp.array2d(dtype=Any),
    contact: wp.array2d(dtype=wp.int32),
    q: wp.array2d(dtype=Any),
    q_nominal: wp.array(dtype=Any),
    qd: wp.array2d(dtype=Any),
    qdd: wp.array2d(dtype=Any),
    tau: wp.array2d(dtype=Any),
    act: wp.array2d(dtype=Any),
    act_prev: wp.array2d(dtype=Any),
    act_prev2: wp.array2d(dtype=Any),
    magnet_act: wp.array2d(dtype=Any),
    kappa: wp.array(dtype=Any),
    smooth_on: wp.array(dtype=wp.int32),
    terms: wp.array2d(dtype=Any),
    factor: wp.array(dtype=Any),
    total: wp.array(dtype=Any),
):
    w = wp.tid()
    c = _coeff_select(coeff_value, coeff_array, use_coeff_array)
    v = base_lin_vel[w]
    om = base_ang_vel[w]
    cmd = command[w]
    k = kappa[0]
    zero = type(k)(0.0)
    one = type(k)(1.0)
    track = c[_KAPPA_TRACK_A] + c[_KAPPA_TRACK_B] * k
    reg = c[_KAPPA_REG_A] + c[_KAPPA_REG_B] * k
    standing = _is_standing(cmd)

    # per-foot terms
    sc = zero
    g = zero
    fh_sum = zero
    fs = zero
    fc = zero
    am = zero
    for i in range(4):
        ci = contact[w, i]
        swing = _in_swing(phase[w, i], standing, literal)
        pz = foot_z[w, i]
        fv = foot_vel[w, i]
        pdes = zero
        if swing != 0:
            pdes = c[_SWING_HEIGHT]
            fh_sum += (pdes - pz) * (pdes - pz)
        sc += type(k)(_sc_foot(ci, standing, literal))
        g += type(k)(_g_foot(swing, ci))
        cf = zero
        if ci != 0:
            cf = one
            fs += fv[0] * fv[0] + fv[1] * fv[1]
        else:
            fc += (pdes - pz) * (pdes - pz) * _abs_pow(fv[2], c[_FC_POWER])
        tm = cf
        if magnet_clock != 0:
            tm = one
            if swing != 0:
                tm = zero
        dm = tm - magnet_act[w, i]
        am += dm * dm

    # per-joint terms; the loop is unrolled (static count): Warp's reverse pass of a
    # dynamic loop does not restore the sums it accumulates, so d(total)/d(...) would miss them
    jp = zero
    js = zero
    ja = zero
    tq = zero
    s1 = zero
    s2 = zero
    for j in range(wp.static(NUM_JOINTS)):
        dq = q[w, j] - q_nominal[j]
        jp += dq * dq
        js += qd[w, j] * qd[w, j]
        ja += qdd[w, j] * qdd[w, j]
        tq += tau[w, j] * tau[w, j]
        d1 = act[w, j] - act_prev[w, j]
        d2 = act[w, j] - type(k)(2.0) * act_prev[w, j] + act_prev2[w, j]
        s1 += d1 * d1
        s2 += d2 * d2

    alpha_jp = c[_JP_MOVING]
    if standing != 0:
        alpha_jp = c[_JP_STANDING]
    on = zero
    if smooth_on[0] != 0:
        on = one

    r_lv = _r_lin_vel(v, cmd, track, c)
    r_av = _r_ang_vel(om, cmd, track, c)
    r_sc = c[_SC_SCALE] * sc
    r_g = c[_G_SCALE] * g
    r_fh = c[_FH_SCALE] * wp.exp(-c[_FH_K] * fh_sum)
    r_fs = reg * c[_FS_SCALE] * fs
    r_fc = c[_FC_SCALE] * fc
    r_o = c[_O_SCALE] * _tilt_angle(base_up[w])
    r_tau = reg * c[_TAU_SCALE] * tq
    r_jp = alpha_jp * jp
    r_js = c[_JS_SCALE] * js
    r_ja = c[_JA_SCALE] * ja
    r_as1 = on * c[_AS1_SCALE] * s1
    r_as2 = on * c[_AS2_SCALE] * s2
    r_bm = _r_base_motion(v, om, literal, c)
    r_am = c[_AM_SCALE] * am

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
    if literal == 0:
        pos = wp.max(pos, zero)
    pen = r_fs + r_fc + r_o + r_tau + r_jp + r_js + r_ja + r_as1 + r_as2 + r_bm + r_am
    f = wp.exp(-c[_PENALTY_K] * pen)
    factor[w] = f
    total[w] = pos * f


_VEC_ARGS = ("base_lin_vel", "base_ang_vel", "base_up", "command")
_ARR1 = ("q_nominal", "kappa", "factor", "total")
_ARR2 = (
    "phase",
    "foot_z",
    "q",
    "qd",
    "qdd",
    "tau",
    "act",
    "act_prev",
    "act_prev2",
    "magnet_act",
    "terms",
)


def _kernel_types(s: type) -> dict[str, Any]:
    types: dict[str, Any] = {
        "coeff_value": _COEFF_VEC[s],
        "coeff_array": wp.array(dtype=_COEFF_VEC[s]),
    }
    types.update({n: wp.array(dtype=_VEC3[s]) for n in _VEC_ARGS})
    types["foot_vel"] = wp.array2d(dtype=_VEC3[s])
    types.update({n: wp.array(dtype=s) for n in _ARR1})
    types.update({n: wp.array2d(dtype=s) for n in _ARR2})
    return types


_KERNEL = {s: wp.overload(_rewards_kernel, _kernel_types(s)) for s in _FLOATS}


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
    *,
    coeffs: wp.array | None = None,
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
        phase: (W, 4) gait phase phi_i [rad], any real (wrapped mod 2 pi).
        foot_z: (W, 4) foot height above the surface [m].
        foot_vel: (W, 4) vec3 foot velocity in world [m/s] (xy tangential, z normal).
        contact: (W, 4) int32 simulator contact flag (nonzero = touching).
        q, qd, qdd, tau: (W, NUM_JOINTS = 12) joint position [rad], velocity [rad/s],
            acceleration [rad/s^2], torque [N m].
        q_nominal: (12,) nominal joint pose [rad].
        act, act_prev, act_prev2: (W, 12) raw joint-target actions at t, t-1, t-2.
        magnet_act: (W, 4) raw magnet commands a_magnet.
        kappa: (1,) schedule factor kappa (device array).
        smooth_on: (1,) int32, 0 = action-smoothness terms off (device array).
        terms: (W, 16) output, columns in ``REWARD_TERMS`` order.
        factor: (W,) output, exp(-0.2 * sum of penalties).
        total: (W,) output, P * factor.
        coeffs: optional (1,) coefficient-vector array from :func:`reward_coeffs` used
            instead of ``params``' numbers (``params`` still picks the variant), for
            gradients w.r.t. the coefficients.

    Every float array is float32 (the env) or every one is float64 (vec3 arrays vec3f or
    vec3d accordingly).
    """
    if terms.shape[1] != NUM_TERMS:
        raise ValueError(f"terms must have {NUM_TERMS} columns, got {terms.shape[1]}")
    if q.shape[1] != NUM_JOINTS or q_nominal.shape[0] != NUM_JOINTS:
        raise ValueError(f"per-joint inputs must have {NUM_JOINTS} columns, got {q.shape[1]}")
    s = wp.float64 if base_lin_vel.dtype == wp.vec3d else wp.float32
    wp.launch(
        _KERNEL[s],
        dim=base_lin_vel.shape[0],
        inputs=[
            _coeff_vector(params, s),
            coeffs,
            int(coeffs is not None),
            1 if params.literal_reading else 0,
            1 if params.magnet_clock else 0,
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


@wp.kernel
def _swing_clearance_kernel(
    phase: wp.array2d[wp.float32],
    command: wp.array[wp.vec3],
    contact: wp.array2d[wp.int32],
    min_gap: wp.array2d[wp.float32],
    clearance: float,
    literal: int,
    judged: wp.array2d[wp.int32],
):
    w, leg = wp.tid()
    c = contact[w, leg]
    swing = _in_swing(phase[w, leg], _is_standing(command[w]), literal)
    if c == 0 and swing != 0 and min_gap[w, leg] <= clearance:
        c = 1
    judged[w, leg] = c


def swing_clearance_contact(
    phase: wp.array,
    command: wp.array,
    contact: wp.array,
    min_gap: wp.array,
    clearance: float,
    judged: wp.array,
    literal: bool = False,
) -> None:
    """The contact flags the reward judges when a swing must clear the surface.

    A foot in its swing window (the reward kernel's test: in the default variant none under
    the standing command) counts as touching until its lowest point is more than ``clearance`` above
    the surface; every other flag is copied. With ``clearance`` at or above the adhesion
    model's lift-off height, R_g pays for a swing only when it re-arms the foot's draw
    (``env.reward.swing_clearance``, docs/rewards.md).

    Args:
        phase: (W, 4) float32 gait phase phi_i [rad] (RR, FR, RL, FL), any real.
        command: (W,) vec3 velocity command; exactly zero = standing.
        contact: (W, 4) int32 contact flags (the adhesion model's: lowest point within the
            contact tolerance).
        min_gap: (W, 4) float32 lowest face point's height above the surface [m].
        clearance: [m] the height a swing foot's lowest point must exceed.
        judged: (W, 4) int32 output.
        literal: the literal variant's swing windows (``RewardParams.literal_reading``).
    """
    wp.launch(
        _swing_clearance_kernel,
        dim=contact.shape,
        inputs=[phase, command, contact, min_gap, float(clearance), int(literal)],
        outputs=[judged],
        device=contact.device,
    )
