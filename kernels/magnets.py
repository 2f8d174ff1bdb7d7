"""Forced magnet release: the gait clock switches a leg's EPM off in its swing window.

A training aid (``env.exploration.forced_release``; ``magwarp eval`` never uses it). In the
worlds it marks, the magnet command that reaches the adhesion model is 0 while the leg is in
its clock swing window and the policy's own command otherwise, so PPO meets the three-leg
stance that its exploration noise alone never reaches on the wall (docs/results.md). The
reward still judges the policy's command.

Twin: ``magwarp.kernels.reference.magnets.forced_release_ref``.
"""

from __future__ import annotations

import warp as wp

from .observations import _in_swing_window, _leg_phase
from .reference.observations import GAIT_PERIOD

__all__ = ["forced_release"]


@wp.kernel
def _forced_release_kernel(
    magnet: wp.array2d[wp.float32],
    ep_time: wp.array[wp.float32],
    lead: float,
    command: wp.array[wp.vec3],
    forced: wp.array[wp.int32],
    period: float,
    magnet_applied: wp.array2d[wp.float32],
):
    w, leg = wp.tid()
    m = magnet[w, leg]
    cmd = command[w]
    standing = cmd[0] == 0.0 and cmd[1] == 0.0 and cmd[2] == 0.0
    swing = _in_swing_window(_leg_phase(ep_time[w] + lead, period, leg))
    if forced[w] != 0 and not standing and swing != 0:
        m = 0.0
    magnet_applied[w, leg] = m


def forced_release(
    magnet: wp.array,
    ep_time: wp.array,
    lead: float,
    command: wp.array,
    forced: wp.array,
    magnet_applied: wp.array,
    period: float = GAIT_PERIOD,
) -> None:
    """Magnet commands with the clock's swing windows switched off in the forced worlds.

    Args:
        magnet: (W, 4) float32 magnet commands (RR, FR, RL, FL) of the policy.
        ep_time: (W,) float32 episode time [s] at the start of the control step.
        lead: [s] added to ``ep_time`` before the clock is read (the env passes one control
            step, so the window is the one the step's reward judges).
        command: (W,) vec3 velocity command; a standing command (exactly zero) has no swing.
        forced: (W,) int32, non-zero = this world's swing windows are forced off.
        magnet_applied: (W, 4) float32 output, what the adhesion model receives.
        period: gait period T [s].
    """
    wp.launch(
        _forced_release_kernel,
        dim=magnet.shape,
        inputs=[magnet, ep_time, float(lead), command, forced, float(period)],
        outputs=[magnet_applied],
        device=magnet.device,
    )
