"""Training driver behind ``magwarp train``: presets, resolved config, PPO run, outputs.

One frozen dataclass tree, :class:`TrainConfig` (``env``: the env's :class:`EnvConfig`,
``ppo``: :class:`PPOSettings`, ``run``: :class:`RunSettings`), is built from a preset
(``paper``, ``gpu``, ``smoke``), the CLI's options and ``--set`` overrides with dotted
names (``env.sim.physics_dt=...``, ``ppo.learning_rate=...``, ``run.checkpoint_every=...``).
:func:`train` builds the env and the learner, optionally restores a checkpoint, runs the
iterations and writes ``config.json``, ``metrics.csv``, TensorBoard events and
``checkpoints/`` under the output folder. See docs/training.md.

Importing this module imports torch but not warp (the env is imported when a run starts).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from magwarp.config import (
    CurriculumSettings,
    EnvConfig,
    SimConfig,
    apply_overrides,
    config_hash,
    describe,
    flatten,
    from_dict,
    to_dict,
)
from magwarp.errors import ConfigError, DeviceError, MagwarpError


class OutputError(MagwarpError):
    """An output folder that cannot be created or written, or that already holds a run."""


# --------------------------------------------------------------------------- config tree


@dataclass(frozen=True)
class PPOSettings:
    """PPO, estimator and network hyper-parameters (``magwarp.rl.ppo.PPOConfig``, frozen).

    Network sizes are comma-separated strings so that ``--set`` can change them.
    """

    num_steps_per_env: int = 24
    """Rollout length T: policy steps per world per iteration."""
    gamma: float = 0.99
    """Discount."""
    lam: float = 0.95
    """GAE lambda."""
    clip_param: float = 0.2
    """PPO surrogate ratio clip."""
    value_clip: float = 0.2
    """Value-loss clip (<= 0: unclipped MSE)."""
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    max_grad_norm: float = 1.0
    """Global gradient-norm clip of the actor-critic."""
    learning_rate: float = 1e-3
    """Initial actor-critic learning rate (a resumed run continues with the saved one)."""
    schedule: str = "adaptive"
    """adaptive (KL-driven learning rate) or fixed."""
    desired_kl: float = 0.01
    lr_factor: float = 1.5
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    advantage_normalization: str = "rollout"
    """rollout, minibatch or none."""
    estimator_learning_rate: float = 1e-3
    """The estimator's own Adam learning rate (fixed)."""
    estimator_max_grad_norm: float = 1.0
    estimator_lin_vel_weight: float = 1.0
    estimator_height_weight: float = 100.0
    """Foot heights in m: x100 weighs a 1 cm error like a 0.1 m/s velocity error."""
    estimator_contact_weight: float = 1.0
    estimator_skip_reset_samples: bool = False
    """Mask the estimator sample right after each reset, for an env whose targets there are
    the terminal state's. ClimbEnv's describe the new episode since 2026-12-14 (the eighth
    session); checkpoints from before save True, so a resumed run keeps it unless set."""
    actor_hidden: str = "256,128,64"
    """Actor MLP hidden sizes, comma-separated."""
    critic_hidden: str = "256,128,64"
    """Critic MLP hidden sizes, comma-separated."""
    estimator_hidden: str = "256,128"
    """Estimator MLP hidden sizes, comma-separated."""
    init_std: float = 0.3
    """Initial action std of the 12 joint actions (1.0 drives the multiplicative reward's
    penalty factor to ~1e-4 and nothing is learned; docs/training.md)."""
    magnet_init_std: float = 0.5
    """Initial action std of the 4 magnet commands."""
    magnet_mean_init: float = 0.5
    """Initial bias of the magnet outputs (0.5 = on half the time)."""
    magnet_max_std: float | None = None
    """Cap of the magnet commands' std (None: none). Evaluation uses the mean; a wide magnet
    std lets training rely on noise to release a held foot (docs/training.md)."""
    joint_max_std: float | None = None
    """Cap of the 12 joint actions' std (None: none). For PPO fine-tuning of a pretrained
    walk, which wider noise knocks over (docs/results.md, "Expert-guided pretraining")."""
    magnet_loss: str = "ppo"
    """How the 4 magnet commands learn: ppo (sampled, in PPO's likelihood; R_am shapes
    them) or regression (the rollout applies their mean, PPO covers the joints only, and an
    MSE to the gait clock's stance indicator trains them; docs/learning.md)."""
    magnet_regression_coef: float = 1.0
    """Weight of that MSE in the actor-critic's loss (magnet_loss=regression)."""
    normalize_observations: bool = True
    normalizer_clip: float = 5.0
    normalizer_update_until: int | None = None
    """Iteration from which the observation statistics freeze (None: never)."""
    critic_warmup_until: int | None = None
    """Iteration before which only the critic and the estimator learn, the actor held (None:
    no warm-up). For PPO from an imitation-pretrained actor, whose critic never saw it."""

    def to_ppo_config(self):
        """The learner's ``PPOConfig`` (ConfigError on an invalid value)."""
        from magwarp.rl.ppo import PPOConfig

        kwargs: dict[str, Any] = dataclasses.asdict(self)
        for name in ("actor_hidden", "critic_hidden", "estimator_hidden"):
            kwargs[name] = _parse_hidden(kwargs[name], f"ppo.{name}")
        try:
            return PPOConfig(**kwargs)
        except ValueError as e:
            raise ConfigError(f"ppo: {e}") from None


def _parse_hidden(text: str, key: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(p) for p in str(text).split(",") if p.strip())
    except ValueError:
        raise ConfigError(f"{key}: expected comma-separated integers, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise ConfigError(f"{key}: expected positive layer sizes, got {text!r}")
    return sizes


@dataclass(frozen=True)
class RunSettings:
    """Length, checkpointing, seeding and logging of a training run."""

    iterations: int = 35000
    """Absolute iteration to stop at (a run resumed at k runs iterations - k more)."""
    checkpoint_every: int = 500
    """Write checkpoints/iter_XXXXXX.pt every K iterations (0: only at the end and on SIGINT)."""
    seed: int = 0
    """Learner seed: network init, action noise, mini-batch order (--seed also sets env.seed)."""
    tensorboard: bool = True
    """Write TensorBoard event files into the output folder (if tensorboard is installed)."""
    print_every: int = 0
    """Without a terminal: print a progress line every N iterations (0: about 20 per run)."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything ``magwarp train`` uses: the env, the learner and the run."""

    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOSettings = field(default_factory=PPOSettings)
    run: RunSettings = field(default_factory=RunSettings)


# --------------------------------------------------------------------------- presets

PAPER_THETA_RAMP = 20000
PAPER_KAPPA_BASE = 0.99975
PAPER_FLAT_END = 1200
PAPER_SMOOTH_START = 1000


def scaled_curriculum(
    flat_end: int, theta_ramp: int, p_ramp: int, p_final: float = 0.85
) -> CurriculumSettings:
    """The paper's four-part shape with other breakpoints, kappa's rate rescaled.

    kappa_base = 0.99975 ** (20000 / theta_ramp), so kappa reaches the paper's value
    (0.99975 ** 20000 = 0.00673) at the end of the theta ramp; smooth_start keeps the
    paper's ratio to flat_end (1000 / 1200); Prob_attach starts where the theta ramp ends.
    """
    return CurriculumSettings(
        flat_end=flat_end,
        theta_ramp=theta_ramp,
        p_start=flat_end + theta_ramp,
        p_ramp=p_ramp,
        p_final=p_final,
        kappa_base=PAPER_KAPPA_BASE ** (PAPER_THETA_RAMP / theta_ramp),
        smooth_start=round(PAPER_SMOOTH_START * flat_end / PAPER_FLAT_END),
    )


# cap of the magnet commands' std in the paper preset (the gpu preset's recipe sets 0.05):
# with the shipped policy's first 585 iterations (no cap, std 0.3-0.4) training released feet
# by noise that evaluation (the mean) never reproduces; 0.1 makes training see the
# deterministic behaviour
MAGNET_MAX_STD = 0.1

# MuJoCo solver iteration cap of the training presets (the library default is 100). On CUDA
# every world waits for the slowest one, and under magnet load on the wall that one needs
# ~20; a cap of 15 made training on the wall ~20 % faster on one H100 and left the shipped
# policy's evaluation unchanged within sampling error (docs/performance.md)
TRAIN_SOLVER_ITERATIONS = 15


def _train_sim() -> SimConfig:
    return SimConfig(solver_iterations=TRAIN_SOLVER_ITERATIONS)


def _paper() -> TrainConfig:
    """The paper's breakpoints (CurriculumSettings defaults), 4096 worlds, 35 000 iterations."""
    return TrainConfig(
        env=EnvConfig(num_worlds=4096, device="cuda", sim=_train_sim()),
        ppo=PPOSettings(magnet_max_std=MAGNET_MAX_STD),
        run=RunSettings(iterations=35000, checkpoint_every=500),
    )


# Sized for the 20 minutes of one GPU (docs/training.md, "GPU training log", runs
# 22-24): 2048 worlds x 24 steps = 49 152 samples per iteration, ~1.35 s per iteration on
# flat ground and ~1.75 s on the wall on one H200; 600 iterations (17 min) in runs of a few
# minutes.
GPU_WORLDS = 2048
GPU_FLAT_END = 80
GPU_THETA_RAMP = 300
GPU_P_RAMP = 120
GPU_HOLD = 100
# Prob_attach at the end of the ramp: training harder than the test's 0.85 (docs/results.md,
# "Training harder than the test")
GPU_P_FINAL = 0.75

# What the shipped policy and every later arm trained with, beyond the paper's recipe, as
# ``--set`` lines (docs/training.md, "The gpu preset's recipe" says where each comes from):
# the gait priors and aids of docs/env.md, 8 s episodes, magnets regressed on the gait
# clock's target, the critic's stuck clock, the minimum release, and joint exploration
# noise capped where the priors' walk on the wall survives it
GPU_RECIPE: tuple[str, ...] = (
    "env.sim.episode_length_s=8",
    "env.sim.swing_lift=0.02",
    "env.sim.swing_stride=0.06",
    "env.observations.stride_relative=true",
    "env.sim.gravity_feedforward=true",
    "env.sim.failed_foot_swings_next=true",
    "env.sim.swing_waits_for_touchdown=true",
    "env.sim.touchdown_press=0.01",
    "env.reward.magnet_target=clock",
    "env.observations.critic_stuck_clock=true",
    "env.observations.magnet_target_hold=true",
    "env.termination.min_release_time=0.1",
    "ppo.magnet_loss=regression",
    "ppo.magnet_regression_coef=20",
    "ppo.magnet_max_std=0.05",
    "ppo.init_std=0.05",
    "ppo.joint_max_std=0.05",
)


def _gpu() -> TrainConfig:
    """Same shape, one GPU, with the recipe: flat 80, theta ramp 300, p ramp 120 to
    Prob_attach 0.75, hold 100 (600 it)."""
    cur = scaled_curriculum(GPU_FLAT_END, GPU_THETA_RAMP, GPU_P_RAMP, GPU_P_FINAL)
    total = cur.p_start + cur.p_ramp + GPU_HOLD
    cfg = TrainConfig(
        env=EnvConfig(num_worlds=GPU_WORLDS, device="cuda", curriculum=cur, sim=_train_sim()),
        ppo=PPOSettings(num_steps_per_env=24),  # the recipe caps the magnets' std
        run=RunSettings(iterations=total, checkpoint_every=50),
    )
    return apply_overrides(cfg, list(GPU_RECIPE))


# Sized for the 2-core CPU on MuJoCo C (docs/training.md, "Presets"): 256 worlds x 24 steps
# = 6144 samples per iteration, ~11 s on the floor and ~20 s on the wall on one core; the
# gpu preset's shape at about half its breakpoints, 400 iterations. MuJoCo C keeps the
# library's solver cap of 100: at 15 its float64 solve stops short at magnet touchdowns
# and the gait prior slides off the wall (87.5 % early termination against 3.1 % at 100;
# MuJoCo Warp's float32 solve converges first and is unaffected; docs/env.md)
CPU_WORLDS = 256
CPU_FLAT_END = 60
CPU_THETA_RAMP = 180
CPU_P_RAMP = 80
CPU_HOLD = 80


def _cpu() -> TrainConfig:
    """The gpu preset (its recipe too) for the CPU: 256 worlds, flat 60, theta ramp 180,
    p ramp 80, hold 80 (400 it)."""
    gpu = _gpu()
    cur = scaled_curriculum(CPU_FLAT_END, CPU_THETA_RAMP, CPU_P_RAMP, gpu.env.curriculum.p_final)
    sim = dataclasses.replace(gpu.env.sim, solver_iterations=SimConfig().solver_iterations)
    env = dataclasses.replace(gpu.env, num_worlds=CPU_WORLDS, device="cpu", curriculum=cur,
                              sim=sim)  # fmt: skip
    total = cur.p_start + cur.p_ramp + CPU_HOLD
    run = dataclasses.replace(gpu.run, iterations=total, checkpoint_every=20)
    return dataclasses.replace(gpu, env=env, run=run)


def _smoke() -> TrainConfig:
    """CPU smoke run: 4 worlds, 8 steps per rollout, 3 iterations touching phases 1 and 2."""
    cur = dataclasses.replace(scaled_curriculum(1, 4, 4), smooth_start=1)
    return TrainConfig(
        env=EnvConfig(
            num_worlds=4, device="cpu", curriculum=cur, sim=SimConfig(episode_length_s=0.2)
        ),
        ppo=PPOSettings(num_steps_per_env=8, num_learning_epochs=2, num_mini_batches=2),
        run=RunSettings(iterations=3, checkpoint_every=2),
    )


PRESETS: dict[str, Callable[[], TrainConfig]] = {
    "paper": _paper, "gpu": _gpu, "cpu": _cpu, "smoke": _smoke,
}
DEFAULT_PRESET = "paper"


def preset_config(name: str) -> TrainConfig:
    """The config tree of a named preset (ConfigError if there is none)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r} (use one of: {', '.join(PRESETS)})")
    return PRESETS[name]()


def apply_ablations(
    cfg: TrainConfig,
    *,
    no_curriculum: bool = False,
    no_probabilistic: bool = False,
    no_modeling: bool = False,
) -> TrainConfig:
    """The paper's ablations (DESIGN.md sections 3-4), each on top of Full.

    w/o curriculum: ``env.curriculum.curriculum = False``; w/o probabilistic adhesion:
    ``env.curriculum.probabilistic = False``; w/o modeling: ``env.adhesion.mode = "ideal"``
    and ``env.curriculum.probabilistic = False``. Without probabilistic adhesion a fixed
    ``env.p_attach`` or ``env.p_attach_range`` of the resumed run is cleared too, since
    either would put the failures back (a later ``--set`` still wins).
    """
    env = cfg.env
    cur, adh = env.curriculum, env.adhesion
    p_attach, p_range = env.p_attach, env.p_attach_range
    if no_curriculum:
        cur = dataclasses.replace(cur, curriculum=False)
    if no_probabilistic or no_modeling:
        cur = dataclasses.replace(cur, probabilistic=False)
        p_attach, p_range = None, None
    if no_modeling:
        adh = dataclasses.replace(adh, mode="ideal")
    if cur is env.curriculum and adh is env.adhesion:
        return cfg
    env = dataclasses.replace(
        env, curriculum=cur, adhesion=adh, p_attach=p_attach, p_attach_range=p_range
    )
    return dataclasses.replace(cfg, env=env)


def _ablation_name(cfg: TrainConfig) -> str:
    c, a = cfg.env.curriculum, cfg.env.adhesion
    if a.mode == "ideal":
        return "w/o modeling"
    if not c.curriculum:
        return "w/o curriculum"
    if not c.probabilistic:
        return "w/o probabilistic"
    return "full"


# --------------------------------------------------------------------------- resolution


@dataclass
class TrainOptions:
    """What the command line asked for; None / False = not given."""

    preset: str | None = None
    device: str | None = None
    worlds: int | None = None
    iterations: int | None = None
    seed: int | None = None
    checkpoint_every: int | None = None
    no_curriculum: bool = False
    no_probabilistic: bool = False
    no_modeling: bool = False
    overrides: tuple[str, ...] = ()
    out: Path | None = None
    resume: Path | None = None
    distributed: bool = False
    """Join a torchrun process group (docs/distributed.md); env.num_worlds is per rank."""


def config_from_json(text: str) -> TrainConfig:
    """Rebuild a TrainConfig from the JSON string a checkpoint or config.json stores."""
    try:
        data = json.loads(text)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"saved training config is not valid JSON: {e}") from None
    if isinstance(data, dict) and "config" in data and "env" not in data:
        data = data["config"]
    try:
        return from_dict(TrainConfig, data)
    except (TypeError, AttributeError) as e:
        raise ConfigError(f"saved training config does not fit this magwarp: {e}") from None


def resolve_config(
    opts: TrainOptions, ckpt: dict[str, Any] | None = None
) -> tuple[str, TrainConfig]:
    """(preset name, config): preset or checkpoint config, then options, then ``--set``.

    With a checkpoint, its saved config is the base and only the options given override
    it; ``--preset`` must then name the checkpoint's preset, and ``--seed`` its seed (the
    checkpoint's RNG states are restored, so another seed would change nothing).
    """
    from magwarp.rl.checkpoint import CheckpointError

    if ckpt is not None:
        extra = ckpt.get("extra", {})
        if "config" not in extra:
            raise CheckpointError(
                "checkpoint has no training config (not written by magwarp train)"
            )
        cfg = config_from_json(extra["config"])
        name = str(extra.get("preset", "custom"))
        if opts.preset is not None and opts.preset != name:
            preset_config(opts.preset)  # unknown names get the usual error
            raise ConfigError(
                f"--preset {opts.preset} differs from the checkpoint's preset {name}: a resumed "
                "run uses the checkpoint's config (override fields with --set)"
            )
        if opts.seed is not None and opts.seed != cfg.run.seed:
            raise ConfigError(
                f"--seed {opts.seed} differs from the checkpoint's seed {cfg.run.seed}: a resumed "
                "run restores the checkpoint's RNG states"
            )
    else:
        name = opts.preset or DEFAULT_PRESET
        cfg = preset_config(name)
    env, run = cfg.env, cfg.run
    if opts.device is not None:
        env = dataclasses.replace(env, device=opts.device)
    if opts.worlds is not None:
        env = dataclasses.replace(env, num_worlds=int(opts.worlds))
    if opts.seed is not None:
        env = dataclasses.replace(env, seed=int(opts.seed))
        run = dataclasses.replace(run, seed=int(opts.seed))
    if opts.iterations is not None:
        run = dataclasses.replace(run, iterations=int(opts.iterations))
    if opts.checkpoint_every is not None:
        run = dataclasses.replace(run, checkpoint_every=int(opts.checkpoint_every))
    cfg = dataclasses.replace(cfg, env=env, run=run)
    cfg = apply_ablations(
        cfg, no_curriculum=opts.no_curriculum, no_probabilistic=opts.no_probabilistic,
        no_modeling=opts.no_modeling,
    )  # fmt: skip
    cfg = apply_overrides(cfg, list(opts.overrides))
    validate(cfg)
    return name, cfg


def validate(cfg: TrainConfig) -> None:
    """Cheap checks that need neither warp nor an env (ConfigError, one line)."""
    if cfg.env.num_worlds < 1:
        raise ConfigError(f"--worlds (env.num_worlds) must be >= 1, got {cfg.env.num_worlds}")
    if cfg.run.iterations < 0:
        raise ConfigError(f"--iterations must be >= 0, got {cfg.run.iterations}")
    if cfg.run.checkpoint_every < 0:
        raise ConfigError(f"--checkpoint-every must be >= 0, got {cfg.run.checkpoint_every}")
    if cfg.run.print_every < 0:
        raise ConfigError(f"run.print_every must be >= 0, got {cfg.run.print_every}")
    dev = cfg.env.device
    if not (dev == "cpu" or dev.startswith("cuda")):
        raise DeviceError(f"unknown device {dev!r} (use cpu or cuda)")
    cfg.env.reward.params()
    cfg.ppo.to_ppo_config()


def layout_hash(cfg: TrainConfig) -> str:
    """Observation-layout hash of a config, computed without building the env."""
    from magwarp.kernels.reference.observations import observation_layout

    obs = cfg.env.observations
    return observation_layout(obs.history, obs.filter_alpha).hash()


# --------------------------------------------------------------------------- docs table


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")


def config_markdown() -> str:
    """docs/config.md: every ``--set`` key of ``magwarp train`` and the presets' values."""
    lines = [
        "# Configuration keys",
        "",
        "Generated from `magwarp.config.describe(magwarp.train.TrainConfig)` and the presets;",
        "`tests/test_train.py` checks that this file is current. Regenerate with",
        '`python -c "import magwarp.train as t; t.write_config_doc()"`.',
        "",
        "Every key can be set with `magwarp train --set key=value` (repeatable, applied in",
        "order after the preset and the other options). Booleans take true/false, tuples",
        "comma-separated values, `None` clears an optional field. Defaults below are the",
        "dataclass defaults; the presets change the keys listed in the second table.",
        "",
        "| key | type | default | meaning |",
        "|---|---|---|---|",
    ]
    for key, tname, default, doc in describe(TrainConfig):
        lines.append(f"| `{key}` | {_md(tname)} | `{_md(default)}` | {_md(doc)} |")
    base = flatten(TrainConfig())
    flat = {name: flatten(PRESETS[name]()) for name in PRESETS}
    lines += [
        "",
        "## Preset values (keys that differ from the defaults)",
        "",
        "| key | default | " + " | ".join(PRESETS) + " |",
        "|---|---|" + "---|" * len(PRESETS),
    ]
    for key in base:
        vals = [flat[name][key] for name in PRESETS]
        if any(v != base[key] for v in vals):
            cells = " | ".join(f"`{_md(repr(v))}`" for v in vals)
            lines.append(f"| `{key}` | `{_md(repr(base[key]))}` | {cells} |")
    return "\n".join(lines) + "\n"


def config_doc_path() -> Path:
    return Path(__file__).resolve().parent.parent / "docs" / "config.md"


def write_config_doc(path: str | os.PathLike | None = None) -> Path:
    path = Path(path) if path is not None else config_doc_path()
    path.write_text(config_markdown())
    return path


# --------------------------------------------------------------------------- outputs


def default_out_dir(preset: str, resume: Path | None) -> Path:
    """A resumed run continues in the checkpoint's run folder; a fresh one gets runs/NAME-TIME."""
    if resume is not None:
        parent = resume.resolve().parent
        return parent.parent if parent.name == "checkpoints" else parent
    return Path("runs") / f"{preset}-{time.strftime('%Y%m%d-%H%M%S')}"


def prepare_out_dir(out: Path, resuming: bool) -> Path:
    """Create ``out`` (and checkpoints/), check it is writable (OutputError otherwise)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "checkpoints").mkdir(exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test-"):
            pass
    except OSError as e:
        raise OutputError(f"cannot write to --out {out}: {e.strerror or e}") from None
    if not resuming and (out / "config.json").exists():
        raise OutputError(
            f"--out {out} already holds a run (config.json); pick another folder or --resume"
        )
    return out


def config_json(cfg: TrainConfig, preset: str) -> str:
    """The config.json text: preset, ablation, config hash, magwarp version, full config."""
    from magwarp import __version__

    doc = {
        "preset": preset,
        "ablation": _ablation_name(cfg),
        "config_hash": config_hash(cfg),
        "magwarp_version": __version__,
        "config": to_dict(cfg),
    }
    return json.dumps(doc, indent=2, default=str)


class MetricsLog:
    """metrics.csv (one row per iteration, every scalar) and TensorBoard scalars.

    On resume the CSV keeps only the rows before the start iteration, and the event
    writer purges later steps, so the files describe the resumed history.
    """

    def __init__(self, out: Path, start: int, tensorboard: bool, note: Callable[[str], None]):
        self.path = out / "metrics.csv"
        self._kept: list[dict[str, str]] = []
        if start > 0 and self.path.is_file():
            with self.path.open(newline="") as f:
                for row in csv.DictReader(f):
                    with contextlib.suppress(KeyError, ValueError):
                        if int(row["iteration"]) < start:
                            self._kept.append(row)
        self._file = None
        self._writer: csv.DictWriter | None = None
        self.columns: list[str] = []
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                note("tensorboard is not installed: no event files (pip install tensorboard)")
            else:
                self.tb = SummaryWriter(log_dir=str(out), purge_step=start if start > 0 else None)

    def write(self, row: dict[str, Any]) -> None:
        if self._writer is None:
            self.columns = list(row)
            self._file = self.path.open("w", newline="")
            self._writer = csv.DictWriter(self._file, fieldnames=self.columns, restval="",
                                          extrasaction="ignore")  # fmt: skip
            self._writer.writeheader()
            for old in self._kept:
                self._writer.writerow(old)
        self._writer.writerow({k: "" if v is None else v for k, v in row.items()})
        self._file.flush()
        if self.tb is not None:
            step = int(row["iteration"])
            for k, v in row.items():
                if k != "iteration" and isinstance(v, int | float) and v is not None:
                    self.tb.add_scalar(k, float(v), step)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        if self.tb is not None:
            self.tb.flush()
            self.tb.close()


class Progress:
    """A rich progress bar on a terminal; otherwise a plain line every ``every`` iterations."""

    def __init__(self, start: int, stop: int, every: int, console=None):
        from rich.console import Console

        self.console = console or Console()
        self.start, self.stop = start, stop
        n = max(stop - start, 1)
        self.every = every if every > 0 else max(1, math.ceil(n / 20))
        self._bar = None
        if self.console.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                BarColumn(bar_width=20), MofNCompleteColumn(), TimeElapsedColumn(),
                TimeRemainingColumn(), TextColumn("{task.fields[info]}"), console=self.console,
            )  # fmt: skip
            self._task = self._bar.add_task("train", total=stop, completed=start, info="")
            self._bar.start()

    @staticmethod
    def info(row: dict[str, Any], bar: bool = False) -> str:
        ep = row.get("mean_episode_length")
        ep_s = "-" if ep is None else f"{ep:.0f}"
        head = "" if bar else f"it {row['iteration'] + 1} | "
        return (
            f"{head}{row['steps_per_s']:,.0f} steps/s | reward {row['mean_reward']:+.4f} | "
            f"ep len {ep_s} | theta {row['theta_deg']:.1f} deg | p_attach {row['p_attach']:.3f}"
        )

    def update(self, row: dict[str, Any]) -> None:
        done = row["iteration"] + 1
        if self._bar is not None:
            self._bar.update(self._task, completed=done, info=self.info(row, bar=True))
        elif (done - self.start) % self.every == 0 or done == self.stop:
            self.console.print(self.info(row), highlight=False, soft_wrap=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


# --------------------------------------------------------------------------- run


@dataclass
class Session:
    """A built env + runner, ready to ``learn`` from ``start``."""

    cfg: TrainConfig
    preset: str
    env: Any
    runner: Any
    start: int
    comm: Any = None
    """The rank's ``magwarp.rl.distributed.Communicator`` (None: one process)."""


def _warp_quiet() -> None:
    import warp as wp

    with contextlib.suppress(AttributeError):
        wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True


def check_device(device: str) -> str:
    """DeviceError unless both torch and Warp can use ``device``; returns Warp's name."""
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise DeviceError(f"device {device!r} requested but torch sees no CUDA GPU here")
    _warp_quiet()
    from magwarp.env import resolve_device

    return resolve_device(device)


def build_session(
    cfg: TrainConfig, preset: str, ckpt: dict[str, Any] | None = None, comm: Any = None
) -> Session:
    """Build the env and the learner; with ``ckpt``, restore learner, RNG and iteration.

    The env always starts fresh episodes: its in-flight episode state is not in the
    checkpoint. The Warp RNG state is restored when the world count is unchanged.
    With ``comm`` (a Communicator, data-parallel training) this rank's env runs on
    ``comm.env_device`` with ``env.seed + 10007 rank`` and its learner is seeded with
    ``run.seed + 10007 rank``; a checkpoint holds rank 0's RNG states, so on resume
    rank 0 restores them and the other ranks start fresh streams (docs/distributed.md).
    """
    import numpy as np
    import torch
    import warp as wp

    from magwarp.rl import OnPolicyRunner, check_layout_hash, restore, widen_privileged

    rank = comm.rank if comm is not None else 0
    env_cfg, learner_seed = cfg.env, cfg.run.seed
    if comm is not None:
        from magwarp.rl.distributed import rank_seed

        env_cfg = dataclasses.replace(
            env_cfg, device=comm.env_device, seed=rank_seed(env_cfg.seed, rank)
        )
        learner_seed = rank_seed(learner_seed, rank)
    check_device(env_cfg.device)
    if comm is not None and env_cfg.device.startswith("cuda"):
        wp.set_device(env_cfg.device)  # nothing of this rank lands on cuda:0 by default
    start = 0
    if ckpt is not None:
        check_layout_hash(ckpt, layout_hash(cfg))
        start = int(ckpt["iteration"])
        if rank > 0:  # not the streams this rank began the original run with
            learner_seed += 7919 * (start + 1)
    from magwarp.env import ClimbEnv

    env = ClimbEnv(env_cfg, iteration=start)
    runner = OnPolicyRunner(env, cfg.ppo.to_ppo_config(), seed=learner_seed, comm=comm)
    if ckpt is not None:
        check_layout_hash(ckpt, env.layout.hash())
        if cfg.env.observations.critic_stuck_clock:  # a checkpoint trained without it
            ckpt = widen_privileged(ckpt, runner)
        restore(runner, ckpt, rng=rank == 0)
        from magwarp.kernels import random as krng

        streams = [("warp_rng", env.buf.rng, 0)]
        if env.prob_attach_rng is not None:
            streams.append(("prob_attach_rng", env.prob_attach_rng, 104729))
        for key, state, offset in streams:
            rng = ckpt["extra"].get(key)
            if rank == 0 and rng is not None and tuple(rng.shape) == (env.num_worlds,):
                host = torch.as_tensor(rng).cpu().numpy().astype(np.uint32)
                state.assign(wp.array(host, dtype=wp.uint32, device=env.device))
            else:
                # another world count, another rank or a checkpoint without it: a fresh
                # stream, distinct from the original run's
                krng.seed_rng(env_cfg.seed + offset + 7919 * (start + 1), state)
        runner.broadcast_from_main()
    return Session(cfg=cfg, preset=preset, env=env, runner=runner, start=start, comm=comm)


def checkpoint_extra(session: Session) -> dict[str, Any]:
    """The ``extra`` dict of a training checkpoint (plain data only)."""
    import numpy as np
    import torch

    env, runner = session.env, session.runner

    def states(rng) -> torch.Tensor:  # uint32 RNG states as plain int64 data
        return torch.from_numpy(rng.numpy().astype(np.int64))

    extra = {
        "curriculum_iteration": int(runner.iteration),
        "warp_rng": states(env.buf.rng),
        "obs_layout_hash": env.layout.hash(),
        "config": config_json(session.cfg, session.preset),
        "config_hash": config_hash(session.cfg),
        "preset": session.preset,
        "num_worlds": int(env.num_worlds),
        "world_size": int(runner.world_size),
    }
    if env.prob_attach_rng is not None:
        extra["prob_attach_rng"] = states(env.prob_attach_rng)
    return extra


def save_training_checkpoint(session: Session, out: Path, numbered: bool = True) -> Path:
    """checkpoints/iter_XXXXXX.pt (if ``numbered``) and checkpoints/last.pt, atomically."""
    from magwarp.rl import save_checkpoint

    extra = checkpoint_extra(session)
    folder = out / "checkpoints"
    if numbered:
        save_checkpoint(folder / f"iter_{session.runner.iteration:06d}.pt", session.runner, extra)
    return save_checkpoint(folder / "last.pt", session.runner, extra)


def schedule_row(env, it: int) -> dict[str, Any]:
    """Curriculum values of iteration ``it`` (host-side twin: no device read)."""
    from magwarp.kernels.reference import curriculum as cur

    s = env.schedule
    fixed_theta = env.cfg.theta_deg is not None
    return {
        "phase": int(cur.curriculum_phase(it, s)),
        "theta_deg": math.degrees(env.theta),
        "p_attach": float(env.p_attach),
        "kappa": float(cur.kappa_schedule(it, s)),
        "adhesion_on": 1 if fixed_theta else int(cur.adhesion_enabled(it, s)),
        "smooth_on": int(cur.smoothness_enabled(it, s)),
    }


@dataclass
class TrainResult:
    out: Path
    iteration: int
    """The next iteration to run (what the last checkpoint stores)."""
    interrupted: bool
    checkpoint: Path | None
    history: list[dict[str, Any]]
    rank: int = 0
    """This process's rank (0 without --distributed); only rank 0 writes outputs."""


SIGINT_NOTE = "interrupt: finishing this iteration and writing a checkpoint (Ctrl-C again aborts)"
SIGNAL_DEBOUNCE_S = 2.0
"""Under torchrun one Ctrl-C reaches a worker twice (terminal, then the launcher)."""


def train(
    opts: TrainOptions, console=None, note: Callable[[str], None] | None = None
) -> TrainResult:
    """Resolve the config, build, (restore,) run and write every output; see module doc.

    A first SIGINT finishes the current iteration, writes the checkpoint and returns with
    ``interrupted=True`` (the CLI then exits 130); a second one aborts at once. With
    ``opts.distributed`` the process joins torchrun's group (docs/distributed.md): every
    rank runs its own env, rank 0 alone writes the outputs, SIGTERM stops like SIGINT,
    and a second signal within 2 s of the first is the launcher's copy, not an abort.
    """
    from magwarp.rl import load_checkpoint

    note = note or (lambda msg: print(f"magwarp: {msg}", file=sys.stderr))
    ckpt = load_checkpoint(opts.resume) if opts.resume is not None else None
    preset, cfg = resolve_config(opts, ckpt)
    if ckpt is not None:
        check_layout_hash_early(ckpt, cfg)
        start = int(ckpt["iteration"])
        if cfg.run.iterations <= start:
            raise ConfigError(
                f"checkpoint is at iteration {start}; --iterations {cfg.run.iterations} leaves "
                "nothing to run (--iterations is the absolute iteration to stop at)"
            )
    check_device(cfg.env.device)
    comm = None
    if opts.distributed:
        from magwarp.rl.distributed import init_distributed

        comm = init_distributed(cfg.env.device)
    try:
        return _train_session(opts, preset, cfg, ckpt, comm, console, note)
    finally:
        if comm is not None:
            comm.close()


def _train_session(
    opts: TrainOptions,
    preset: str,
    cfg: TrainConfig,
    ckpt: dict[str, Any] | None,
    comm: Any,
    console,
    note: Callable[[str], None],
) -> TrainResult:
    main = comm is None or comm.is_main

    def prepare() -> Path:
        out = opts.out if opts.out is not None else default_out_dir(preset, opts.resume)
        out = prepare_out_dir(Path(out), resuming=ckpt is not None)
        (out / "config.json").write_text(config_json(cfg, preset) + "\n")
        return out

    out = prepare() if comm is None else comm.run_on_main(prepare)
    session = build_session(cfg, preset, ckpt, comm)
    start, stop = session.start, cfg.run.iterations
    log = MetricsLog(out, start, cfg.run.tensorboard, note) if main else None
    progress = Progress(start, stop, cfg.run.print_every, console) if main else None
    stop_flag = {"sigint": False, "at": 0.0}
    t_start = time.perf_counter()

    def on_iteration(it: int, stats: dict[str, Any]) -> bool:
        if main:
            row = {"iteration": it, **schedule_row(session.env, it)}
            row.update((k, v) for k, v in stats.items() if k != "iteration")
            row["wall_s"] = time.perf_counter() - t_start
            log.write(row)
            progress.update(row)
            every = cfg.run.checkpoint_every
            if every > 0 and (it + 1) % every == 0 and it + 1 < stop:
                save_training_checkpoint(session, out)
        return stop_flag["sigint"]

    def on_sigint(signum, frame):
        now = time.monotonic()
        if stop_flag["sigint"]:
            if comm is not None and now - stop_flag["at"] < SIGNAL_DEBOUNCE_S:
                return
            raise KeyboardInterrupt
        stop_flag["sigint"], stop_flag["at"] = True, now
        if main:
            note(SIGINT_NOTE)

    signals = [signal.SIGINT] + ([signal.SIGTERM] if comm is not None else [])
    previous: dict[int, Any] = {}
    with contextlib.suppress(ValueError):  # not the main thread: no handler
        for sig in signals:
            previous[sig] = signal.signal(sig, on_sigint)
    try:
        history = session.runner.learn(start, stop, on_iteration=on_iteration)
    finally:
        if progress is not None:
            progress.close()
        if log is not None:
            log.close()
        for sig, prev in previous.items():
            signal.signal(sig, prev if prev is not None else signal.SIG_DFL)
    interrupted = stop_flag["sigint"]
    last = out / "checkpoints" / "last.pt"
    path = save_training_checkpoint(session, out) if main else last
    if comm is not None:
        interrupted = comm.any(interrupted)  # also waits for rank 0's checkpoint
    return TrainResult(
        out=out, iteration=int(session.runner.iteration), interrupted=interrupted,
        checkpoint=path, history=history, rank=comm.rank if comm is not None else 0,
    )  # fmt: skip


def check_layout_hash_early(ckpt: dict[str, Any], cfg: TrainConfig) -> None:
    """Compare the checkpoint's observation-layout hash before building anything."""
    from magwarp.rl import check_layout_hash

    check_layout_hash(ckpt, layout_hash(cfg))


__all__ = [
    "DEFAULT_PRESET",
    "PRESETS",
    "MetricsLog",
    "OutputError",
    "PPOSettings",
    "Progress",
    "RunSettings",
    "Session",
    "TrainConfig",
    "TrainOptions",
    "TrainResult",
    "apply_ablations",
    "build_session",
    "checkpoint_extra",
    "config_from_json",
    "config_json",
    "config_markdown",
    "preset_config",
    "resolve_config",
    "save_training_checkpoint",
    "scaled_curriculum",
    "train",
    "validate",
    "write_config_doc",
]
