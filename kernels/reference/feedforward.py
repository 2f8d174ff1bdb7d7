"""NumPy twin of ``kernels.feedforward``: static gravity compensation of the stance legs.

The stance feet (magnet commanded ON and the foot attached, i.e. held by its EPM) carry
the robot's weight in static equilibrium:
the foot forces f_i (on the robot, world frame) are the damped minimum-norm solution of

    sum_i f_i = -m g,        sum_i r_i x f_i = 0,        r_i = x_i - c

(x_i foot contact point, c whole-body COM), i.e. f = A^T (A A^T + damping I)^-1 b. Each
stance leg's hinge j (world anchor p_j, unit axis a_j) then gets

    tau_j = -(a_j x (x_i - p_j)) . f_i

(= -J^T f: the torque with which the leg pushes the surface with -f_i), clamped to
+-limit. Swing legs and worlds with no stance foot get zero.
"""

from __future__ import annotations

import numpy as np

MAGNET_ON = 0.5
"""A foot counts as stance when its magnet command is >= this (the EPM threshold)."""


def _skew(r: np.ndarray) -> np.ndarray:
    x, y, z = r
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def stance_forces(
    feet: np.ndarray, com: np.ndarray, weight: np.ndarray, stance: np.ndarray,
    damping: float = 1e-3,
) -> np.ndarray:  # fmt: skip
    """Foot forces (W, 4, 3) [N] of the static equilibrium (see the module docstring).

    ``feet``: (W, 4, 3) contact points; ``com``: (W, 3); ``weight``: (W, 3) the force the
    feet must supply (-m g); ``stance``: (W, 4) bool.
    """
    W = feet.shape[0]
    out = np.zeros((W, 4, 3))
    for w in range(W):
        legs = np.flatnonzero(stance[w])
        if len(legs) == 0:
            continue
        a = np.zeros((6, 3 * len(legs)))
        for j, i in enumerate(legs):
            a[:3, 3 * j : 3 * j + 3] = np.eye(3)
            a[3:, 3 * j : 3 * j + 3] = _skew(feet[w, i] - com[w])
        b = np.r_[weight[w], 0.0, 0.0, 0.0]
        y = np.linalg.solve(a @ a.T + damping * np.eye(6), b)
        out[w, legs] = (a.T @ y).reshape(-1, 3)
    return out


def gravity_feedforward(
    feet: np.ndarray, com: np.ndarray, weight: np.ndarray, magnet: np.ndarray,
    attached: np.ndarray, anchors: np.ndarray, axes: np.ndarray, limit: float,
    damping: float = 1e-3,
) -> np.ndarray:  # fmt: skip
    """Hinge torques (W, 12) [N m], leg-major, of the static gravity compensation.

    ``magnet``: (W, 4) commands, ``attached``: (W, 4) EPM attachment flags (stance where
    the command is >= MAGNET_ON and the foot is attached: a foot in the air or switching
    carries nothing); ``anchors``, ``axes``: (W, 12, 3) world anchor points and unit axes
    of the hinges (leg k owns hinges 3k..3k+2).
    """
    stance = (magnet >= MAGNET_ON) & (attached != 0)
    f = stance_forces(feet, com, weight, stance, damping)
    leg = np.arange(12) // 3
    lever = feet[:, leg] - anchors  # (W, 12, 3)
    tau = -np.einsum("wjk,wjk->wj", np.cross(axes, lever), f[:, leg])
    return np.clip(np.where(stance[:, leg], tau, 0.0), -limit, limit)


gravity_feedforward_ref = gravity_feedforward
"""The name ``magwarp.kernels`` exports the twin under (beside the Warp version)."""

__all__ = ["MAGNET_ON", "gravity_feedforward", "gravity_feedforward_ref", "stance_forces"]
