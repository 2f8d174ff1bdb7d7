"""Typed configuration for every magwarp command, with dotted ``key=value`` overrides.

One tree of frozen dataclasses holds every tunable number. Commands build the default tree
(or a preset), then apply ``--set section.field=value`` overrides; unknown keys and values
that do not parse as the field's type raise :class:`ConfigError` (a one-line message).
``magwarp config`` prints the generated table of every key (docs/config.md).
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from magwarp.errors import ConfigError

if TYPE_CHECKING:
    from magwarp.kernels.reference.rewards import RewardParams


@dataclass(frozen=True)
class SimConfig:
    """Physics and control timing of the Newton climbing env."""

    physics_dt: float = 0.0025
    """Physics step [s]; 5 ms EPM switching = 2 steps, 0-8 ms delay = 0-3 steps."""
    decimation: int = 8
    """Physics steps per policy step: 8 x 2.5 ms = 20 ms (50 Hz control)."""
    episode_length_s: float = 20.0
    """Training episode length [s] (time-outs are bootstrapped)."""
    action_scale: float = 0.5
    """Joint target = nominal + action_scale x clip(action) [rad]."""
    action_clip: float = 4.0
    """Raw joint actions are clipped to +-action_clip before scaling."""
    reset_yaw_range: float = 0.5
    """Initial heading drawn uniformly in +-reset_yaw_range [rad] about the surface normal."""
    solver_iterations: int = 100
    solver_ls_iterations: int = 50
    solver_tolerance: float = 1e-8
    """MuJoCo solver tolerance: the solver stops once every world's cost improves less
    (a larger value cuts iterations under magnet load; docs/performance.md)."""
    solver_ls_tolerance: float = 0.01
    """MuJoCo line-search tolerance."""
    njmax: int | None = None
    """MuJoCo constraint rows per world (None: assets/robot.toml [sim])."""
    nconmax: int | None = None
    """MuJoCo contacts per world (None: assets/robot.toml [sim])."""
    impratio: float = 10.0
    """MuJoCo frictional-to-normal impedance ratio: > 1 makes sticking friction stiffer
    (less creep of a magnet-loaded foot under a sustained shear load)."""
    cone: str | None = None
    """Friction cone, pyramidal or elliptic (None: assets/robot.toml [sim])."""
    graph: bool = True
    """Capture the decimated step as one Warp graph (CUDA graph; a Warp CPU graph on CPU).
    The ``mujoco_c`` backend steps eagerly whatever this says."""
    backend: str = "auto"
    """Physics backend. ``mujoco_warp``: Newton's SolverMuJoCo on MuJoCo Warp, for CUDA or
    the CPU. ``mujoco_c``: the CPU only, MuJoCo's C implementation with one model and data
    per world behind Newton's model and state (magwarp.native_solver), the same physics
    (tests/test_native_solver.py) many times faster on a CPU (docs/performance.md).
    ``auto``: ``mujoco_c`` on the CPU, ``mujoco_warp`` on CUDA."""
    backend_threads: int = 1
    """``mujoco_c``: threads that step the worlds (MuJoCo releases the GIL in mj_step)."""
    solver_cap_prints: bool = False
    """``mujoco_warp``: let the solver print a line whenever a world's solve or line search
    stops at its cap. At the training presets' cap of 15 that is 1-2 % of the
    world-substeps, over a million lines in an 8-minute GPU training call, so it is off
    by default; the cap is reached all the same, and the other overflow prints stay on."""
    gravity_feedforward: bool = False
    """Static gravity compensation: stance legs (magnet commanded ON and attached) get the
    joint torques -J^T f of the foot forces f that hold the robot's weight in static
    equilibrium, added to the PD torque (kernels.feedforward; a controller's own
    feed-forward, e.g. the MPC's, replaces it). Off: the paper's action space, PD targets
    only."""
    settle_steps: int = 1
    """Control steps at an episode's start whose joint actions are replaced by 0 (the
    nominal pose) before they reach the PD targets; the magnet commands pass. The placed
    robot settles on its feet, and the reset's magnet draws on its pads, before the policy
    moves a joint: a policy's first action, computed from an observation without history,
    otherwise tips a front foot on its passive ankle (0: the policy acts from the first
    step; docs/results.md, "Waiting for support")."""
    failed_foot_swings_next: bool = False
    """Beyond the paper: at each swing window's start (and an episode's first step), a foot
    whose last draw failed and that has not lifted off since swings next. The gait clock
    jumps forward to its window, so the robot replaces the failed foot before it lifts a
    held one (kernels.gait; docs/results.md, "A failed foot swings next"). The clock reads
    the sim's draw outcome: on hardware that needs a pad that senses its own hold. Off: the
    paper's clock, phi_i = 2 pi t / T + (pi/2) i from the episode time."""
    swing_waits_for_touchdown: bool = False
    """Beyond the paper: the gait clock does not open the next leg's swing window while
    another foot is still in the air (lifted off and not yet touched down, by the adhesion
    state): it holds at the end of the current window until that foot lands, so a swing that
    a noisy or slow leg leaves short never leaves the robot on two feet (kernels.gait;
    docs/results.md, "Late touchdowns"). On hardware it needs a touchdown sensor or the
    estimator's contact. Off: the paper's clock runs on the episode time."""
    swing_lift: float = 0.0
    """[m] Beyond the paper: a swing prior added to the policy's joint targets. In each
    leg's swing window (a non-zero command, after the settle steps) its targets move along
    the joint direction that lifts the ankle from the surface at the nominal pose, by
    sin(pi u) times this height, u the window's progress (kernels.gait). The policy's
    actions are residuals around a step instead of around a standing pose. 0: the paper's
    action space (docs/env.md, "Swing lift")."""
    touchdown_press: float = 0.0
    """[m] Beyond the paper: with the swing prior, each landing ankle aims this far below
    the surface around its touchdown, deepening over its swing window's second half and
    letting go over the first quarter-cycle of stance (kernels.gait), so the leg pushes a
    foot that landed on its rim flat. Live under the same conditions as ``swing_lift``.
    0: none (docs/env.md, "Touchdown press")."""
    swing_stride: float = 0.0
    """[m] Beyond the paper: a stride prior added to the policy's joint targets, the
    largest half-stride. Each ankle moves back over its stance, relative to the base, by
    the distance the commanded velocity (v + wz x r) covers in it, and forward again over
    its swing window, capped at this half-stride and ramped in over the first period
    after the settle steps (kernels.gait). 0: the paper's action space (docs/env.md,
    "Swing stride")."""

    def __post_init__(self) -> None:
        if self.settle_steps < 0:
            raise ConfigError(f"env.sim.settle_steps must be >= 0, got {self.settle_steps}")
        if not math.isfinite(self.swing_lift) or not 0.0 <= self.swing_lift <= 0.05:
            raise ConfigError(f"env.sim.swing_lift must be in [0, 0.05] m, got {self.swing_lift}")
        if not math.isfinite(self.touchdown_press) or not 0.0 <= self.touchdown_press <= 0.02:
            raise ConfigError(
                f"env.sim.touchdown_press must be in [0, 0.02] m, got {self.touchdown_press}"
            )
        if not math.isfinite(self.swing_stride) or not 0.0 <= self.swing_stride <= 0.15:
            raise ConfigError(
                f"env.sim.swing_stride must be in [0, 0.15] m, got {self.swing_stride}"
            )


@dataclass(frozen=True)
class AdhesionSettings:
    """EPM adhesion model (DESIGN.md section 3); see docs/adhesion.md."""

    law: str = "reluctance"
    """Gap law: reluctance (F0/(1+g/g0)^2) or exponential (F0 exp(-g/lambda))."""
    f0: float = 697.0
    g0: float = 0.36e-3
    lam: float = 0.376e-3
    contact_tol: float = 0.5e-3
    liftoff_height: float = 3.0e-3
    switch_time: float = 5.0e-3
    mode: str = "realistic"
    """realistic, or ideal (the paper's 'w/o modeling')."""
    alignment: str = "continuous"
    """continuous (per-point gap law), or binary (force only when flush)."""
    epm_rule: str = "sim"
    """sim (DESIGN.md section 3), or hardware (ON unless c~ < 0.5 for > 20 ms)."""
    hw_release_time: float = 0.02
    approach_limit: bool = True
    """Cap the pull on sample points above the surface to what closes their gap in one
    physics step (a speculative bound: a discrete step never drives a foot through)."""
    approach_allowance: float = 2e-3
    """[m] overshoot the capped pull may cause in one step (larger: more pull on raised
    points, deeper penetration; 0.5 mm before 2026-12-14, which let exploration noise
    peel stance feet: docs/adhesion.md, "Approach limit")."""
    approach_limit_in_contact: bool = True
    """Keep that cap on a foot that already touches (True), or cap only feet that touch
    nowhere (False): then a tilted stance foot keeps the gap law's pull on its raised
    points instead of peeling open (docs/adhesion.md, "Approach limit")."""
    patches: str = ""
    """Non-ferromagnetic rectangles 'x0:y0:x1:y1[,...]' [m], shared by all worlds."""
    file: str = ""
    """Optional TOML with fitted gap-law parameters (magwarp fit-adhesion)."""


@dataclass(frozen=True)
class CommandSettings:
    vx: tuple[float, float] = (-0.5, 0.5)
    vy: tuple[float, float] = (-0.3, 0.3)
    wz: tuple[float, float] = (-0.5, 0.5)
    standing_fraction: float = 0.1


@dataclass(frozen=True)
class RandomizationSettings:
    enabled: bool = True
    kp: tuple[float, float] = (0.4, 0.6)
    kd: tuple[float, float] = (0.12, 0.18)
    friction: tuple[float, float] = (0.3, 0.5)
    noise_scale: tuple[float, float] = (1.0, 1.0)
    action_delay_s: tuple[float, float] = (0.0, 0.008)
    ankle_kp: tuple[float, float] = (0.04, 0.06)
    ankle_kd: tuple[float, float] = (0.0005, 0.0015)
    ori_bias: float = 0.05
    notify_every_step: bool = False
    """Hand re-drawn gains/friction to the solver after every step (a host sync on CUDA);
    False: at reset() and at every set_iteration() (once per training iteration)."""


@dataclass(frozen=True)
class ObservationSettings:
    history: int = 3
    """Control steps of measured joint position/velocity history (t-1 .. t-h)."""
    filter_alpha: float = 0.35
    noise: bool = True
    critic_stuck_clock: bool = False
    """Append the all-attached timer / 5 s (the stuck rule's clock) to the critic's
    privileged state (31 entries instead of 30), so the value sees a stuck termination
    coming. A checkpoint trained without it resumes with zero critic weights for it."""
    magnet_target_hold: bool = False
    """The learner's magnet target (what ``ppo.magnet_loss=regression`` fits) keeps a swing
    leg ON while any other leg is unattached (a failed draw, a foot not yet down), so the
    gait waits for three-leg support instead of leaving the robot on two feet. Off: the
    clock's stance indicator alone. Forced releases and the evaluation do not use it."""
    stride_relative: bool = False
    """With env.sim.swing_stride: the policy observes its joint positions (and their
    history) and its ankle positions less the stride's joint and ankle offsets of the next
    step, and R_jp measures the posture about the stride, so the walk looks to the policy
    and the posture penalty like a step in place (docs/env.md, "Swing stride"). Off: the
    measured positions, and R_jp about the nominal pose."""


@dataclass(frozen=True)
class RewardSettings:
    variant: str = "default"
    """default (documented working scales) or literal (the paper's printed constants)."""
    magnet_target: str = "auto"
    """c_i of R_am: clock (1 outside the leg's swing window, the Phase-1 text), contact (the
    foot touches the surface, Table II as printed) or auto (the variant's: default clock,
    literal contact). docs/rewards.md."""
    lv_scale: float | None = None
    """R_lv's weight; None = the variant's (3.0)."""
    lv_k: float | None = None
    """[s^2/m^2] R_lv width exp(-k |v_des - v|^2); None = the variant's (default 25)."""
    av_scale: float | None = None
    """R_av's weight; None = the variant's (3.0)."""
    av_k: float | None = None
    """[s^2/rad^2] R_av width; None = the variant's (default 16)."""
    fs_scale: float | None = None
    """[s^2/m^2] R_fs (foot slip) scale; None = the variant's (default 10)."""
    jp_moving: float | None = None
    """[1/rad^2] R_jp's alpha under a moving command; None = the variant's (0.75). Longer
    strides leave the nominal pose further, so this weight sets how fast a walk pays."""
    penalty_k: float | None = None
    """k of the factor exp(-k sum penalties); None = the variant's (0.2, the paper's)."""
    swing_hold: bool = False
    """Judge a leg's swing window as stance in R_g, R_fh, R_fc and R_am while any other leg
    is unattached (by the privileged attachment, a reset's draws included): the reward's
    gait waits for three-leg support, as the magnet target does with
    env.observations.magnet_target_hold. Off: the clock's windows alone."""
    swing_clearance: float = 0.0
    """[m] Beyond the paper: a swing-window foot counts as touching, for every reward term,
    until its lowest point is more than this above the surface, so R_g pays only for a
    swing that clears it. 0 = the adhesion model's contact flag (within contact_tol, the
    paper's reading); at or above env.adhesion.liftoff_height (3 mm) a rewarded swing
    re-arms the foot's draw. docs/rewards.md."""

    def params(self) -> RewardParams:
        """The kernels' ``RewardParams`` of these settings (ConfigError on a bad value)."""
        from magwarp.kernels.reference.rewards import MAGNET_TARGETS, VARIANTS, RewardParams

        if self.variant not in VARIANTS:
            raise ConfigError(
                f"env.reward.variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}"
            )
        if self.magnet_target != "auto" and self.magnet_target not in MAGNET_TARGETS:
            raise ConfigError(
                f"env.reward.magnet_target must be auto, {' or '.join(MAGNET_TARGETS)}, "
                f"got {self.magnet_target!r}"
            )
        if not math.isfinite(self.swing_clearance) or not 0.0 <= self.swing_clearance <= 0.05:
            raise ConfigError(
                f"env.reward.swing_clearance must be in [0, 0.05] m, got {self.swing_clearance}"
            )
        params = RewardParams.from_variant(self.variant)
        if self.magnet_target != "auto":
            params = dataclasses.replace(params, magnet_target=self.magnet_target)
        return dataclasses.replace(params, **self._scale_overrides())

    def _scale_overrides(self) -> dict[str, float]:
        overrides = {}
        for name in REWARD_SCALE_OVERRIDES:
            value = getattr(self, name)
            if value is None:
                continue
            # penalty_k 0 = no penalties at all, jp_moving 0 = no pose penalty while moving; a
            # zero scale or width is not a setting
            zero_ok = name in ("penalty_k", "jp_moving")
            if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not zero_ok):
                bound = ">= 0" if zero_ok else "> 0"
                raise ConfigError(f"env.reward.{name} must be finite and {bound}, got {value}")
            overrides[name] = float(value)
        return overrides


REWARD_SCALE_OVERRIDES: tuple[str, ...] = (
    "lv_scale", "lv_k", "av_scale", "av_k", "fs_scale", "jp_moving", "penalty_k",
)
"""RewardSettings fields that replace the RewardParams field of the same name when set."""


@dataclass(frozen=True)
class CurriculumSettings:
    flat_end: int = 1200
    theta_ramp: int = 20000
    p_start: int = 21200
    p_ramp: int = 13800
    p_final: float = 0.85
    kappa_base: float = 0.99975
    smooth_start: int = 1000
    curriculum: bool = True
    """False = the paper's 'w/o curriculum' (wall and adhesion from t = 0)."""
    probabilistic: bool = True
    """False = the paper's 'w/o probabilistic adhesion' (Prob_attach = 1)."""
    flat_adhesion: bool = False
    """True: the adhesion forces are on in phase 1 too (the floor with the magnets pulling;
    not the paper's curriculum), so the flat stage trains its magnet timing against a real
    pull before the wall. docs/curriculum.md."""


@dataclass(frozen=True)
class TerminationSettings:
    min_release_time: float = 0.0
    """[s] how long a foot must stay unattached to restart the 5 s all-attached ("stuck")
    timer; 0 = any unattached control step restarts it (the paper's rule, always used by
    magwarp eval). A training run can set e.g. 0.1 so that a one-step magnet blip drawn
    by the exploration noise no longer escapes the rule."""

    def __post_init__(self) -> None:
        from magwarp.kernels.reference.termination import TerminationParams

        stuck_time = TerminationParams.stuck_time  # a release longer than it never counts
        if not 0.0 <= self.min_release_time < stuck_time:
            raise ConfigError(
                f"env.termination.min_release_time must be in [0, {stuck_time:g}) s, "
                f"got {self.min_release_time}"
            )


@dataclass(frozen=True)
class ExplorationSettings:
    forced_release: float = 0.0
    """Fraction of the worlds (the first round(f * W)) whose magnets the gait clock switches
    off in each leg's swing window, whatever the policy commands (its command still earns
    R_am). A training aid that makes PPO meet the three-leg stance on the wall, which its
    exploration noise does not reach; 0 = off, and magwarp eval always turns it off."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.forced_release <= 1.0:
            raise ConfigError(
                f"env.exploration.forced_release must be in [0, 1], got {self.forced_release}"
            )


@dataclass(frozen=True)
class EnvConfig:
    num_worlds: int = 16
    device: str = "cpu"
    seed: int = 0
    theta_deg: float | None = None
    """Fixed gravity rotation [deg]; None = driven by the curriculum."""
    p_attach: float | None = None
    """Fixed Prob_attach; None = driven by the curriculum."""
    p_attach_range: tuple[float, float] | None = None
    """Training: `(low, high)` to draw each episode's Prob_attach uniformly in [low, high]
    at its reset, per world, in place of `p_attach` and the curriculum's value, from the
    curriculum's Prob_attach phase on (`curriculum.p_start`) while `curriculum.probabilistic`
    is on. A policy then meets sound steel and frequent failures in one batch. None = off;
    magwarp eval always turns it off."""
    sim: SimConfig = field(default_factory=SimConfig)
    adhesion: AdhesionSettings = field(default_factory=AdhesionSettings)
    commands: CommandSettings = field(default_factory=CommandSettings)
    randomization: RandomizationSettings = field(default_factory=RandomizationSettings)
    observations: ObservationSettings = field(default_factory=ObservationSettings)
    reward: RewardSettings = field(default_factory=RewardSettings)
    curriculum: CurriculumSettings = field(default_factory=CurriculumSettings)
    termination: TerminationSettings = field(default_factory=TerminationSettings)
    exploration: ExplorationSettings = field(default_factory=ExplorationSettings)


# --------------------------------------------------------------------------- overrides


def _parse_value(text: str, annotation: Any, key: str) -> Any:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if text.strip().lower() in ("none", "null") and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _parse_value(text, inner[0], key)
    if annotation is bool:
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"--set {key}: expected true/false, got {text!r}")
    if annotation is int:
        try:
            return int(text)
        except ValueError:
            raise ConfigError(f"--set {key}: expected an integer, got {text!r}") from None
    if annotation is float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"--set {key}: expected a number, got {text!r}") from None
    if annotation is str:
        return text
    if origin is tuple:
        parts = [p for p in text.replace("(", "").replace(")", "").split(",") if p.strip()]
        if len(parts) != len(args):
            raise ConfigError(
                f"--set {key}: expected {len(args)} comma-separated values, got {text!r}"
            )
        return tuple(_parse_value(p.strip(), a, key) for p, a in zip(parts, args, strict=True))
    raise ConfigError(f"--set {key}: unsupported field type {annotation!r}")


def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def apply_override(cfg: Any, key: str, text: str) -> Any:
    """Return a copy of the dataclass tree ``cfg`` with dotted ``key`` set from ``text``."""
    head, _, rest = key.partition(".")
    types_ = _field_types(type(cfg))
    if head not in types_:
        raise ConfigError(f"unknown config key {key!r} (see `magwarp config` for the list)")
    current = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"unknown config key {key!r} ({head!r} has no sub-keys)")
        return dataclasses.replace(cfg, **{head: apply_override(current, rest, text)})
    if dataclasses.is_dataclass(current):
        raise ConfigError(f"config key {key!r} is a section; set one of its fields")
    return dataclasses.replace(cfg, **{head: _parse_value(text, types_[head], key)})


def apply_overrides(cfg: Any, items: list[str] | tuple[str, ...]) -> Any:
    """Apply ``key=value`` strings in order."""
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"malformed --set {item!r}: expected key=value")
        cfg = apply_override(cfg, key.strip(), value.strip())
    return cfg


def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> value for every leaf field."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a dataclass tree from :func:`to_dict` output (lists become tuples)."""
    kwargs = {}
    types_ = _field_types(cls)
    for name, value in data.items():
        if name not in types_:
            raise ConfigError(f"unknown config key {name!r} in saved config")
        ann = types_[name]
        if dataclasses.is_dataclass(ann):
            kwargs[name] = from_dict(ann, value)
        elif isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def config_hash(cfg: Any) -> str:
    import hashlib

    blob = json.dumps(to_dict(cfg), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def describe(cls: type, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key, type, default, doc) rows for the generated config table."""
    import ast
    import inspect
    import textwrap

    docs: dict[str, str] = {}
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, nxt in zip(body, [*body[1:], None], strict=True):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    except (OSError, TypeError):
        pass
    rows = []
    default = cls()
    for name, ann in _field_types(cls).items():
        value = getattr(default, name)
        if dataclasses.is_dataclass(value):
            rows.extend(describe(type(value), f"{prefix}{name}."))
        else:
            tname = getattr(ann, "__name__", str(ann)).replace("typing.", "")
            rows.append((f"{prefix}{name}", tname, repr(value), docs.get(name, "")))
    return rows


def patch_rects(spec: str) -> list[tuple[float, float, float, float]]:
    """Rectangles ``(x0, y0, x1, y1)`` [m] of a patch spec ``x0:y0:x1:y1[,...]``
    (``adhesion.patches``, ``--patches``), corners sorted, each finite with a positive area.

    Lives here, beside the setting, so that ``magwarp scene`` parses it without the env."""
    rects = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        parts = item.split(":")
        if len(parts) != 4:
            raise ConfigError(f"patch {item!r}: expected x0:y0:x1:y1 in metres")
        try:
            x0, y0, x1, y1 = (float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"patch {item!r}: expected numbers") from None
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
            raise ConfigError(f"--patches {spec!r}: coordinates must be finite")
        x0, x1, y0, y1 = min(x0, x1), max(x0, x1), min(y0, y1), max(y0, y1)
        if x1 <= x0 or y1 <= y0:
            raise ConfigError(f"--patches {spec!r}: a rectangle has zero area")
        rects.append((x0, y0, x1, y1))
    return rects
