"""magwarp.rl.magnet_head and scripts/fit_magnet_head.py: the magnet rows of the actor's last
layer refit to the clock, everything else untouched."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import load_script
from magwarp.kernels.reference.magnets import clock_swing_f32

from magwarp.rl.magnet_head import clock_magnet_target, fit_magnet_head
from magwarp.rl.networks import ActorCritic


def test_clock_magnet_target_is_off_in_the_swing_window_only_when_walking():
    t = np.array([0.1, 0.1, 0.45, 1.0], dtype=np.float32)
    cmd = np.array([[0.2, 0, 0], [0, 0, 0], [0, 0.1, 0], [0, 0, -0.3]], dtype=np.float32)
    got = clock_magnet_target(t, cmd)
    want = np.where(clock_swing_f32(t), 0.0, 1.0)
    want[1] = 1.0  # standing: no swing window
    np.testing.assert_array_equal(got, want)
    assert got[0].tolist() == [1, 1, 1, 0]  # FL swings first


def test_fit_recovers_a_linear_target_and_leaves_the_joints_alone():
    torch.manual_seed(0)
    ac = ActorCritic(40, 5, 16, (32, 24), (16,), 1.0, 4, 1.0, 0.5)
    x = torch.randn(3000, 40)
    feats = ac.actor[:-1](x).detach()
    w, b = torch.randn(24, 4), torch.randn(4)
    targets = feats @ w + b
    state = {k: v.clone() for k, v in ac.state_dict().items()}
    joints_before = ac.actor(x)[:, :12].detach()
    fit = fit_magnet_head(ac, feats, targets, ridge=0.0)
    out = ac.actor(x).detach()
    torch.testing.assert_close(out[:, 12:], targets, atol=1e-3, rtol=1e-3)
    assert torch.equal(out[:, :12], joints_before)
    changed = {k for k, v in ac.state_dict().items() if not torch.equal(v, state[k])}
    assert changed == {"actor.4.weight", "actor.4.bias"}
    assert torch.equal(ac.actor[-1].weight[:12], state["actor.4.weight"][:12])
    assert fit.samples == 3000 and fit.rmse_after < 1e-3 < fit.rmse_before


def test_fit_separates_a_binary_target_and_reports_it():
    torch.manual_seed(1)
    ac = ActorCritic(20, 5, 16, (32,), (16,), 1.0, 4, 1.0, 0.5)
    feats = ac.actor[:-1](torch.randn(2000, 20)).detach()
    targets = (feats[:, :4] > 0).float()  # a feature's sign: linearly separable
    fit = fit_magnet_head(ac, feats, targets)
    assert fit.accuracy_after > 0.9 > fit.accuracy_before
    assert fit.swing_off_after > 0.9 and fit.rmse_after < fit.rmse_before
    with pytest.raises(ValueError, match="magnet targets"):
        fit_magnet_head(ac, feats, targets[:, :3])
    with pytest.raises(ValueError, match="ridge"):
        fit_magnet_head(ac, feats, targets, ridge=-1.0)


@pytest.fixture(scope="module")
def script():
    return load_script("fit_magnet_head")


def test_script_writes_a_checkpoint_with_only_the_magnet_rows_changed(script, tmp_path):
    from magwarp.pretrained import pretrained_checkpoint
    from magwarp.rl import load_checkpoint

    src, out = pretrained_checkpoint(), tmp_path / "head.pt"
    rc = script.main(["--policy", str(src), "--out", str(out), "--worlds", "2", "--steps", "20",
                      "--forced-release", "0.5", "--json", str(tmp_path / "r.json")])  # fmt: skip
    assert rc == 0
    old, new = load_checkpoint(src), load_checkpoint(out)
    changed = [k for k in old["actor_critic"]
               if not torch.equal(old["actor_critic"][k], new["actor_critic"][k])]  # fmt: skip
    assert sorted(changed) == ["actor.6.bias", "actor.6.weight"]  # the last layer, 64 -> 16
    for k in changed:  # its joint rows are kept
        assert torch.equal(old["actor_critic"][k][:12], new["actor_critic"][k][:12])
    for part in ("estimator", "obs_normalizer", "privileged_normalizer", "optimizer"):
        assert str(old[part]) == str(new[part])
    report = json.loads(new["extra"]["magnet_head"])
    assert report["samples"] == 40 and report == json.loads((tmp_path / "r.json").read_text())
    assert report["forced_release"] == 0.5


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--policy", "missing.pt", "--out", "x.pt"], "checkpoint not found"),
        (["--policy", "a.pt", "--out", "x.pt", "--steps", "0"], "--steps >= 1"),
        (["--policy", "a.pt", "--out", "x.pt", "--ridge", "-1"], "--ridge >= 0"),
        (["--policy", "a.pt", "--out", "x.pt", "--forced-release", "1.5"], "--forced-release"),
        (["--out", "x.pt"], "--policy"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(script, argv, needle, capsys):
    assert script.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and err.startswith("fit_magnet_head: error")
