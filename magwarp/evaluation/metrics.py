"""The paper's evaluation metrics (DESIGN.md section 6) on per-episode logs.

Pure functions of NumPy arrays and :class:`EpisodeLog` records: no warp, no torch, no env.
Every function returns plain Python floats / ints / None, ready for strict JSON: a value
that is undefined (no sample, no counted failure, a non-finite input) is ``None``, never
NaN. Per-episode values are aggregated as mean and population standard deviation
(ddof = 0) over the episodes where they are defined.

Definitions (docs/evaluation.md states them with the edge cases):

- velocity-tracking RMSE: sqrt of the mean over the episode's samples of
  ||[vx, vy, wz] - command||^2 (m/s and rad/s mixed, as in the paper);
- early termination: the episode ended because the robot fell or got stuck (the env's
  criteria), not by reaching the horizon;
- walking time: the episode's length (<= the horizon);
- retention: of the (leg, sample) pairs in clock stance, the fraction whose foot is
  attached and receives adhesion force (force > 0);
- recovery rate at dT: of the episode's adhesion failures (failed draws) at times
  t_f <= T_hor - dT, the fraction after which the episode runs more than dT further
  without a termination; None when no failure is counted for that dT.

Three diagnostics beside the paper's metrics (not in its Table I):

- tracking gain of vx, vy, wz: the least-squares slope through the origin of the
  episodes' mean velocity on their command, sum(c v_mean) / sum(c^2): 1 when the robot
  goes where it is told on average, 0 when it ignores the command (an RMSE alone cannot
  tell a slow walk from standing still);
- early termination by failed placement draws: episodes grouped by how many feet failed
  their draw at the episode start (DESIGN.md section 3), with how many of each ended early;
- touchdown tilt: over the episodes' touchdowns (the adhesion model's, after a lift-off
  past the lift-off height), the foot face's tilt from the surface at the end of the
  touchdown's control step, pooled: its mean [deg] and the fraction of touchdowns tilted
  more than ``TILTED_TOUCHDOWN_DEG``. A tilted face holds a fraction of the EPM's force.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from magwarp.robot import LEG_NAMES

RECOVERY_DT: tuple[float, ...] = (1.2, 2.4, 3.6)
"""The paper's recovery windows dT [s] (Table I)."""

TIME_EPS = 1e-6
"""[s] tolerance of the time comparisons (control-step times are sums of 0.02 s)."""

TERMINATIONS: tuple[str, ...] = ("fell", "stuck")
"""Early-termination kinds, in the order of the JSON's ``terminations`` object."""

VELOCITY_AXES: tuple[str, ...] = ("vx", "vy", "wz")
"""The command's components, in the order of ``EpisodeLog.command`` and ``vel_sum``."""

NUM_FEET = len(LEG_NAMES)

TILTED_TOUCHDOWN_DEG = 10.0
"""[deg] a touchdown tilted more than this counts as tilted (the touchdown diagnostic)."""


@dataclass(frozen=True)
class EpisodeLog:
    """What one evaluated episode leaves behind (sums, not trajectories).

    Args:
        length_s: episode length [s] (walking time), <= ``horizon_s``.
        horizon_s: T_hor [s].
        termination: None (reached the horizon), "fell" or "stuck".
        vel_sq_sum: sum over velocity samples of ||[vx, vy, wz] - command||^2.
        vel_samples: number of velocity samples in that sum.
        stance_samples: (leg, sample) pairs in clock stance (swing flag 0).
        retained_samples: of those, pairs whose foot is attached with force > 0.
        failure_times: time [s] since the episode start of every adhesion failure
            (failed draw), one entry per failure, ascending; the placement draws of the
            episode start are at 0.
        command: the episode's command (vx, vy, wz).
        vel_sum: sum over the velocity samples of [vx, vy, wz].
        touchdowns: the episode's touchdowns (after a lift-off past the lift-off height).
        touchdown_tilt_sum: sum of their face tilts [deg].
        tilted_touchdowns: of those, touchdowns tilted more than ``TILTED_TOUCHDOWN_DEG``.
    """

    length_s: float
    horizon_s: float
    termination: str | None = None
    vel_sq_sum: float = 0.0
    vel_samples: int = 0
    stance_samples: int = 0
    retained_samples: int = 0
    failure_times: tuple[float, ...] = field(default_factory=tuple)
    command: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_sum: tuple[float, float, float] = (0.0, 0.0, 0.0)
    touchdowns: int = 0
    touchdown_tilt_sum: float = 0.0
    tilted_touchdowns: int = 0

    def __post_init__(self) -> None:
        if self.termination is not None and self.termination not in TERMINATIONS:
            raise ValueError(f"termination must be None, fell or stuck, got {self.termination!r}")

    @classmethod
    def from_steps(
        cls,
        *,
        dt: float,
        horizon_s: float,
        velocity: np.ndarray,
        command: Sequence[float],
        swing: np.ndarray,
        attached: np.ndarray,
        force_n: np.ndarray,
        failure_times: Iterable[float] = (),
        termination: str | None = None,
        touchdown_tilts_deg: Iterable[float] = (),
    ) -> EpisodeLog:
        """Build a log from per-step samples (one row per control step of ``dt`` s).

        ``velocity`` (S, 3) [vx, vy, wz] samples, ``command`` (3,), ``swing`` /
        ``attached`` (T, 4) flags, ``force_n`` (T, 4) [N]; the episode length is T dt;
        ``touchdown_tilts_deg``: the face tilt [deg] of every touchdown.
        """
        tilts = np.asarray(list(touchdown_tilts_deg), dtype=np.float64)
        v = np.asarray(velocity, dtype=np.float64).reshape(-1, 3)
        err = v - np.asarray(command, dtype=np.float64).reshape(1, 3)
        swing = np.asarray(swing).reshape(-1, 4)
        stance = swing == 0
        kept = stance & (np.asarray(attached).reshape(-1, 4) != 0)
        kept &= np.asarray(force_n, dtype=np.float64).reshape(-1, 4) > 0.0
        return cls(
            length_s=float(swing.shape[0] * dt),
            horizon_s=float(horizon_s),
            termination=termination,
            vel_sq_sum=float((err**2).sum()),
            vel_samples=int(v.shape[0]),
            stance_samples=int(stance.sum()),
            retained_samples=int(kept.sum()),
            failure_times=tuple(sorted(float(t) for t in failure_times)),
            command=tuple(float(c) for c in np.asarray(command, dtype=np.float64).reshape(3)),
            vel_sum=tuple(float(x) for x in v.sum(axis=0)),
            touchdowns=int(tilts.size),
            touchdown_tilt_sum=float(tilts.sum()),
            tilted_touchdowns=int((tilts > TILTED_TOUCHDOWN_DEG).sum()),
        )


def finite_or_none(x: float | None) -> float | None:
    """``float(x)`` if it is finite, else None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def velocity_rmse(velocity: np.ndarray, command: Sequence[float]) -> float | None:
    """sqrt(mean_t ||velocity_t - command||^2) for (S, 3) samples; None without samples."""
    v = np.asarray(velocity, dtype=np.float64).reshape(-1, 3)
    if v.shape[0] == 0:
        return None
    err = v - np.asarray(command, dtype=np.float64).reshape(1, 3)
    return finite_or_none(math.sqrt(float((err**2).sum(axis=1).mean())))


def retention(swing: np.ndarray, attached: np.ndarray, force_n: np.ndarray) -> float | None:
    """Fraction of clock-stance (leg, step) pairs attached with force > 0; None if no stance."""
    stance = np.asarray(swing).reshape(-1, 4) == 0
    total = int(stance.sum())
    if total == 0:
        return None
    kept = stance & (np.asarray(attached).reshape(-1, 4) != 0)
    kept &= np.asarray(force_n, dtype=np.float64).reshape(-1, 4) > 0.0
    return int(kept.sum()) / total


def episode_rmse(log: EpisodeLog) -> float | None:
    if log.vel_samples <= 0:
        return None
    return finite_or_none(math.sqrt(log.vel_sq_sum / log.vel_samples))


def episode_retention(log: EpisodeLog) -> float | None:
    if log.stance_samples <= 0:
        return None
    return log.retained_samples / log.stance_samples


def early_terminated(log: EpisodeLog) -> bool:
    """The episode ended by a fall or by the stuck rule (not by the horizon)."""
    return log.termination is not None


def recovery_counts(log: EpisodeLog, dt_window: float) -> tuple[int, int]:
    """(counted failures, recovered failures) of one episode for the window dT [s].

    A failure at t_f is counted iff t_f <= T_hor - dT; it is recovered iff the episode
    reached the horizon or terminated more than dT after it (end - t_f > dT).
    """
    limit = log.horizon_s - dt_window + TIME_EPS
    counted = [t for t in log.failure_times if t <= limit]
    if log.termination is None:
        return len(counted), len(counted)
    recovered = sum(1 for t in counted if log.length_s - t > dt_window + TIME_EPS)
    return len(counted), recovered


def recovery_rate(log: EpisodeLog, dt_window: float) -> float | None:
    """Recovered / counted failures of one episode at dT; None if none is counted."""
    counted, recovered = recovery_counts(log, dt_window)
    return recovered / counted if counted else None


def mean_std(values: Iterable[float | None]) -> dict[str, float | None]:
    """{"mean", "std"} (population std) of the defined values; None if there are none."""
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return {"mean": None, "std": None}
    arr = np.asarray(vals, dtype=np.float64)
    return {"mean": finite_or_none(arr.mean()), "std": finite_or_none(arr.std())}


def placement_failures(log: EpisodeLog) -> int:
    """How many feet failed their placement draw at the episode start (failures at t = 0)."""
    return sum(1 for t in log.failure_times if t < TIME_EPS)


def episode_mean_velocity(log: EpisodeLog) -> np.ndarray | None:
    """The episode's mean [vx, vy, wz] over its velocity samples; None without samples."""
    if log.vel_samples <= 0:
        return None
    return np.asarray(log.vel_sum, dtype=np.float64) / log.vel_samples


def tracking(logs: Sequence[EpisodeLog]) -> dict:
    """{"gain": {vx, vy, wz}, "speed": {mean, std}, "command_speed": {mean, std}}.

    gain: sum(c v_mean) / sum(c^2) over the episodes with velocity samples, per component
    (None where every command is 0); speed / command_speed: the episodes' |mean (vx, vy)|
    and |command (vx, vy)| [m/s].
    """
    pairs = [(np.asarray(lg.command, dtype=np.float64), m) for lg in logs
             if (m := episode_mean_velocity(lg)) is not None]  # fmt: skip
    gain: dict[str, float | None] = {}
    for j, axis in enumerate(VELOCITY_AXES):
        den = sum(c[j] * c[j] for c, _ in pairs)
        num = sum(c[j] * m[j] for c, m in pairs)
        gain[axis] = finite_or_none(num / den) if den > 0.0 else None
    return {
        "gain": gain,
        "speed": mean_std(float(np.hypot(m[0], m[1])) for _, m in pairs),
        "command_speed": mean_std(float(np.hypot(c[0], c[1])) for c, _ in pairs),
    }


def by_placement_failures(logs: Sequence[EpisodeLog]) -> dict[str, dict[str, int]]:
    """{"0": {"episodes", "early_terminated"}, ..., "4": ...}: the episodes grouped by how
    many feet failed their placement draw, and how many of each group ended early."""
    out = {str(n): {"episodes": 0, "early_terminated": 0} for n in range(NUM_FEET + 1)}
    for lg in logs:
        group = out[str(min(placement_failures(lg), NUM_FEET))]
        group["episodes"] += 1
        group["early_terminated"] += int(early_terminated(lg))
    return out


def touchdown_tilt(logs: Sequence[EpisodeLog]) -> dict:
    """{"count", "mean_deg", "tilted_fraction", "tilted_above_deg"} pooled over the
    episodes' touchdowns (mean and fraction None without a touchdown)."""
    n = sum(lg.touchdowns for lg in logs)
    total = sum(lg.touchdown_tilt_sum for lg in logs)
    tilted = sum(lg.tilted_touchdowns for lg in logs)
    return {
        "count": n,
        "mean_deg": finite_or_none(total / n) if n else None,
        "tilted_fraction": (tilted / n) if n else None,
        "tilted_above_deg": TILTED_TOUCHDOWN_DEG,
    }


def dt_key(dt_window: float) -> str:
    """JSON key of a recovery window: 1.2 -> "1.2"."""
    return f"{dt_window:g}"


def summarize(
    logs: Sequence[EpisodeLog],
    *,
    p_attach: float,
    theta_deg: float,
    horizon_s: float,
    windows: Sequence[float] = RECOVERY_DT,
) -> dict:
    """One ``results`` entry of the evaluation JSON (docs/evaluation.md) for ``logs``."""
    n = len(logs)
    terms = {k: sum(1 for lg in logs if lg.termination == k) for k in TERMINATIONS}
    recovery = {}
    for w in windows:
        rates = [recovery_rate(lg, w) for lg in logs]
        defined = [r for r in rates if r is not None]
        recovery[dt_key(w)] = {**mean_std(defined), "n": len(defined)}
    return {
        "p_attach": float(p_attach),
        "theta_deg": float(theta_deg),
        "episodes": n,
        "horizon_s": float(horizon_s),
        "vel_rmse": mean_std(episode_rmse(lg) for lg in logs),
        "early_termination_rate": (sum(terms.values()) / n) if n else None,
        "terminations": terms,
        "avg_walking_time": mean_std(lg.length_s for lg in logs),
        "retention": mean_std(episode_retention(lg) for lg in logs),
        "recovery_rate": recovery,
        "adhesion_failures": sum(len(lg.failure_times) for lg in logs),
        "tracking": tracking(logs),
        "placement_failures": by_placement_failures(logs),
        "touchdown_tilt": touchdown_tilt(logs),
    }


__all__ = [
    "RECOVERY_DT",
    "TERMINATIONS",
    "TILTED_TOUCHDOWN_DEG",
    "TIME_EPS",
    "VELOCITY_AXES",
    "EpisodeLog",
    "by_placement_failures",
    "dt_key",
    "early_terminated",
    "episode_mean_velocity",
    "episode_retention",
    "episode_rmse",
    "finite_or_none",
    "mean_std",
    "placement_failures",
    "recovery_counts",
    "recovery_rate",
    "retention",
    "summarize",
    "touchdown_tilt",
    "tracking",
    "velocity_rmse",
]
