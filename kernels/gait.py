"""The gait time that drives the clock: the episode time, or that with a failed foot first.

``advance_gait_time`` moves each world's gait time on by one control step. With
``failed_first`` (``env.sim.failed_foot_swings_next``) it also looks, at each swing
window's start and at an episode's first step, for a foot whose last draw failed and that
has not lifted off since (it gives no force until it steps again, DESIGN.md section 3). If
one is found and it is not the foot whose window is opening, the gait time jumps forward
by whole quarter-cycles to that foot's window, so the robot replaces the failed foot before
it lifts a held one. With ``wait_touchdown`` (``env.sim.swing_waits_for_touchdown``) a step
that would open a leg's swing window while another foot is still in the air (lifted off
and not yet touched down) leaves the gait time where it was, so the clock holds at the end
of the current window until that foot lands. Without either rule the gait time is the
episode time, bit for bit (the same float32 additions), so the clock is the paper's
phi_i = 2 pi t / T + ...

Twin: ``magwarp.kernels.reference.gait.advance_gait_time_ref``.
"""

from __future__ import annotations

import warp as wp

from .observations import _in_swing_window, _leg_phase
from .reference.gait import EDGE_NUDGE, STANCE_FRACTION
from .reference.observations import GAIT_PERIOD

__all__ = ["advance_gait_time", "stride_offsets", "stride_targets", "swing_lift_targets"]

_EDGE_NUDGE = wp.constant(EDGE_NUDGE)
_STANCE_FRACTION = wp.constant(STANCE_FRACTION)


@wp.func
def _swing_window(t: float, period: float) -> int:
    frac = t / period
    frac = frac - wp.floor(frac)
    return wp.min(int(frac * 4.0), 3)


@wp.kernel
def _advance_gait_time_kernel(
    dt: float,
    draw_ok: wp.array2d[wp.int32],
    armed: wp.array2d[wp.int32],
    failed_first: int,
    wait_touchdown: int,
    period: float,
    gait_time: wp.array[wp.float32],
):
    w = wp.tid()
    t_old = gait_time[w]
    t = t_old + dt
    if failed_first != 0:
        k_old = _swing_window(t_old, period)
        k = _swing_window(t, period)
        if k != k_old or t_old == 0.0:
            best = int(4)  # noqa: RUF046, UP018 (a dynamic Warp variable, reassigned in the loop)
            for leg in range(4):
                if draw_ok[w, leg] == 0 and armed[w, leg] == 0:
                    ahead = (3 - leg - k + 8) % 4
                    best = wp.min(best, ahead)
            if best > 0 and best < 4:
                t = t + float(best) * (0.25 * period)
                if _swing_window(t, period) != (k + best) % 4:
                    t = t + _EDGE_NUDGE * period
    if wait_touchdown != 0 and t_old != 0.0:
        k_new = _swing_window(t, period)
        if k_new != _swing_window(t_old, period):
            swing_leg = (3 - k_new + 4) % 4
            for leg in range(4):
                if leg != swing_leg and armed[w, leg] != 0:
                    t = t_old  # a foot is still in the air: the next swing waits for it
    gait_time[w] = t


def advance_gait_time(
    gait_time: wp.array,
    dt: float,
    draw_ok: wp.array,
    armed: wp.array,
    failed_first: bool,
    period: float = GAIT_PERIOD,
    wait_touchdown: bool = False,
) -> None:
    """Advance the gait time by one control step, in place; see the module docstring.

    Args:
        gait_time: (W,) float32 gait time [s]; 0 at an episode's start (in/out).
        dt: control step [s].
        draw_ok: (W, 4) int32, the foot's last draw succeeded (adhesion state).
        armed: (W, 4) int32, the foot has lifted off since its last draw (adhesion state).
        failed_first: jump to a failed foot's swing window at a window's start.
        period: gait period T [s].
        wait_touchdown: hold the gait time rather than open a swing window while a foot
            other than the window's own is ``armed`` (in the air since its lift-off).
    """
    wp.launch(
        _advance_gait_time_kernel,
        dim=gait_time.shape[0],
        inputs=[float(dt), draw_ok, armed, int(bool(failed_first)), int(bool(wait_touchdown)),
                float(period)],
        outputs=[gait_time],
        device=gait_time.device,
    )


@wp.func
def _prior_live(cmd: wp.vec3, t: float, settle_time: float) -> int:
    # the swing priors act under a moving command, after the settle steps
    if cmd[0] == 0.0 and cmd[1] == 0.0 and cmd[2] == 0.0:
        return 0
    if t < settle_time:
        return 0
    return 1


@wp.func
def _lift_profile(ph: float, height: float, press: float) -> float:
    # the ankle's lift along the surface normal at the clock phase ph [m]: the swing's bump,
    # less a press that deepens over the window's second half and lets go over the first
    # quarter-cycle of stance
    z = float(0.0)  # noqa: UP018 (a dynamic Warp variable, reassigned below)
    if _in_swing_window(ph) != 0:
        u = ph / (0.5 * wp.pi)
        z = height * wp.sin(wp.pi * u)
        if press > 0.0 and u > 0.5:
            s = wp.sin(wp.pi * (u - 0.5))
            z = z - press * s * s
    elif press > 0.0 and ph >= 0.5 * wp.pi and ph < wp.pi:
        c = wp.cos(0.5 * wp.pi * (ph / (0.5 * wp.pi) - 1.0))
        z = -press * c * c
    return z


@wp.kernel
def _swing_lift_kernel(
    gait_time: wp.array[wp.float32],
    command: wp.array[wp.vec3],
    ep_time: wp.array[wp.float32],
    settle_time: float,
    lift_dq: wp.array[wp.float32],
    height: float,
    press: float,
    period: float,
    target: wp.array2d[wp.float32],
):
    w, k = wp.tid()
    leg = k // 3
    if _prior_live(command[w], ep_time[w], settle_time) == 0:
        return
    # the clock's own phase and swing window (kernels.observations)
    ph = _leg_phase(gait_time[w], period, leg)
    z = _lift_profile(ph, height, press)
    if z != 0.0:
        target[w, k] = target[w, k] + z * lift_dq[k]


def swing_lift_targets(
    gait_time: wp.array,
    command: wp.array,
    ep_time: wp.array,
    settle_time: float,
    lift_dq: wp.array,
    height: float,
    target: wp.array,
    period: float = GAIT_PERIOD,
    press: float = 0.0,
) -> None:
    """Add the clock's swing lift to the joint targets, in place (``env.sim.swing_lift``).

    In leg i's swing window (the clock's phase in (0, pi/2)) its three targets move by
    ``height * sin(pi u) * lift_dq[3i:3i+3]``, u in (0, 1) the window's progress: with
    ``lift_dq`` the joint motion per metre of ankle lift along the base's z (the surface
    normal), computed at the nominal pose, the foot rises about ``height`` at mid-swing.
    With ``press`` (``env.sim.touchdown_press``) the ankle also aims below the surface
    around its touchdown: ``press * sin^2(pi (u - 1/2))`` deeper over the window's second
    half, then ``press * cos^2(pi v / 2)`` over the first quarter-cycle of stance (v in
    [0, 1) its progress), so the landing leg pushes a foot that touched on its rim flat.
    A world with a zero (standing) command, or in the settle steps (``ep_time <
    settle_time``), gets neither.

    Args:
        gait_time: (W,) float32 gait time [s] at the step's start.
        command: (W,) vec3 velocity command (vx, vy, wz).
        ep_time: (W,) float32 episode time [s] at the step's start.
        settle_time: no lift while ``ep_time`` is below it [s].
        lift_dq: (12,) float32 joint motion per metre of lift [rad/m], leg-major.
        height: peak lift [m].
        target: (W, 12) float32 joint targets [rad] (in/out).
        period: gait period T [s].
        press: touchdown press depth [m] (0: none).
    """
    wp.launch(
        _swing_lift_kernel,
        dim=target.shape,
        inputs=[gait_time, command, ep_time, float(settle_time), lift_dq, float(height),
                float(press), float(period)],
        outputs=[target],
        device=target.device,
    )  # fmt: skip


@wp.func
def _wrap_angle(a: float) -> float:
    return a - 2.0 * wp.pi * wp.floor((a + wp.pi) / (2.0 * wp.pi))


@wp.func
def _leg_ik(p: wp.vec3, hip: wp.vec3, yd: float, l1: float, l2: float, knee_sign: float) -> wp.vec3:
    # the closed form of kernels.reference.gait.leg_ik (yd = side * offset)
    d = p - hip
    z2 = -wp.sqrt(wp.max(d[1] * d[1] + d[2] * d[2] - yd * yd, 1.0e-8))
    a = _wrap_angle(wp.atan2(d[2], d[1]) - wp.atan2(z2, yd))
    c = (d[0] * d[0] + z2 * z2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    k = knee_sign * wp.acos(wp.clamp(c, -1.0, 1.0))
    f = wp.atan2(-d[0], -z2) - wp.atan2(l2 * wp.sin(k), l1 + l2 * wp.cos(k))
    return wp.vec3(a, f, k)


@wp.func
def _stride_offset(
    cmd: wp.vec3,
    r: wp.vec3,
    t: float,
    settle_time: float,
    half_stride: float,
    period: float,
    gait_t: float,
    leg: int,
) -> wp.vec3:
    # the ankle's offset from its nominal place in the base's xy plane (z = 0); the caller
    # has checked the command and the settle time
    # half the distance the base covers over a stance, at this ankle: (v + wz x r) Ts / 2
    half = 0.5 * _STANCE_FRACTION * period
    ax = (cmd[0] - cmd[2] * r[1]) * half
    ay = (cmd[1] + cmd[2] * r[0]) * half
    n = wp.sqrt(ax * ax + ay * ay)
    scale = wp.min(1.0, half_stride / wp.max(n, 1.0e-12))
    scale = scale * wp.clamp((t - settle_time) / period, 0.0, 1.0)
    ph = _leg_phase(gait_t, period, leg)
    c = float(1.0)  # noqa: UP018 (a dynamic Warp variable, reassigned below)
    if _in_swing_window(ph) != 0:
        c = -wp.cos(2.0 * ph)  # -1 at lift-off, +1 at touchdown
    elif ph >= 0.5 * wp.pi:
        c = 1.0 - 2.0 * (ph - 0.5 * wp.pi) / (2.0 * wp.pi * _STANCE_FRACTION)
    else:
        c = -1.0  # phase 0: the stance's end
    return wp.vec3(c * scale * ax, c * scale * ay, 0.0)


@wp.kernel
def _stride_kernel(
    gait_time: wp.array[wp.float32],
    command: wp.array[wp.vec3],
    ep_time: wp.array[wp.float32],
    settle_time: float,
    hip: wp.array[wp.vec3],
    foot: wp.array[wp.vec3],
    side: wp.array[wp.float32],
    offset: float,
    thigh: float,
    shank: float,
    knee_sign: float,
    half_stride: float,
    period: float,
    target: wp.array2d[wp.float32],
):
    w, leg = wp.tid()
    cmd = command[w]
    t = ep_time[w]
    if _prior_live(cmd, t, settle_time) == 0:
        return
    r = foot[leg]
    p = r + _stride_offset(cmd, r, t, settle_time, half_stride, period, gait_time[w], leg)
    yd = side[leg] * offset
    q = _leg_ik(p, hip[leg], yd, thigh, shank, knee_sign)
    dq = q - _leg_ik(r, hip[leg], yd, thigh, shank, knee_sign)
    dq = wp.vec3(_wrap_angle(dq[0]), dq[1], dq[2])
    for j in range(3):
        target[w, 3 * leg + j] = target[w, 3 * leg + j] + dq[j]


@wp.kernel
def _stride_offsets_kernel(
    gait_time: wp.array[wp.float32],
    command: wp.array[wp.vec3],
    ep_time: wp.array[wp.float32],
    settle_time: float,
    foot: wp.array[wp.vec3],
    half_stride: float,
    period: float,
    out: wp.array2d[wp.vec3],
):
    w, leg = wp.tid()
    cmd = command[w]
    t = ep_time[w]
    o = wp.vec3(0.0, 0.0, 0.0)
    if _prior_live(cmd, t, settle_time) != 0:
        o = _stride_offset(cmd, foot[leg], t, settle_time, half_stride, period, gait_time[w], leg)
    out[w, leg] = o


def stride_offsets(
    gait_time: wp.array,
    command: wp.array,
    ep_time: wp.array,
    settle_time: float,
    foot: wp.array,
    half_stride: float,
    out: wp.array,
    period: float = GAIT_PERIOD,
) -> None:
    """The stride's ankle offsets from the nominal ankles, (W, 4) vec3 in the base frame
    (z = 0) [m], written to ``out``: where :func:`stride_targets` puts each ankle. Arguments
    as there.

    Twin: ``magwarp.kernels.reference.gait.stride_offset_ref`` (its x, y).
    """
    wp.launch(
        _stride_offsets_kernel,
        dim=out.shape,
        inputs=[gait_time, command, ep_time, float(settle_time), foot, float(half_stride),
                float(period)],
        outputs=[out],
        device=out.device,
    )  # fmt: skip


def stride_targets(
    gait_time: wp.array,
    command: wp.array,
    ep_time: wp.array,
    settle_time: float,
    hip: wp.array,
    foot: wp.array,
    side: wp.array,
    dims: tuple[float, float, float, float],
    half_stride: float,
    target: wp.array,
    period: float = GAIT_PERIOD,
) -> None:
    """Add the clock's stride to the joint targets, in place (``env.sim.swing_stride``).

    Each ankle follows, in the base's xy plane, the path a crawl at the commanded velocity
    needs: over its stance (three quarters of the cycle) it moves back, relative to the
    base, by the distance the base covers at that ankle, ``(v + wz x r) * 0.75 T``, and
    over its swing window forward again (a half cosine). The half-stride is capped at
    ``half_stride`` [m] by norm, and ramps in over the period after the settle steps. The
    joint offsets are the exact inverse kinematics of the moved ankle less those of the
    nominal one. A world with a zero command, or in the settle steps, gets none.

    Args:
        gait_time: (W,) float32 gait time [s] at the step's start.
        command: (W,) vec3 velocity command (vx, vy, wz).
        ep_time: (W,) float32 episode time [s] at the step's start.
        settle_time: no stride while ``ep_time`` is below it [s].
        hip: (4,) vec3 abduction joints in the base frame [m].
        foot: (4,) vec3 nominal ankle positions in the base frame [m].
        side: (4,) float32 +1 left leg, -1 right leg.
        dims: (offset, thigh, shank, knee_sign): abduction-to-flexion offset, link
            lengths [m] and the knee's branch.
        half_stride: the largest half-stride [m].
        target: (W, 12) float32 joint targets [rad] (in/out).
        period: gait period T [s].
    """
    offset, thigh, shank, knee_sign = (float(v) for v in dims)
    wp.launch(
        _stride_kernel,
        dim=(target.shape[0], 4),
        inputs=[gait_time, command, ep_time, float(settle_time), hip, foot, side, offset, thigh,
                shank, knee_sign, float(half_stride), float(period)],
        outputs=[target],
        device=target.device,
    )  # fmt: skip
