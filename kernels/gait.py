"""The gait time that drives the clock: the episode time, or that with a failed foot first.

``advance_gait_time`` moves each world's gait time on by one control step. With
``failed_first`` (``env.sim.failed_foot_swings_next``) it also looks, at each swing
window's start and at an episode's first step, for a foot whose last draw failed and that
has not lifted off since (it gives no force until it steps again, DESIGN.md section 3). If
one is found and it is not the foot whose window is opening, the gait time jumps forward
by whole quarter-cycles to that foot's window, so the robot replaces the failed foot before
it lifts a held one. Without ``failed_first`` the gait time is the episode time, bit for
bit (the same float32 additions), so the clock is the paper's phi_i = 2 pi t / T + ...

Twin: ``magwarp.kernels.reference.gait.advance_gait_time_ref``.
"""

from __future__ import annotations

import warp as wp

from .observations import _in_swing_window, _leg_phase
from .reference.gait import EDGE_NUDGE
from .reference.observations import GAIT_PERIOD

__all__ = ["advance_gait_time", "swing_lift_targets"]

_EDGE_NUDGE = wp.constant(EDGE_NUDGE)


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
    gait_time[w] = t


def advance_gait_time(
    gait_time: wp.array,
    dt: float,
    draw_ok: wp.array,
    armed: wp.array,
    failed_first: bool,
    period: float = GAIT_PERIOD,
) -> None:
    """Advance the gait time by one control step, in place; see the module docstring.

    Args:
        gait_time: (W,) float32 gait time [s]; 0 at an episode's start (in/out).
        dt: control step [s].
        draw_ok: (W, 4) int32, the foot's last draw succeeded (adhesion state).
        armed: (W, 4) int32, the foot has lifted off since its last draw (adhesion state).
        failed_first: jump to a failed foot's swing window at a window's start.
        period: gait period T [s].
    """
    wp.launch(
        _advance_gait_time_kernel,
        dim=gait_time.shape[0],
        inputs=[float(dt), draw_ok, armed, int(bool(failed_first)), float(period)],
        outputs=[gait_time],
        device=gait_time.device,
    )


@wp.kernel
def _swing_lift_kernel(
    gait_time: wp.array[wp.float32],
    command: wp.array[wp.vec3],
    ep_time: wp.array[wp.float32],
    settle_time: float,
    lift_dq: wp.array[wp.float32],
    height: float,
    period: float,
    target: wp.array2d[wp.float32],
):
    w, k = wp.tid()
    leg = k // 3
    cmd = command[w]
    if cmd[0] == 0.0 and cmd[1] == 0.0 and cmd[2] == 0.0:
        return
    if ep_time[w] < settle_time:
        return
    # the clock's own phase and swing window (kernels.observations)
    ph = _leg_phase(gait_time[w], period, leg)
    if _in_swing_window(ph) != 0:
        u = ph / (0.5 * wp.pi)
        target[w, k] = target[w, k] + height * wp.sin(wp.pi * u) * lift_dq[k]


def swing_lift_targets(
    gait_time: wp.array,
    command: wp.array,
    ep_time: wp.array,
    settle_time: float,
    lift_dq: wp.array,
    height: float,
    target: wp.array,
    period: float = GAIT_PERIOD,
) -> None:
    """Add the clock's swing lift to the joint targets, in place (``env.sim.swing_lift``).

    In leg i's swing window (the clock's phase in (0, pi/2)) its three targets move by
    ``height * sin(pi u) * lift_dq[3i:3i+3]``, u in (0, 1) the window's progress: with
    ``lift_dq`` the joint motion per metre of ankle lift along the base's z (the surface
    normal), computed at the nominal pose, the foot rises about ``height`` at mid-swing.
    A world with a zero (standing) command, or in the settle steps (``ep_time <
    settle_time``), gets no lift.

    Args:
        gait_time: (W,) float32 gait time [s] at the step's start.
        command: (W,) vec3 velocity command (vx, vy, wz).
        ep_time: (W,) float32 episode time [s] at the step's start.
        settle_time: no lift while ``ep_time`` is below it [s].
        lift_dq: (12,) float32 joint motion per metre of lift [rad/m], leg-major.
        height: peak lift [m].
        target: (W, 12) float32 joint targets [rad] (in/out).
        period: gait period T [s].
    """
    wp.launch(
        _swing_lift_kernel,
        dim=target.shape,
        inputs=[gait_time, command, ep_time, float(settle_time), lift_dq, float(height),
                float(period)],
        outputs=[target],
        device=target.device,
    )  # fmt: skip
