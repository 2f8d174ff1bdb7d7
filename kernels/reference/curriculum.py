"""NumPy twin of the training curriculum (see docs/curriculum.md).

Per training iteration t (PPO iteration, integer): the gravity tilt theta(t), the
attachment probability Prob_attach(t), the reward scheduling factor kappa(t) and the
on/off switches of the adhesion forces and the action-smoothness terms. Every function
is vectorised over ``t`` (scalar in -> Python scalar out, array in -> ndarray out).
Imports NumPy and the standard library only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CurriculumSchedule:
    """Breakpoints of the paper's three-phase curriculum (defaults: the paper's numbers).

    Phase 1 (t <= flat_end): floor, adhesion forces disabled. Phase 2: theta ramps from 0
    to theta_max over ``theta_ramp`` iterations. Phase 3: Prob_attach ramps from 1 to
    ``p_final`` over ``p_ramp`` iterations starting at ``p_start``.
    ``curriculum=False`` is the paper's "w/o curriculum" ablation (theta = theta_max,
    adhesion and smoothness on from t = 0, same p and kappa schedules);
    ``probabilistic=False`` is "w/o probabilistic adhesion" (Prob_attach = 1 always).
    ``flat_adhesion=True`` keeps the adhesion forces on in phase 1 as well (the floor with the
    magnets pulling; not the paper's curriculum), so a flat stage meets the pull of its own
    magnet commands before the wall.
    """

    flat_end: int = 1200
    theta_ramp: int = 20000
    p_start: int = 21200
    p_ramp: int = 13800
    p_final: float = 0.85
    kappa_base: float = 0.99975
    kappa_start: int = 1200
    smooth_start: int = 1000
    theta_max: float = math.pi / 2
    curriculum: bool = True
    probabilistic: bool = True
    flat_adhesion: bool = False


def _out(x: np.ndarray):
    return x.item() if x.ndim == 0 else x


def theta_schedule(t, s: CurriculumSchedule):
    """Gravity tilt [rad]: min(theta_max, max(0, theta_max (t - flat_end) / theta_ramp))."""
    t = np.asarray(t, dtype=np.float64)
    if not s.curriculum:
        return _out(np.full(t.shape, s.theta_max))
    ramp = max(s.theta_ramp, 1)
    th = np.minimum(s.theta_max, np.maximum(0.0, s.theta_max * (t - s.flat_end) / ramp))
    return _out(th)


def prob_attach_schedule(t, s: CurriculumSchedule):
    """Prob_attach: 1 - (1 - p_final) min(max(t - p_start, 0), p_ramp) / p_ramp (1 if off)."""
    t = np.asarray(t, dtype=np.float64)
    if not s.probabilistic:
        return _out(np.ones(t.shape))
    ramp = max(s.p_ramp, 1)
    frac = np.minimum(np.maximum(t - s.p_start, 0.0), ramp) / ramp
    return _out(1.0 - (1.0 - s.p_final) * frac)


def kappa_schedule(t, s: CurriculumSchedule):
    """Reward scheduling factor kappa = kappa_base ** max(t - kappa_start, 0)."""
    t = np.asarray(t, dtype=np.float64)
    return _out(np.power(s.kappa_base, np.maximum(t - s.kappa_start, 0.0)))


def adhesion_enabled(t, s: CurriculumSchedule):
    """1 where adhesion forces are applied: t > flat_end (always 1 without curriculum or with
    ``flat_adhesion``)."""
    t = np.asarray(t)
    if not s.curriculum or s.flat_adhesion:
        return _out(np.ones(t.shape, dtype=np.int32))
    return _out((t > s.flat_end).astype(np.int32))


def smoothness_enabled(t, s: CurriculumSchedule):
    """1 where the action-smoothness terms are on: t >= smooth_start (always without curriculum)."""
    t = np.asarray(t)
    if not s.curriculum:
        return _out(np.ones(t.shape, dtype=np.int32))
    return _out((t >= s.smooth_start).astype(np.int32))


def curriculum_phase(t, s: CurriculumSchedule):
    """Phase number for logging: 1 (t <= flat_end), 2 (t <= p_start), else 3.

    Without curriculum there is no flat phase: 2 until p_start, then 3.
    """
    t = np.asarray(t)
    ph = np.where(t <= s.p_start, 2, 3)
    if s.curriculum:
        ph = np.where(t <= s.flat_end, 1, ph)
    return _out(ph.astype(np.int32))


def gravity_vector(theta, g: float = 9.81) -> np.ndarray:
    """Gravity R_y(theta) (0, 0, -g) = (-g sin theta, 0, -g cos theta) [m/s^2].

    ``theta`` scalar -> (3,), array (...) -> (..., 3). theta = 0 floor, pi/2 wall (gravity
    along -x of the surface frame, so the wall's "up" is +x), pi ceiling.
    """
    th = np.asarray(theta, dtype=np.float64)
    return np.stack([-g * np.sin(th), np.zeros_like(th), -g * np.cos(th)], axis=-1)


def draw_prob_attach_ref(
    mask: np.ndarray, uniforms: np.ndarray, low: float, high: float, prob_attach: np.ndarray
) -> np.ndarray:
    """Per-world Prob_attach drawn uniformly in [low, high] where ``mask`` is nonzero (a
    reset); the other worlds keep ``prob_attach``. Returns a new float32 (W,) array."""
    out = np.array(prob_attach, dtype=np.float32, copy=True)
    sel = np.asarray(mask) != 0
    lo = np.float32(low)
    u = np.asarray(uniforms, dtype=np.float32)
    out[sel] = lo + (np.float32(high) - lo) * u[sel]
    return out
