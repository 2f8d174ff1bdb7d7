"""Per-episode domain-randomization draws (NumPy twin of ``magwarp.kernels.randomization``).

Every parameter is drawn uniformly from its range at an episode reset, one value per world
(the joint gains are one scale per world, shared by all 12 joints). Uniform columns of the
``uniforms`` (W, DOMAIN_UNIFORMS) input:

    0 kp_scale, 1 kd_scale, 2 friction, 3 noise_scale, 4 action_delay_s, 5 ankle_kp,
    6 ankle_kd, 7-9 ori_bias (x, y, z)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

DOMAIN_UNIFORMS = 10

COL_KP = 0
COL_KD = 1
COL_FRICTION = 2
COL_NOISE = 3
COL_DELAY = 4
COL_ANKLE_KP = 5
COL_ANKLE_KD = 6
COL_ORI_BIAS = 7  # 7, 8, 9


@dataclass(frozen=True)
class RandomizationRanges:
    """Uniform ranges (lo, hi) of the per-episode draws.

    kp_scale, kd_scale are in the paper's units; the env multiplies them by its S_p, S_d.
    ``enabled=False`` gives the nominal values: range midpoints, zero delay, zero bias.
    """

    kp_scale: tuple[float, float] = (0.4, 0.6)
    kd_scale: tuple[float, float] = (0.12, 0.18)
    friction: tuple[float, float] = (0.3, 0.5)
    noise_scale: tuple[float, float] = (1.0, 1.0)
    action_delay_s: tuple[float, float] = (0.0, 0.008)
    ankle_kp: tuple[float, float] = (0.04, 0.06)
    ankle_kd: tuple[float, float] = (0.0005, 0.0015)
    ori_bias: tuple[float, float] = (-0.05, 0.05)  # rad, per axis
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in (
            "kp_scale", "kd_scale", "friction", "noise_scale", "action_delay_s",
            "ankle_kp", "ankle_kd", "ori_bias",
        ):  # fmt: skip
            lo, hi = getattr(self, name)
            if hi < lo:
                raise ValueError(f"{name}: hi < lo")
        if self.action_delay_s[0] < 0.0:
            raise ValueError("action_delay_s must be >= 0")


@dataclass
class DomainSample:
    """Per-world draws (W,) each; ori_bias (W, 3); delay_steps int32 physics steps."""

    kp: np.ndarray
    kd: np.ndarray
    friction: np.ndarray
    noise_scale: np.ndarray
    delay_steps: np.ndarray
    ankle_kp: np.ndarray
    ankle_kd: np.ndarray
    ori_bias: np.ndarray

    def copy(self) -> DomainSample:
        return DomainSample(**{k: np.array(v, copy=True) for k, v in self.__dict__.items()})


def delay_to_steps(delay_s: np.ndarray | float, physics_dt: float) -> np.ndarray:
    """Action delay in whole physics steps: floor(delay_s / dt + 0.5) (half rounds up)."""
    d = np.asarray(delay_s, dtype=np.float32) / np.float32(physics_dt)
    return np.floor(d + np.float32(0.5)).astype(np.int32)


def _draw(u: np.ndarray, rng: tuple[float, float], enabled: bool) -> np.ndarray:
    lo, hi = np.float32(rng[0]), np.float32(rng[1])
    if not enabled:
        return np.full(u.shape, np.float32(0.5) * (lo + hi), dtype=np.float32)
    return lo + u.astype(np.float32) * (hi - lo)


def nominal_domain(
    n_worlds: int, ranges: RandomizationRanges | None = None, physics_dt: float = 2.5e-3
) -> DomainSample:
    """The values drawn with ``enabled=False`` for every world."""
    r = ranges or RandomizationRanges()
    disabled = replace(r, enabled=False)
    empty = DomainSample(
        *(np.zeros(n_worlds, np.float32) for _ in range(4)),
        np.zeros(n_worlds, np.int32),
        np.zeros(n_worlds, np.float32),
        np.zeros(n_worlds, np.float32),
        np.zeros((n_worlds, 3), np.float32),
    )
    u = np.zeros((n_worlds, DOMAIN_UNIFORMS), np.float32)
    return sample_domain(u, np.ones(n_worlds, np.int32), disabled, physics_dt, empty)


def sample_domain(
    uniforms: np.ndarray,
    mask: np.ndarray,
    ranges: RandomizationRanges,
    physics_dt: float,
    current: DomainSample,
) -> DomainSample:
    """Redraw the domain parameters of the masked worlds.

    Args:
        uniforms: (W, DOMAIN_UNIFORMS) uniforms in [0, 1).
        mask: (W,) int, nonzero = redraw this world (others keep ``current``).
        ranges: the ranges (and the ``enabled`` switch).
        physics_dt: physics step in s (the delay is rounded to whole steps).
        current: the values before the draw (not modified).

    Returns:
        a new DomainSample.
    """
    u = np.asarray(uniforms, dtype=np.float32)
    m = np.asarray(mask) != 0
    en = ranges.enabled
    out = current.copy()
    out.kp[m] = _draw(u[m, COL_KP], ranges.kp_scale, en)
    out.kd[m] = _draw(u[m, COL_KD], ranges.kd_scale, en)
    out.friction[m] = _draw(u[m, COL_FRICTION], ranges.friction, en)
    out.noise_scale[m] = _draw(u[m, COL_NOISE], ranges.noise_scale, en)
    out.ankle_kp[m] = _draw(u[m, COL_ANKLE_KP], ranges.ankle_kp, en)
    out.ankle_kd[m] = _draw(u[m, COL_ANKLE_KD], ranges.ankle_kd, en)
    if en:
        delay = _draw(u[m, COL_DELAY], ranges.action_delay_s, True)
        out.delay_steps[m] = delay_to_steps(delay, physics_dt)
        out.ori_bias[m] = _draw(u[m, COL_ORI_BIAS : COL_ORI_BIAS + 3], ranges.ori_bias, True)
    else:
        out.delay_steps[m] = 0
        out.ori_bias[m] = 0.0
    return out
