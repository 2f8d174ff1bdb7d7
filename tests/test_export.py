"""`magwarp export`: ONNX / TorchScript graphs equal the torch policy, metadata, bad input.

The checkpoints are real learner checkpoints (an OnPolicyRunner on the toy env with the
climbing env's dimensions) whose weights and normalizer statistics are randomized, so the
actions and estimates are far from the initial ones and every part of the graph matters.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from magwarp.cli.app import main
from magwarp.kernels.reference.observations import observation_layout

from magwarp.config import to_dict

TOL = 1e-5


def random_checkpoint(
    path: Path, seed: int = 0, observations: dict | None = None, **sim: object
) -> Path:
    """A learner checkpoint with the env's dimensions and random weights / statistics;
    ``sim`` sets fields of its training config's ``env.sim``, ``observations`` those of
    its ``env.observations``."""
    from magwarp.env import PRIVILEGED_SIZE
    from magwarp.rl import OnPolicyRunner, PPOConfig, ToyVecEnv, save_checkpoint
    from magwarp.train import TrainConfig

    cfg = TrainConfig()
    layout = observation_layout(cfg.env.observations.history, cfg.env.observations.filter_alpha)
    env = ToyVecEnv(
        num_worlds=2, obs_dim=layout.proprio_size, privileged_dim=PRIVILEGED_SIZE,
        estimator_offset=layout.estimator_offset,
    )  # fmt: skip
    small = PPOConfig(actor_hidden=(32, 16), critic_hidden=(16,), estimator_hidden=(32,))
    runner = OnPolicyRunner(env, small, seed=seed)
    pol = runner.policy
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in pol.modules():
            if isinstance(m, torch.nn.Linear):
                m.weight.copy_(torch.randn(m.weight.shape, generator=g) / math.sqrt(m.in_features))
                m.bias.copy_(0.1 * torch.randn(m.bias.shape, generator=g))
        P = layout.proprio_size
        mean = 0.3 * torch.randn(P, generator=g)
        pol.obs_normalizer.merge(100.0, mean, 0.5 + 1.5 * torch.rand(P, generator=g))
    saved = {"preset": "smoke", "ablation": "full", "config": to_dict(cfg)}
    saved["config"]["env"]["sim"].update(sim)
    saved["config"]["env"]["observations"].update(observations or {})
    extra = {
        "obs_layout_hash": layout.hash(),
        "config": json.dumps(saved, default=str),
        "config_hash": "0123456789abcdef",
    }
    return save_checkpoint(path, runner, extra)


def torch_outputs(ckpt: Path, obs: np.ndarray) -> dict[str, np.ndarray]:
    """act_inference of the checkpoint's policy plus its estimator outputs."""
    from magwarp.export import load_policy
    from magwarp.rl.networks import Estimator

    pol = load_policy(ckpt).policy
    x = torch.from_numpy(obs)
    with torch.no_grad():
        actions, contact = pol.act_inference(x)
        est = Estimator.features(pol.estimator(pol.obs_normalizer(x)))
    return {
        "actions": actions.numpy(), "lin_vel": est[:, :3].numpy(),
        "foot_height": est[:, 3:7].numpy(), "contact_prob": contact.numpy(),
    }  # fmt: skip


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    ckpt = random_checkpoint(root / "toy.pt")
    onnx_path, ts_path = root / "toy.onnx", root / "toy.ts"
    main(["export", "--policy", str(ckpt), "--format", "onnx", "--out", str(onnx_path)])
    main(["export", "--policy", str(ckpt), "--format", "torchscript", "--out", str(ts_path)])
    return {"ckpt": ckpt, "onnx": onnx_path, "ts": ts_path, "root": root}


def _random_obs(batch: int, seed: int) -> np.ndarray:
    P = observation_layout().proprio_size
    return (2.0 * np.random.default_rng(seed).standard_normal((batch, P))).astype(np.float32)


def test_onnx_equals_the_torch_policy_on_random_inputs(exported):
    import onnxruntime as ort

    sess = ort.InferenceSession(str(exported["onnx"]), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["obs"]
    assert sess.get_inputs()[0].type == "tensor(float)"
    assert [o.name for o in sess.get_outputs()] == [
        "actions", "lin_vel", "foot_height", "contact_prob",
    ]  # fmt: skip
    for batch, seed in ((1, 0), (7, 1), (64, 2)):  # the batch axis is dynamic
        obs = _random_obs(batch, seed)
        got = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"obs": obs}),
                       strict=True))  # fmt: skip
        want = torch_outputs(exported["ckpt"], obs)
        assert got["actions"].shape == (batch, 16)
        for name, ref in want.items():
            assert np.abs(got[name] - ref).max() <= TOL, name
    # the random weights make the outputs non-trivial: a broken graph cannot pass by luck
    assert want["actions"].std() > 0.3
    assert 0.05 < want["contact_prob"].mean() < 0.95


def test_onnx_graph_opset_and_metadata(exported):
    import onnx

    from magwarp.robot import JOINT_NAMES, load_params, nominal_joint_angles

    model = onnx.load(str(exported["onnx"]))
    onnx.checker.check_model(model)
    assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= 17
    assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    meta = {p.key: p.value for p in model.metadata_props}
    ckpt = torch.load(exported["ckpt"], weights_only=True)
    layout = observation_layout()
    assert meta["format"] == "magwarp-policy-v1"
    assert meta["obs_layout_hash"] == ckpt["extra"]["obs_layout_hash"] == layout.hash()
    assert json.loads(meta["obs_layout"]) == json.loads(json.dumps(layout.describe()))
    assert int(meta["obs_size"]) == layout.proprio_size == 149
    assert int(meta["estimator_offset"]) == layout.estimator_offset
    assert meta["leg_order"] == "RR,FR,RL,FL"
    assert meta["joint_order"].split(",") == list(JOINT_NAMES)
    assert float(meta["action_scale"]) == 0.5 and float(meta["action_clip"]) == 4.0
    assert meta["gravity_feedforward"] == "False"  # the paper's action space
    from magwarp.deploy.runtime import PolicyInfo

    assert PolicyInfo.from_metadata(meta).gravity_feedforward is False
    assert PolicyInfo.from_metadata({**meta, "gravity_feedforward": "True"}).gravity_feedforward
    old = {k: v for k, v in meta.items() if k != "gravity_feedforward"}  # an older export
    assert PolicyInfo.from_metadata(old).gravity_feedforward is False
    assert meta["settle_steps"] == "1"  # the env's default: the first step holds the pose
    assert PolicyInfo.from_metadata(meta).settle_steps == 1
    old = {k: v for k, v in meta.items() if k != "settle_steps"}  # an export before the key
    assert PolicyInfo.from_metadata(old).settle_steps == 0
    assert meta["failed_foot_swings_next"] == "False"  # the paper's clock unless trained with it
    on = {**meta, "failed_foot_swings_next": "True"}
    assert PolicyInfo.from_metadata(on).failed_foot_swings_next
    assert not PolicyInfo.from_metadata(old).failed_foot_swings_next
    assert meta["swing_waits_for_touchdown"] == "False"
    on = {**meta, "swing_waits_for_touchdown": "True"}
    assert PolicyInfo.from_metadata(on).swing_waits_for_touchdown
    before = {k: v for k, v in meta.items() if k != "swing_waits_for_touchdown"}
    assert not PolicyInfo.from_metadata(before).swing_waits_for_touchdown
    assert math.isclose(float(meta["control_rate_hz"]), 50.0)
    assert math.isclose(float(meta["control_dt"]), 0.02)
    assert meta["config_hash"] == "0123456789abcdef"
    assert np.allclose(json.loads(meta["nominal_q"]), nominal_joint_angles(load_params()))
    assert meta["epm_rule"] == "sim" and float(meta["hw_release_time"]) == 0.02
    assert json.loads(meta["train_config"])["ablation"] == "full"


def test_torchscript_equals_the_torch_policy_and_keeps_metadata(exported):
    import onnx

    from magwarp.export import read_torchscript_metadata

    with pytest.warns(DeprecationWarning):  # torch.jit is deprecated in torch 2.13
        module = torch.jit.load(str(exported["ts"]))
    onnx_meta = {p.key: p.value for p in onnx.load(str(exported["onnx"])).metadata_props}
    for batch, seed in ((1, 3), (9, 4)):
        obs = _random_obs(batch, seed)
        with torch.no_grad():
            got = [t.numpy() for t in module(torch.from_numpy(obs))]
        want = torch_outputs(exported["ckpt"], obs)
        for g, name in zip(got, ("actions", "lin_vel", "foot_height", "contact_prob"),
                           strict=True):  # fmt: skip
            assert np.abs(g - want[name]).max() <= TOL, name
    assert read_torchscript_metadata(exported["ts"]) == onnx_meta


def test_pretrained_resolves_to_the_shipped_checkpoint(exported, tmp_path, monkeypatch, capsys):
    import magwarp.pretrained as pre

    monkeypatch.setattr(pre, "PRETRAINED_DIR", tmp_path / "none")
    (tmp_path / "none").mkdir()
    out = tmp_path / "p.onnx"
    with pytest.raises(SystemExit) as e:
        main(["export", "--policy", "pretrained", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "full.pt" in err
    assert not out.exists()
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    shutil.copy(exported["ckpt"], shipped / "full.pt")
    monkeypatch.setattr(pre, "PRETRAINED_DIR", shipped)
    main(["export", "--policy", "pretrained", "--out", str(out)])
    import onnx

    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta["source"] == "full.pt"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--policy", "{root}/missing.pt", "--out", "{root}/x.onnx"], "not found"),
        (["--policy", "{ckpt}", "--format", "tflite", "--out", "{root}/x.onnx"], "--format"),
        (["--policy", "{ckpt}", "--out", "{root}"], "folder"),
        (["--policy", "{root}/garbage.pt", "--out", "{root}/x.onnx"], "corrupt"),
        (["--out", "{root}/x.onnx"], "--policy"),
    ],
)
def test_bad_input_is_one_line_with_exit_2(exported, args, needle, capsys):
    root = exported["root"]
    (root / "garbage.pt").write_bytes(b"not a checkpoint")
    args = [a.format(root=root, ckpt=exported["ckpt"]) for a in args]
    with pytest.raises(SystemExit) as e:
        main(["export", *args])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2
    assert len(err.splitlines()) == 1 and err.startswith("magwarp: error:"), err
    assert needle in err
    assert not (root / "x.onnx").exists()


@pytest.mark.parametrize("rule", [False, True])
def test_export_verify_checks_the_graph_and_times_the_runtime(tmp_path, capsys, rule):
    """``--verify`` of a policy trained with or without the gait rules (whose runtime then
    reads the pads' hold and touchdown sensors) and with the swing lift: exit 0, the
    graph's largest difference from the torch policy within 1e-5."""
    ckpt = random_checkpoint(tmp_path / "p.pt", seed=3, failed_foot_swings_next=rule,
                             swing_waits_for_touchdown=rule, swing_lift=0.02)  # fmt: skip
    main(["export", "--policy", str(ckpt), "--out", str(tmp_path / "p.onnx"), "--verify"])
    out = capsys.readouterr().out
    diff = float(out.split("max |onnx - torch| = ")[1].split()[0])
    assert diff <= TOL
