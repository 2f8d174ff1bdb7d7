"""Magnet-command training aids: forced release in swing windows, and a held target.

A training aid (``env.exploration.forced_release``; ``magwarp eval`` never uses it). In the
worlds it marks, the magnet command that reaches the adhesion model is 0 while the leg is in
its clock swing window and the policy's own command otherwise, so PPO meets the three-leg
stance that its exploration noise alone never reaches on the wall (docs/results.md). The
reward still judges the policy's command.

``hold_for_support`` edits the learner's magnet target (``env.observations.
magnet_target_hold``): a swing leg's target stays ON while fewer than ``min_support`` of
the other legs are attached, so a failed draw makes the gait wait instead of leaving the
robot on two feet. ``hold_swing_for_support`` applies the same wait to the reward's gait
terms (``env.reward.swing_hold``): it hands the reward kernel a phase in which such a leg is
in stance (half a cycle on), so R_g and R_fh ask it to stay down instead of lifting off.

Twins: ``magwarp.kernels.reference.magnets.forced_release_ref``, ``hold_for_support_ref``
and ``hold_swing_for_support_ref``.
"""

from __future__ import annotations

import warp as wp

from .observations import _in_swing_window, _leg_phase
from .reference.observations import GAIT_PERIOD
from .rewards import _in_swing

__all__ = ["forced_release", "hold_for_support", "hold_swing_for_support"]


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


@wp.kernel
def _hold_for_support_kernel(
    target: wp.array2d[wp.float32],
    support: wp.array2d[wp.int32],
    min_support: int,
    held: wp.array2d[wp.float32],
):
    w, leg = wp.tid()
    t = target[w, leg]
    if t < 0.5:
        n = wp.int32(0)
        for j in range(4):
            if j != leg and support[w, j] != 0:
                n += 1
        if n < min_support:
            t = 1.0
    held[w, leg] = t


def hold_for_support(
    target: wp.array,
    support: wp.array,
    held: wp.array,
    min_support: int = 3,
) -> None:
    """A magnet target whose OFF entries turn ON while the other legs give too little support.

    Args:
        target: (W, 4) float32 magnet target (RR, FR, RL, FL): 1 = ON, 0 = OFF (swing).
        support: (W, 4) int32, non-zero = that leg's foot is attached.
        held: (W, 4) float32 output; may be ``target`` itself (each entry reads only its own
            target and the support row).
        min_support: how many of the other three legs must be attached for an OFF to stand.
    """
    wp.launch(
        _hold_for_support_kernel,
        dim=target.shape,
        inputs=[target, support, int(min_support)],
        outputs=[held],
        device=target.device,
    )


@wp.kernel
def _hold_swing_kernel(
    phase: wp.array2d[wp.float32],
    support: wp.array2d[wp.int32],
    min_support: int,
    held: wp.array2d[wp.float32],
):
    w, leg = wp.tid()
    phi = phase[w, leg]
    if _in_swing(phi, 0, 0) != 0:
        n = wp.int32(0)
        for j in range(4):
            if j != leg and support[w, j] != 0:
                n += 1
        if n < min_support:
            phi = phi + wp.float32(3.14159265358979)
    held[w, leg] = phi


def hold_swing_for_support(
    phase: wp.array,
    support: wp.array,
    held: wp.array,
    min_support: int = 3,
) -> None:
    """The gait phase as the reward should judge it while support is missing.

    A leg in its swing window (phase mod 2 pi in (0, pi/2), the reward kernel's test) whose
    other three legs have fewer than ``min_support`` feet attached gets its phase moved on
    by pi, into stance; every other entry is copied.

    Args:
        phase: (W, 4) float32 gait phase phi_i [rad] (RR, FR, RL, FL), any real.
        support: (W, 4) int32, non-zero = that leg's foot is attached.
        held: (W, 4) float32 output; may be ``phase`` itself.
        min_support: how many of the other three legs must be attached for a swing to stand.
    """
    wp.launch(
        _hold_swing_kernel,
        dim=phase.shape,
        inputs=[phase, support, int(min_support)],
        outputs=[held],
        device=phase.device,
    )
