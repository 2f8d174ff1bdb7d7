"""Export a trained policy for deployment: ONNX (opset 17) or TorchScript (docs/export.md).

One graph holds what the robot computer needs per control step: the observation
normalizer, the concurrent estimator and the actor, exactly as
:meth:`magwarp.rl.networks.ConcurrentPolicy.act_inference` computes them::

    obs (batch, P) float32 raw filtered observation   (P = 149 for history 3)
    obs_n        = clip((obs - mean) / std, +-clip)
    est_raw      = estimator(obs_n)                    (batch, 11)
    lin_vel      = est_raw[:, 0:3]                     m/s, heading frame
    foot_height  = est_raw[:, 3:7]                     m, RR FR RL FL
    contact_prob = sigmoid(est_raw[:, 7:11])           RR FR RL FL
    actions      = actor(cat(obs_n[:, :k], lin_vel, foot_height, contact_prob, obs_n[:, k:]))
                                                       (batch, 16) deterministic mean

Outputs in that order: ``actions``, ``lin_vel``, ``foot_height``, ``contact_prob``.
The ONNX graph is written node by node with ``onnx.helper`` from the module weights (Gemm,
Elu, Sigmoid, Slice, Concat, Clip), not through torch's exporter: the legacy exporter is
deprecated and the dynamo one needs onnxscript. Metadata (``metadata_props`` in ONNX, the
archive file ``magwarp_metadata.json`` in TorchScript) holds the observation layout and
its hash, the leg and joint order, the nominal pose, the action scale and clip, the control
rate, the EPM rule parameters, the config hash and the training config.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from magwarp.errors import MagwarpError

FORMATS: tuple[str, ...] = ("onnx", "torchscript")
OPSET = 17
ONNX_IR_VERSION = 8  # readable by onnxruntime >= 1.10
METADATA_FORMAT = "magwarp-policy-v1"
INPUT_NAME = "obs"
OUTPUTS: tuple[tuple[str, int], ...] = (
    ("actions", 16),
    ("lin_vel", 3),
    ("foot_height", 4),
    ("contact_prob", 4),
)
TORCHSCRIPT_METADATA_FILE = "magwarp_metadata.json"
LEG_ORDER = "RR,FR,RL,FL"


class ExportError(MagwarpError):
    """An export request that cannot be carried out (format, output path, missing package)."""


@dataclass
class LoadedPolicy:
    """A checkpoint's inference policy (CPU, eval mode) and the metadata of its export."""

    policy: Any  # magwarp.rl.ConcurrentPolicy
    metadata: dict[str, str]
    source: Path


# --------------------------------------------------------------------------- loading


def resolve_policy(policy: str) -> Path:
    """``pretrained`` -> the shipped checkpoint; anything else is a checkpoint path."""
    if policy == "pretrained":
        from magwarp.pretrained import pretrained_checkpoint

        return pretrained_checkpoint()
    return Path(policy)


def _train_config(extra: dict[str, Any]):
    """(EnvConfig, config JSON text, ablation, preset) of a checkpoint's ``extra``."""
    from magwarp.config import EnvConfig

    text = extra.get("config")
    if not text:
        return EnvConfig(), "", None, None
    from magwarp.train import config_from_json

    env = config_from_json(text).env
    saved = json.loads(text)
    return env, str(text), saved.get("ablation"), saved.get("preset")


def policy_metadata(ckpt: dict[str, Any], env_cfg, config_text: str, ablation, preset,
                    source: Path) -> dict[str, str]:  # fmt: skip
    """The export metadata (string values; JSON for structured ones)."""
    from magwarp import __version__
    from magwarp.control.kinematics import LegKinematics
    from magwarp.kernels.reference.observations import observation_layout
    from magwarp.robot import JOINT_NAMES, load_params, nominal_joint_angles

    obs = env_cfg.observations
    layout = observation_layout(obs.history, obs.filter_alpha)
    sim, adh = env_cfg.sim, env_cfg.adhesion
    control_dt = sim.physics_dt * sim.decimation
    legs = LegKinematics.from_params(load_params())
    lift_dq = legs.lift_direction()
    hip, foot, side, dims = legs.stride_geometry()
    meta: dict[str, Any] = {
        "format": METADATA_FORMAT,
        "magwarp_version": __version__,
        "obs_layout": json.dumps(layout.describe(), sort_keys=True),
        "obs_layout_hash": layout.hash(),
        "obs_size": layout.proprio_size,
        "actor_obs_size": layout.actor_size,
        "estimator_offset": layout.estimator_offset,
        "history": layout.history,
        "filter_alpha": layout.alpha,
        "gait_period": layout.clock_period,
        "leg_order": LEG_ORDER,
        "joint_order": ",".join(JOINT_NAMES),
        "action_layout": "12 joint actions (leg-major, abd flex knee) then 4 magnet commands",
        "nominal_q": json.dumps([float(v) for v in nominal_joint_angles(load_params())]),
        "action_scale": sim.action_scale,
        "action_clip": sim.action_clip,
        "gravity_feedforward": bool(sim.gravity_feedforward),
        "settle_steps": int(sim.settle_steps),
        "failed_foot_swings_next": bool(sim.failed_foot_swings_next),
        "swing_waits_for_touchdown": bool(sim.swing_waits_for_touchdown),
        "swing_lift": float(sim.swing_lift),
        "swing_lift_dq": json.dumps([float(v) for v in lift_dq]),
        "touchdown_press": float(sim.touchdown_press),
        "swing_stride": float(sim.swing_stride),
        "stride_relative": bool(env_cfg.observations.stride_relative),
        "stride_geometry": json.dumps(
            {"hip": hip.tolist(), "foot": foot.tolist(), "side": side.tolist(), "dims": list(dims)}
        ),
        "control_dt": control_dt,
        "control_rate_hz": 1.0 / control_dt,
        "magnet_threshold": 0.5,
        "contact_threshold": 0.5,
        "epm_rule": adh.epm_rule,
        "hw_release_time": adh.hw_release_time,
        "epm_switch_time": adh.switch_time,
        "outputs": json.dumps([list(o) for o in OUTPUTS]),
        "config_hash": str(ckpt["extra"].get("config_hash", "")),
        "checkpoint_iteration": int(ckpt["iteration"]),
        "ablation": ablation or "",
        "preset": preset or "",
        "source": source.name,
        "train_config": config_text,
    }
    return {k: str(v) for k, v in meta.items()}


def load_policy(path: str | Path) -> LoadedPolicy:
    """Rebuild a checkpoint's ConcurrentPolicy (CPU, eval) and its export metadata.

    CheckpointError for a missing/unreadable file, a layout hash that does not match the
    checkpoint's training config, or weights that do not fit.
    """
    from magwarp.kernels.reference.observations import observation_layout
    from magwarp.rl import CheckpointError, ConcurrentPolicy, check_layout_hash, load_checkpoint
    from magwarp.rl.checkpoint import config_from_checkpoint
    from magwarp.rl.networks import NUM_ACTIONS

    path = Path(path)
    ckpt = load_checkpoint(path, map_location="cpu")
    ppo = config_from_checkpoint(ckpt)
    env_cfg, text, ablation, preset = _train_config(ckpt.get("extra", {}))
    obs = env_cfg.observations
    layout = observation_layout(obs.history, obs.filter_alpha)
    check_layout_hash(ckpt, layout.hash())
    dims = ckpt["dims"]
    want = {"obs": layout.proprio_size, "estimator_offset": layout.estimator_offset,
            "actions": NUM_ACTIONS}  # fmt: skip
    for k, v in want.items():
        if int(dims.get(k, -1)) != int(v):
            raise CheckpointError(
                f"checkpoint {path}: {k} is {dims.get(k)}, the observation layout needs {v}"
            )
    pol = ConcurrentPolicy(
        int(dims["obs"]), int(dims["privileged"]), int(dims["estimator_offset"]),
        int(dims["actions"]), ppo.actor_hidden, ppo.critic_hidden, ppo.estimator_hidden,
        normalize=ppo.normalize_observations, normalizer_clip=ppo.normalizer_clip,
    )  # fmt: skip
    try:
        pol.actor_critic.load_state_dict(ckpt["actor_critic"])
        pol.estimator.load_state_dict(ckpt["estimator"])
        pol.obs_normalizer.load_state_dict(ckpt["obs_normalizer"])
        pol.privileged_normalizer.load_state_dict(ckpt["privileged_normalizer"])
    except (RuntimeError, KeyError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"checkpoint does not fit the policy: {first}") from None
    meta = policy_metadata(ckpt, env_cfg, text, ablation, preset, path)
    return LoadedPolicy(pol.cpu().eval(), meta, path)


# --------------------------------------------------------------------------- torch module


def inference_module(policy):
    """A torch module ``obs -> (actions, lin_vel, foot_height, contact_prob)`` sharing the
    policy's weights (the computation of ``act_inference``, estimator outputs split)."""
    import torch
    from torch import nn

    from magwarp.rl.networks import Estimator

    class _Inference(nn.Module):
        def __init__(self, pol):
            super().__init__()
            self.obs_normalizer = pol.obs_normalizer
            self.estimator = pol.estimator
            self.actor = pol.actor_critic.actor
            self.k = int(pol.estimator_offset)

        def forward(self, obs: torch.Tensor):
            obs_n = self.obs_normalizer(obs)
            est = Estimator.features(self.estimator(obs_n))
            actor_in = torch.cat([obs_n[:, : self.k], est, obs_n[:, self.k :]], dim=1)
            return self.actor(actor_in), est[:, 0:3], est[:, 3:7], est[:, 7:11]

    return _Inference(policy).eval()


# --------------------------------------------------------------------------- ONNX graph


class _Graph:
    """Accumulates ONNX nodes and initializers with unique names."""

    def __init__(self):
        self.nodes: list = []
        self.inits: list = []
        self._n = 0

    def const(self, name: str, array) -> str:
        from onnx import numpy_helper

        self.inits.append(numpy_helper.from_array(array, name))
        return name

    def node(self, op: str, inputs: list[str], out: str | None = None, **attrs) -> str:
        from onnx import helper

        self._n += 1
        out = out or f"{op.lower()}_{self._n}"
        self.nodes.append(helper.make_node(op, inputs, [out], name=f"{op}_{self._n}", **attrs))
        return out

    def slice(self, x: str, start: int, end: int, out: str | None = None) -> str:
        import numpy as np

        i64 = lambda v: np.asarray([v], dtype=np.int64)  # noqa: E731
        s = self.const(f"slice{self._n + 1}_start", i64(start))
        e = self.const(f"slice{self._n + 1}_end", i64(end))
        a = self.const(f"slice{self._n + 1}_axis", i64(1))
        return self.node("Slice", [x, s, e, a], out)

    def mlp(self, seq, x: str, prefix: str, out: str | None = None) -> str:
        """Gemm (transB) per Linear, Elu per ELU; the last node's output is ``out``."""
        import numpy as np
        from torch import nn

        layers = list(seq)
        for i, m in enumerate(layers):
            last = out if i == len(layers) - 1 else None
            if isinstance(m, nn.Linear):
                w = self.const(
                    f"{prefix}.{i}.weight", m.weight.detach().cpu().numpy().astype(np.float32)
                )
                b = self.const(
                    f"{prefix}.{i}.bias", m.bias.detach().cpu().numpy().astype(np.float32)
                )
                x = self.node("Gemm", [x, w, b], last, transB=1)
            elif isinstance(m, nn.ELU):
                x = self.node("Elu", [x], last, alpha=float(m.alpha))
            else:
                raise ExportError(f"cannot export layer {type(m).__name__} of {prefix}")
        return x


def onnx_model(loaded: LoadedPolicy):
    """The ONNX ModelProto of a loaded policy (checked with ``onnx.checker``)."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper

    pol = loaded.policy
    norm = pol.obs_normalizer
    P, k = pol.obs_dim, pol.estimator_offset
    g = _Graph()
    mean = g.const("obs_normalizer.mean", norm._mean32.detach().cpu().numpy().astype(np.float32))
    std = g.const("obs_normalizer.std", norm._std32.detach().cpu().numpy().astype(np.float32))
    lo = g.const("obs_normalizer.clip_lo", np.asarray(-norm.clip, dtype=np.float32))
    hi = g.const("obs_normalizer.clip_hi", np.asarray(norm.clip, dtype=np.float32))
    x = g.node("Sub", [INPUT_NAME, mean])
    x = g.node("Div", [x, std])
    obs_n = g.node("Clip", [x, lo, hi], "obs_n")
    raw = g.mlp(pol.estimator.net, obs_n, "estimator.net", "estimator_raw")
    lin_vel = g.slice(raw, 0, 3, "lin_vel")
    heights = g.slice(raw, 3, 7, "foot_height")
    contact = g.node("Sigmoid", [g.slice(raw, 7, 11)], "contact_prob")
    parts = [g.slice(obs_n, 0, k), lin_vel, heights, contact, g.slice(obs_n, k, P)]
    actor_in = g.node("Concat", parts, "actor_obs", axis=1)
    g.mlp(pol.actor_critic.actor, actor_in, "actor", "actions")
    inputs = [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", P])]
    outputs = [
        helper.make_tensor_value_info(n, TensorProto.FLOAT, ["batch", s]) for n, s in OUTPUTS
    ]
    graph = helper.make_graph(g.nodes, "magwarp_policy", inputs, outputs, initializer=g.inits)
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="magwarp",
        producer_version=loaded.metadata["magwarp_version"],
        doc_string="magwarp climbing policy: normalizer + estimator + actor (docs/export.md)",
    )  # fmt: skip
    model.ir_version = ONNX_IR_VERSION
    helper.set_model_props(model, loaded.metadata)
    onnx.checker.check_model(model)
    return model


# --------------------------------------------------------------------------- writing


def _require(module: str, extra: str) -> None:
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise ExportError(f"{module} is not installed: pip install 'magwarp[{extra}]'")


def export_policy(policy: str, fmt: str, out: str | Path) -> tuple[Path, dict[str, str]]:
    """Write ``policy`` (a checkpoint path or ``pretrained``) as ``fmt`` to ``out``;
    returns the path and the metadata written with it."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown --format {fmt!r} (use {' or '.join(FORMATS)})")
    out = Path(out)
    if out.is_dir():
        raise ExportError(f"--out {out} is a folder; give a file path")
    if fmt == "onnx":
        _require("onnx", "export")
    loaded = load_policy(resolve_policy(policy))
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        if fmt == "onnx":
            tmp.write_bytes(onnx_model(loaded).SerializeToString())
        else:
            write_torchscript(loaded, tmp)
        tmp.replace(out)
    except OSError as e:
        raise ExportError(f"cannot write {out}: {e.strerror or e}") from None
    return out, loaded.metadata


def verify_export(path: str | Path, fmt: str, policy: str, samples: int = 256,
                  steps: int = 500, seed: int = 0) -> dict[str, float]:  # fmt: skip
    """Check an export against the torch policy and time it (``magwarp export --verify``).

    ``max_abs_diff``: max |export - torch| over every output on ``samples`` random
    observations (standard normal x 2). For ONNX also ``runtime_step_ms``: the median
    wall time of one :meth:`magwarp.deploy.ClimbRuntime.step` (batch 1, one onnxruntime
    thread, random measurements, ``steps`` steps after 20 warm-up steps).
    """
    import time

    import numpy as np
    import torch

    loaded = load_policy(resolve_policy(policy))
    rng = np.random.default_rng(seed)
    obs = (2.0 * rng.standard_normal((samples, loaded.policy.obs_dim))).astype(np.float32)
    with torch.no_grad():
        want = [t.numpy() for t in inference_module(loaded.policy)(torch.from_numpy(obs))]
    if fmt == "onnx":
        from magwarp.deploy import ClimbRuntime, Measurement

        runtime = ClimbRuntime(path, num_robots=1)
        out = runtime.policy(obs)
        got = [out[name] for name, _ in OUTPUTS]
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path), map_location="cpu")
        with torch.no_grad():
            got = [t.numpy() for t in module(torch.from_numpy(obs))]
    diff = max(float(np.abs(g - w).max()) for g, w in zip(got, want, strict=True))
    result = {"max_abs_diff": diff, "samples": float(samples)}
    if fmt == "onnx":
        times = []
        for k in range(steps + 20):
            g = rng.standard_normal(3)
            u = rng.uniform
            # a policy trained with the gait rule: its runtime reads the pads' hold sensors
            pads = np.zeros((1, 4), dtype=bool) if runtime.failed_foot_swings_next else None
            air = np.zeros((1, 4), dtype=bool) if runtime.swing_waits_for_touchdown else None
            meas = Measurement(u(-1, 1, 12), u(-3, 3, 12), g / np.linalg.norm(g), u(-1, 1, 3),
                               u(-0.2, 0.2, 12), u(-0.5, 0.5, 3), pad_failed=pads,
                               pad_airborne=air)  # fmt: skip
            t0 = time.perf_counter()
            runtime.step(meas)
            if k >= 20:
                times.append(time.perf_counter() - t0)
        result["runtime_step_ms"] = 1e3 * float(np.median(times))
        result["runtime_steps"] = float(steps)
    return result


def write_torchscript(loaded: LoadedPolicy, path: Path) -> None:
    """Traced TorchScript module; metadata in the archive's ``magwarp_metadata.json``."""
    import torch

    module = inference_module(loaded.policy)
    example = torch.zeros(2, loaded.policy.obs_dim)
    files = {TORCHSCRIPT_METADATA_FILE: json.dumps(loaded.metadata, sort_keys=True)}
    with torch.no_grad(), warnings.catch_warnings():
        # torch 2.13 marks torch.jit deprecated; the format is still what it loads
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(module, (example,), check_trace=False)
        torch.jit.save(traced, str(path), _extra_files=files)


def read_torchscript_metadata(path: str | Path) -> dict[str, str]:
    """The metadata dict stored in an exported TorchScript file."""
    import torch

    files = {TORCHSCRIPT_METADATA_FILE: ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.load(str(path), map_location="cpu", _extra_files=files)
    return json.loads(files[TORCHSCRIPT_METADATA_FILE])


__all__ = [
    "FORMATS",
    "OPSET",
    "OUTPUTS",
    "ExportError",
    "LoadedPolicy",
    "export_policy",
    "inference_module",
    "load_policy",
    "onnx_model",
    "read_torchscript_metadata",
    "resolve_policy",
    "verify_export",
]
