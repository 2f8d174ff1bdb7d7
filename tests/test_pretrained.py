"""The shipped Full policy (`--policy pretrained`): files, ONNX = checkpoint, a CPU eval.

docs/results.md gives its figures; this checks that what ships is what they describe:
the checkpoint loads into the env it was trained for, the committed ONNX export gives the
checkpoint's actions and estimates, and `magwarp eval --policy pretrained` runs on CPU
through both paths with the same outcome.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from magwarp.cli import app as app_mod

from magwarp.pretrained import pretrained_checkpoint, pretrained_onnx

onnxruntime = pytest.importorskip("onnxruntime")


def test_shipped_files_are_small_and_describe_a_full_policy():
    from magwarp.rl import load_checkpoint

    ckpt_path, onnx_path = pretrained_checkpoint(), pretrained_onnx()
    assert ckpt_path.stat().st_size < 8 * 2**20 and onnx_path.stat().st_size < 8 * 2**20
    ckpt = load_checkpoint(ckpt_path, map_location="cpu")
    saved = json.loads(ckpt["extra"]["config"])
    assert saved["ablation"] in (None, "Full", "full")
    env = saved["config"]["env"]
    assert env["adhesion"]["mode"] == "realistic"
    assert env["curriculum"]["curriculum"] and env["curriculum"]["probabilistic"]
    assert ckpt["iteration"] > env["curriculum"]["p_start"]  # trained on the wall with failures


def test_onnx_export_gives_the_checkpoint_actions():
    from magwarp.deploy import ClimbRuntime
    from magwarp.export import inference_module, load_policy

    loaded = load_policy(pretrained_checkpoint())
    rng = np.random.default_rng(7)
    obs = rng.standard_normal((64, loaded.policy.obs_dim)).astype(np.float32)
    with torch.no_grad():
        want = [t.numpy() for t in inference_module(loaded.policy)(torch.from_numpy(obs))]
    got = ClimbRuntime(pretrained_onnx(), num_robots=1).policy(obs)
    assert np.abs(got["actions"] - want[0]).max() <= 1e-5
    assert np.abs(got["contact_prob"] - want[3]).max() <= 1e-5
    # the metadata's layout hash is the checkpoint's
    import onnx

    meta = {p.key: p.value for p in onnx.load(str(pretrained_onnx())).metadata_props}
    assert loaded.metadata["obs_layout_hash"] == meta["obs_layout_hash"]


def _eval(tmp_path, policy: str, name: str) -> dict:
    out = tmp_path / f"{name}.json"
    app_mod.main([
        "eval", "--policy", policy, "--episodes", "2", "--worlds", "2", "--horizon", "1",
        "--p-attach", "1.0", "--seed", "5", "--json", str(out),
    ])  # fmt: skip
    return json.loads(out.read_text())


def test_eval_pretrained_on_cpu_through_checkpoint_and_onnx(tmp_path):
    pt = _eval(tmp_path, "pretrained", "pt")
    ox = _eval(tmp_path, str(pretrained_onnx()), "onnx")
    a, b = pt["results"][0], ox["results"][0]
    assert pt["config"]["policy"].endswith("full.pt")
    assert a["episodes"] == b["episodes"] == 2
    assert a["early_termination_rate"] == b["early_termination_rate"]
    # the two paths agree to ~1e-6 per step (test_deploy); through 50 steps of contact-rich
    # physics that grows to a few 1e-3 in RMSE, far below a broken path's difference
    assert a["vel_rmse"]["mean"] == pytest.approx(b["vel_rmse"]["mean"], rel=1e-2)
