"""Fault tolerance (issue 6): NaN worlds, SIGKILL + resume, partial checkpoints,
determinism, and bad input (one line + exit 2 each; the cases are counted in the
parametrize list of ``test_bad_input_one_line_exit_2``).

tests/test_train.py already covers: SIGINT, resume equality, --resume of a missing file,
garbage bytes as a checkpoint, --preset nope, malformed / unknown --set, --worlds 0,
--out under a file, --device cuda, a layout change through --set. The cases here are
the other variants the issue lists.
"""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from magwarp.cli.app import main
from magwarp.kernels.reference.termination import CAUSE_NON_FINITE

REPO = Path(__file__).resolve().parent.parent
LOSS_COLUMNS = ("ppo/surrogate", "ppo/value", "ppo/entropy", "ppo/kl", "ppo/estimator",
                "ppo/lr", "mean_reward")  # fmt: skip


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------------- NaN worlds


def _env(worlds: int = 4, backend: str = "auto"):
    from magwarp.config import CommandSettings, EnvConfig, SimConfig
    from magwarp.env import ClimbEnv

    return ClimbEnv(EnvConfig(num_worlds=worlds, theta_deg=90.0, p_attach=1.0, seed=3,
                              commands=CommandSettings(standing_fraction=1.0),
                              sim=SimConfig(backend=backend)))  # fmt: skip


def inject_nan(env, worlds_qd=(1,), worlds_q=(2,)) -> None:
    """NaN into one joint velocity of ``worlds_qd`` and one coordinate of ``worlds_q``."""
    rl = env.rl
    qd = env.state_0.joint_qd.numpy()
    for w in worlds_qd:
        qd[w * rl.dofs_per_world + 7] = np.nan
    env.state_0.joint_qd.assign(qd)
    q = env.state_0.joint_q.numpy()
    for w in worlds_q:
        q[w * rl.coords_per_world + 9] = np.nan
    env.state_0.joint_q.assign(q)


def _hold(env) -> torch.Tensor:
    a = torch.zeros(env.num_worlds, 16)
    a[:, 12:] = 1.0
    return a


@pytest.fixture(scope="module", params=["mujoco_c", "mujoco_warp"])
def nan_rollout(request):
    """Two identical envs; NaN goes into worlds 1 (qd) and 2 (q) of one after 5 steps."""
    clean, hit = _env(backend=request.param), _env(backend=request.param)
    a = _hold(clean)
    for _ in range(5):
        clean.step(a)
        hit.step(a)
    inject_nan(hit)
    steps = []
    for _ in range(4):
        clean.step(a)
        hit.step(a)
        steps.append({
            "done": hit.done.numpy().copy(), "cause": hit.cause.numpy().copy(),
            "reward": hit.reward.numpy().copy(), "obs": hit.obs.numpy().copy(),
            "q": hit.state_0.joint_q.numpy().reshape(4, -1).copy(),
            "clean_q": clean.state_0.joint_q.numpy().reshape(4, -1).copy(),
            "clean_reward": clean.reward.numpy().copy(),
        })  # fmt: skip
    return steps


def test_nan_world_is_done_with_cause_non_finite_and_reset(nan_rollout):
    first = nan_rollout[0]
    assert first["done"].tolist() == [0, 1, 1, 0]
    assert first["cause"][1] == first["cause"][2] == CAUSE_NON_FINITE
    # the reset wrote a finite state and the observation the policy sees next is finite
    assert np.isfinite(first["q"]).all()
    assert np.isfinite(first["obs"]).all()


def test_nan_world_does_not_touch_the_other_worlds(nan_rollout):
    for s in nan_rollout:
        for w in (0, 3):
            assert np.array_equal(s["q"][w], s["clean_q"][w])
            assert s["reward"][w] == s["clean_reward"][w]
            assert s["done"][w] == 0


def test_nan_world_reward_is_finite(nan_rollout):
    assert np.isfinite(nan_rollout[0]["reward"]).all()


def test_nan_world_runs_again_after_its_reset(nan_rollout):
    for s in nan_rollout[1:]:
        assert s["done"][1] == s["done"][2] == 0, s["cause"]
        assert np.isfinite(s["reward"]).all()


class _NaNInjector:
    """The runner's env with NaN injected into two worlds at step 3 of every rollout."""

    def __init__(self, env, period: int):
        self._env, self._period, self._n = env, period, 0

    def __getattr__(self, name):
        return getattr(self._env, name)

    def step(self, actions, contact_prob=None):
        if self._n % self._period == 3:
            inject_nan(self._env)
        self._n += 1
        return self._env.step(actions, contact_prob=contact_prob)


def test_training_with_nan_worlds_keeps_finite_losses():
    from magwarp.train import TrainOptions, build_session, resolve_config

    preset, cfg = resolve_config(TrainOptions(preset="smoke", iterations=2))
    s = build_session(cfg, preset)
    r = s.runner
    r.env = _NaNInjector(r.env, cfg.ppo.num_steps_per_env)
    history = r.learn(0, 2)
    assert len(history) == 2
    for stats in history:
        assert stats["termination/non_finite"] >= 2  # counted, per iteration
        for key, value in stats.items():
            if key.startswith("ppo/") or key in ("mean_reward", "mean_episode_return"):
                assert value is None or math.isfinite(value), (key, value)
    for p in r.policy.parameters():
        assert torch.isfinite(p).all()


# ---------------------------------------------------------------------- SIGKILL and resume


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A smoke run with a checkpoint every iteration, SIGKILLed when iter_000002.pt appears
    (so most often while it writes last.pt or runs iteration 3)."""
    out = tmp_path_factory.mktemp("kill") / "run"
    cmd = [sys.executable, "-m", "magwarp.cli", "train", "--preset", "smoke", "--device", "cpu",
           "--out", str(out), "--iterations", "200", "--checkpoint-every", "1",
           "--set", "run.tensorboard=false"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    target = out / "checkpoints" / "iter_000002.pt"
    try:
        deadline = time.monotonic() + 180
        while not target.exists():
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "no checkpoint within 180 s"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    return out


def test_sigkill_then_resume_loses_at_most_one_interval(killed, tmp_path):
    import shutil

    from magwarp.rl import load_checkpoint

    run = tmp_path / "run"
    shutil.copytree(killed, run)
    last = run / "checkpoints" / "last.pt"
    done = len(_rows(run / "metrics.csv"))  # iterations the killed run finished
    k = int(load_checkpoint(last)["iteration"])  # a complete checkpoint, whatever the timing
    assert k >= 1 and done - k <= 1  # checkpoint_every = 1: at most one iteration lost
    for p in (run / "checkpoints").glob("iter_*.pt"):  # every numbered one is complete too
        load_checkpoint(p)
    # a partial temp file (SIGKILL inside torch.save) next to last.pt is ignored
    partial = run / "checkpoints" / ".last.pt.dead.tmp"
    junk = last.read_bytes()[:1000]
    partial.write_bytes(junk)
    main(["train", "--resume", str(last), "--iterations", str(k + 2)])
    rows = _rows(run / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == list(range(k + 2))
    assert int(load_checkpoint(last)["iteration"]) == k + 2
    assert partial.read_bytes() == junk  # neither read nor replaced


def test_same_seed_same_losses(killed, tmp_path):
    """A fresh in-process smoke run reproduces the killed subprocess run's first losses."""
    out = tmp_path / "again"
    main(["train", "--preset", "smoke", "--device", "cpu", "--out", str(out), "--iterations",
          "2", "--set", "run.tensorboard=false"])  # fmt: skip
    a, b = _rows(killed / "metrics.csv")[:2], _rows(out / "metrics.csv")
    assert len(a) == len(b) == 2
    for ra, rb in zip(a, b, strict=True):
        for key in LOSS_COLUMNS:
            assert ra[key] == rb[key], key
        assert float(ra["ppo/surrogate"]) != 0.0 or float(ra["ppo/value"]) != 0.0


def test_failed_write_keeps_the_previous_checkpoint(killed, tmp_path, monkeypatch):
    """A crash inside torch.save (after part of the file is out) leaves last.pt as it was."""
    import magwarp.rl.checkpoint as ck
    from magwarp.rl import load_checkpoint
    from magwarp.train import TrainOptions, build_session, resolve_config, save_training_checkpoint

    last = killed / "checkpoints" / "last.pt"
    ckpt = load_checkpoint(last)
    preset, cfg = resolve_config(TrainOptions(), ckpt)
    session = build_session(cfg, preset, ckpt)
    out = tmp_path / "w"
    (out / "checkpoints").mkdir(parents=True)
    good = out / "checkpoints" / "last.pt"
    good.write_bytes(last.read_bytes())

    def dying_save(obj, f):
        f.write(b"PK\x03\x04 partial")
        raise KeyboardInterrupt  # like a signal arriving mid-write

    monkeypatch.setattr(ck.torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        save_training_checkpoint(session, out, numbered=False)
    monkeypatch.undo()
    assert good.read_bytes() == last.read_bytes()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["last.pt"]


# ---------------------------------------------------------------------- bad input


def _truncated(killed: Path, tmp: Path) -> Path:
    data = (killed / "checkpoints" / "last.pt").read_bytes()
    path = tmp / "truncated.pt"
    path.write_bytes(data[: len(data) // 2])
    return path


def _layout_altered(killed: Path, tmp: Path) -> Path:
    data = torch.load(killed / "checkpoints" / "last.pt", weights_only=True)
    data["extra"]["obs_layout_hash"] = "0123456789abcdef"
    path = tmp / "layout.pt"
    torch.save(data, path)
    return path


def _readonly_dir(tmp: Path) -> Path:
    if os.geteuid() == 0:  # root writes into a chmod 500 folder: use a read-only file system
        return Path("/proc/magwarp-read-only/run")
    d = tmp / "ro"
    d.mkdir()
    d.chmod(0o500)
    return d / "run"


def _existing_file(tmp: Path) -> Path:
    f = tmp / "a_file"
    f.write_text("x")
    return f


_TRAIN = ["train", "--preset", "smoke", "--device", "cpu"]
_NO_GPU = pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is present")

P = pytest.param
BAD_INPUT = [  # argv builder (killed run, tmp) -> argv, expected text
    P(lambda k, t: ["eval", "--policy", str(t / "none.pt"), "--episodes", "1"], "not found",
      id="missing-checkpoint-eval"),
    P(lambda k, t: ["train", "--resume", str(_truncated(k, t))], "corrupt",
      id="corrupt-checkpoint-truncated"),
    P(lambda k, t: ["train", "--resume", str(_layout_altered(k, t)), "--out", str(t / "o")],
      "layout mismatch", id="incompatible-observation-layout"),
    P(lambda k, t: ["train", "--resume", str(k / "checkpoints" / "last.pt"), "--preset", "x"],
      "unknown preset", id="unknown-preset-on-resume"),
    P(lambda k, t: ["rollout", "--worlds", "1", "--set", "sim.nope=1"], "unknown config key",
      id="unknown-set-key-rollout"),
    P(lambda k, t: [*_TRAIN, "--worlds", "-4"], ">= 1", id="negative-worlds-train"),
    P(lambda k, t: ["rollout", "--worlds", "-3"], ">= 1", id="negative-worlds-rollout"),
    P(lambda k, t: ["eval", "--controller", "hold", "--p-attach", "1.5"], "outside [0, 1]",
      id="p-attach-above-1-eval"),
    P(lambda k, t: ["rollout", "--p-attach", "-0.5"], "[0, 1]", id="p-attach-below-0-rollout"),
    P(lambda k, t: ["eval", "--controller", "hold", "--device", "cuda", "--episodes", "1"],
      "no CUDA", id="cuda-without-gpu-eval", marks=_NO_GPU),
    P(lambda k, t: ["rollout", "--device", "cuda"], "no CUDA", id="cuda-without-gpu-rollout",
      marks=_NO_GPU),
    P(lambda k, t: [*_TRAIN, "--out", str(_readonly_dir(t))], "cannot write",
      id="out-under-read-only-folder"),
    P(lambda k, t: [*_TRAIN, "--out", str(_existing_file(t))], "cannot write",
      id="out-is-an-existing-file"),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "needle"), BAD_INPUT)
def test_bad_input_one_line_exit_2(argv, needle, killed, tmp_path, capsys):
    args = argv(killed, tmp_path)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    err = [ln for ln in err if ln.startswith("magwarp:") or "CUDA" not in ln]
    assert len(err) == 1 and err[0].startswith("magwarp: error: "), err
    assert needle in err[0], err[0]
