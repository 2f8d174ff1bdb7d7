"""Crawl gait of the MPC baseline, timed by the env's gait clock (DESIGN.md section 1).

Leg i (RR, FR, RL, FL = 0..3) has phase fraction ``frac_i(t) = (t / T + (i + 1) / 4) mod 1``
(phi_i = 2 pi frac_i) with T = 1.2 s and is in swing while ``0 < frac_i < 1/4``: one leg at a
time, in the order FL, RL, FR, RR, 0.3 s each. :func:`env_swing` reproduces the env's
float32 clock bit for bit (``magwarp.kernels.observations.gait_clock``), so the MPC's
schedule for the coming control step is the swing flag the env will report after it.

Swing feet follow a minimum-jerk path to a point above the foothold, then descend onto it
(:func:`swing_position`); footholds are
Raibert's: the hip's neutral point at touchdown, plus half a stance of commanded motion,
plus a velocity-error feedback term.
"""

from __future__ import annotations

import numpy as np
import torch

from magwarp.control.kinematics import rot_z
from magwarp.kernels.reference.magnets import clock_swing_f32
from magwarp.kernels.reference.observations import GAIT_PERIOD

SWING_FRACTION = 0.25
"""Fraction of the period a leg swings (phi in (0, pi/2))."""
LEG_OFFSET = np.array([0.25, 0.5, 0.75, 1.0])
"""(i + 1) / 4 per leg."""


def env_swing(ep_time: torch.Tensor, period: float = GAIT_PERIOD) -> torch.Tensor:
    """(W, 4) bool swing flags of the env's clock at times ``ep_time`` (W,) float32 [s].

    The same float32 operations as the env's ``_leg_phase``
    (``magwarp.kernels.reference.magnets.clock_swing_f32``): ``frac = t / T + (i + 1) * 0.25``,
    wrapped with ``floor``, ``phi = 2 pi frac``, swing iff ``0 < phi < pi / 2``.
    """
    t = ep_time.detach().to("cpu", torch.float32).numpy()
    return torch.from_numpy(clock_swing_f32(t, period)).to(ep_time.device)


BOUNDARY_TOL = 1e-6
"""Phase fractions this close to a swing boundary are snapped onto it."""


def phase_fraction(t: np.ndarray, period: float = GAIT_PERIOD) -> np.ndarray:
    """(..., 4) phase fractions in [0, 1) of every leg at times ``t`` (...) [s] (float64).

    Fractions within :data:`BOUNDARY_TOL` of a window boundary (0 or 1/4) are snapped onto
    it, so a time that is a boundary in exact arithmetic (a multiple of T/4) counts as
    stance, as the env's open swing interval does, instead of depending on rounding.
    """
    frac = np.asarray(t, dtype=np.float64)[..., None] / period + LEG_OFFSET
    frac = frac - np.floor(frac)
    frac = np.where(np.abs(frac - SWING_FRACTION) < BOUNDARY_TOL, SWING_FRACTION, frac)
    return np.where((frac < BOUNDARY_TOL) | (frac > 1.0 - BOUNDARY_TOL), 0.0, frac)


def swing_mask(t: np.ndarray, period: float = GAIT_PERIOD) -> np.ndarray:
    """(..., 4) bool: leg in swing at time ``t`` (float64 twin of :func:`env_swing`)."""
    frac = phase_fraction(t, period)
    return (frac > 0.0) & (frac < SWING_FRACTION)


def swing_progress(t: np.ndarray, period: float = GAIT_PERIOD) -> np.ndarray:
    """(..., 4) swing progress in [0, 1]: frac / (1/4) inside the swing window, 1 in the
    first half of the stance after it (touched down), 0 in the second half (about to lift).
    """
    frac = phase_fraction(t, period)
    s = np.minimum(frac / SWING_FRACTION, 1.0)
    return np.where(frac > 0.5 + 0.5 * SWING_FRACTION, 0.0, s)


def time_to_touchdown(t: np.ndarray, period: float = GAIT_PERIOD) -> np.ndarray:
    """(..., 4) seconds until each leg's next touchdown (end of its swing window)."""
    frac = phase_fraction(t, period)
    return np.mod(SWING_FRACTION - frac, 1.0) * period


def since_touchdown(t: np.ndarray, period: float = GAIT_PERIOD) -> np.ndarray:
    """(..., 4) seconds since each leg's last scheduled touchdown (a full period in swing)."""
    frac = phase_fraction(t, period)
    return np.where(frac >= SWING_FRACTION, (frac - SWING_FRACTION) * period, period)


def min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 10 u^3 - 15 u^4 + 6 u^5 on [0, 1] (zero velocity and acceleration
    at both ends, so the passive ankle is not kicked at lift-off or at the end)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def swing_position(
    p0: np.ndarray, p1: np.ndarray, s: np.ndarray, height: float, hover: float, s_xy: float
) -> np.ndarray:
    """Point of the swing trajectory from ``p0`` to ``p1`` (..., 3) at progress ``s`` (...).

    Up to ``s_xy`` the foot moves to a point ``hover`` [m] above ``p1`` along a
    minimum-jerk blend (a quintic Bezier) with an extra lift of ``height`` [m] peaking
    half-way (``16 u^2 (1 - u)^2``); after it, it descends straight onto ``p1`` at constant
    speed, so a foot that meets the surface early (tilted on its passive ankle, rim first)
    is pressed down gently instead of being driven into it.
    """
    s = np.asarray(s, dtype=np.float64)[..., None]
    u = np.clip(s / s_xy, 0.0, 1.0)
    up = np.array([0.0, 0.0, 1.0])
    above = p1 + hover * up
    p = p0 + (above - p0) * min_jerk(u) + (16.0 * height * (u * (1.0 - u)) ** 2) * up
    d = np.clip((s - s_xy) / (1.0 - s_xy), 0.0, 1.0)
    return np.where(s > s_xy, above - hover * d * up, p)


def raibert_foothold(
    base_td: np.ndarray,
    yaw_td: np.ndarray,
    neutral_b: np.ndarray,
    v_ref_w: np.ndarray,
    v_w: np.ndarray,
    wz: np.ndarray,
    stance_time: float,
    k_v: float,
    max_offset: float,
    fraction: float = 1.0,
    shift_w: np.ndarray | None = None,
) -> np.ndarray:
    """Footholds (W, 4, 3) in the surface frame (z as ``base_td``'s; the caller sets it).

    ``base_td`` (W, 4, 3) and ``yaw_td`` (W, 4): predicted base position and heading at each
    leg's touchdown; ``neutral_b`` (4, 3): the neutral ankle positions in the base frame;
    ``v_ref_w``, ``v_w`` (W, 3): commanded and measured velocity; ``wz`` (W,): commanded
    yaw rate. Raibert's rule in the base frame at touchdown: the neutral point, plus
    ``fraction`` of half a stance of commanded motion (``v T/2`` and the neutral point
    turned by ``wz T/2``), plus ``k_v (v - v_ref)``, plus ``shift_w`` (W, 3) (surface
    frame); the offset from the neutral point is clipped to ``max_offset`` [m]: the
    passive ankle keeps a swinging foot aligned with its shank, so a foot placed far from
    neutral lands tilted (docs/mpc.md).
    """
    rz = rot_z(yaw_td)  # (W, 4, 3, 3)
    lin = fraction * 0.5 * stance_time * v_ref_w + k_v * (v_w - v_ref_w)  # (W, 3)
    if shift_w is not None:
        lin = lin + shift_w
    off = np.einsum("wfji,wj->wfi", rz, lin)
    turn = rot_z(fraction * 0.5 * stance_time * wz)
    off = off + np.einsum("wij,fj->wfi", turn, neutral_b) - neutral_b
    off[..., 2] = 0.0
    n = np.linalg.norm(off, axis=-1, keepdims=True)
    off = off * np.minimum(1.0, max_offset / np.maximum(n, 1e-12))
    return base_td + np.einsum("wfij,wfj->wfi", rz, neutral_b + off)


def stride_scale(
    cmd: np.ndarray, neutral_b: np.ndarray, stance_time: float, max_travel: float
) -> np.ndarray:
    """(W,) factor <= 1 for commands (W, 3) [vx, vy, wz] so that no foot travels more than
    ``max_travel`` [m] relative to the base during a stance (the legs' reach)."""
    v = cmd[:, None, :2]
    w = cmd[:, None, 2:3]
    r = neutral_b[None, :, :2]
    u = v + w * np.stack([-r[..., 1], r[..., 0]], axis=-1)  # v + w x r, planar
    travel = stance_time * np.linalg.norm(u, axis=-1).max(axis=1)
    return np.minimum(1.0, max_travel / np.maximum(travel, 1e-12))
