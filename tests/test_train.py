"""`magwarp train`: presets, config resolution, outputs, checkpoints, resume, SIGINT, errors.

The end-to-end runs use the smoke preset on the CPU (4 worlds, 8 steps per rollout); one
session-scoped fixture runs them once for all tests.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from magwarp.cli.app import main
from magwarp.kernels.reference.curriculum import (
    CurriculumSchedule,
    curriculum_phase,
    kappa_schedule,
)
from magwarp.kernels.reference.rewards import REWARD_TERMS
from magwarp.kernels.reference.termination import CAUSE_NAMES

from magwarp.config import ConfigError, SimConfig, flatten
from magwarp.train import (
    PRESETS,
    PPOSettings,
    TrainConfig,
    TrainOptions,
    config_doc_path,
    config_markdown,
    preset_config,
    resolve_config,
)

REPO = Path(__file__).resolve().parent.parent
LOSS_COLUMNS = (
    "ppo/surrogate",
    "ppo/value",
    "ppo/entropy",
    "ppo/kl",
    "ppo/estimator",
    "ppo/lr",
    "mean_reward",
)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _train(*args: str) -> None:
    main(["train", "--preset", "smoke", "--device", "cpu", *args])


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    """A: 4 smoke iterations. B, C: both resumed from A's iteration-2 checkpoint to 4."""
    root = tmp_path_factory.mktemp("train")
    a, b, c = root / "A", root / "B", root / "C"
    _train("--out", str(a), "--iterations", "4")
    ckpt = a / "checkpoints" / "iter_000002.pt"
    for out in (b, c):
        main(["train", "--resume", str(ckpt), "--out", str(out), "--iterations", "4"])
    return {"A": a, "B": b, "C": c, "ckpt": ckpt, "root": root}


# ---------------------------------------------------------------------- end to end


def test_smoke_run_writes_every_output(runs):
    a = runs["A"]
    assert (a / "config.json").is_file()
    assert list(a.glob("events.out.tfevents.*")), "no TensorBoard event file"
    names = sorted(p.name for p in (a / "checkpoints").glob("*.pt"))
    assert names == ["iter_000002.pt", "iter_000004.pt", "last.pt"]
    rows = _rows(a / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3]
    cols = set(rows[0])
    for term in (*REWARD_TERMS, "factor"):
        assert f"term/{term}" in cols
    for cause in CAUSE_NAMES.values():
        assert f"termination/{cause}" in cols
    for key in ("theta_deg", "p_attach", "kappa", "steps_per_s", "mean_episode_length",
                "ppo/estimator_lin_vel", "ppo/estimator_height", "ppo/estimator_contact",
                *LOSS_COLUMNS):  # fmt: skip
        assert key in cols, key
    # the smoke schedule: flat_end 1, theta ramp 4 -> phases 1, 1, 2, 2 and 0, 0, 22.5, 45 deg
    assert [int(r["phase"]) for r in rows] == [1, 1, 2, 2]
    assert [float(r["theta_deg"]) for r in rows] == pytest.approx([0.0, 0.0, 22.5, 45.0])
    assert [int(r["adhesion_on"]) for r in rows] == [0, 0, 1, 1]
    assert float(rows[3]["kappa"]) < float(rows[2]["kappa"]) < 1.0
    assert all(float(r["p_attach"]) == 1.0 for r in rows)


def test_checkpoint_loads_weights_only(runs):
    data = torch.load(runs["A"] / "checkpoints" / "last.pt", weights_only=True)
    assert data["iteration"] == 4
    extra = data["extra"]
    assert extra["curriculum_iteration"] == 4
    assert extra["preset"] == "smoke"
    assert extra["warp_rng"].dtype == torch.int64 and extra["warp_rng"].shape == (4,)
    assert len(extra["obs_layout_hash"]) == 16
    from magwarp.train import config_from_json

    cfg = config_from_json(extra["config"])
    assert cfg == dataclasses.replace(
        preset_config("smoke"),
        env=dataclasses.replace(preset_config("smoke").env, device="cpu"),
        run=dataclasses.replace(preset_config("smoke").run, iterations=4),
    )


def test_resumed_runs_are_identical(runs):
    """Two runs resumed from one checkpoint with the same seed give identical losses.

    (A resumed run is not identical to the uninterrupted one: the env starts fresh
    episodes, its in-flight episode state is not saved; see docs/training.md.)
    """
    b, c = _rows(runs["B"] / "metrics.csv"), _rows(runs["C"] / "metrics.csv")
    assert [int(r["iteration"]) for r in b] == [2, 3]
    for rb, rc in zip(b, c, strict=True):
        for key in LOSS_COLUMNS:
            assert rb[key] == rc[key], key
    ckb = torch.load(runs["B"] / "checkpoints" / "last.pt", weights_only=True)
    ckc = torch.load(runs["C"] / "checkpoints" / "last.pt", weights_only=True)
    for key, value in ckb["actor_critic"].items():
        assert torch.equal(value, ckc["actor_critic"][key]), key
    assert torch.equal(ckb["extra"]["warp_rng"], ckc["extra"]["warp_rng"])


def test_restored_learner_equals_saved(runs):
    from magwarp.rl import load_checkpoint
    from magwarp.train import build_session

    ckpt = load_checkpoint(runs["ckpt"])
    preset, cfg = resolve_config(TrainOptions(), ckpt)
    s = build_session(cfg, preset, ckpt)
    r = s.runner
    assert s.start == r.iteration == 2
    for name, module in (
        ("actor_critic", r.policy.actor_critic),
        ("estimator", r.policy.estimator),
        ("obs_normalizer", r.policy.obs_normalizer),
        ("privileged_normalizer", r.policy.privileged_normalizer),
    ):
        state = module.state_dict()
        assert state.keys() == ckpt[name].keys()
        for key, value in state.items():
            assert torch.equal(value, ckpt[name][key]), f"{name}.{key}"
    saved = ckpt["optimizer"]["state"]
    for idx, st in r.alg.optimizer.state_dict()["state"].items():
        for key, value in st.items():
            assert torch.equal(torch.as_tensor(value), torch.as_tensor(saved[idx][key]))
    assert r.alg.learning_rate == ckpt["learning_rate"]
    assert torch.equal(torch.get_rng_state(), ckpt["rng"]["torch_cpu"])
    assert torch.equal(r.shuffle_generator.get_state(), ckpt["rng"]["shuffle_generator"])
    assert torch.equal(r.action_generator.get_state(), ckpt["rng"]["action_generator"])
    rng = torch.from_numpy(s.env.buf.rng.numpy().astype("int64"))
    assert torch.equal(rng, ckpt["extra"]["warp_rng"])
    assert s.env.iteration == 2


def test_resume_in_place_keeps_earlier_rows(runs, tmp_path):
    d = tmp_path / "D"
    shutil.copytree(runs["A"], d)
    main(["train", "--resume", str(d / "checkpoints" / "iter_000002.pt"), "--iterations", "3"])
    rows = _rows(d / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    original = _rows(runs["A"] / "metrics.csv")
    assert rows[:2] == original[:2]
    assert torch.load(d / "checkpoints" / "last.pt", weights_only=True)["iteration"] == 3


def test_resume_adds_the_critic_stuck_clock(runs, tmp_path):
    """A run trained without the clock resumes with it: one more privileged entry, and
    the rule and exploration settings are recorded in the resumed run's config."""
    out = tmp_path / "E"
    main(["train", "--resume", str(runs["ckpt"]), "--out", str(out), "--iterations", "3",
          "--set", "env.observations.critic_stuck_clock=true",
          "--set", "env.termination.min_release_time=0.1",
          "--set", "env.exploration.forced_release=0.5"])  # fmt: skip
    before = torch.load(runs["ckpt"], weights_only=True)
    after = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    assert after["dims"]["privileged"] == before["dims"]["privileged"] + 1
    assert after["iteration"] == 3
    env = json.loads((out / "config.json").read_text())["config"]["env"]
    assert env["observations"]["critic_stuck_clock"] is True
    assert env["termination"]["min_release_time"] == 0.1
    assert env["exploration"]["forced_release"] == 0.5


def test_sigint_checkpoints_and_exits_130(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "magwarp.cli", "train", "--preset", "smoke", "--device", "cpu",
           "--out", str(out), "--iterations", "200", "--checkpoint-every", "0"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            path = out / "metrics.csv"
            if path.is_file() and len(path.read_text().splitlines()) >= 2:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted at iteration" in stdout
    data = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    done = len(_rows(out / "metrics.csv"))
    assert 1 <= data["iteration"] == done < 200
    assert (out / "checkpoints" / f"iter_{done:06d}.pt").is_file()


# ---------------------------------------------------------------------- config


def test_presets_breakpoints():
    paper = preset_config("paper").env.curriculum
    assert (paper.flat_end, paper.theta_ramp, paper.p_start, paper.p_ramp, paper.p_final) == (
        1200, 20000, 21200, 13800, 0.85,
    )  # fmt: skip
    assert preset_config("paper").run.iterations == 35000
    gpu = preset_config("gpu")
    g = gpu.env.curriculum
    assert g.p_start == g.flat_end + g.theta_ramp
    assert g.p_start + g.p_ramp < gpu.run.iterations  # a hold at p_final
    assert 500 <= gpu.run.iterations <= 1000  # ~20 min of one H100 (docs/training.md)
    assert gpu.env.num_worlds == 2048 and gpu.ppo.num_steps_per_env == 24
    assert preset_config("paper").ppo.magnet_max_std == 0.1
    assert gpu.env.sim.solver_iterations == preset_config("paper").env.sim.solver_iterations == 15
    assert preset_config("smoke").env.sim.solver_iterations == SimConfig().solver_iterations
    # kappa reaches the paper's value at the end of the theta ramp
    sp = CurriculumSchedule(kappa_start=paper.flat_end)
    sg = CurriculumSchedule(kappa_base=g.kappa_base, kappa_start=g.flat_end)
    k_paper = kappa_schedule(paper.flat_end + paper.theta_ramp, sp)
    k_gpu = kappa_schedule(g.flat_end + g.theta_ramp, sg)
    assert k_gpu == pytest.approx(k_paper, rel=1e-9)
    assert k_paper == pytest.approx(0.0067337, rel=1e-4)
    assert g.smooth_start == round(1000 * g.flat_end / 1200)
    assert g.p_final == 0.75 and paper.p_final == 0.85
    # the cpu preset: the gpu preset's settings at a CPU's size, the same kappa at its ramp's end
    cpu = preset_config("cpu")
    c = cpu.env.curriculum
    assert cpu.env.device == "cpu" and cpu.env.num_worlds == 256
    assert c.p_start == c.flat_end + c.theta_ramp and c.p_start + c.p_ramp < cpu.run.iterations
    assert c.flat_end < g.flat_end and c.theta_ramp < g.theta_ramp and c.p_ramp < g.p_ramp
    sc = CurriculumSchedule(kappa_base=c.kappa_base, kappa_start=c.flat_end)
    assert kappa_schedule(c.flat_end + c.theta_ramp, sc) == pytest.approx(k_paper, rel=1e-9)
    assert cpu.ppo == gpu.ppo
    assert dataclasses.replace(cpu.run, iterations=gpu.run.iterations,
                               checkpoint_every=gpu.run.checkpoint_every) == gpu.run  # fmt: skip
    # MuJoCo C keeps the library's solver cap; the rest of the sim is the gpu preset's
    assert cpu.env.sim == dataclasses.replace(
        gpu.env.sim, solver_iterations=SimConfig().solver_iterations
    )
    assert dataclasses.replace(cpu.env, device="cuda", num_worlds=2048, curriculum=g,
                               sim=gpu.env.sim) == gpu.env  # fmt: skip
    s = preset_config("smoke")
    sched = CurriculumSchedule(flat_end=s.env.curriculum.flat_end,
                               p_start=s.env.curriculum.p_start)  # fmt: skip
    phases = {int(curriculum_phase(t, sched)) for t in range(s.run.iterations)}
    assert phases == {1, 2}
    assert s.env.device == "cpu" and s.env.num_worlds == 4


def test_ablation_flags():
    _, full = resolve_config(TrainOptions(preset="smoke"))
    assert full.env.curriculum.curriculum and full.env.curriculum.probabilistic
    assert full.env.adhesion.mode == "realistic"
    _, c = resolve_config(TrainOptions(preset="smoke", no_curriculum=True))
    assert not c.env.curriculum.curriculum and c.env.curriculum.probabilistic
    _, p = resolve_config(TrainOptions(preset="smoke", no_probabilistic=True))
    assert p.env.curriculum.curriculum and not p.env.curriculum.probabilistic
    assert p.env.adhesion.mode == "realistic"
    _, m = resolve_config(TrainOptions(preset="smoke", no_modeling=True))
    assert m.env.adhesion.mode == "ideal" and not m.env.curriculum.probabilistic
    assert m.env.curriculum.curriculum
    for cfg in (c, p, m):  # nothing else changes
        diff = {k for k, v in flatten(cfg).items() if flatten(full)[k] != v}
        assert diff <= {"env.curriculum.curriculum", "env.curriculum.probabilistic",
                        "env.adhesion.mode"}  # fmt: skip



def test_ablations_without_probabilistic_adhesion_clear_a_fixed_prob_attach():
    from magwarp.train import apply_ablations

    _, full = resolve_config(TrainOptions(preset="smoke"))
    fixed = dataclasses.replace(
        full, env=dataclasses.replace(full.env, p_attach=0.75, p_attach_range=(0.7, 1.0))
    )
    for flags in ({"no_probabilistic": True}, {"no_modeling": True}):
        env = apply_ablations(fixed, **flags).env
        assert env.p_attach is None and env.p_attach_range is None
        assert not env.curriculum.probabilistic
    kept = apply_ablations(fixed, no_curriculum=True).env
    assert kept.p_attach == 0.75 and kept.p_attach_range == (0.7, 1.0)


def test_options_and_set_overrides():
    opts = TrainOptions(
        preset="smoke", worlds=7, seed=3, iterations=9, checkpoint_every=4,
        overrides=("env.sim.physics_dt=0.002", "ppo.learning_rate=3e-4",
                   "ppo.actor_hidden=64,32", "run.tensorboard=false", "env.num_worlds=5"),
    )  # fmt: skip
    _, cfg = resolve_config(opts)
    assert cfg.env.sim.physics_dt == 0.002 and cfg.ppo.learning_rate == 3e-4
    assert cfg.env.seed == cfg.run.seed == 3
    assert cfg.run.iterations == 9 and cfg.run.checkpoint_every == 4
    assert cfg.env.num_worlds == 5  # --set is applied after the options
    assert cfg.run.tensorboard is False
    assert cfg.ppo.to_ppo_config().actor_hidden == (64, 32)
    with pytest.raises(ConfigError, match="unknown config key"):
        resolve_config(TrainOptions(preset="smoke", overrides=("ppo.nope=1",)))
    with pytest.raises(ConfigError, match="comma-separated integers"):
        resolve_config(TrainOptions(preset="smoke", overrides=("ppo.actor_hidden=a,b",)))
    with pytest.raises(ConfigError, match="schedule"):
        resolve_config(TrainOptions(preset="smoke", overrides=("ppo.schedule=cosine",)))
    _, cfg = resolve_config(TrainOptions(preset="smoke", overrides=(
        "ppo.magnet_max_std=0.2", "env.reward.magnet_target=contact")))  # fmt: skip
    assert cfg.ppo.to_ppo_config().magnet_max_std == 0.2
    _, capped = resolve_config(TrainOptions(preset="smoke", overrides=("ppo.joint_max_std=0.04",)))
    assert capped.ppo.to_ppo_config().joint_max_std == 0.04
    with pytest.raises(ConfigError, match="joint_max_std"):
        resolve_config(TrainOptions(preset="smoke", overrides=("ppo.joint_max_std=0",)))
    assert cfg.env.reward.magnet_target == "contact"
    assert resolve_config(TrainOptions(preset="smoke"))[1].ppo.magnet_max_std is None
    assert resolve_config(TrainOptions(preset="gpu", overrides=(
        "ppo.magnet_max_std=none",)))[1].ppo.magnet_max_std is None  # fmt: skip
    with pytest.raises(ConfigError, match="magnet_target"):
        resolve_config(TrainOptions(preset="smoke", overrides=("env.reward.magnet_target=x",)))
    with pytest.raises(ConfigError, match="magnet_max_std"):
        resolve_config(TrainOptions(preset="smoke", overrides=("ppo.magnet_max_std=-1",)))


def test_gpu_and_cpu_presets_carry_the_recipe_the_paper_preset_does_not():
    from magwarp.train import GPU_RECIPE

    gpu, cpu, paper = (flatten(preset_config(n)) for n in ("gpu", "cpu", "paper"))
    for line in GPU_RECIPE:
        key, _, _ = line.partition("=")
        assert gpu[key] == cpu[key] != paper[key], key
    assert gpu["env.sim.touchdown_press"] == 0.01 and gpu["env.sim.swing_stride"] == 0.06
    assert gpu["ppo.joint_max_std"] == 0.05 and gpu["env.sim.episode_length_s"] == 8.0
    # the cpu preset keeps MuJoCo C's solver cap, the recipe otherwise unchanged
    assert cpu["env.sim.solver_iterations"] == SimConfig().solver_iterations
    assert gpu["env.sim.solver_iterations"] == 15
    # an ablation flag and a later --set still apply on top of the recipe
    _, cfg = resolve_config(TrainOptions(preset="gpu", no_curriculum=True,
                                         overrides=("env.sim.touchdown_press=0",)))  # fmt: skip
    assert not cfg.env.curriculum.curriculum and cfg.env.sim.touchdown_press == 0.0
    assert cfg.env.sim.swing_waits_for_touchdown


def test_cpu_preset_with_its_recipe_trains_an_iteration(tmp_path):
    """The recipe's aids together build an env that steps and learns (2 worlds, 8 steps)."""
    out = tmp_path / "cpu"
    main(["train", "--preset", "cpu", "--worlds", "2", "--iterations", "2",
          "--checkpoint-every", "0", "--out", str(out),
          "--set", "ppo.num_steps_per_env=8", "--set", "ppo.num_mini_batches=2"])  # fmt: skip
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [0, 1]
    assert all(math.isfinite(float(r["mean_reward"])) for r in rows)
    saved = json.loads((out / "config.json").read_text())
    assert saved["preset"] == "cpu"
    assert saved["config"]["env"]["sim"]["touchdown_press"] == 0.01


def test_reward_scale_overrides_replace_only_their_field():
    from magwarp.kernels.reference.rewards import RewardParams

    _, cfg = resolve_config(TrainOptions(preset="gpu", overrides=(
        "env.reward.lv_k=5", "env.reward.penalty_k=0.1", "env.reward.lv_scale=6",
        "env.reward.jp_moving=0.25")))  # fmt: skip
    got, default = cfg.env.reward.params(), RewardParams.default()
    assert got.lv_k == 5.0 and got.penalty_k == 0.1 and got.lv_scale == 6.0
    assert got.jp_moving == 0.25 and got.jp_standing == default.jp_standing
    changed = {k for k, v in got.as_dict().items() if v != default.as_dict()[k]}
    assert changed == {"lv_k", "penalty_k", "lv_scale", "jp_moving"}
    literal = dataclasses.replace(cfg.env.reward, variant="literal").params()
    assert literal.lv_k == 5.0 and literal.av_k == RewardParams.literal().av_k
    zero = resolve_config(TrainOptions(preset="smoke", overrides=(
        "env.reward.penalty_k=0", "env.reward.jp_moving=0")))  # fmt: skip
    assert zero[1].env.reward.params().penalty_k == 0.0
    assert zero[1].env.reward.params().jp_moving == 0.0
    for bad in ("env.reward.lv_k=0", "env.reward.av_k=-1", "env.reward.fs_scale=nan",
                "env.reward.av_scale=inf", "env.reward.jp_moving=-1",
                "env.reward.penalty_k=-0.1"):  # fmt: skip
        with pytest.raises(ConfigError, match=bad.split("=")[0].removeprefix("env.")):
            resolve_config(TrainOptions(preset="smoke", overrides=(bad,)))


def test_saved_config_without_newer_fields_takes_their_defaults():
    import json

    from magwarp.config import to_dict
    from magwarp.train import config_from_json

    data = to_dict(preset_config("gpu"))
    del data["ppo"]["magnet_max_std"], data["env"]["reward"]["magnet_target"]
    cfg = config_from_json(json.dumps(data, default=str))
    assert cfg.ppo.magnet_max_std is None and cfg.env.reward.magnet_target == "auto"
    assert cfg.env.num_worlds == 2048  # everything saved is kept


def test_ppo_settings_mirror_ppoconfig():
    from magwarp.rl.ppo import PPOConfig

    mine = {f.name for f in dataclasses.fields(PPOSettings)}
    theirs = {f.name for f in dataclasses.fields(PPOConfig)}
    assert mine == theirs
    assert PPOSettings().to_ppo_config() == PPOConfig()


def test_config_doc_is_current():
    assert config_doc_path().read_text() == config_markdown(), (
        'docs/config.md is stale: run python -c "import magwarp.train as t; t.write_config_doc()"'
    )
    text = config_markdown()
    for key in ("env.sim.physics_dt", "ppo.learning_rate", "run.checkpoint_every",
                "env.curriculum.flat_end"):  # fmt: skip
        assert f"`{key}`" in text
    assert set(PRESETS) == {"paper", "gpu", "cpu", "smoke"}
    assert TrainConfig() == TrainConfig()


# ---------------------------------------------------------------------- CLI errors


def _cli_error(capsys, *args: str) -> str:
    with pytest.raises(SystemExit) as exc:
        main(["train", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("magwarp: error: ")
    return err[0]


def test_cli_errors_one_line_exit_2(capsys, tmp_path):
    assert "not found" in _cli_error(capsys, "--resume", str(tmp_path / "missing.pt"))
    assert "unknown preset" in _cli_error(capsys, "--preset", "nope")
    assert "malformed --set" in _cli_error(capsys, "--preset", "smoke", "--set", "novalue")
    assert "unknown config key" in _cli_error(capsys, "--preset", "smoke", "--set", "a.b=1")
    assert ">= 1" in _cli_error(capsys, "--preset", "smoke", "--worlds", "0")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert "corrupt" in _cli_error(capsys, "--resume", str(bad))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    msg = _cli_error(capsys, "--preset", "smoke", "--out", str(blocker / "sub"))
    assert "cannot write" in msg
    if not torch.cuda.is_available():
        assert "no CUDA" in _cli_error(capsys, "--preset", "smoke", "--device", "cuda")


def test_cli_layout_mismatch_and_resume_conflicts(capsys, runs, tmp_path):
    ckpt = str(runs["ckpt"])
    out = str(tmp_path / "x")
    msg = _cli_error(capsys, "--resume", ckpt, "--out", out, "--set", "env.observations.history=2")
    assert "layout mismatch" in msg
    assert "differs" in _cli_error(capsys, "--resume", ckpt, "--out", out, "--preset", "gpu")
    assert "nothing to run" in _cli_error(capsys, "--resume", ckpt, "--iterations", "2")


def test_cli_exit_code_in_subprocess(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "magwarp.cli", "train", "--preset", "smoke", "--set", "oops"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == ["magwarp: error: malformed --set 'oops': expected key=value"]


def test_prob_attach_range_streams_are_checkpointed_and_restored(tmp_path):
    """With env.p_attach_range the checkpoint keeps the draws' RNG states, and a resume
    carries on from them (so two resumes draw alike and none replays the run's start)."""
    rng_set = ["--set", "env.p_attach_range=0.5,1.0", "--set", "env.curriculum.p_start=0"]
    _train("--out", str(tmp_path / "A"), "--iterations", "2", *rng_set)
    saved = torch.load(tmp_path / "A" / "checkpoints" / "last.pt", weights_only=True)["extra"]
    assert saved["prob_attach_rng"].shape == saved["warp_rng"].shape == (4,)
    assert not torch.equal(saved["prob_attach_rng"], saved["warp_rng"])
    from magwarp.rl import load_checkpoint
    from magwarp.train import build_session

    ckpt = load_checkpoint(tmp_path / "A" / "checkpoints" / "last.pt")
    preset, cfg = resolve_config(TrainOptions(), ckpt)
    session = build_session(cfg, preset, ckpt)
    got = session.env.prob_attach_rng.numpy().astype("int64")
    assert got.tolist() == saved["prob_attach_rng"].tolist()
    plain = torch.load(REPO / "assets" / "pretrained" / "full.pt", weights_only=True)["extra"]
    assert "prob_attach_rng" not in plain  # a run without the range stores nothing new
