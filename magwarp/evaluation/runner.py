"""Run a controller in the climbing env and log every episode for the paper's metrics.

For each evaluated condition (theta, p_attach) the env runs ``ceil(N / W)`` batches on its
W parallel worlds; in a batch every world starts a fresh episode at a reset and is counted
until that first episode ends (the env resets it and starts another, which is not
counted). The env's own episode length is the horizon, so its time-out ends the
episode at T_hor and its fall / stuck criteria are the early terminations.

Per control step, on the env's device (torch views of the env's Warp arrays, one host
read every ten steps to stop a batch early once every world has ended):

- velocity sample ``[vx, vy, wz]`` (``base_lin_vel_h[:2]``, ``base_ang_vel_h[2]``) against
  the episode's command, for steps after which the world did not end;
- retention sample: per leg, clock stance (``swing == 0``) and ``attached and force_n > 0``
  for every step of the episode, the last one included;
- adhesion failures: the increase of ``failed_count`` (cumulative per foot since the reset)
  over the step, for steps after which the world did not end, plus the failed draws of
  the placement at the reset (time 0).

The env resets an ended world inside ``step``: its pose, velocities and failure counters
then already describe the next episode, so the last step of every episode contributes no
velocity sample and its failures are not seen (docs/evaluation.md quantifies this); its
clock and adhesion outputs are not refreshed by the reset and are still the step's own.

Evaluation conditions are the same for every controller: the adhesion section is the
default realistic model (``adhesion.mode = "realistic"``, whatever a policy was trained
with) with ``--patches``, and the termination section is the paper's stuck rule (a
training run's ``env.termination.min_release_time`` is not carried over), and the solver
runs to the library's iteration cap (a training preset's ``sim.solver_iterations = 15`` is
a MuJoCo Warp speed setting, under which MuJoCo C lets a walk slide: docs/env.md); only p_attach,
theta and the patches change, and ``--set`` may change other keys (not the ones the
options pin).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from magwarp.config import (
    AdhesionSettings,
    EnvConfig,
    ExplorationSettings,
    SimConfig,
    TerminationSettings,
    apply_overrides,
    patch_rects,
    to_dict,
)
from magwarp.errors import ConfigError, DeviceError, MagwarpError
from magwarp.evaluation.metrics import TILTED_TOUCHDOWN_DEG, EpisodeLog, summarize

MAX_DEFAULT_WORLDS = 64
STOP_CHECK_EVERY = 10
"""Control steps between host reads of "has every world ended?"."""

PINNED_KEYS: dict[str, str] = {
    "num_worlds": "--worlds",
    "device": "--device",
    "seed": "--seed",
    "theta_deg": "--theta",
    "p_attach": "--p-attach",
    "sim.episode_length_s": "--horizon",
    "adhesion.patches": "--patches",
}
"""``--set`` keys that an option of ``magwarp eval`` owns."""


class NotAvailableError(MagwarpError):
    """A controller kind that this version of magwarp cannot evaluate yet."""


MAGNET_SOURCES = ("controller", "clock")
"""Values of ``--magnets``: the controller's own magnet commands or the gait clock's."""
ACTION_MODES = ("mean", "sampled", "sampled-magnets")
"""Values of ``--actions``: a policy's mean actions (the evaluation), or samples of its
training distribution, for all 16 actions or for the 4 magnet commands only (diagnostics)."""
MAX_JOINT_NOISE = 1.0
"""The largest ``--joint-noise`` std [action units]."""


@dataclass(frozen=True)
class EvalOptions:
    """What ``magwarp eval`` was asked (see cli/commands_eval.py for the meanings)."""

    episodes: int = 100
    horizon_s: float = 10.0
    p_attach: tuple[float, ...] = (1.0, 0.85)
    theta_deg: tuple[float, ...] = (90.0,)
    patches: str = ""
    device: str = "cpu"
    worlds: int | None = None
    seed: int = 0
    overrides: tuple[str, ...] = ()
    label: str | None = None
    controller: str | None = None
    policy: str | None = None
    trace: str | None = None
    """Path of the per-leg trace of world 0's first episode of the first condition."""
    record: str | None = None
    """Path of the USD recording of the same episode (``.usd``, ``.usda`` or ``.usdc``)."""
    magnets: str = "controller"
    """Who commands the magnets: ``controller`` (its own outputs) or ``clock`` (ON outside
    each leg's swing window of the gait clock, OFF in it: a diagnostic that separates the
    controller's legs from its magnet timing)."""
    actions: str = "mean"
    """A policy's actions: ``mean`` (deterministic, the evaluation of DESIGN.md), ``sampled``
    (drawn from the training distribution, mean + std * N(0, 1), seeded by ``seed``) or
    ``sampled-magnets`` (only the 4 magnet commands drawn): diagnostics of what the
    exploration noise does that the mean does not."""
    joint_noise: float = 0.0
    """Std of white Gaussian noise added to any controller's 12 joint actions every control
    step (action units; seeded by ``seed``): a diagnostic of how much exploration-like
    noise a gait survives. 0: none."""

    @property
    def num_worlds(self) -> int:
        if self.worlds is not None:
            return int(self.worlds)
        return min(self.episodes, MAX_DEFAULT_WORLDS)


# --------------------------------------------------------------------------- parsing


def parse_float_list(text: str, option: str, lo: float, hi: float) -> tuple[float, ...]:
    """``"1.0,0.85"`` -> (1.0, 0.85); ConfigError if empty, not numbers or outside [lo, hi]."""
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    if not items:
        raise ConfigError(f"{option}: expected comma-separated numbers, got {text!r}")
    out = []
    for s in items:
        try:
            v = float(s)
        except ValueError:
            raise ConfigError(f"{option}: {s!r} is not a number") from None
        if not math.isfinite(v) or not lo <= v <= hi:
            raise ConfigError(f"{option}: {s} is outside [{lo:g}, {hi:g}]")
        out.append(v)
    return tuple(out)


def check_patches(spec: str) -> str:
    """Validate a ``--patches`` spec (rectangles ``x0:y0:x1:y1[,...]`` in metres)."""
    if not spec.strip():
        return ""
    patch_rects(spec)
    return spec.strip()


def validate(opts: EvalOptions) -> None:
    """Cheap checks of the options (no env, no warp): ConfigError with one line."""
    if opts.episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {opts.episodes}")
    if not (math.isfinite(opts.horizon_s) and opts.horizon_s > 0):
        raise ConfigError(f"--horizon must be > 0 s, got {opts.horizon_s}")
    if opts.num_worlds < 1:
        raise ConfigError(f"--worlds must be >= 1, got {opts.worlds}")
    if not opts.p_attach:
        raise ConfigError("--p-attach: give at least one value")
    for p in opts.p_attach:
        if not 0.0 <= p <= 1.0:
            raise ConfigError(f"--p-attach: {p:g} is outside [0, 1]")
    for th in opts.theta_deg:
        if not 0.0 <= th <= 180.0:
            raise ConfigError(f"--theta: {th:g} is outside [0, 180] degrees")
    dev = opts.device
    if not (dev == "cpu" or dev.startswith("cuda")):
        raise DeviceError(f"unknown device {dev!r} (use cpu or cuda)")
    for item in opts.overrides:
        key = item.partition("=")[0].strip()
        if key == "adhesion.mode":
            raise ConfigError(
                "--set adhesion.mode: evaluation always uses the realistic adhesion model"
            )
        if key in PINNED_KEYS:
            raise ConfigError(f"--set {key}: set by {PINNED_KEYS[key]}, not by --set")
    if opts.magnets not in MAGNET_SOURCES:
        raise ConfigError(
            f"--magnets must be one of {', '.join(MAGNET_SOURCES)}, got {opts.magnets!r}"
        )
    if opts.actions not in ACTION_MODES:
        raise ConfigError(
            f"--actions must be one of {', '.join(ACTION_MODES)}, got {opts.actions!r}"
        )
    if opts.actions != "mean" and (
        opts.policy is None or Path(opts.policy).suffix.lower() == ".onnx"
    ):
        raise ConfigError("--actions sampled* needs a --policy checkpoint (.pt or pretrained)")
    if not (math.isfinite(opts.joint_noise) and 0.0 <= opts.joint_noise <= MAX_JOINT_NOISE):
        raise ConfigError(f"--joint-noise must be in [0, {MAX_JOINT_NOISE:g}], got "
                          f"{opts.joint_noise:g}")  # fmt: skip
    if opts.record is not None:
        from magwarp.usd.scene import check_usd_path, require_pxr

        check_usd_path(opts.record, "--record")
        require_pxr()


# --------------------------------------------------------------------------- controllers


class Controller(Protocol):
    """What the runner drives: ``bind`` once to the env, ``act`` every control step."""

    name: str
    standing: bool
    """True: the controller is evaluated under the standing command (0, 0, 0)."""
    default_label: str

    def base_env_config(self) -> EnvConfig: ...

    def bind(self, env) -> None: ...

    def describe(self) -> dict[str, Any]: ...

    def act(self, env) -> tuple[Any, ...]:
        """(actions (W, 16), contact_prob (W, 4) or None[, feedforward (W, 12) or None])
        for the env's current state; feedforward joint torques [N m] are optional."""
        ...


class HoldController:
    """Joints held at the nominal pose (zero joint actions), magnets commanded ON (1.0),
    the standing command, the simulator's contact flag in place of an estimator."""

    name = "hold"
    standing = True
    default_label = "hold"

    def base_env_config(self) -> EnvConfig:
        return EnvConfig()

    def bind(self, env) -> None:
        self._actions = env.actions.new_zeros(env.actions.shape)
        self._actions[:, 12:] = 1.0

    def describe(self) -> dict[str, Any]:
        return {}

    def act(self, env):
        return self._actions, None


class GaitController:
    """The gait priors without a policy: nominal joint actions, the env's swing lift and
    stride (``sim.swing_lift`` 2 cm and ``sim.swing_stride`` 6 cm unless ``--set``), the
    gravity feed-forward and the gait rule on, each magnet OFF in its leg's swing window of
    the clock and ON otherwise, the moving commands, the contact flag as the estimator.

    A baseline for a policy trained with the priors: what they give before learning."""

    name = "gait"
    standing = False
    default_label = "gait prior"

    def base_env_config(self) -> EnvConfig:
        base = EnvConfig()
        sim = dataclasses.replace(base.sim, swing_lift=0.02, swing_stride=0.06,
                                  gravity_feedforward=True,
                                  failed_foot_swings_next=True)  # fmt: skip
        return dataclasses.replace(base, sim=sim)

    def bind(self, env) -> None:
        import warp as wp

        self._actions = env.actions.new_zeros(env.actions.shape)
        self._swing = wp.to_torch(env.buf.swing)

    def describe(self) -> dict[str, Any]:
        return {}

    def act(self, env):
        magnets = self._actions[:, 12:]
        magnets.copy_(self._swing).neg_().add_(1.0)  # 1 - swing, in place
        return self._actions, None


class PolicyController:
    """A ``magwarp train`` checkpoint (.pt): deterministic actions of the concurrent policy,
    its estimator's contact probability as c~ (``ConcurrentPolicy.act_inference``)."""

    name = "policy"
    standing = False

    def __init__(self, path: Path):
        from magwarp.rl import load_checkpoint
        from magwarp.rl.checkpoint import config_from_checkpoint

        self.path = Path(path)
        self.ckpt = load_checkpoint(self.path, map_location="cpu")
        self.ppo = config_from_checkpoint(self.ckpt)
        extra = self.ckpt.get("extra", {})
        self.train_env: EnvConfig | None = None
        self.ablation: str | None = None
        self.preset: str | None = None
        if "config" in extra:
            from magwarp.train import config_from_json

            self.train_env = config_from_json(extra["config"]).env
            with contextlib.suppress(TypeError, ValueError, AttributeError):
                saved = json.loads(extra["config"])
                self.ablation = saved.get("ablation")
                self.preset = saved.get("preset")
        self.default_label = self.ablation or self.path.stem
        self.policy = None

    def base_env_config(self) -> EnvConfig:
        """The env the policy was trained in (observation layout, timing, DR, commands)."""
        return self.train_env or EnvConfig()

    def bind(self, env) -> None:
        from magwarp.rl import CheckpointError, ConcurrentPolicy, check_layout_hash
        from magwarp.rl.protocol import torch_device

        check_layout_hash(self.ckpt, env.layout.hash())
        dims = self.ckpt["dims"]
        want = {"obs": env.obs.shape[1], "privileged": env.privileged.shape[1],
                "actions": env.num_actions, "estimator_offset": env.estimator_offset}  # fmt: skip
        for k, v in want.items():
            if int(dims.get(k, -1)) != int(v):
                raise CheckpointError(
                    f"checkpoint does not fit the env: {k} is {dims.get(k)} there, {v} here"
                )
        c = self.ppo
        pol = ConcurrentPolicy(
            int(dims["obs"]), int(dims["privileged"]), int(dims["estimator_offset"]),
            int(dims["actions"]), c.actor_hidden, c.critic_hidden, c.estimator_hidden,
            normalize=c.normalize_observations, normalizer_clip=c.normalizer_clip,
            magnet_max_std=c.magnet_max_std, joint_max_std=c.joint_max_std,
        )  # fmt: skip
        try:
            pol.actor_critic.load_state_dict(self.ckpt["actor_critic"])
            pol.estimator.load_state_dict(self.ckpt["estimator"])
            pol.obs_normalizer.load_state_dict(self.ckpt["obs_normalizer"])
            pol.privileged_normalizer.load_state_dict(self.ckpt["privileged_normalizer"])
        except (RuntimeError, KeyError, ValueError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise CheckpointError(f"checkpoint does not fit the policy: {first}") from None
        self.policy = pol.to(torch_device(env.device)).eval()

    def describe(self) -> dict[str, Any]:
        return {
            "policy": str(self.path),
            "checkpoint_iteration": int(self.ckpt["iteration"]),
            "ablation": self.ablation,
            "preset": self.preset,
        }

    def act(self, env):
        return self.policy.act_inference(env.obs)


class _Diagnostic:
    """A controller wrapped by a diagnostic option: the inner controller's env, name and
    command kind; its label and description extended by ``suffix`` and ``{key: value}``."""

    def __init__(self, inner: Controller, suffix: str, key: str, value: str):
        self.inner = inner
        self.name = inner.name
        self.standing = inner.standing
        self.default_label = f"{inner.default_label} + {suffix}"
        self._described = {key: value}

    def base_env_config(self) -> EnvConfig:
        return self.inner.base_env_config()

    def bind(self, env) -> None:
        self.inner.bind(env)

    def describe(self) -> dict[str, Any]:
        return {**self.inner.describe(), **self._described}


class ClockMagnets(_Diagnostic):
    """Wraps a controller: its joint actions, magnet commands from the gait clock.

    The magnet command of leg i is 0 while the env's clock has the leg in its swing window
    and 1 otherwise (the env's own ``swing`` flags of the last step; standing command: all
    1). Everything else (contact probability, feed-forward torques) is the controller's.
    """

    def __init__(self, inner: Controller):
        super().__init__(inner, "clock magnets", "magnets", "clock")
        self._swing = None

    def bind(self, env) -> None:
        import warp as wp

        super().bind(env)
        self._swing = wp.to_torch(env.buf.swing)

    def act(self, env):
        actions, *rest = self.inner.act(env)
        actions = actions.clone()
        actions[:, -4:] = (self._swing == 0).to(actions.dtype)
        return (actions, *rest)


class SampledActions(_Diagnostic):
    """Wraps a :class:`PolicyController`: actions drawn from the policy's training
    distribution (mean + std * N(0, 1), the std under its caps) instead of its mean, for
    all actions or only the magnet commands. The draws come from a generator of their own,
    seeded by ``seed``, so a run is reproducible and the env's random streams are untouched.
    """

    def __init__(self, inner: PolicyController, mode: str, seed: int):
        super().__init__(inner, f"{mode} actions", "actions", mode)
        self.mode = mode
        self.seed = int(seed)
        self._gen = None
        self._std = None

    def bind(self, env) -> None:
        import torch

        super().bind(env)
        actor_critic = self.inner.policy.actor_critic
        with torch.no_grad():  # the policy is fixed: its std is computed once
            std = actor_critic.action_std().detach().clone()
        if self.mode == "sampled-magnets":
            std[: actor_critic.num_actions - actor_critic.num_magnets] = 0.0
        self._std = std
        self._gen = torch.Generator(device=std.device)
        self._gen.manual_seed(self.seed)

    def act(self, env):
        import torch

        mean, prob = self.inner.act(env)
        noise = torch.randn(mean.shape, generator=self._gen, device=mean.device, dtype=mean.dtype)
        return mean + noise * self._std, prob


class JointNoise(_Diagnostic):
    """Wraps any controller: white Gaussian noise of std ``std`` (action units) added to its
    12 joint actions every step, from a generator of its own seeded by ``seed`` (the env's
    random streams are untouched); the magnet commands and contact probabilities pass."""

    def __init__(self, inner: Controller, std: float, seed: int):
        super().__init__(inner, f"joint noise {std:g}", "joint_noise", float(std))
        self.std = float(std)
        self.seed = int(seed)
        self._gen = None

    def act(self, env):
        import torch

        actions, *rest = self.inner.act(env)
        if self._gen is None:  # on the device of the first actions (the env's)
            self._gen = torch.Generator(device=actions.device)
            self._gen.manual_seed(self.seed)
        noise = torch.randn((actions.shape[0], 12), generator=self._gen,
                            device=actions.device, dtype=actions.dtype)  # fmt: skip
        noisy = actions.clone()
        noisy[:, :12] += self.std * noise
        return (noisy, *rest)


def make_controller(controller: str | None, policy: str | None) -> Controller:
    """The controller of ``--controller`` / ``--policy`` (exactly one must be given)."""
    if controller is not None and policy is not None:
        raise ConfigError("give either --policy or --controller, not both")
    if controller is None and policy is None:
        raise ConfigError("nothing to evaluate: give --policy PATH.pt or --controller "
                          "hold|gait|mpc")  # fmt: skip
    if policy is not None:
        if policy == "pretrained":
            from magwarp.pretrained import pretrained_checkpoint

            return PolicyController(pretrained_checkpoint())
        if Path(policy).suffix.lower() == ".onnx":
            from magwarp.evaluation.onnx_controller import OnnxController

            return OnnxController(Path(policy))
        return PolicyController(Path(policy))
    if controller == "hold":
        return HoldController()
    if controller == "gait":
        return GaitController()
    if controller == "mpc":
        from magwarp.control.mpc import MPCController

        return MPCController()
    raise ConfigError(f"unknown controller {controller!r} (use hold, gait or mpc, or --policy "
                      "PATH)")  # fmt: skip


# --------------------------------------------------------------------------- env setup


def eval_env_config(
    base: EnvConfig, opts: EvalOptions, standing: bool, theta_deg: float, p_attach: float
) -> EnvConfig:
    """The env config of one evaluation condition (see the module docstring)."""
    cfg = dataclasses.replace(
        base,
        num_worlds=opts.num_worlds,
        device=opts.device,
        seed=int(opts.seed),
        theta_deg=float(theta_deg),
        p_attach=float(p_attach),
        p_attach_range=None,  # a training aid only
        sim=dataclasses.replace(
            base.sim,
            episode_length_s=float(opts.horizon_s),
            solver_iterations=SimConfig().solver_iterations,  # whatever trained
        ),
        adhesion=dataclasses.replace(AdhesionSettings(), patches=opts.patches),
        commands=dataclasses.replace(base.commands, standing_fraction=1.0 if standing else 0.0),
        termination=TerminationSettings(),  # the paper's stuck rule, whatever trained
        exploration=ExplorationSettings(),  # a training aid only
    )
    cfg = apply_overrides(cfg, list(opts.overrides))
    if cfg.adhesion.mode != "realistic":  # unreachable through --set (pinned): a safeguard
        raise ConfigError("evaluation always uses the realistic adhesion model")
    control_dt = cfg.sim.physics_dt * cfg.sim.decimation
    steps = round(opts.horizon_s / control_dt)
    if steps < 1 or abs(steps * control_dt - opts.horizon_s) > 1e-6:
        raise ConfigError(
            f"--horizon {opts.horizon_s:g} s is not a whole number of control steps "
            f"({control_dt * 1e3:g} ms)"
        )
    return cfg


def check_device(device: str) -> str:
    """DeviceError unless torch and Warp can both use ``device``; Warp made quiet."""
    import torch
    import warp as wp

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise DeviceError(f"device {device!r} requested but torch sees no CUDA GPU here")
    with contextlib.suppress(AttributeError):
        wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    from magwarp.env import resolve_device

    return resolve_device(device)


def set_condition(env, theta_deg: float, p_attach: float) -> None:
    """Point a built env at another (theta, p_attach) and restart its RNG from the seed.

    Every condition therefore sees the same random streams (the same commands and draws
    as far as the trajectories agree), as if the env had been built for it.
    """
    env.set_conditions(theta_deg, p_attach, seed=env.cfg.seed)
    env.set_iteration(0)


# --------------------------------------------------------------------------- episodes


def run_batch(env, controller: Controller, take: int, trace=None, record=None) -> list[EpisodeLog]:
    """Reset every world, run until each world's first episode ended; logs of worlds < take.

    ``trace``: a :class:`magwarp.evaluation.trace.TraceRecorder` that records its world's
    signals each step; its :class:`Trace` of that world's first episode is then in
    ``trace.result``. ``record``: a :class:`magwarp.usd.UsdRecorder` (poses and EPM states
    of its world, ``record.start()`` after the reset, ``record.record(k)`` after step k);
    its :class:`~magwarp.usd.Recording` of that episode is then in ``record.result``.
    """
    import torch
    import warp as wp

    t = wp.to_torch
    W, T, dt = env.num_worlds, env.max_episode_steps, env.control_dt
    horizon = T * dt
    env.reset()
    if record is not None:
        record.start()
    dev = env.obs.device
    lin, ang = t(env.buf.meas["base_lin_vel_h"]), t(env.buf.meas["base_ang_vel_h"])
    swing = t(env.buf.swing)
    ad = env.adhesion
    attached, force, failed = t(ad.attached), t(ad.force_n), t(ad.failed_count)
    armed, tilt = t(ad.armed), t(ad.tilt)
    with torch.inference_mode():
        command = t(env.buf.command).clone()
        failed_prev = failed.clone()
        armed_prev = armed.clone()
        placement = failed.sum(1).to(torch.int64)
        active = torch.ones(W, dtype=torch.bool, device=dev)
        sq_sum = torch.zeros(W, dtype=torch.float64, device=dev)
        vel_sum = torch.zeros(W, 3, dtype=torch.float64, device=dev)
        n_vel = torch.zeros(W, dtype=torch.int64, device=dev)
        n_stance = torch.zeros(W, dtype=torch.int64, device=dev)
        n_kept = torch.zeros(W, dtype=torch.int64, device=dev)
        fails = torch.zeros(T, W, dtype=torch.int64, device=dev)
        end_step = torch.full((W,), T, dtype=torch.int64, device=dev)
        outcome = torch.zeros(W, dtype=torch.int64, device=dev)  # 0 horizon, 1 fell, 2 stuck
        zero64 = torch.zeros((), dtype=torch.float64, device=dev)
        n_td = torch.zeros(W, dtype=torch.int64, device=dev)
        n_tilted = torch.zeros(W, dtype=torch.int64, device=dev)
        td_tilt = torch.zeros(W, dtype=torch.float64, device=dev)
        tilted_rad = math.radians(TILTED_TOUCHDOWN_DEG)
        for k in range(T):
            actions, contact_prob, *rest = controller.act(env)
            env.step(actions, contact_prob=contact_prob, feedforward=rest[0] if rest else None)
            if trace is not None:
                trace.record(k, contact_prob)
            if record is not None:
                record.record(k)
            done = env.done != 0
            live = active & ~done
            stance = swing == 0
            kept = stance & (attached != 0) & (force > 0.0)
            n_stance += torch.where(active, stance.sum(1), 0)
            n_kept += torch.where(active, kept.sum(1), 0)
            vel = torch.cat((lin[:, :2], ang[:, 2:3]), dim=1)
            err2 = ((vel - command) ** 2).sum(1).to(torch.float64)
            sq_sum += torch.where(live, err2, zero64)
            vel_sum += torch.where(live[:, None], vel.to(torch.float64), zero64)
            n_vel += live.to(torch.int64)
            fails[k] = torch.where(live, (failed - failed_prev).clamp(min=0).sum(1), 0)
            failed_prev.copy_(failed)
            # a touchdown clears `armed` (set at the lift-off past the lift-off height)
            td = live[:, None] & (armed_prev != 0) & (armed == 0)
            n_td += td.sum(1)
            n_tilted += (td & (tilt > tilted_rad)).sum(1)
            td_tilt += torch.where(td, tilt, 0.0).sum(1, dtype=torch.float64)  # [rad]
            armed_prev.copy_(armed)
            ended = active & done
            end_step = torch.where(ended, k + 1, end_step)
            outcome = torch.where(ended & (env.fell != 0), 1, outcome)
            outcome = torch.where(ended & (env.stuck != 0), 2, outcome)
            active &= ~done
            if (k + 1) % STOP_CHECK_EVERY == 0 and not bool(active.any()):
                break
        host = {name: v.cpu().numpy() for name, v in (
            ("sq", sq_sum), ("vs", vel_sum), ("cmd", command), ("nv", n_vel), ("ns", n_stance),
            ("nk", n_kept), ("fails", fails), ("end", end_step), ("out", outcome),
            ("place", placement), ("ntd", n_td), ("ntl", n_tilted), ("tdt", td_tilt))}  # fmt: skip
    logs = []
    names = {0: None, 1: "fell", 2: "stuck"}
    if trace is not None:
        w = trace.world
        trace.result = trace.finish(int(host["end"][w]), names[int(host["out"][w])])
    if record is not None:
        w = record.world
        record.result = record.finish(int(host["end"][w]), names[int(host["out"][w])])
    for w in range(min(take, W)):
        times = [0.0] * int(host["place"][w])
        for k in host["fails"][:, w].nonzero()[0]:
            times += [(int(k) + 1) * dt] * int(host["fails"][k, w])
        logs.append(
            EpisodeLog(
                length_s=float(host["end"][w]) * dt,
                horizon_s=horizon,
                termination=names[int(host["out"][w])],
                vel_sq_sum=float(host["sq"][w]),
                vel_samples=int(host["nv"][w]),
                stance_samples=int(host["ns"][w]),
                retained_samples=int(host["nk"][w]),
                failure_times=tuple(times),
                command=tuple(float(c) for c in host["cmd"][w]),
                vel_sum=tuple(float(x) for x in host["vs"][w]),
                touchdowns=int(host["ntd"][w]),
                touchdown_tilt_sum=math.degrees(float(host["tdt"][w])),
                tilted_touchdowns=int(host["ntl"][w]),
            )
        )
    return logs


def run_condition(
    env, controller: Controller, episodes: int, trace=None, record=None
) -> list[EpisodeLog]:
    """``episodes`` logs from ``ceil(episodes / W)`` batches of the env's W worlds
    (``trace`` and ``record`` record in the first batch only)."""
    logs: list[EpisodeLog] = []
    while len(logs) < episodes:
        first = not logs
        logs += run_batch(env, controller, episodes - len(logs), trace if first else None,
                          record if first else None)  # fmt: skip
    return logs


# --------------------------------------------------------------------------- evaluate


def evaluate(opts: EvalOptions, note: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run every condition of ``opts`` and return the evaluation JSON document."""
    from magwarp import __version__

    note = note or (lambda msg: None)
    validate(opts)
    opts = dataclasses.replace(opts, patches=check_patches(opts.patches))
    controller = make_controller(opts.controller, opts.policy)
    if opts.actions != "mean":
        controller = SampledActions(controller, opts.actions, opts.seed)
    if opts.magnets == "clock":
        controller = ClockMagnets(controller)
    if opts.joint_noise > 0.0:
        controller = JointNoise(controller, opts.joint_noise, opts.seed)
    conditions = [(th, p) for th in opts.theta_deg for p in opts.p_attach]
    base = controller.base_env_config()
    cfg = eval_env_config(base, opts, controller.standing, *conditions[0])
    check_device(opts.device)
    from magwarp.env import ClimbEnv

    t0 = time.perf_counter()
    env = ClimbEnv(cfg)
    controller.bind(env)
    note(f"env built in {time.perf_counter() - t0:.1f} s ({env.num_worlds} worlds, {env.device})")
    horizon = env.max_episode_steps * env.control_dt
    results = []
    for i, (theta, p) in enumerate(conditions):
        t0 = time.perf_counter()
        set_condition(env, theta, p)
        recorder = None
        if opts.trace is not None and i == 0:
            from magwarp.evaluation.trace import TraceRecorder

            recorder = TraceRecorder(env, controller.name, theta, p)
        usd = None
        if opts.record is not None and i == 0:
            from magwarp.usd import UsdRecorder

            usd = UsdRecorder(env, controller.name, theta, p, opts.patches)
        logs = run_condition(env, controller, opts.episodes, recorder, usd)
        if recorder is not None:
            from magwarp.evaluation.trace import write_trace

            note(f"wrote trace {write_trace(recorder.result, opts.trace)} "
                 f"({len(recorder.result)} steps of world 0)")  # fmt: skip
        if usd is not None:
            from magwarp.usd import write_recording

            note(f"wrote recording {write_recording(usd.result, opts.record)} "
                 f"({len(usd.result)} time samples of world 0)")  # fmt: skip
        results.append(summarize(logs, p_attach=p, theta_deg=theta, horizon_s=horizon))
        note(
            f"theta {theta:g} deg, p_attach {p:g}: {opts.episodes} episodes in "
            f"{time.perf_counter() - t0:.1f} s"
        )
    env_dict = to_dict(dataclasses.replace(env.cfg, theta_deg=None, p_attach=None))
    config = {
        "episodes": opts.episodes,
        "horizon_s": horizon,
        "worlds": env.num_worlds,
        "batches": math.ceil(opts.episodes / env.num_worlds),
        "device": str(env.device),
        "p_attach": list(opts.p_attach),
        "theta_deg": list(opts.theta_deg),
        "patches": opts.patches,
        "set": list(opts.overrides),
        "standing_command": controller.standing,
        "magnets": opts.magnets,
        "actions": opts.actions,
        "control_dt": env.control_dt,
        **controller.describe(),
        "magwarp_version": __version__,
        "env": env_dict,
    }
    return {
        "label": opts.label or controller.default_label,
        "controller": controller.name,
        "seed": int(opts.seed),
        "config": config,
        "results": results,
    }


__all__ = [
    "PINNED_KEYS",
    "ClockMagnets",
    "Controller",
    "EvalOptions",
    "GaitController",
    "HoldController",
    "NotAvailableError",
    "PolicyController",
    "SampledActions",
    "check_patches",
    "eval_env_config",
    "evaluate",
    "make_controller",
    "parse_float_list",
    "patch_rects",
    "run_batch",
    "run_condition",
    "set_condition",
    "validate",
]
