"""Reward terms of the paper's Table II (NumPy twin of ``magwarp.kernels.rewards``).

Every term is a small function vectorised over worlds (leading axis W), Isaac-Lab style.
``compute_rewards_ref`` evaluates all sixteen in the order of :data:`REWARD_TERMS` and
forms the paper's multiplicative total

    R = P * exp(-penalty_k * sum(penalties)),   P = R_lv + R_av + R_g + R_fh + R_sc

(``P`` clamped at >= 0 in the ``default`` variant). Two variants (see docs/rewards.md):

* ``literal``: the printed constants and the literal readings of Table II.
* ``default``: the same terms, signs and multiplicative form, with scales/widths chosen so
  that every term moves the total, and four corrected readings: R_sc only under the
  standing command, no leg in swing under the standing command (gait / foot-height /
  clearance targets), R_bm a bounded penalty that grows with motion, P clamped at 0.

Frames (DESIGN.md section 1): the surface is z = 0 with normal +z. ``base_lin_vel`` and
``base_ang_vel`` are in the base *heading* frame (x forward along the surface, z = surface
normal). Foot heights and velocities are in the world (surface) frame. The standing
command is the command (0, 0, 0) exactly. ``a`` in R_as1 / R_as2 is the policy's raw
joint-target output (dimensionless, target = q_nominal + action_scale * a), magnet
commands excluded.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

REWARD_TERMS: tuple[str, ...] = (
    "lv",
    "av",
    "sc",
    "g",
    "fh",
    "fs",
    "fc",
    "o",
    "tau",
    "jp",
    "js",
    "ja",
    "as1",
    "as2",
    "bm",
    "am",
)
"""Term names, in the column order of the (W, 16) ``terms`` output."""

POSITIVE_TERMS: tuple[str, ...] = ("lv", "av", "g", "fh", "sc")
"""Terms summed into the positive part P."""

PENALTY_TERMS: tuple[str, ...] = tuple(t for t in REWARD_TERMS if t not in POSITIVE_TERMS)
"""Terms inside exp(-penalty_k * sum)."""

TERM_INDEX: dict[str, int] = {name: i for i, name in enumerate(REWARD_TERMS)}
NUM_TERMS = len(REWARD_TERMS)

VARIANTS: tuple[str, ...] = ("default", "literal")

MAGNET_TARGETS: tuple[str, ...] = ("contact", "clock")
"""Readings of c_i in R_am: the simulator's contact flag (Table II as printed) or the gait
clock's stance indicator (the Phase-1 text: magnets OFF in swing, ON in stance)."""

TWO_PI = np.float32(2.0 * np.pi)
HALF_PI = np.float32(0.5 * np.pi)


@dataclass(frozen=True)
class RewardParams:
    """Every coefficient and width of Table II. Field defaults are the ``default`` variant.

    ``*_scale`` multiplies a term; ``*_k`` is the coefficient inside an exponential (the
    inverse squared width, in the inverse units of the squared quantity). Units of the
    penalty scales are the inverse of the units of the quantity they multiply.
    """

    variant: str = "default"
    """'default' (working reward) or 'literal' (printed constants and readings)."""
    # positive terms
    lv_scale: float = 3.0
    lv_k: float = 25.0
    """[s^2/m^2] R_lv width: exp(-k |v_des_xy - v_xy|^2); sigma = 0.2 m/s."""
    av_scale: float = 3.0
    av_k: float = 16.0
    """[s^2/rad^2] R_av width; sigma = 0.25 rad/s."""
    sc_scale: float = 0.5
    g_scale: float = 0.5
    fh_scale: float = 0.5
    fh_k: float = 625.0
    """[1/m^2] R_fh width: exp(-k sum f_i dz_i^2); sigma = 0.04 m."""
    swing_height: float = 0.08
    """[m] p_des_z during swing (R_fh, R_fc)."""
    # penalties
    fs_scale: float = 10.0
    """[s^2/m^2] R_fs: sum over contact feet of |v_xy,i|^2."""
    fc_scale: float = 140.0
    """[m^-2 (m/s)^-power] R_fc."""
    fc_power: float = 0.5
    """Exponent of |v_z,i| in R_fc."""
    o_scale: float = 3.0
    """[1/rad] R_o: times the tilt angle."""
    tau_scale: float = 1.0e-3
    """[1/(N m)^2] R_tau."""
    jp_standing: float = 3.0
    """[1/rad^2] alpha_jp under the standing command."""
    jp_moving: float = 0.75
    """[1/rad^2] alpha_jp otherwise."""
    js_scale: float = 3.0e-3
    """[s^2/rad^2] R_js (the table's nameless row)."""
    ja_scale: float = 2.0e-6
    """[s^4/rad^2] R_ja."""
    as1_scale: float = 0.25
    """R_as1 on raw actions (dimensionless)."""
    as2_scale: float = 0.12
    """R_as2 on raw actions (dimensionless)."""
    bm_scale: float = 3.0
    bm_w_k: float = 1.0
    """[s^2/rad^2] R_bm coefficient of |w_xy|^2."""
    bm_v_k: float = 1.0
    """[s/m] R_bm coefficient of |v_z|."""
    am_scale: float = 0.5
    """R_am: sum_i (c_i - a_magnet,i)^2."""
    magnet_target: str = "clock"
    """c_i of R_am: 'clock' = 1 outside leg i's swing window (default) or 'contact' = the
    foot touches the surface (as printed; on a wall it rewards never releasing a held
    foot, docs/rewards.md)."""
    # total and schedules
    penalty_k: float = 0.2
    """R = P exp(-penalty_k * sum penalties)."""
    kappa_track_a: float = 1.5
    kappa_track_b: float = -0.5
    """R_lv, R_av multiplied by (a + b kappa) = 1.5 - 0.5 kappa."""
    kappa_reg_a: float = 0.5
    kappa_reg_b: float = 0.5
    """R_fs, R_tau multiplied by (a + b kappa) = 0.5 + 0.5 kappa."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"reward variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.magnet_target not in MAGNET_TARGETS:
            raise ValueError(
                f"reward magnet_target must be one of {MAGNET_TARGETS}, got {self.magnet_target!r}"
            )

    @property
    def magnet_clock(self) -> bool:
        """True when R_am's target is the gait clock's stance indicator."""
        return self.magnet_target == "clock"

    @property
    def literal_reading(self) -> bool:
        """True for the literal readings (R_sc, swing gating, R_bm form, P unclamped)."""
        return self.variant == "literal"

    @classmethod
    def default(cls) -> RewardParams:
        """The documented working reward (every preset uses it)."""
        return cls()

    @classmethod
    def literal(cls) -> RewardParams:
        """Table II as printed: its constants and its literal readings."""
        return replace(
            cls(),
            variant="literal",
            lv_k=5.0,
            av_k=5.0,
            fh_k=1.0,
            fs_scale=0.5,
            fc_scale=140.0,
            tau_scale=0.003,
            js_scale=0.003,
            ja_scale=0.003,
            as1_scale=2.5,
            as2_scale=1.2,
            bm_w_k=0.5,
            bm_v_k=0.2,
            am_scale=0.15,
            magnet_target="contact",
        )

    @classmethod
    def from_variant(cls, variant: str) -> RewardParams:
        """``RewardParams.default()`` or ``RewardParams.literal()`` by name."""
        if variant == "default":
            return cls.default()
        if variant == "literal":
            return cls.literal()
        raise ValueError(f"reward variant must be one of {VARIANTS}, got {variant!r}")

    def as_dict(self) -> dict[str, float | str]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


# --------------------------------------------------------------------------- helpers


def _f32(x: np.ndarray | float) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def _scalar(x: np.ndarray | float | int) -> float:
    return float(np.asarray(x).reshape(-1)[0])


def _vec3(x: np.ndarray) -> np.ndarray:
    return _f32(x).reshape(-1, 3)


def _foot_vec3(x: np.ndarray) -> np.ndarray:
    return _f32(x).reshape(-1, 4, 3)


def standing_command(command: np.ndarray) -> np.ndarray:
    """(W,) bool: the command is exactly (0, 0, 0)."""
    c = _f32(command).reshape(-1, 3)
    return np.all(c == 0.0, axis=1)


def wrap_phase(phase: np.ndarray) -> np.ndarray:
    """Gait phase mod 2 pi in [0, 2 pi), float32 (same rounding as the kernel)."""
    m = np.fmod(_f32(phase), TWO_PI)
    return np.where(m < 0.0, m + TWO_PI, m).astype(np.float32)


def swing_mask(phase: np.ndarray, command: np.ndarray, params: RewardParams) -> np.ndarray:
    """(W, 4) bool: leg i is in its swing window, phi_i mod 2 pi in (0, pi/2).

    In the default variant no leg is in swing under the standing command.
    """
    m = wrap_phase(phase)
    swing = (m > 0.0) & (m < HALF_PI)
    if not params.literal_reading:
        swing &= ~standing_command(command)[:, None]
    return swing


def swing_clearance_contact_ref(
    phase: np.ndarray,
    command: np.ndarray,
    contact: np.ndarray,
    min_gap: np.ndarray,
    clearance: float,
    params: RewardParams | None = None,
) -> np.ndarray:
    """(W, 4) int32: the contact flags with every swing-window foot whose lowest point is
    at most ``clearance`` [m] above the surface counted as touching (the swing test of
    ``params``' variant; None = default)."""
    swing = swing_mask(phase, command, params or RewardParams.default())
    low = _f32(min_gap) <= np.float32(clearance)
    c = np.asarray(contact) != 0
    return (c | (swing & low)).astype(np.int32)


def track_scale(kappa: float, params: RewardParams) -> float:
    """(1.5 - 0.5 kappa) for R_lv, R_av."""
    return params.kappa_track_a + params.kappa_track_b * kappa


def reg_scale(kappa: float, params: RewardParams) -> float:
    """(0.5 + 0.5 kappa) for R_fs, R_tau."""
    return params.kappa_reg_a + params.kappa_reg_b * kappa


# --------------------------------------------------------------------------- terms


def r_lin_vel(
    base_lin_vel: np.ndarray, command: np.ndarray, kappa: float, params: RewardParams
) -> np.ndarray:
    """R_lv = (1.5 - 0.5 kappa) * 3.0 * exp(-k |v_des_xy - v_xy|^2).

    Args:
        base_lin_vel: (W, 3) base velocity in the heading frame [m/s].
        command: (W, 3) (vx, vy [m/s], wz [rad/s]).
        kappa: schedule factor in [0, 1].
    """
    v = _vec3(base_lin_vel)
    c = _vec3(command)
    err = np.sum((c[:, :2] - v[:, :2]) ** 2, axis=1)
    return track_scale(kappa, params) * params.lv_scale * np.exp(-params.lv_k * err)


def r_ang_vel(
    base_ang_vel: np.ndarray, command: np.ndarray, kappa: float, params: RewardParams
) -> np.ndarray:
    """R_av = (1.5 - 0.5 kappa) * 3.0 * exp(-k (w_des_z - w_z)^2).

    Args:
        base_ang_vel: (W, 3) base angular velocity in the heading frame [rad/s]; z = yaw
            rate about the surface normal.
        command: (W, 3); column 2 is the yaw-rate command [rad/s].
    """
    w = _vec3(base_ang_vel)
    c = _vec3(command)
    err = (c[:, 2] - w[:, 2]) ** 2
    return track_scale(kappa, params) * params.av_scale * np.exp(-params.av_k * err)


def r_stand_contact(contact: np.ndarray, command: np.ndarray, params: RewardParams) -> np.ndarray:
    """R_sc = 0.5 * sum_i r_i.

    Literal: r_i = +1 if foot i is in contact under the standing command, -1 otherwise
    (so -1 per foot whenever the command is non-zero). Default: under the standing
    command r_i = +1 in contact / -1 not; under a moving command r_i = 0.

    Args:
        contact: (W, 4) simulator contact flags (nonzero = touching the surface).
    """
    c = np.asarray(contact) != 0
    stand = standing_command(command)[:, None]
    if params.literal_reading:
        r = np.where(c & stand, 1.0, -1.0)
    else:
        r = np.where(stand, np.where(c, 1.0, -1.0), 0.0)
    return params.sc_scale * np.sum(r, axis=1)


def r_gait(
    phase: np.ndarray, contact: np.ndarray, command: np.ndarray, params: RewardParams
) -> np.ndarray:
    """R_g = 0.5 * sum_i g_i; g_i = +1 if (swing and no contact) or (stance and contact),
    -1 otherwise.

    Args:
        phase: (W, 4) gait phase phi_i [rad] (any real; wrapped mod 2 pi).
        contact: (W, 4) simulator contact flags.
    """
    swing = swing_mask(phase, command, params)
    c = np.asarray(contact) != 0
    g = np.where(swing != c, 1.0, -1.0)
    return params.g_scale * np.sum(g, axis=1)


def foot_target_height(phase: np.ndarray, command: np.ndarray, params: RewardParams) -> np.ndarray:
    """(W, 4) p_des_z: swing_height during swing, 0 otherwise [m]."""
    return np.where(swing_mask(phase, command, params), params.swing_height, 0.0)


def r_foot_height(
    phase: np.ndarray, foot_z: np.ndarray, command: np.ndarray, params: RewardParams
) -> np.ndarray:
    """R_fh = 0.5 * exp(-k * sum_i f_i (p_des_z,i - p_z,i)^2), f_i = 1 in swing.

    Args:
        foot_z: (W, 4) foot height above the surface [m].
    """
    swing = swing_mask(phase, command, params)
    dz = params.swing_height - _f32(foot_z)
    s = np.sum(np.where(swing, dz * dz, 0.0), axis=1)
    return params.fh_scale * np.exp(-params.fh_k * s)


def r_foot_slip(
    foot_vel: np.ndarray, contact: np.ndarray, kappa: float, params: RewardParams
) -> np.ndarray:
    """R_fs = (0.5 + 0.5 kappa) * scale * sum_i c_i |v_xy,i|^2.

    Args:
        foot_vel: (W, 4, 3) foot velocity in the world frame [m/s] (xy tangential).
    """
    v = _foot_vec3(foot_vel)
    c = np.asarray(contact) != 0
    s = np.sum(np.where(c, np.sum(v[..., :2] ** 2, axis=2), 0.0), axis=1)
    return reg_scale(kappa, params) * params.fs_scale * s


def r_foot_clearance(
    phase: np.ndarray,
    foot_z: np.ndarray,
    foot_vel: np.ndarray,
    contact: np.ndarray,
    command: np.ndarray,
    params: RewardParams,
) -> np.ndarray:
    """R_fc = 140 * sum_i (1 - c_i) (p_des_z,i - p_z,i)^2 |v_z,i|^0.5 (v_z normal, as printed)."""
    pdes = foot_target_height(phase, command, params)
    dz = pdes - _f32(foot_z)
    vz = np.abs(_foot_vec3(foot_vel)[..., 2])
    c = np.asarray(contact) != 0
    s = np.sum(np.where(c, 0.0, dz * dz * vz**params.fc_power), axis=1)
    return params.fc_scale * s


def tilt_angle(base_up: np.ndarray) -> np.ndarray:
    """(W,) angle [rad] between the base z-axis (in world) and the surface normal +z."""
    u = _vec3(base_up).astype(np.float64)
    return np.arctan2(np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2), u[:, 2])


def r_orientation(base_up: np.ndarray, params: RewardParams) -> np.ndarray:
    """R_o = 3 * angle(base z-axis, surface normal) [rad]."""
    return params.o_scale * tilt_angle(base_up)


def r_torque(tau: np.ndarray, kappa: float, params: RewardParams) -> np.ndarray:
    """R_tau = (0.5 + 0.5 kappa) * scale * |tau|^2; tau (W, 12) [N m]."""
    return reg_scale(kappa, params) * params.tau_scale * np.sum(_f32(tau) ** 2, axis=1)


def r_joint_pos(
    q: np.ndarray, q_nominal: np.ndarray, command: np.ndarray, params: RewardParams
) -> np.ndarray:
    """R_jp = alpha_jp |q - q_nominal|^2, alpha_jp = 3 standing / 0.75 otherwise; q [rad]."""
    d = _f32(q) - _f32(q_nominal)[None, :]
    alpha = np.where(standing_command(command), params.jp_standing, params.jp_moving)
    return alpha * np.sum(d * d, axis=1)


def r_joint_vel(qd: np.ndarray, params: RewardParams) -> np.ndarray:
    """R_js = scale * |qd|^2; qd (W, 12) [rad/s]."""
    return params.js_scale * np.sum(_f32(qd) ** 2, axis=1)


def r_joint_acc(qdd: np.ndarray, params: RewardParams) -> np.ndarray:
    """R_ja = scale * |qdd|^2; qdd (W, 12) [rad/s^2]."""
    return params.ja_scale * np.sum(_f32(qdd) ** 2, axis=1)


def r_action_smooth1(
    act: np.ndarray, act_prev: np.ndarray, smooth_on: int, params: RewardParams
) -> np.ndarray:
    """R_as1 = scale * |a_t - a_{t-1}|^2 (0 while smoothing is off); raw joint actions."""
    d = _f32(act) - _f32(act_prev)
    on = 1.0 if int(smooth_on) != 0 else 0.0
    return on * params.as1_scale * np.sum(d * d, axis=1)


def r_action_smooth2(
    act: np.ndarray,
    act_prev: np.ndarray,
    act_prev2: np.ndarray,
    smooth_on: int,
    params: RewardParams,
) -> np.ndarray:
    """R_as2 = scale * |a_t - 2 a_{t-1} + a_{t-2}|^2 (0 while smoothing is off)."""
    d = _f32(act) - 2.0 * _f32(act_prev) + _f32(act_prev2)
    on = 1.0 if int(smooth_on) != 0 else 0.0
    return on * params.as2_scale * np.sum(d * d, axis=1)


def r_base_motion(
    base_lin_vel: np.ndarray, base_ang_vel: np.ndarray, params: RewardParams
) -> np.ndarray:
    """R_bm from roll/pitch rate w_xy [rad/s] and normal velocity v_z [m/s] (heading frame).

    Literal (as printed): 3.0 exp(-0.5 |w_xy|^2 + 0.2 |v_z|): 3.0 at rest, shrinks with w_xy.
    Default: 3.0 (1 - exp(-(k_w |w_xy|^2 + k_v |v_z|))): 0 at rest, grows, bounded by 3.
    """
    v = _vec3(base_lin_vel).astype(np.float64)
    w = _vec3(base_ang_vel).astype(np.float64)
    w2 = w[:, 0] ** 2 + w[:, 1] ** 2
    vz = np.abs(v[:, 2])
    if params.literal_reading:
        return params.bm_scale * np.exp(-params.bm_w_k * w2 + params.bm_v_k * vz)
    return params.bm_scale * (1.0 - np.exp(-(params.bm_w_k * w2 + params.bm_v_k * vz)))


def magnet_target(
    phase: np.ndarray | None,
    contact: np.ndarray,
    command: np.ndarray | None,
    params: RewardParams,
) -> np.ndarray:
    """(W, 4) float32 c_i of R_am: contact flag, or 1 outside the swing window ('clock')."""
    if params.magnet_clock:
        return (~swing_mask(phase, command, params)).astype(np.float32)
    return (np.asarray(contact) != 0).astype(np.float32)


def r_action_magnet(
    magnet_act: np.ndarray,
    contact: np.ndarray,
    params: RewardParams,
    phase: np.ndarray | None = None,
    command: np.ndarray | None = None,
) -> np.ndarray:
    """R_am = scale * sum_i (c_i - a_magnet,i)^2; a_magnet the raw magnet outputs (W, 4).

    c_i per ``params.magnet_target``; the 'clock' reading needs ``phase`` and ``command``.
    """
    if params.magnet_clock and (phase is None or command is None):
        raise ValueError("magnet_target 'clock' needs the gait phase and the command")
    d = magnet_target(phase, contact, command, params) - _f32(magnet_act)
    return params.am_scale * np.sum(d * d, axis=1)


# --------------------------------------------------------------------------- total


def combine_terms(terms: np.ndarray, params: RewardParams) -> tuple[np.ndarray, np.ndarray]:
    """(factor, total) from (W, 16) terms: factor = exp(-k sum penalties), total = P factor."""
    t = np.asarray(terms, dtype=np.float64)
    pos = sum(t[:, TERM_INDEX[n]] for n in POSITIVE_TERMS)
    pen = sum(t[:, TERM_INDEX[n]] for n in PENALTY_TERMS)
    if not params.literal_reading:
        pos = np.maximum(pos, 0.0)
    factor = np.exp(-params.penalty_k * pen)
    return factor, pos * factor


def compute_rewards_ref(
    base_lin_vel: np.ndarray,
    base_ang_vel: np.ndarray,
    base_up: np.ndarray,
    command: np.ndarray,
    phase: np.ndarray,
    foot_z: np.ndarray,
    foot_vel: np.ndarray,
    contact: np.ndarray,
    q: np.ndarray,
    q_nominal: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    tau: np.ndarray,
    act: np.ndarray,
    act_prev: np.ndarray,
    act_prev2: np.ndarray,
    magnet_act: np.ndarray,
    kappa: np.ndarray | float,
    smooth_on: np.ndarray | int,
    params: RewardParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All sixteen terms, the penalty factor and the total, per world.

    Shapes as in the kernel: (W, 3) vectors, (W, 4) per foot, (W, 4, 3) foot velocities,
    (W, 12) per joint, q_nominal (12,); kappa and smooth_on scalars or (1,) arrays.

    Returns:
        terms (W, 16) float32 in :data:`REWARD_TERMS` order, factor (W,) float32 =
        exp(-0.2 sum penalties), total (W,) float32 = P * factor.
    """
    k = _scalar(kappa)
    s = int(_scalar(smooth_on))
    p = params
    cols = {
        "lv": r_lin_vel(base_lin_vel, command, k, p),
        "av": r_ang_vel(base_ang_vel, command, k, p),
        "sc": r_stand_contact(contact, command, p),
        "g": r_gait(phase, contact, command, p),
        "fh": r_foot_height(phase, foot_z, command, p),
        "fs": r_foot_slip(foot_vel, contact, k, p),
        "fc": r_foot_clearance(phase, foot_z, foot_vel, contact, command, p),
        "o": r_orientation(base_up, p),
        "tau": r_torque(tau, k, p),
        "jp": r_joint_pos(q, q_nominal, command, p),
        "js": r_joint_vel(qd, p),
        "ja": r_joint_acc(qdd, p),
        "as1": r_action_smooth1(act, act_prev, s, p),
        "as2": r_action_smooth2(act, act_prev, act_prev2, s, p),
        "bm": r_base_motion(base_lin_vel, base_ang_vel, p),
        "am": r_action_magnet(magnet_act, contact, p, phase, command),
    }
    terms = np.stack([np.asarray(cols[n], dtype=np.float64) for n in REWARD_TERMS], axis=1)
    factor, total = combine_terms(terms, p)
    return terms.astype(np.float32), factor.astype(np.float32), total.astype(np.float32)
