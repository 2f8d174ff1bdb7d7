"""scripts/mpc_pretrain.py: DAgger of the MPC into a checkpoint's actor, written atomically."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("mpc_pretrain")


def test_writes_a_resumable_checkpoint_with_a_new_actor(script, tmp_path, capsys):
    from magwarp.evaluation.runner import PolicyController
    from magwarp.pretrained import pretrained_checkpoint
    from magwarp.rl import load_checkpoint

    src = pretrained_checkpoint()
    out = tmp_path / "bc.pt"
    argv = ["--from", str(src), "--out", str(out), "--worlds", "2", "--rounds", "2",
            "--steps", "6", "--epochs", "2", "--json", str(tmp_path / "r.json")]  # fmt: skip
    rc = script.main(argv)
    assert rc == 0 and out.is_file()
    old, new = load_checkpoint(src), load_checkpoint(out)
    changed = [k for k in old["actor_critic"]
               if not torch.equal(old["actor_critic"][k], new["actor_critic"][k])]  # fmt: skip
    assert changed and all(k.startswith("actor.") for k in changed)
    assert any(not torch.equal(old["estimator"][k], v) for k, v in new["estimator"].items())
    for part in ("obs_normalizer", "privileged_normalizer", "optimizer"):
        assert str(old[part]) == str(new[part])
    assert new["iteration"] == old["iteration"]
    cfg = json.loads(new["extra"]["config"])
    assert cfg["config"]["env"]["sim"]["gravity_feedforward"] is True
    assert new["extra"]["config_hash"] == cfg["config_hash"] != old["extra"]["config_hash"]
    report = json.loads(new["extra"]["imitation"])
    assert [r["samples"] for r in report["rounds"]] == [12, 24]
    assert json.loads((tmp_path / "r.json").read_text())["rounds"] == report["rounds"]
    ctl = PolicyController(out)  # eval and resume read the feed-forward from the config
    assert ctl.base_env_config().sim.gravity_feedforward is True


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--from", "missing.pt", "--out", "x.pt"], "checkpoint not found"),
        (["--from", "a.pt", "--out", "x.pt", "--worlds", "0"], "--worlds >= 1"),
        (["--from", "a.pt", "--out", "x.pt", "--p-attach", "2"], "--p-attach in [0, 1]"),
        (["--out", "x.pt"], "--from"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(script, argv, needle, capsys):
    assert script.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and err.startswith("mpc_pretrain: error")


def test_refuses_to_overwrite_its_source(script, tmp_path, capsys):
    from magwarp.pretrained import pretrained_checkpoint

    src = pretrained_checkpoint()
    assert script.main(["--from", str(src), "--out", str(src)]) == 2
    assert script.main(["--from", "pretrained", "--out", str(src)]) == 2
    assert "--out must differ" in capsys.readouterr().err
