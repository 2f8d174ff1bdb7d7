"""Observation layout, gait clock, noise, low-pass filter and histories (NumPy twin).

This module defines what the policy sees (DESIGN.md §5) and is the behaviour that
``magwarp.kernels.observations`` reproduces on device. It imports no Warp: the deploy runtime
uses it as is.

Layout (``observation_layout(history=3)``), proprioceptive part produced by the env::

    q(12) qd(12) target_hist(24) q_hist(12h) qd_hist(12h) gravity_b(3) ang_vel_b(3)
    foot_pos_b(12) clock(8) command(3)

The actor's observation is the same with the estimator block (11) inserted between
``foot_pos_b`` and ``clock``. See docs/observations.md for the full table.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache

import numpy as np

N_LEGS = 4
N_JOINTS = 12
GAIT_PERIOD = 1.2  # s
FILTER_ALPHA = 0.35
DEFAULT_HISTORY = 3
ESTIMATOR_SIZE = 11
# order inside the estimator block: base linear velocity (base frame, x y z), foot heights
# (RR FR RL FL), contact probabilities (RR FR RL FL)
ESTIMATOR_FIELDS: tuple[tuple[str, int], ...] = (
    ("lin_vel_b", 3),
    ("foot_height", 4),
    ("contact_prob", 4),
)
LAYOUT_FORMAT = "magwarp-obs-v1"

# Block ids (shared with the Warp kernel's element table).
BLOCK_Q = 0
BLOCK_QD = 1
BLOCK_TARGET_HIST = 2
BLOCK_Q_HIST = 3
BLOCK_QD_HIST = 4
BLOCK_GRAVITY = 5
BLOCK_ANG_VEL = 6
BLOCK_FOOT_POS = 7
BLOCK_ESTIMATOR = 8
BLOCK_CLOCK = 9
BLOCK_COMMAND = 10

BLOCK_IDS: dict[str, int] = {
    "q": BLOCK_Q,
    "qd": BLOCK_QD,
    "target_hist": BLOCK_TARGET_HIST,
    "q_hist": BLOCK_Q_HIST,
    "qd_hist": BLOCK_QD_HIST,
    "gravity_b": BLOCK_GRAVITY,
    "ang_vel_b": BLOCK_ANG_VEL,
    "foot_pos_b": BLOCK_FOOT_POS,
    "estimator": BLOCK_ESTIMATOR,
    "clock": BLOCK_CLOCK,
    "command": BLOCK_COMMAND,
}

# Uniform half-widths of DESIGN §5 (rad, rad/s, m).
NOISE_Q = 0.1
NOISE_QD = 0.5
NOISE_GRAVITY = 0.05
NOISE_ANG_VEL = 0.1
NOISE_FOOT_POS = 0.015


# --------------------------------------------------------------------------------------
# Gait clock
# --------------------------------------------------------------------------------------


def gait_phase(t: np.ndarray | float, period: float = GAIT_PERIOD) -> np.ndarray:
    """Gait phases phi_i = 2 pi t / T + (pi/2) i, i = 1..4 for legs RR, FR, RL, FL.

    Args:
        t: episode time in s, shape (W,) (a scalar gives (1, 4)).
        period: gait period T in s.

    Returns:
        (W, 4) phases in rad, not wrapped.
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    i = np.arange(1, N_LEGS + 1, dtype=np.float64)
    return 2.0 * np.pi * t[:, None] / period + 0.5 * np.pi * i[None, :]


def clock_fraction_f32(t: np.ndarray, period: float = GAIT_PERIOD) -> np.ndarray:
    """(W, 4) float32 wrapped cycle fraction of each leg's phase at times ``t`` (W,) [s], as
    the device computes it: ``frac = t / T + (i + 1) / 4`` less its floor (phi = 2 pi frac)."""
    f32 = np.float32
    off = (np.arange(N_LEGS, dtype=f32) + f32(1.0)) * f32(0.25)
    frac = np.asarray(t, dtype=f32)[:, None] / f32(period) + off
    return frac - np.floor(frac)


def wrap_phase(phase: np.ndarray) -> np.ndarray:
    """Phase wrapped to [0, 2 pi)."""
    return np.mod(phase, 2.0 * np.pi)


def clock_obs(phase: np.ndarray) -> np.ndarray:
    """Clock observation (W, 8) = [sin phi_1, cos phi_1, sin phi_2, cos phi_2, ...].

    sin/cos are interleaved per leg, legs in the order RR, FR, RL, FL.
    """
    phase = np.asarray(phase, dtype=np.float64)
    out = np.empty((*phase.shape[:-1], 2 * phase.shape[-1]), dtype=np.float64)
    out[..., 0::2] = np.sin(phase)
    out[..., 1::2] = np.cos(phase)
    return out


def in_swing(phase: np.ndarray) -> np.ndarray:
    """Swing window of the clock: (phi_i mod 2 pi) in the open interval (0, pi/2). (W, 4) bool."""
    p = wrap_phase(np.asarray(phase, dtype=np.float64))
    return (p > 0.0) & (p < 0.5 * np.pi)


# --------------------------------------------------------------------------------------
# Layout
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObsBlock:
    """One named block of an observation vector."""

    name: str
    size: int
    offset: int
    noise: float  # uniform noise half-width (units of the block); 0 = noise-free
    filtered: bool  # passes through the first-order low-pass filter

    @property
    def slice(self) -> slice:
        return slice(self.offset, self.offset + self.size)

    @property
    def noisy(self) -> bool:
        return self.noise > 0.0


@dataclass(frozen=True)
class BlockTable:
    """An ordered tuple of blocks with contiguous offsets."""

    blocks: tuple[ObsBlock, ...]

    @property
    def size(self) -> int:
        return sum(b.size for b in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.blocks)

    def __getitem__(self, name: str) -> ObsBlock:
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(name)

    def __contains__(self, name: object) -> bool:
        return any(b.name == name for b in self.blocks)

    def slice(self, name: str) -> slice:
        return self[name].slice

    def offset(self, name: str) -> int:
        return self[name].offset

    @property
    def slices(self) -> dict[str, slice]:
        return {b.name: b.slice for b in self.blocks}

    @property
    def noisy_blocks(self) -> dict[str, float]:
        """Noisy block name -> uniform noise half-width."""
        return {b.name: b.noise for b in self.blocks if b.noisy}

    @property
    def filtered_blocks(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.blocks if b.filtered)

    @property
    def n_noise(self) -> int:
        """Number of noise uniforms one observation consumes (columns of ``noise_u``)."""
        return sum(b.size for b in self.blocks if b.noisy)

    def filtered_mask(self) -> np.ndarray:
        """(size,) bool: element is low-pass filtered."""
        m = np.zeros(self.size, dtype=bool)
        for b in self.blocks:
            m[b.slice] = b.filtered
        return m

    def noise_amplitudes(self) -> np.ndarray:
        """(size,) float64 noise half-width per element (0 for noise-free elements)."""
        a = np.zeros(self.size, dtype=np.float64)
        for b in self.blocks:
            a[b.slice] = b.noise
        return a

    def noise_columns(self) -> np.ndarray:
        """(size,) int: column of ``noise_u`` used by each element, -1 if noise-free.

        Columns are assigned to the noisy elements in layout order.
        """
        cols = np.full(self.size, -1, dtype=np.int64)
        noisy = self.noise_amplitudes() > 0.0
        cols[noisy] = np.arange(int(noisy.sum()))
        return cols

    def element_table(self) -> dict[str, np.ndarray]:
        """Per-element constants for the Warp kernel: block id, index in block, noise column,
        noise half-width and filtered flag (all (size,))."""
        block = np.empty(self.size, dtype=np.int32)
        index = np.empty(self.size, dtype=np.int32)
        for b in self.blocks:
            block[b.slice] = BLOCK_IDS[b.name]
            index[b.slice] = np.arange(b.size)
        return {
            "block": block,
            "index": index,
            "noise_col": self.noise_columns().astype(np.int32),
            "amp": self.noise_amplitudes().astype(np.float32),
            "filtered": self.filtered_mask().astype(np.int32),
        }


def _block_specs(history: int) -> list[tuple[str, int, float, bool]]:
    # (name, size, noise half-width, filtered), DESIGN §5 order
    return [
        ("q", N_JOINTS, NOISE_Q, True),
        ("qd", N_JOINTS, NOISE_QD, True),
        ("target_hist", 2 * N_JOINTS, 0.0, True),
        ("q_hist", N_JOINTS * history, NOISE_Q, True),
        ("qd_hist", N_JOINTS * history, NOISE_QD, True),
        ("gravity_b", 3, NOISE_GRAVITY, True),
        ("ang_vel_b", 3, NOISE_ANG_VEL, True),
        ("foot_pos_b", 3 * N_LEGS, NOISE_FOOT_POS, True),
        ("estimator", ESTIMATOR_SIZE, 0.0, False),
        ("clock", 2 * N_LEGS, 0.0, False),
        ("command", 3, 0.0, False),
    ]


def _table(specs: list[tuple[str, int, float, bool]]) -> BlockTable:
    blocks = []
    offset = 0
    for name, size, noise, filtered in specs:
        blocks.append(ObsBlock(name, size, offset, float(noise), bool(filtered)))
        offset += size
    return BlockTable(tuple(blocks))


@dataclass(frozen=True)
class ObservationLayout:
    """Observation layout: the env's proprioceptive vector and the actor's vector.

    ``proprio`` is what the env writes (and the estimator reads); ``actor`` is the same with
    the estimator outputs inserted at ``estimator_offset``.
    """

    history: int
    alpha: float
    clock_period: float
    proprio: BlockTable
    actor: BlockTable

    @property
    def proprio_size(self) -> int:
        return self.proprio.size

    @property
    def actor_size(self) -> int:
        return self.actor.size

    @property
    def n_noise(self) -> int:
        return self.proprio.n_noise

    @property
    def estimator_offset(self) -> int:
        """Index of the proprio vector before which the estimator block is inserted."""
        return self.actor.offset("estimator")

    def describe(self) -> dict:
        """Canonical description (what the hash covers)."""
        return {
            "format": LAYOUT_FORMAT,
            "history": self.history,
            "alpha": self.alpha,
            "clock_period": self.clock_period,
            "leg_order": "RR,FR,RL,FL",
            "clock": "interleaved sin,cos per leg",
            "gravity_noise": "add bias+noise, renormalise",
            "history_order": "newest first",
            "estimator_fields": [list(f) for f in ESTIMATOR_FIELDS],
            "blocks": [[b.name, b.size, b.noise, b.filtered] for b in self.actor.blocks],
        }

    def hash(self) -> str:
        """Stable 16-hex-digit hash of the layout, for checkpoints and exported models."""
        text = json.dumps(self.describe(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

    def insert_estimator(self, proprio: np.ndarray, estimator: np.ndarray) -> np.ndarray:
        """Actor observation (..., actor_size) from proprio (..., P) and estimator (..., 11)."""
        k = self.estimator_offset
        return np.concatenate([proprio[..., :k], estimator, proprio[..., k:]], axis=-1)


@cache
def observation_layout(
    history: int = DEFAULT_HISTORY,
    alpha: float = FILTER_ALPHA,
    clock_period: float = GAIT_PERIOD,
) -> ObservationLayout:
    """Build the observation layout.

    Args:
        history: number h of past control steps of measured q and qd (t-1 ... t-h).
        alpha: low-pass filter coefficient (obs_f = (1-alpha) obs_f_old + alpha obs_new).
        clock_period: gait period T in s.
    """
    if history < 1:
        raise ValueError("history must be >= 1")
    specs = _block_specs(history)
    actor = _table(specs)
    proprio = _table([s for s in specs if s[0] != "estimator"])
    return ObservationLayout(int(history), float(alpha), float(clock_period), proprio, actor)


# --------------------------------------------------------------------------------------
# Histories
# --------------------------------------------------------------------------------------


def push_history(buf: np.ndarray, new: np.ndarray) -> np.ndarray:
    """Shift a (W, h, C) history (index 0 = newest) by one step and put ``new`` (W, C) first."""
    out = np.empty_like(buf)
    out[:, 1:] = buf[:, :-1]
    out[:, 0] = new
    return out


def reset_history(mask: np.ndarray, buf: np.ndarray, value: np.ndarray) -> np.ndarray:
    """Fill every slot of the masked worlds' history (W, h, C) with ``value`` (W, C)."""
    out = np.array(buf, copy=True)
    m = np.asarray(mask) != 0
    out[m] = np.asarray(value, dtype=buf.dtype)[m][:, None, :]
    return out


# --------------------------------------------------------------------------------------
# Assembly, noise, filter
# --------------------------------------------------------------------------------------


def raw_observation(
    layout: ObservationLayout,
    q: np.ndarray,
    qd: np.ndarray,
    target_hist: np.ndarray,
    q_hist: np.ndarray,
    qd_hist: np.ndarray,
    gravity_b: np.ndarray,
    ang_vel_b: np.ndarray,
    foot_pos_b: np.ndarray,
    ep_time: np.ndarray,
    command: np.ndarray,
    noise_u: np.ndarray | None = None,
    noise_scale: np.ndarray | float = 1.0,
    ori_bias: np.ndarray | None = None,
) -> np.ndarray:
    """Unfiltered, noisy proprioceptive observation (W, layout.proprio_size).

    Args:
        q, qd: (W, 12) measured joint positions (rad) and velocities (rad/s).
        target_hist: (W, 2, 12) joint position targets at t-1, t-2 (rad).
        q_hist, qd_hist: (W, h, 12) measured q, qd at t-1 ... t-h (newest first).
        gravity_b: (W, 3) unit gravity direction in the base frame.
        ang_vel_b: (W, 3) base angular velocity in the base frame (rad/s).
        foot_pos_b: (W, 4, 3) or (W, 12) foot positions in the base frame (m).
        ep_time: (W,) episode time (s), drives the clock.
        command: (W, 3) velocity command (vx, vy, wz).
        noise_u: (W, layout.n_noise) uniforms in [0, 1); None = no noise.
        noise_scale: (W,) multiplier of every noise half-width (0 disables noise).
        ori_bias: (W, 3) per-episode orientation bias added to the gravity direction
            before renormalising; None = zero.
    """
    w = q.shape[0]
    h = layout.history
    if q_hist.shape[1] != h or qd_hist.shape[1] != h:
        raise ValueError(f"history buffers must have {h} steps")
    f64 = np.float64
    phase = gait_phase(np.asarray(ep_time, dtype=f64), layout.clock_period)
    parts = {
        "q": np.asarray(q, f64),
        "qd": np.asarray(qd, f64),
        "target_hist": np.asarray(target_hist, f64).reshape(w, -1),
        "q_hist": np.asarray(q_hist, f64).reshape(w, -1),
        "qd_hist": np.asarray(qd_hist, f64).reshape(w, -1),
        "gravity_b": np.asarray(gravity_b, f64).reshape(w, 3),
        "ang_vel_b": np.asarray(ang_vel_b, f64).reshape(w, 3),
        "foot_pos_b": np.asarray(foot_pos_b, f64).reshape(w, 3 * N_LEGS),
        "clock": clock_obs(phase),
        "command": np.asarray(command, f64).reshape(w, 3),
    }
    scale = np.broadcast_to(np.asarray(noise_scale, f64), (w,))
    col = 0
    for b in layout.proprio.blocks:
        if not b.noisy:
            continue
        if noise_u is not None:
            u = np.asarray(noise_u, f64)[:, col : col + b.size]
            parts[b.name] = parts[b.name] + b.noise * scale[:, None] * (2.0 * u - 1.0)
        if b.name == "gravity_b":
            g = parts[b.name]
            if ori_bias is not None:
                g = g + np.asarray(ori_bias, f64).reshape(w, 3)
            norm = np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-6)
            parts[b.name] = g / norm
        col += b.size
    return np.concatenate([parts[n] for n in layout.proprio.names], axis=1)


def low_pass(
    filt_old: np.ndarray,
    raw: np.ndarray,
    reset: np.ndarray,
    filtered_mask: np.ndarray,
    alpha: float = FILTER_ALPHA,
) -> np.ndarray:
    """obs_f = (1-alpha) obs_f_old + alpha raw on filtered elements; raw elsewhere and in
    worlds with reset != 0."""
    out = (1.0 - alpha) * np.asarray(filt_old, np.float64) + alpha * raw
    keep_raw = (np.asarray(reset)[:, None] != 0) | ~np.asarray(filtered_mask)[None, :]
    return np.where(keep_raw, raw, out)


def assemble_observations(
    layout: ObservationLayout,
    q: np.ndarray,
    qd: np.ndarray,
    target_hist: np.ndarray,
    q_hist: np.ndarray,
    qd_hist: np.ndarray,
    gravity_b: np.ndarray,
    ang_vel_b: np.ndarray,
    foot_pos_b: np.ndarray,
    ep_time: np.ndarray,
    command: np.ndarray,
    noise_u: np.ndarray | None,
    noise_scale: np.ndarray | float,
    ori_bias: np.ndarray | None,
    filt_state: np.ndarray,
    reset: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy, filtered proprioceptive observation (twin of the Warp ``assemble_observations``).

    Returns ``(obs, new_filt_state)``, both (W, P); they are equal (the filter state of an
    unfiltered element is its raw value).
    """
    raw = raw_observation(
        layout, q, qd, target_hist, q_hist, qd_hist, gravity_b, ang_vel_b, foot_pos_b,
        ep_time, command, noise_u, noise_scale, ori_bias,
    )  # fmt: skip
    obs = low_pass(filt_state, raw, reset, layout.proprio.filtered_mask(), layout.alpha)
    return obs, obs.copy()
