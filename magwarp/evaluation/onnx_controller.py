"""``magwarp eval --policy PATH.onnx``: an exported policy driving the sim through the
deploy runtime (sim-to-sim).

:class:`OnnxController` does not read ``env.obs``. Every control step it hands the env's
raw measured signals (joint q / qd, gravity direction and angular velocity in the base
frame, face centres in the base frame, the velocity command: ``env.buf.meas``,
``env.buf.command``) to a :class:`magwarp.deploy.ClimbRuntime`, which keeps its own
filter, histories, previous targets, gait clock and EPM rule state, exactly as it would
on the robot; the runtime's raw actions and estimated contact probabilities go to
``env.step``. Sim-only signals: an episode start (``env.buf.ep_time == 0``: the env
reset the world) restarts the runtime for that world; with ``sim.failed_foot_swings_next``
the adhesion state's failed draws stand in for the pads' hold sensors
(``Measurement.pad_failed``); with ``sim.swing_waits_for_touchdown`` its ``armed`` feet
stand in for a touchdown sensor (``Measurement.pad_airborne``); and with ``sensor_noise``
(default)
the env's noise draws (``u_noise``, ``noise_scale``, ``ori_bias``) are applied inside the
runtime as the env applies them to its own observation, so the ONNX policy is evaluated
under the same observation noise as the checkpoint.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from magwarp.config import EnvConfig
from magwarp.errors import ConfigError


class OnnxController:
    """A ``magwarp export`` ONNX file evaluated through :mod:`magwarp.deploy`."""

    name = "policy"
    standing = False

    def __init__(self, path: str | Path, sensor_noise: bool = True, threads: int = 1):
        from magwarp.deploy import OnnxPolicy

        self.path = Path(path)
        self.model = OnnxPolicy(self.path, threads)  # DeployError (one line) if unusable
        self.sensor_noise = bool(sensor_noise)
        meta = self.model.info.metadata
        self.train_env: EnvConfig | None = None
        self.ablation = meta.get("ablation") or None
        self.preset = meta.get("preset") or None
        if meta.get("train_config"):
            from magwarp.train import config_from_json

            self.train_env = config_from_json(meta["train_config"]).env
            if self.ablation is None:
                self.ablation = json.loads(meta["train_config"]).get("ablation")
        self.default_label = self.ablation or self.path.stem
        self.runtime = None
        self.last = None
        """The runtime's :class:`~magwarp.deploy.StepOutput` of the latest ``act``."""

    def base_env_config(self) -> EnvConfig:
        """The env the policy was trained in (from the export's ``train_config``)."""
        return self.train_env or EnvConfig()

    def bind(self, env) -> None:
        import warp as wp

        from magwarp.deploy import ClimbRuntime

        info = self.model.info
        checks = {
            "observation layout hash": (info.metadata.get("obs_layout_hash"), env.layout.hash()),
            "observation size": (info.layout.proprio_size, int(env.obs.shape[1])),
            "control period [s]": (round(info.control_dt, 9), round(env.control_dt, 9)),
            "action scale": (info.action_scale, float(env.cfg.sim.action_scale)),
            "action clip": (info.action_clip, float(env.cfg.sim.action_clip)),
        }
        for what, (theirs, ours) in checks.items():
            if theirs != ours:
                raise ConfigError(f"{self.path}: {what} is {theirs} in the export, {ours} in "
                                  "the env")  # fmt: skip
        self.runtime = ClimbRuntime(
            self.model, env.num_worlds, epm_rule=env.cfg.adhesion.epm_rule,
            failed_foot_swings_next=env.cfg.sim.failed_foot_swings_next,
            swing_waits_for_touchdown=env.cfg.sim.swing_waits_for_touchdown,
        )  # fmt: skip
        t, m, b = wp.to_torch, env.buf.meas, env.buf
        self._draw = (t(env.adhesion.draw_ok), t(env.adhesion.armed))
        self._views = {
            "q": t(m["q"]), "qd": t(m["qd"]), "gravity_b": t(m["gravity_b"]),
            "ang_vel_b": t(m["ang_vel_b"]), "foot_pos_b": t(m["foot_pos_b"]),
            "command": t(b.command),
        }  # fmt: skip
        self._ep_time = t(b.ep_time)
        self._noise = (t(b.u_noise), t(b.noise_scale), t(b.ori_bias))
        self._device = env.obs.device

    def describe(self) -> dict[str, Any]:
        meta = self.model.info.metadata
        return {
            "policy": str(self.path),
            "policy_format": "onnx",
            "checkpoint_iteration": int(meta.get("checkpoint_iteration", -1)),
            "ablation": self.ablation,
            "preset": self.preset,
        }

    def act(self, env):
        import torch

        from magwarp.deploy import Measurement, SensorNoise

        host = {k: v.cpu().numpy() for k, v in self._views.items()}
        rt = self.runtime
        if rt.failed_foot_swings_next or rt.swing_waits_for_touchdown:
            from magwarp.kernels.reference.gait import failed_draw

            draw_ok, armed = (v.cpu().numpy() for v in self._draw)
            if rt.failed_foot_swings_next:
                host["pad_failed"] = failed_draw(draw_ok, armed)  # what a hold sensor reports
            if rt.swing_waits_for_touchdown:
                host["pad_airborne"] = armed != 0  # what a touchdown sensor reports
        starting = self._ep_time.cpu().numpy() == 0.0
        if starting.any():
            self.runtime.reset(starting)
        noise = None
        if self.sensor_noise:
            u, scale, bias = (v.cpu().numpy() for v in self._noise)
            noise = SensorNoise(u, scale, bias)
        out = self.last = self.runtime.step(Measurement(**host), noise)
        actions = torch.from_numpy(out.actions).to(self._device)
        contact = torch.from_numpy(out.contact_prob).to(self._device)
        return actions, contact
