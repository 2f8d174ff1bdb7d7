"""Learner checkpoints: weights_only round trip, exact resume, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from magwarp.errors import MagwarpError
from magwarp.rl import (
    CheckpointError,
    OnPolicyRunner,
    PPOConfig,
    ToyVecEnv,
    check_layout_hash,
    load_checkpoint,
    restore,
    save_checkpoint,
)
from magwarp.rl.checkpoint import config_from_checkpoint

SMALL = dict(actor_hidden=(32, 32), critic_hidden=(32, 32), estimator_hidden=(32,))
CFG = PPOConfig(num_steps_per_env=6, num_mini_batches=2, num_learning_epochs=2, **SMALL)
EXTRA = {
    "curriculum": {"iteration": 3, "phase": "flat", "theta": 0.0},
    "warp_rng": torch.arange(16, dtype=torch.int64),
    "obs_layout_hash": "abc123",
    "config_json": json.dumps({"num_worlds": 16, "seed": 7}),
    "ranges": [[0.0, 1.0], [-0.5, 0.5]],
}


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _runner(seed: int = 0, obs_dim: int = 6) -> OnPolicyRunner:
    return OnPolicyRunner(ToyVecEnv(num_worlds=16, obs_dim=obs_dim, seed=5), CFG, seed=seed)


def _assert_same(a, b, where="root"):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype, where
        assert torch.equal(a.cpu(), b.cpu()), where
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def _losses(hist):
    return [{k: v for k, v in h.items() if not k.endswith("_s")} for h in hist]


def test_round_trip_restores_every_tensor(tmp_path):
    from magwarp.rl.checkpoint import checkpoint_dict

    src = _runner(seed=1)
    src.learn(0, 3)
    path = save_checkpoint(tmp_path / "ckpt.pt", src, EXTRA)
    # plain data only: a bare weights_only load works
    raw = torch.load(path, weights_only=True)
    assert raw["iteration"] == 3 and raw["extra"]["obs_layout_hash"] == "abc123"
    assert json.loads(raw["extra"]["config_json"])["seed"] == 7
    saved = checkpoint_dict(src, EXTRA)
    _assert_same(saved, raw)
    assert raw["optimizer"]["state"], "optimizer state (Adam moments) is stored"

    dst = _runner(seed=2)  # different init
    w_src, w_dst = src.policy.actor_critic.actor[0].weight, dst.policy.actor_critic.actor[0].weight
    assert not torch.equal(w_src, w_dst)
    torch.manual_seed(999)  # disturb the global RNG: restore puts it back
    extra = restore(dst, load_checkpoint(path))
    _assert_same(extra, EXTRA)
    _assert_same(checkpoint_dict(dst, EXTRA), saved)
    assert dst.iteration == 3 and dst.alg.learning_rate == src.alg.learning_rate
    assert torch.equal(torch.get_rng_state(), saved["rng"]["torch_cpu"])
    assert config_from_checkpoint(raw) == CFG


def test_two_resumed_runs_are_identical(tmp_path):
    src = _runner(seed=1)
    src.learn(0, 2)
    path = save_checkpoint(tmp_path / "ckpt.pt", src, {})
    runs = []
    for seed in (3, 4):  # constructor seeds are overridden by the checkpoint
        r = _runner(seed=seed)
        restore(r, load_checkpoint(path))
        runs.append(_losses(r.learn(r.iteration, r.iteration + 3)))
    assert runs[0] == runs[1]
    assert [h["iteration"] for h in runs[0]] == [2, 3, 4]
    # and a differently seeded fresh run does differ (the comparison can fail)
    other = _losses(_runner(seed=3).learn(2, 5))
    assert other != runs[0]


def test_save_is_atomic_and_overwrites(tmp_path):
    r = _runner()
    p = tmp_path / "sub" / "model.pt"
    save_checkpoint(p, r, {"a": 1})
    r.learn(0, 1)
    save_checkpoint(p, r, {"a": 2})
    assert load_checkpoint(p)["extra"] == {"a": 2}
    assert sorted(x.name for x in p.parent.iterdir()) == ["model.pt"]
    with pytest.raises(CheckpointError, match=r"extra\.bad: ndarray"):
        save_checkpoint(p, r, {"bad": np.zeros(3)})
    assert sorted(x.name for x in p.parent.iterdir()) == ["model.pt"]
    assert load_checkpoint(p)["extra"] == {"a": 2}


@pytest.mark.parametrize("kind", ["garbage", "truncated", "empty"])
def test_corrupt_file_gives_one_line_error(tmp_path, kind):
    p = tmp_path / "bad.pt"
    if kind == "garbage":
        p.write_bytes(b"\x00not a checkpoint" * 10)
    elif kind == "empty":
        p.write_bytes(b"")
    else:
        save_checkpoint(p, _runner(), {})
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(p)
    assert isinstance(e.value, MagwarpError)
    msg = str(e.value)
    assert "\n" not in msg and "corrupt" in msg and str(p) in msg


def test_missing_foreign_and_incompatible(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "nope.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": torch.zeros(2)}, foreign)
    with pytest.raises(CheckpointError, match="not a magwarp learner checkpoint"):
        load_checkpoint(foreign)
    p = save_checkpoint(tmp_path / "ok.pt", _runner(), {})
    with pytest.raises(CheckpointError, match="obs is 6 there, 7 here"):
        restore(_runner(obs_dim=7), load_checkpoint(p))
    ckpt = load_checkpoint(p)
    ckpt["version"] = 99
    torch.save(ckpt, tmp_path / "v99.pt")
    with pytest.raises(CheckpointError, match="version 99"):
        load_checkpoint(tmp_path / "v99.pt")
    wide = OnPolicyRunner(
        ToyVecEnv(num_worlds=16, seed=5), PPOConfig(**{**SMALL, "actor_hidden": (16,)})
    )
    with pytest.raises(CheckpointError, match="actor_hidden"):
        restore(wide, load_checkpoint(p))


def test_layout_hash_check(tmp_path):
    ckpt = load_checkpoint(save_checkpoint(tmp_path / "c.pt", _runner(), EXTRA))
    check_layout_hash(ckpt, "abc123")
    with pytest.raises(CheckpointError, match="layout mismatch"):
        check_layout_hash(ckpt, "def456")
    with pytest.raises(CheckpointError, match="no obs_layout_hash"):
        check_layout_hash({"extra": {}}, "abc123")


def test_widen_privileged_keeps_every_value_and_trains_on():
    """A checkpoint resumed with one more privileged entry (the stuck clock): the critic's
    values are unchanged whatever the new entry holds, and training then uses it."""
    from magwarp.rl import widen_privileged
    from magwarp.rl.checkpoint import checkpoint_dict

    src = _runner(seed=1)
    src.learn(0, 3)
    ckpt = checkpoint_dict(src, EXTRA)
    wide = OnPolicyRunner(ToyVecEnv(num_worlds=16, privileged_dim=4, seed=5), CFG, seed=1)
    with pytest.raises(CheckpointError, match="privileged"):
        restore(wide, ckpt)
    restore(wide, widen_privileged(ckpt, wide))
    assert ckpt["actor_critic"]["critic.0.weight"].shape[1] == src.policy.actor_obs_dim + 3
    g = torch.Generator().manual_seed(0)
    actor_obs = torch.randn(32, src.policy.actor_obs_dim, generator=g)
    priv = torch.randn(32, 3, generator=g)
    clock = torch.rand(32, 1, generator=g) * 5.0
    with torch.no_grad():
        v_old = src.policy.actor_critic.value(actor_obs, priv)
        v_new = wide.policy.actor_critic.value(actor_obs, torch.cat([priv, clock], dim=1))
    torch.testing.assert_close(v_new, v_old)
    norm = wide.policy.privileged_normalizer
    assert norm.mean[-1] == 0.0 and norm.var[-1] == 1.0
    torch.testing.assert_close(norm.mean[:3], src.policy.privileged_normalizer.mean)
    wide.learn(3, 5)
    assert wide.policy.actor_critic.critic[0].weight[:, -1].abs().max() > 0.0
    assert widen_privileged(checkpoint_dict(wide), wide)["dims"]["privileged"] == 4
    with pytest.raises(CheckpointError, match="cannot shrink"):
        widen_privileged(checkpoint_dict(wide), src)


def _run_checkpoints(tmp_path, n=3, config_hash="h1"):
    """n checkpoints of one toy run, one per learning iteration."""
    r = _runner(seed=1)
    paths = []
    for i in range(n):
        r.learn(i, i + 1)
        paths.append(
            save_checkpoint(tmp_path / f"iter_{i + 1:06d}.pt", r, {"config_hash": config_hash})
        )
    return r, paths


def test_average_checkpoints_is_the_mean_of_the_weights_and_the_rest_is_the_latest(tmp_path):
    from magwarp.rl import average_checkpoints

    _, paths = _run_checkpoints(tmp_path)
    ckpts = [load_checkpoint(p) for p in paths]
    avg = average_checkpoints(list(reversed(ckpts)))  # order does not matter
    for part in ("actor_critic", "estimator"):
        for name, v in avg[part].items():
            want = torch.stack([c[part][name].double() for c in ckpts]).mean(0).float()
            torch.testing.assert_close(v, want, rtol=0, atol=1e-7)
    w = [c["actor_critic"]["actor.0.weight"] for c in ckpts]
    assert not torch.equal(w[0], w[-1])  # the iterations did move the weights
    assert not torch.equal(avg["actor_critic"]["actor.0.weight"], w[-1])
    norm = [c["obs_normalizer"] for c in ckpts]
    torch.testing.assert_close(avg["obs_normalizer"]["mean"], sum(n["mean"] for n in norm) / 3)
    assert torch.equal(avg["obs_normalizer"]["count"], norm[-1]["count"])
    _assert_same(avg["optimizer"], ckpts[-1]["optimizer"])
    assert avg["iteration"] == 3 and avg["extra"]["averaged_from"] == [1, 2, 3]
    # a learner checkpoint like any other: it saves, loads and restores
    path = tmp_path / "avg.pt"
    from magwarp.rl.checkpoint import save_checkpoint_data

    save_checkpoint_data(path, avg)
    dst = _runner(seed=2)
    restore(dst, load_checkpoint(path))
    torch.testing.assert_close(
        dst.policy.actor_critic.actor[0].weight, avg["actor_critic"]["actor.0.weight"]
    )


def test_average_checkpoints_refuses_other_runs_repeats_and_nothing(tmp_path):
    from magwarp.rl import average_checkpoints

    _, paths = _run_checkpoints(tmp_path / "a", n=2, config_hash="h1")
    _, other = _run_checkpoints(tmp_path / "b", n=1, config_hash="h2")
    a = [load_checkpoint(p) for p in paths]
    with pytest.raises(CheckpointError, match="different runs"):
        average_checkpoints([*a, load_checkpoint(other[0])])
    with pytest.raises(CheckpointError, match="twice"):
        average_checkpoints([a[0], a[0]])
    with pytest.raises(CheckpointError, match="nothing"):
        average_checkpoints([])
    bad = dict(a[1], actor_critic=dict(a[1]["actor_critic"], log_std=torch.zeros(3)))
    with pytest.raises(CheckpointError, match="shapes differ"):
        average_checkpoints([a[0], bad])
