"""Episode termination: "fell", "stuck" and time-out (NumPy twin of
``magwarp.kernels.termination``).

"Fell" (DESIGN.md section 6) is one shared criterion used by training and evaluation:
base speed along gravity above 1.5 m/s, base more than 0.4 m from the surface, base
tilted more than 90 deg from the surface normal, base body touching the surface, or
non-finite state. "Stuck": all four feet attached continuously for more than 5.0 s under
a non-zero command (the standing command (0, 0, 0) never triggers it).

``min_release_time`` (default 0, the paper's rule: any step with a foot unattached restarts
the all-attached timer) makes a release count only once a foot has stayed unattached that
long; a shorter gap, such as a one-step magnet blip from exploration noise with the foot
still on the steel, neither restarts the timer nor pauses it. Training can use it to close
that escape from the rule; evaluation keeps the paper's rule.

Cause codes, one per world: 0 none, 1 speed along gravity, 2 height above the surface,
3 tilt, 4 base touching the surface, 5 non-finite state, 6 stuck, 7 time-out. When several
hold, the first in the priority order 5, 1, 2, 3, 4, 6, 7 is reported (a non-finite state
makes the other tests meaningless). The flags are exclusive: fell = cause in 1..5, stuck
only if not fell, time_out only if neither.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

CAUSE_NONE = 0
CAUSE_FALL_SPEED = 1
CAUSE_HEIGHT = 2
CAUSE_TILT = 3
CAUSE_BASE_CONTACT = 4
CAUSE_NON_FINITE = 5
CAUSE_STUCK = 6
CAUSE_TIME_OUT = 7

CAUSE_NAMES: dict[int, str] = {
    CAUSE_NONE: "none",
    CAUSE_FALL_SPEED: "fall_speed",
    CAUSE_HEIGHT: "height",
    CAUSE_TILT: "tilt",
    CAUSE_BASE_CONTACT: "base_contact",
    CAUSE_NON_FINITE: "non_finite",
    CAUSE_STUCK: "stuck",
    CAUSE_TIME_OUT: "time_out",
}
"""Cause code -> name (for logs and evaluation JSON)."""

FELL_CAUSES: tuple[int, ...] = (
    CAUSE_FALL_SPEED,
    CAUSE_HEIGHT,
    CAUSE_TILT,
    CAUSE_BASE_CONTACT,
    CAUSE_NON_FINITE,
)


@dataclass(frozen=True)
class TerminationParams:
    """Thresholds of the termination criteria (SI units)."""

    max_fall_speed: float = 1.5
    """[m/s] fell if dot(v_base, g/|g|) exceeds this (positive = moving along gravity)."""
    max_height: float = 0.4
    """[m] fell if the base origin is farther than this above the surface."""
    max_tilt: float = 0.5 * np.pi
    """[rad] fell if the base z-axis is tilted more than this from the surface normal."""
    base_contact_tol: float = 1.0e-3
    """[m] fell if the lowest point of the base collision box is at or below this height."""
    stuck_time: float = 5.0
    """[s] stuck if all four feet stay attached continuously longer than this."""
    min_release_time: float = 0.0
    """[s] a foot must stay unattached this long (rounded to whole checks) for the
    all-attached timer to restart; 0 = any unattached check restarts it (the paper)."""

    def __post_init__(self) -> None:
        if self.max_fall_speed <= 0 or self.max_height <= 0 or self.stuck_time <= 0:
            raise ValueError("termination thresholds must be positive")
        if not self.min_release_time >= 0.0:
            raise ValueError("min_release_time must be >= 0")
        if not 0.0 < self.max_tilt <= np.pi:
            raise ValueError("max_tilt must be in (0, pi]")


class TerminationResult(NamedTuple):
    """Per-world outputs; exactly one of fell / stuck / time_out is 1 when done is 1."""

    fell: np.ndarray  # (W,) int32
    stuck: np.ndarray  # (W,) int32
    time_out: np.ndarray  # (W,) int32
    done: np.ndarray  # (W,) int32
    cause: np.ndarray  # (W,) int32 cause code
    all_attached_time: np.ndarray  # (W,) float32, updated timer
    release_time: np.ndarray  # (W,) float32, updated time since a foot became unattached


def _v3(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).reshape(-1, 3)


def fell_cause_ref(
    base_pos: np.ndarray,
    base_lin_vel: np.ndarray,
    gravity: np.ndarray,
    base_up: np.ndarray,
    base_min_z: np.ndarray,
    state_finite: np.ndarray,
    params: TerminationParams | None = None,
) -> np.ndarray:
    """(W,) int32 "fell" cause code (0 = not fallen, else 1..5), the shared criterion.

    Args:
        base_pos: (W, 3) base position, world-local [m]; z = height above the surface.
        base_lin_vel: (W, 3) base linear velocity in world [m/s].
        gravity: (W, 3) per-world gravity vector [m/s^2] (zero vector: speed test skipped).
        base_up: (W, 3) base body z-axis in world.
        base_min_z: (W,) lowest point of the base collision box above the surface [m].
        state_finite: (W,) int, 1 if all of the world's state is finite.
        params: thresholds (default TerminationParams()).
    """
    p = params or TerminationParams()
    pos = _v3(base_pos).astype(np.float64)
    vel = _v3(base_lin_vel).astype(np.float64)
    g = _v3(gravity).astype(np.float64)
    up = _v3(base_up).astype(np.float64)
    mz = np.asarray(base_min_z, dtype=np.float32).reshape(-1).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        finite = (
            (np.asarray(state_finite).reshape(-1) != 0)
            & np.all(np.isfinite(pos), axis=1)
            & np.all(np.isfinite(vel), axis=1)
            & np.all(np.isfinite(up), axis=1)
            & np.isfinite(mz)
        )
        gn = np.linalg.norm(g, axis=1)
        speed = np.where(gn > 0.0, np.sum(vel * g, axis=1) / np.where(gn > 0.0, gn, 1.0), 0.0)
        tilt = np.arctan2(np.sqrt(up[:, 0] ** 2 + up[:, 1] ** 2), up[:, 2])
        cause = np.zeros(pos.shape[0], dtype=np.int32)
        tests = (
            (CAUSE_BASE_CONTACT, mz <= p.base_contact_tol),
            (CAUSE_TILT, tilt > p.max_tilt),
            (CAUSE_HEIGHT, pos[:, 2] > p.max_height),
            (CAUSE_FALL_SPEED, speed > p.max_fall_speed),
            (CAUSE_NON_FINITE, ~finite),
        )
    # applied lowest priority first, so later (higher-priority) causes overwrite
    for code, hit in tests:
        cause[hit] = code
    return cause


def is_standing_command(command: np.ndarray) -> np.ndarray:
    """(W,) bool: the command is exactly (0, 0, 0)."""
    return np.all(_v3(command) == 0.0, axis=1)


def update_attached_time(
    attached: np.ndarray,
    all_attached_time: np.ndarray,
    dt: float,
    release_time: np.ndarray | None = None,
    min_release_time: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The (W,) float32 all-attached timer and release timer after one check.

    While all four feet are attached: timer + dt, release 0. Otherwise release + dt, and
    the timer restarts at 0 once release + dt/2 > ``min_release_time`` (so 0 restarts it
    at once, the paper's rule); a shorter gap keeps counting it (+ dt).
    ``release_time`` None means zeros, valid only with ``min_release_time`` 0.
    """
    all4 = np.all(np.asarray(attached).reshape(-1, 4) != 0, axis=1)
    t = np.asarray(all_attached_time, dtype=np.float32).reshape(-1)
    if release_time is None:
        if min_release_time > 0.0:
            raise ValueError("min_release_time > 0 needs the release_time state")
        release_time = np.zeros_like(t)
    r = np.asarray(release_time, dtype=np.float32).reshape(-1)
    dt32 = np.float32(dt)
    r_new = np.where(all4, np.float32(0.0), r + dt32).astype(np.float32)
    released = ~all4 & (r_new + np.float32(0.5) * dt32 > np.float32(min_release_time))
    t_new = np.where(released, np.float32(0.0), t + dt32).astype(np.float32)
    return t_new, r_new


def check_termination_ref(
    base_pos: np.ndarray,
    base_lin_vel: np.ndarray,
    gravity: np.ndarray,
    base_up: np.ndarray,
    base_min_z: np.ndarray,
    state_finite: np.ndarray,
    attached: np.ndarray,
    command: np.ndarray,
    all_attached_time: np.ndarray,
    dt: float,
    episode_time: np.ndarray,
    horizon: float,
    params: TerminationParams | None = None,
    release_time: np.ndarray | None = None,
) -> TerminationResult:
    """Fell / stuck / time-out per world, and the updated all-attached timer.

    Args (beyond :func:`fell_cause_ref`):
        attached: (W, 4) int, 1 = foot attached (EPM ON and the draw succeeded).
        command: (W, 3) velocity command; (0, 0, 0) exactly never gets stuck.
        all_attached_time: (W,) timer before this step [s] (not modified).
        dt: time since the previous check [s] (the control period).
        episode_time: (W,) elapsed episode time at the end of this step [s].
        horizon: episode length [s]; time_out if episode_time >= horizon.
        release_time: (W,) time a foot has been unattached before this step [s] (not
            modified; None = zeros, only with ``params.min_release_time`` 0).
    """
    p = params or TerminationParams()
    cause = fell_cause_ref(base_pos, base_lin_vel, gravity, base_up, base_min_z, state_finite, p)
    timer, release = update_attached_time(
        attached, all_attached_time, dt, release_time, p.min_release_time
    )
    fell = cause != CAUSE_NONE
    stuck = ~fell & (timer > np.float32(p.stuck_time)) & ~is_standing_command(command)
    et = np.asarray(episode_time, dtype=np.float32).reshape(-1)
    time_out = ~fell & ~stuck & (et >= np.float32(horizon))
    cause = np.where(stuck, CAUSE_STUCK, cause)
    cause = np.where(time_out, CAUSE_TIME_OUT, cause).astype(np.int32)
    i32 = np.int32
    return TerminationResult(
        fell=fell.astype(i32),
        stuck=stuck.astype(i32),
        time_out=time_out.astype(i32),
        done=(fell | stuck | time_out).astype(i32),
        cause=cause,
        all_attached_time=timer,
        release_time=release,
    )
