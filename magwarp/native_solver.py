"""SolverMuJoCo's C backend over many worlds: one ``MjModel`` and ``MjData`` per world.

Newton's ``SolverMuJoCo(use_mujoco_cpu=True)`` steps MuJoCo's C implementation but only
its template world (DESIGN.md §8). MuJoCo Warp, the backend for many worlds, runs its CPU
kernels on one thread, and a walking policy's contacts make it ~300 µs per world-substep
here, where MuJoCo C takes ~20–60 µs. :class:`NativeMuJoCoSolver` keeps Newton's model,
states and control (every magwarp kernel reads them) and steps each world's own MuJoCo
copy in C:

- Newton's solver is built with ``use_mujoco_cpu=True, separate_worlds=True``: it compiles
  the template ``MjModel`` and keeps the per-world parameter rows (``mjw_model``) that
  ``notify_model_changed`` writes; each world's ``MjModel`` copy takes its row (PD and
  ankle gains, friction, gravity).
- Each substep, Newton's own conversions turn the control (joint targets, joint torques,
  ``body_f``) into every world's ``ctrl``/``qfrc_applied``/``xfrc_applied``; after
  ``mj_step`` they turn ``qpos``/``qvel`` back into Newton's joint and body state.
- MuJoCo's ``MjData`` holds the physics between substeps in float64, with its own warm
  start; :meth:`reset` copies Newton's state into the reset worlds and clears the rest.

It runs eagerly (a Python loop over worlds cannot sit in a Warp graph) and on the CPU only.
The conversions are ``SolverMuJoCo``'s private methods, pinned by ``newton==1.8.*``;
``tests/test_native_solver.py`` checks the result against MuJoCo Warp step by step.
"""

from __future__ import annotations

import copy
import logging
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import mujoco
import numpy as np
import warp as wp

# model fields that Newton keeps per world (``mjw_model``) and a world's copy takes
_PER_WORLD_FIELDS = (
    "actuator_gainprm",
    "actuator_biasprm",
    "dof_damping",
    "dof_frictionloss",
    "dof_armature",
    "jnt_stiffness",
    "geom_friction",
    "geom_solref",
    "geom_solimp",
    "geom_margin",
    "geom_gap",
    "body_mass",
    "body_inertia",
    "body_ipos",
    "body_iquat",
)
# MuJoCo's warnings for a state it finds unstable (it then resets the data to qpos0)
_INSTABILITY_WARNINGS = (
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQACC),
)

_log = logging.getLogger(__name__)


def _log_mujoco_warning(message: str) -> None:
    _log.info("MuJoCo: %s", message)


class _BatchData:
    """The per-world arrays Newton's conversions write and read, shaped (worlds, n).

    ``SolverMuJoCo`` treats any object with ``nworld`` as MuJoCo Warp data, so its
    kernels fill these Warp arrays for every world at once; the NumPy views share their
    memory (CPU arrays).
    """

    def __init__(self, worlds: int, nq: int, nv: int, nu: int, nbody: int) -> None:
        self.nworld = worlds
        self.qpos = wp.zeros((worlds, nq), dtype=wp.float32, device="cpu")
        self.qvel = wp.zeros((worlds, nv), dtype=wp.float32, device="cpu")
        self.ctrl = wp.zeros((worlds, nu), dtype=wp.float32, device="cpu")
        self.qfrc_applied = wp.zeros((worlds, nv), dtype=wp.float32, device="cpu")
        self.xfrc_applied = wp.zeros((worlds, nbody), dtype=wp.spatial_vector, device="cpu")
        self.qpos_np = self.qpos.numpy()
        self.qvel_np = self.qvel.numpy()
        self.ctrl_np = self.ctrl.numpy()
        self.qfrc_np = self.qfrc_applied.numpy()
        self.xfrc_np = self.xfrc_applied.numpy()


class NativeMuJoCoSolver:
    """MuJoCo C for every world of a Newton model, behind ``SolverMuJoCo``'s interface.

    Args:
        model: a finalized Newton model on the CPU (one robot per world).
        threads: worlds are stepped by this many threads (MuJoCo releases the GIL in
            ``mj_step``); 1 steps them in the calling thread.
        **solver_kwargs: ``SolverMuJoCo`` options (iterations, cone, impratio, ...).
    """

    def __init__(self, model: Any, *, threads: int = 1, **solver_kwargs: Any) -> None:
        import newton

        if not str(model.device).startswith("cpu"):
            raise ValueError("the native MuJoCo backend runs on the CPU only")
        solver_kwargs.pop("nconmax", None)  # MuJoCo C sizes its contact arrays itself
        solver_kwargs.pop("njmax", None)
        if mujoco.get_mju_user_warning() is None:
            # MuJoCo prints its warnings and appends them to MUJOCO_LOG.TXT in the working
            # directory; an unstable world is reported to the env as NaN (step) instead
            mujoco.set_mju_user_warning(_log_mujoco_warning)
        self.model = model
        self.inner = newton.solvers.SolverMuJoCo(
            model, use_mujoco_cpu=True, separate_worlds=True, **solver_kwargs
        )
        template = self.inner.mj_model
        self.worlds = int(model.world_count)
        self.mj_models = [copy.deepcopy(template) for _ in range(self.worlds)]
        self.mj_datas = [mujoco.MjData(m) for m in self.mj_models]
        self.batch = _BatchData(self.worlds, template.nq, template.nv, template.nu, template.nbody)
        self._pool = ThreadPoolExecutor(threads) if threads > 1 else None
        self._chunks = np.array_split(np.arange(self.worlds), max(1, threads))
        self._timestep = -1.0
        self._copy_world_params()
        state = model.state()
        state.joint_q.assign(model.joint_q)
        state.joint_qd.assign(model.joint_qd)
        self.reset(state)

    # ------------------------------------------------------------------ parameters

    def notify_model_changed(self, flags: int) -> None:
        """Newton's update of the per-world rows, then every world's copy takes its row."""
        self.inner.notify_model_changed(flags)
        self._copy_world_params()

    def _copy_world_params(self) -> None:
        src = self.inner.mjw_model
        for name in _PER_WORLD_FIELDS:
            rows = getattr(src, name).numpy()
            for w, m in enumerate(self.mj_models):
                getattr(m, name)[:] = rows[w if rows.shape[0] > 1 else 0]
        # Newton's C backend writes world 0's gravity to its one MjModel, not to mjw_model
        gravity = self.model.gravity.numpy()
        for w, m in enumerate(self.mj_models):
            m.opt.gravity[:] = gravity[w]

    # ------------------------------------------------------------------ state

    def reset(
        self, state: Any, world_mask: wp.array | None = None, flags: int | None = None
    ) -> None:
        """Clear the masked worlds' (all when ``None``) warm start, activations and applied
        forces, and copy ``state``'s joint coordinates into them."""
        if world_mask is None:
            worlds = np.arange(self.worlds)
        else:
            worlds = np.flatnonzero(world_mask.numpy()[: self.worlds])
        if worlds.size == 0:  # the env calls this every step, mostly with no world to reset
            return
        b = self.batch
        self.inner._update_mjc_data(b, self.model, state, world_mask=world_mask)
        for w in worlds:
            d = self.mj_datas[int(w)]
            d.qpos[:] = b.qpos_np[w]
            d.qvel[:] = b.qvel_np[w]
            d.qacc_warmstart[:] = 0.0
            d.qfrc_applied[:] = 0.0
            d.xfrc_applied[:] = 0.0
            d.act[:] = 0.0

    def step(self, state_in: Any, state_out: Any, control: Any, contacts: Any, dt: float) -> None:
        """One physics step of every world: Newton's state and control in, ``mj_step``,
        Newton's state out.

        As on MuJoCo Warp, ``state_in`` is pushed into MuJoCo every step, so an edit of
        Newton's state between steps takes effect. A world whose state is not finite is
        not stepped and comes back NaN; one that MuJoCo finds unstable (it would reset it
        to ``qpos0``) comes back NaN too, so that the env terminates it.
        """
        b = self.batch
        self.inner._apply_mjc_control(self.model, state_in, control, b)
        self.inner._update_mjc_data(b, self.model, state_in)
        if dt != self._timestep:
            for m in self.mj_models:
                m.opt.timestep = dt
            self._timestep = dt
        finite = np.isfinite(b.qpos_np).all(axis=1) & np.isfinite(b.qvel_np).all(axis=1)
        if self._pool is None:
            self._step_worlds(self._chunks[0], finite)
        else:
            list(self._pool.map(self._step_worlds, self._chunks, [finite] * len(self._chunks)))
        self.inner._update_newton_state(self.model, state_out, b, state_in)

    def _step_worlds(self, worlds: np.ndarray, finite: np.ndarray) -> None:
        b, mj_step = self.batch, mujoco.mj_step
        for w in worlds:
            if not finite[w]:
                b.qpos_np[w] = np.nan
                continue
            m, d = self.mj_models[w], self.mj_datas[w]
            d.qpos[:] = b.qpos_np[w]
            d.qvel[:] = b.qvel_np[w]
            d.ctrl[:] = b.ctrl_np[w]
            d.qfrc_applied[:] = b.qfrc_np[w]
            d.xfrc_applied[:] = b.xfrc_np[w]
            warned = _instability_warnings(d)
            mj_step(m, d)
            if _instability_warnings(d) != warned:
                b.qpos_np[w] = np.nan
                continue
            b.qpos_np[w] = d.qpos
            b.qvel_np[w] = d.qvel


def _instability_warnings(d: Any) -> int:
    """How often MuJoCo found bad positions, velocities or accelerations in ``d``."""
    return sum(int(d.warning[k].number) for k in _INSTABILITY_WARNINGS)
