"""``magwarp eval --record PATH.usd``: one evaluated episode as an animated USD stage.

:class:`UsdRecorder` is driven by :func:`magwarp.evaluation.runner.run_batch` like the trace
recorder: :meth:`~UsdRecorder.start` after the batch's reset and :meth:`~UsdRecorder.record`
after every control step copy world ``world``'s 17 body poses (Newton ``body_q``: position,
quaternion x y z w, world frame = the USD frame) and each foot's ``epm_on``, ``attached``
and ``force_n`` into a preallocated tensor on the env's device (no host read per step);
:meth:`~UsdRecorder.finish` keeps the episode's samples and copies them to the host once.

Sample k (time code k, ``timeCodesPerSecond`` = the control rate) is the state after k
control steps, k = 0 .. L-1 for an episode of L steps: the env resets an ended world inside
its last step, so the state after step L is already the next episode's start and is not
recorded. :func:`write_recording` writes the scene of :mod:`magwarp.usd.scene` with those
time samples on every body's translate / orient ops, the feet's ``magwarp:epm_on``,
``magwarp:attached``, ``magwarp:force_n`` attributes and the EPM disc's display colour
(red while the EPM is on).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magwarp.usd.scene import (
    BODY_NAMES,
    EPM_OFF_COLOR,
    EPM_ON_COLOR,
    FOOT_NAMES,
    UsdError,
    body_path,
    build_stage,
)


@dataclass
class Recording:
    """``body_q`` (L, 17, 7) [px py pz qx qy qz qw] in BODY_NAMES order; ``epm``,
    ``attached`` (L, 4) 0/1 and ``force`` (L, 4) [N] per foot (RR FR RL FL)."""

    body_q: np.ndarray
    epm: np.ndarray
    attached: np.ndarray
    force: np.ndarray
    control_dt: float
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.body_q.shape[0])


def world_body_indices(env, world: int = 0) -> np.ndarray:
    """Global body indices of ``world``'s bodies, in BODY_NAMES order (matched by label)."""
    labels = list(env.model.body_label)
    worlds = env.model.body_world.numpy()
    short = {lbl.rsplit("/", 1)[-1]: i for i, lbl in enumerate(labels) if worlds[i] == world}
    missing = [n for n in BODY_NAMES if n not in short]
    if missing:
        raise UsdError(f"the env's model has no bodies {missing} in world {world}")
    return np.asarray([short[n] for n in BODY_NAMES], dtype=np.int64)


class UsdRecorder:
    """Records world ``world``'s poses and EPM states during one batch (module doc)."""

    def __init__(self, env, controller: str, theta_deg: float, p_attach: float,
                 patches: str = "", world: int = 0):  # fmt: skip
        import torch
        import warp as wp

        self.env, self.world = env, int(world)
        self.dt = float(env.control_dt)
        t = wp.to_torch
        self._epm, self._att = t(env.adhesion.epm_on), t(env.adhesion.attached)
        self._force = t(env.adhesion.force_n)
        dev = self._epm.device
        self._idx = torch.as_tensor(world_body_indices(env, self.world), device=dev)
        T = env.max_episode_steps + 1
        self._q = torch.zeros((T, len(BODY_NAMES), 7), dtype=torch.float32, device=dev)
        self._feet = torch.zeros((T, 3, 4), dtype=torch.float32, device=dev)
        self.result: Recording | None = None
        self.meta: dict[str, Any] = {
            "controller": controller, "theta_deg": float(theta_deg), "p_attach": float(p_attach),
            "patches": patches, "world": self.world, "seed": int(env.cfg.seed),
        }  # fmt: skip

    def _copy(self, k: int) -> None:
        import warp as wp

        if k >= self._q.shape[0]:
            return
        # state_0 is looked up every time: the env swaps its two states between steps
        body_q = wp.to_torch(self.env.state_0.body_q)
        self._q[k].copy_(body_q[self._idx])
        w, row = self.world, self._feet[k]
        row[0].copy_(self._epm[w])
        row[1].copy_(self._att[w])
        row[2].copy_(self._force[w])

    def start(self) -> None:
        """Sample 0: the state right after the batch's reset."""
        self._copy(0)

    def record(self, k: int) -> None:
        """Sample k + 1: the state after control step k (0-based)."""
        self._copy(k + 1)

    def finish(self, steps: int, termination: str | None) -> Recording:
        """The first ``steps`` samples (the episode's L steps: states 0 .. L-1)."""
        n = max(1, min(int(steps), self._q.shape[0]))
        q = self._q[:n].cpu().numpy().astype(np.float64)
        f = self._feet[:n].cpu().numpy()
        meta = {**self.meta, "termination": termination or "", "steps": int(steps)}
        return Recording(q, f[:, 0].round().astype(np.int32), f[:, 1].round().astype(np.int32),
                         f[:, 2].astype(np.float64), self.dt, meta)  # fmt: skip


def write_recording(rec: Recording, path: str | Path) -> Path:
    """The scene with the recording's time samples, saved at ``path``."""
    from pxr import Gf, UsdGeom

    meta = rec.meta
    stage = build_stage(path, meta.get("theta_deg", 90.0), meta.get("patches", ""))
    rate = 1.0 / rec.control_dt
    stage.SetTimeCodesPerSecond(rate)
    stage.SetFramesPerSecond(rate)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(len(rec) - 1)
    world = stage.GetDefaultPrim()
    for key in ("controller", "p_attach", "seed", "world", "termination", "steps"):
        world.SetCustomDataByKey(f"magwarp:{key}", meta.get(key, ""))
    world.SetCustomDataByKey("magwarp:control_dt", rec.control_dt)
    for b, name in enumerate(BODY_NAMES):
        ops = UsdGeom.Xformable(stage.GetPrimAtPath(body_path(name))).GetOrderedXformOps()
        translate, orient = ops[0].GetAttr(), ops[1].GetAttr()
        for k in range(len(rec)):
            px, py, pz, qx, qy, qz, qw = rec.body_q[k, b]
            translate.Set(Gf.Vec3d(px, py, pz), k)
            orient.Set(Gf.Quatd(qw, Gf.Vec3d(qx, qy, qz)), k)
    on_c, off_c = Gf.Vec3f(*EPM_ON_COLOR), Gf.Vec3f(*EPM_OFF_COLOR)
    for j, name in enumerate(FOOT_NAMES):
        prim = stage.GetPrimAtPath(body_path(name))
        epm, att = prim.GetAttribute("magwarp:epm_on"), prim.GetAttribute("magwarp:attached")
        force = prim.GetAttribute("magwarp:force_n")
        color = UsdGeom.Gprim(
            stage.GetPrimAtPath(f"{body_path(name)}/epm_disc")
        ).GetDisplayColorAttr()
        for k in range(len(rec)):
            epm.Set(int(rec.epm[k, j]), k)
            att.Set(int(rec.attached[k, j]), k)
            force.Set(float(rec.force[k, j]), k)
            color.Set([on_c if rec.epm[k, j] else off_c], k)
    stage.GetRootLayer().Save()
    return Path(path)
