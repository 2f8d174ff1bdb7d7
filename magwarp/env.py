"""The climbing env: N worlds of the magnetic quadruped on the plane z = 0, in one Newton model.

Floor, wall and ceiling differ only in gravity, g(theta) = R_y(theta) (0, 0, -9.81). Each
control step runs ``decimation`` physics steps of Newton's SolverMuJoCo with the solver's
implicit joint PD, the EPM adhesion kernel adding each foot's magnetic wrench before every
physics step; then it measures the state, computes every reward term, the terminations
and the observations, and resets the worlds that ended. Everything the learner reads is a
torch tensor that shares memory with a Warp array (``wp.to_torch``): no copies, and on
CUDA no host synchronisation inside the step, which is captured as one CUDA graph.

Episode randomization that changes model properties (PD and ankle gains, friction) is
written at resets, outside the graph, followed by ``notify_model_changed``.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import newton
import numpy as np
import torch
import warp as wp

from magwarp.config import EnvConfig, SimConfig, patch_rects
from magwarp.control.kinematics import LegKinematics, quat_to_matrix
from magwarp.errors import ConfigError, DeviceError
from magwarp.kernels import adhesion as kadh
from magwarp.kernels import commands as kcmd
from magwarp.kernels import curriculum as kcur
from magwarp.kernels import feedforward as kff
from magwarp.kernels import gait as kgait
from magwarp.kernels import magnets as kmag
from magwarp.kernels import observations as kobs
from magwarp.kernels import random as krng
from magwarp.kernels import randomization as kdr
from magwarp.kernels import rewards as krew
from magwarp.kernels import state as kst
from magwarp.kernels import termination as kterm
from magwarp.kernels.reference import adhesion as ref_adh
from magwarp.kernels.reference.commands import CommandRanges
from magwarp.kernels.reference.curriculum import (
    CurriculumSchedule,
    prob_attach_schedule,
    theta_schedule,
)
from magwarp.kernels.reference.observations import observation_layout
from magwarp.kernels.reference.randomization import DOMAIN_UNIFORMS, RandomizationRanges
from magwarp.kernels.reference.rewards import REWARD_TERMS
from magwarp.kernels.reference.termination import CAUSE_NON_FINITE, TerminationParams
from magwarp.robot import RobotLayout, build_scene, load_params, make_native_solver, make_solver

NUM_ACTIONS = 16
ESTIMATOR_TARGETS = ("base_lin_vel", 3), ("foot_height", 4), ("contact", 4)
PRIVILEGED_SIZE = 3 + 3 + 4 + 4 + 4 + 4 + 1 + 2 + 2 + 3
"""true base lin vel (3) and ang vel (3) in the heading frame, foot heights (4), contacts
(4), attachment (4), adhesion force / F0 (4), friction (1), joint kp, kd (2), ankle kp, kd
(2, x1/0.05 and x1/0.001), gravity direction in the base frame (3); with
``env.observations.critic_stuck_clock`` one more: the all-attached timer / stuck time."""

_LAWS = {"reluctance": ref_adh.LAW_RELUCTANCE, "exponential": ref_adh.LAW_EXPONENTIAL}
_MODES = {"realistic": ref_adh.MODE_REALISTIC, "ideal": ref_adh.MODE_IDEAL}
_ALIGN = {"continuous": ref_adh.ALIGN_CONTINUOUS, "binary": ref_adh.ALIGN_BINARY}
_RULES = {"sim": ref_adh.RULE_SIM, "hardware": ref_adh.RULE_HARDWARE}


BACKENDS = ("mujoco_warp", "mujoco_c", "auto")


_log = logging.getLogger(__name__)

# MuJoCo C's solver cap below which the gait prior slides off the wall (docs/env.md): the
# library's; the training presets' 15 is a MuJoCo Warp setting, where the float32 solve
# converges first
_C_MIN_SOLVER_ITERATIONS = SimConfig.solver_iterations


def resolve_backend(name: str, device: str) -> str:
    """``sim.backend`` for ``device``: ``auto`` is MuJoCo C on the CPU, MuJoCo Warp on CUDA."""
    if name not in BACKENDS:
        raise ConfigError(f"sim.backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    on_cpu = str(device).startswith("cpu")
    if name == "auto":
        return "mujoco_c" if on_cpu else "mujoco_warp"
    if name == "mujoco_c" and not on_cpu:
        raise ConfigError(f"sim.backend mujoco_c runs on the CPU only, not on {device}")
    return name


def _prob_attach_seed(seed: int) -> int:
    """Seed of the per-world Prob_attach stream (env.p_attach_range), apart from the env's."""
    return (int(seed) + 0x51ED27) & 0x7FFFFFFF


def _choice(table: dict[str, int], value: str, key: str) -> int:
    if value not in table:
        raise ConfigError(f"{key} must be one of {', '.join(table)}, got {value!r}")
    return table[value]


def parse_patches(spec: str) -> np.ndarray:
    """Rectangles ``x0:y0:x1:y1[,...]`` [m] -> (P, 4) float32 array (:func:`patch_rects`)."""
    return np.asarray(patch_rects(spec), dtype=np.float32).reshape(-1, 4)


def adhesion_config(cfg: EnvConfig) -> ref_adh.AdhesionConfig:
    """The kernel-level adhesion configuration of an env config (fitted file applied)."""
    a = cfg.adhesion
    f0, g0, lam, law = a.f0, a.g0, a.lam, a.law
    if a.file:
        from magwarp.adhesion_params import load_adhesion_file

        fitted = load_adhesion_file(a.file)
        law = fitted.get("law", law)
        f0 = fitted.get("f0", f0)
        g0 = fitted.get("g0", g0)
        lam = fitted.get("lam", lam)
    if not a.approach_allowance >= 0.0:
        raise ConfigError(f"adhesion.approach_allowance must be >= 0, got {a.approach_allowance}")
    return ref_adh.AdhesionConfig(
        law=_choice(_LAWS, law, "adhesion.law"),
        f0=f0,
        g0=g0,
        lam=lam,
        contact_tol=a.contact_tol,
        liftoff_height=a.liftoff_height,
        switch_time=a.switch_time,
        mode=_choice(_MODES, a.mode, "adhesion.mode"),
        alignment=_choice(_ALIGN, a.alignment, "adhesion.alignment"),
        epm_rule=_choice(_RULES, a.epm_rule, "adhesion.epm_rule"),
        hw_release_time=a.hw_release_time,
        approach_limit=a.approach_limit,
        approach_allowance=a.approach_allowance,
        approach_limit_in_contact=a.approach_limit_in_contact,
    )


def resolve_device(name: str) -> str:
    """Check that a device exists here; ``cuda`` means the first CUDA device."""
    if name.startswith("cuda") and not torch.cuda.is_available():
        # checked before Warp starts, so the error is the only line printed
        raise DeviceError(f"device {name!r} requested but no CUDA GPU is available here")
    wp.init()
    if name.startswith("cuda"):
        if not wp.is_cuda_available():
            raise DeviceError(f"device {name!r} requested but no CUDA GPU is available here")
        return "cuda:0" if name == "cuda" else name
    if name != "cpu":
        raise DeviceError(f"unknown device {name!r} (use cpu or cuda)")
    return "cpu"


class StepBuffers:
    """Per-world Warp arrays the step reads and writes (allocated once)."""

    def __init__(self, num_worlds: int, layout, device: str, privileged_size: int):
        W = num_worlds
        z = lambda shape, dt=wp.float32: wp.zeros(shape, dtype=dt, device=device)  # noqa: E731
        self.actions = z((W, NUM_ACTIONS))
        self.actions_settled = z((W, NUM_ACTIONS))  # with env.sim.settle_steps
        self.contact_prob = z((W, 4))
        self.feedforward = z((W, 12))
        self.act, self.act_prev, self.act_prev2 = z((W, 12)), z((W, 12)), z((W, 12))
        self.magnet = z((W, 4))
        self.magnet_applied = z((W, 4))  # after env.exploration.forced_release
        self.magnet_target = z((W, 4))  # the clock's stance indicator for the next step
        self.support = z((W, 4), wp.int32)  # attached, as the privileged state reports it
        self.target, self.target_prev, self.target_applied = z((W, 12)), z((W, 12)), z((W, 12))
        self.target_hist = z((W, 2, 12))
        self.q_hist = z((W, layout.history, 12))
        self.qd_hist = z((W, layout.history, 12))
        self.qd_prev = z((W, 12))
        self.tau = z((W, 12))
        m = {}
        for name in ("base_pos", "base_lin_vel_w", "base_lin_vel_h", "base_ang_vel_h", "base_up",
                     "gravity_b", "ang_vel_b"):  # fmt: skip
            m[name] = z(W, wp.vec3)
        m["base_min_z"] = z(W)
        m["finite"] = z(W, wp.int32)
        m["foot_pos_b"] = z((W, 4), wp.vec3)
        m["foot_vel"] = z((W, 4), wp.vec3)
        m["foot_z"] = z((W, 4))
        m["q"], m["qd"], m["qdd"] = z((W, 12)), z((W, 12)), z((W, 12))
        self.meas = m
        # the joint and ankle positions less the stride (env.observations.stride_relative)
        self.stride_dq, self.q_rel = z((W, 12)), z((W, 12))
        self.stride_foot, self.foot_rel = z((W, 4), wp.vec3), z((W, 4), wp.vec3)
        self.phase = z((W, 4))
        self.reward_phase = z((W, 4))  # the phase R_g/R_fh judge (env.reward.swing_hold)
        self.swing = z((W, 4), wp.int32)
        self.reward_contact = z((W, 4), wp.int32)  # with env.reward.swing_clearance
        self.command = z(W, wp.vec3)
        self.ep_time = z(W)
        # the clock's time: ep_time, or ahead of it (env.sim.failed_foot_swings_next)
        self.gait_time = z(W)
        self.all_attached_time = z(W)
        self.release_time = z(W)
        # outputs
        self.obs = z((W, layout.proprio_size))
        self.obs_filter = z((W, layout.proprio_size))
        self.privileged = z((W, privileged_size))
        self.estimator_target = z((W, 11))
        self.terms = z((W, len(REWARD_TERMS)))
        self.factor = z(W)
        self.reward = z(W)
        self.fell, self.stuck, self.time_out = z(W, wp.int32), z(W, wp.int32), z(W, wp.int32)
        self.done, self.cause = z(W, wp.int32), z(W, wp.int32)
        self.reset_mask = z(W, wp.int32)
        self.first_step = z(W, wp.int32)
        self.fk_mask = z(W, wp.bool)
        self.solver_reset_mask = z(W + 1, wp.bool)  # Newton's mask has a global-world entry
        # randomness: one RNG stream per world
        self.rng = z(W, wp.uint32)
        self.u_adhesion = z((W, 4))
        self.u_noise = z((W, max(layout.n_noise, 1)))
        # columns: domain randomization, then 4 for the command, then 1 for the heading
        self.u_reset = z((W, DOMAIN_UNIFORMS + 5))
        # episode parameters (domain randomization)
        self.kp, self.kd = z(W), z(W)
        self.kp_abs, self.kd_abs = z(W), z(W)
        self.friction, self.noise_scale = z(W), z(W)
        self.delay_steps = z(W, wp.int32)
        self.ankle_kp, self.ankle_kd = z(W), z(W)
        self.ori_bias = z(W, wp.vec3)
        # schedule values, in device arrays so graph replays see them change
        self.iteration = z(1, wp.int32)
        self.sched_theta, self.sched_p, self.sched_kappa = z(1), z(1), z(1)
        self.sched_adhesion_on, self.sched_smooth_on = z(1, wp.int32), z(1, wp.int32)
        self.theta = z(W)
        self.prob_attach = z(W)
        self.adhesion_on = z(W, wp.int32)


class ClimbEnv:
    """Batched climbing env. Actions (W, 16): 12 joint actions then 4 magnet commands.

    Torch views (shared memory): ``obs`` (W, P) proprioceptive observation,
    ``privileged`` (W, privileged_size), ``estimator_target`` (W, 11), ``magnet_target``
    (W, 4) the gait clock's stance indicator for the next action (0 in the leg's swing
    window at the step's end time, 1 elsewhere and when standing; with
    ``env.observations.magnet_target_hold`` also 1 in a swing window while another leg is
    unattached), ``reward`` (W,),
    ``terms`` (W, 16) reward terms in ``REWARD_TERMS`` order, ``done``, ``time_out``,
    ``fell``, ``stuck`` (W,) int32, ``actions`` (W, 16) input buffer.
    """

    num_actions = NUM_ACTIONS
    term_names = REWARD_TERMS
    scalar_term_names = ("factor",)
    """Per-world extras the learner logs next to the reward terms."""

    def __init__(self, cfg: EnvConfig | None = None, *, iteration: int = 0):
        cfg = cfg or EnvConfig()
        self._validate(cfg)
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        self.backend = resolve_backend(cfg.sim.backend, self.device)
        if self.backend == "mujoco_c" and cfg.sim.solver_iterations < _C_MIN_SOLVER_ITERATIONS:
            _log.warning(
                "sim.solver_iterations=%d on MuJoCo C: below %d the float64 solve stops short "
                "at magnet touchdowns and a walk slides off the wall (docs/env.md, "
                "\"Physics backends\")", cfg.sim.solver_iterations, _C_MIN_SOLVER_ITERATIONS,
            )  # fmt: skip
        # a Python loop over the worlds' MuJoCo data cannot sit in a Warp graph
        self._capture = cfg.sim.graph and self.backend == "mujoco_warp"
        if self._capture and cfg.sim.decimation % 2:
            # the two Newton states swap every physics step: a captured graph must end on
            # the buffers it started from
            raise ConfigError("sim.decimation must be even when sim.graph is on")
        self.num_worlds = W = cfg.num_worlds
        sim = cfg.sim
        self.physics_dt = sim.physics_dt
        self.decimation = sim.decimation
        self.control_dt = sim.physics_dt * sim.decimation
        self.max_episode_steps = round(sim.episode_length_s / self.control_dt)
        # time-out on the step that reaches the episode length (float32 time sums round)
        self._horizon = (self.max_episode_steps - 0.5) * self.control_dt
        self.robot = load_params()
        self.layout = observation_layout(cfg.observations.history, cfg.observations.filter_alpha)
        self.estimator_offset = self.layout.estimator_offset
        self.adhesion_cfg = adhesion_config(cfg)
        self.schedule = self._schedule(cfg)
        self.reward_params = cfg.reward.params()
        self.termination_params = TerminationParams(
            min_release_time=cfg.termination.min_release_time
        )
        self.privileged_size = PRIVILEGED_SIZE + int(cfg.observations.critic_stuck_clock)
        self.command_ranges = CommandRanges(
            vx=cfg.commands.vx, vy=cfg.commands.vy, wz=cfg.commands.wz,
            standing_fraction=cfg.commands.standing_fraction,
        )  # fmt: skip
        r = cfg.randomization
        self.dr_ranges = RandomizationRanges(
            enabled=r.enabled, kp_scale=r.kp, kd_scale=r.kd, friction=r.friction,
            noise_scale=r.noise_scale if cfg.observations.noise else (0.0, 0.0),
            action_delay_s=r.action_delay_s, ankle_kp=r.ankle_kp, ankle_kd=r.ankle_kd,
            ori_bias=(-r.ori_bias, r.ori_bias),
        )  # fmt: skip

        with wp.ScopedDevice(self.device):
            self._build_sim()
            self.buf = StepBuffers(W, self.layout, self.device, self.privileged_size)
            self._obs_consts = kobs.ObservationConstants.create(self.layout, self.device)
            self.adhesion = kadh.AdhesionState(W, self.device)
            patches = parse_patches(cfg.adhesion.patches)
            self._patches = wp.array(patches.reshape(-1, 4), dtype=wp.vec4, device=self.device)
            self._patch_world = wp.full(len(patches), -1, dtype=wp.int32, device=self.device)
            self._nominal_q = wp.array(self.rl.nominal_q.astype(np.float32), dtype=wp.float32)
            legs = LegKinematics.from_params(self.robot)
            self._lift_dq = wp.array(legs.lift_direction().astype(np.float32), dtype=wp.float32)
            hip, foot, side, self._leg_dims = legs.stride_geometry()
            self._hip = wp.array(hip.astype(np.float32), dtype=wp.vec3)
            self._foot_nominal = wp.array(foot.astype(np.float32), dtype=wp.vec3)
            self._leg_side = wp.array(side.astype(np.float32), dtype=wp.float32)
            self._stride_relative = cfg.observations.stride_relative and cfg.sim.swing_stride > 0
            krng.seed_rng(cfg.seed, self.buf.rng)
            self.forced_release_worlds = round(cfg.exploration.forced_release * W)
            forced = np.zeros(W, dtype=np.int32)
            forced[: self.forced_release_worlds] = 1
            self._forced = wp.array(forced, dtype=wp.int32)
            self._magnet_on = wp.ones((W, 4), dtype=wp.float32)
            self._every_world = wp.ones(W, dtype=wp.int32)
            # fixed at construction: the per-world draw is part of the step's captured graph
            self._draws_prob_attach = cfg.p_attach_range is not None
            if self._draws_prob_attach:
                self._p_bounds = wp.zeros(2, dtype=wp.float32)
                self._p_uniform = wp.zeros((W, 1), dtype=wp.float32)
                self._p_uniform_flat = self._p_uniform.reshape((W,))
                # its own stream, so that the other draws stay as they are without the range
                self._p_rng = wp.zeros(W, dtype=wp.uint32)
                krng.seed_rng(_prob_attach_seed(cfg.seed), self._p_rng)
        self._graphs: dict[tuple[int, int], object] = {}
        self._theta_applied: float | None = None
        self._torch_views()
        self.set_iteration(iteration)
        self.reset()

    # ------------------------------------------------------------------ construction

    @staticmethod
    def _validate(cfg: EnvConfig) -> None:
        if cfg.num_worlds < 1:
            raise ConfigError(f"num_worlds must be >= 1, got {cfg.num_worlds}")
        if not 0.0 < cfg.sim.physics_dt <= 0.0025 + 1e-12:
            raise ConfigError("sim.physics_dt must be in (0, 2.5 ms]")
        if cfg.sim.backend_threads < 1:
            raise ConfigError(f"sim.backend_threads must be >= 1, got {cfg.sim.backend_threads}")
        if cfg.sim.decimation < 1:
            raise ConfigError("sim.decimation must be >= 1")
        if cfg.p_attach is not None and not 0.0 <= cfg.p_attach <= 1.0:
            raise ConfigError(f"p_attach must be in [0, 1], got {cfg.p_attach}")
        if cfg.p_attach_range is not None:
            low, high = cfg.p_attach_range
            if not 0.0 <= low <= high <= 1.0:
                raise ConfigError(
                    f"p_attach_range must be (low, high) with 0 <= low <= high <= 1, "
                    f"got {cfg.p_attach_range}"
                )

    @staticmethod
    def _schedule(cfg: EnvConfig) -> CurriculumSchedule:
        c = cfg.curriculum
        return CurriculumSchedule(
            flat_end=c.flat_end, theta_ramp=c.theta_ramp, p_start=c.p_start, p_ramp=c.p_ramp,
            p_final=c.p_final, kappa_base=c.kappa_base, kappa_start=c.flat_end,
            smooth_start=c.smooth_start, curriculum=c.curriculum,
            probabilistic=c.probabilistic and cfg.adhesion.mode != "ideal",
            flat_adhesion=c.flat_adhesion,
        )  # fmt: skip

    def _build_sim(self) -> None:
        sim, rp = self.cfg.sim, self.robot
        scene = build_scene(self.num_worlds, rp)
        self.model = scene.finalize(device=self.device)
        self.rl = rl = RobotLayout.from_model(self.model, self.num_worlds, rp)
        options = dict(
            **{k: v for k, v in (("njmax", sim.njmax), ("nconmax", sim.nconmax),
                                 ("cone", sim.cone)) if v is not None},
            impratio=sim.impratio,
            iterations=sim.solver_iterations,
            ls_iterations=sim.solver_ls_iterations,
            tolerance=sim.solver_tolerance,
            ls_tolerance=sim.solver_ls_tolerance,
        )  # fmt: skip
        if self.backend == "mujoco_c":
            self.solver = make_native_solver(self.model, rp, threads=sim.backend_threads,
                                             **options)  # fmt: skip
        else:
            self.solver = make_solver(self.model, rp, cap_prints=sim.solver_cap_prints,
                                      **options)  # fmt: skip
        self.state_0 = self.model.state()
        self.state_1 = self.model.state()
        self.control = self.model.control()
        newton.eval_fk(self.model, self.model.joint_q, self.model.joint_qd, self.state_0)
        i32 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.int32))  # noqa: E731
        self._base_body = i32(rl.base_body)
        self._foot_body = i32(rl.foot_bodies)
        self._q_idx = i32(rl.actuated_q)
        self._qd_idx = i32(rl.actuated_qd)
        self._ankle_dof = i32(rl.ankle_qd.reshape(self.num_worlds, -1))
        self._foot_shape = i32(rl.foot_contact_shapes.reshape(self.num_worlds, -1))
        if np.any(rl.base_q != np.arange(self.num_worlds) * rl.coords_per_world):
            raise RuntimeError("expected world-major joint coordinates with the free base first")
        self._template_q = wp.array(
            self.model.joint_q.numpy()[: rl.coords_per_world], dtype=wp.float32
        )
        # the same points carry the magnetic force and the foot's contact spheres
        self._face_points = wp.array(rl.face_points, dtype=wp.vec3)
        self._face_weights = wp.array(rl.face_weights, dtype=wp.float32)
        self._face_normal = wp.vec3(*rl.face_normal)
        self._face_center = wp.vec3(*rl.face_center)
        self._base_half = wp.vec3(*rl.base_half_extents)
        if sim.gravity_feedforward:
            self._build_gravity_feedforward()

    def _build_gravity_feedforward(self) -> None:
        """Index arrays of ``kernels.feedforward``: body ranges, each hinge's body and frame."""
        m, rl, W = self.model, self.rl, self.num_worlds
        body_world = m.body_world.numpy()
        start = np.arange(W) * rl.bodies_per_world
        if len(body_world) < W * rl.bodies_per_world or np.any(
            body_world[: W * rl.bodies_per_world] != np.repeat(np.arange(W), rl.bodies_per_world)
        ):
            raise RuntimeError("expected world-major bodies for the gravity feed-forward")
        qd_start = m.joint_qd_start.numpy()
        dofs = rl.actuated_qd.reshape(-1)
        joints = np.searchsorted(qd_start[:-1], dofs, side="right") - 1
        if np.any(qd_start[joints] != dofs):
            raise RuntimeError("expected one hinge per actuated DoF")
        x_c = m.joint_X_c.numpy()[joints]  # (p, q) of the joint frame in the child body
        axis = m.joint_axis.numpy()[dofs]
        axis_child = np.einsum("jab,jb->ja", quat_to_matrix(x_c[:, 3:7]), axis)
        shape = (W, 12, 3)
        self._ff_body_start = wp.array(start.astype(np.int32))
        self._ff_hinge_body = wp.array(
            m.joint_child.numpy()[joints].reshape(W, 12).astype(np.int32)
        )
        self._ff_hinge_anchor = wp.array(
            x_c[:, :3].reshape(shape).astype(np.float32), dtype=wp.vec3
        )
        self._ff_hinge_axis = wp.array(axis_child.reshape(shape).astype(np.float32), dtype=wp.vec3)

    def _torch_views(self) -> None:
        b = self.buf
        t = wp.to_torch
        self.actions = t(b.actions)
        self.contact_prob = t(b.contact_prob)
        self.feedforward = t(b.feedforward)
        self.obs = t(b.obs)
        self.privileged = t(b.privileged)
        self.estimator_target = t(b.estimator_target)
        self.magnet_target = t(b.magnet_target)
        self.reward = t(b.reward)
        self.terms = t(b.terms)
        self.factor = t(b.factor)
        self.done = t(b.done)
        self.time_out = t(b.time_out)
        self.fell = t(b.fell)
        self.stuck = t(b.stuck)
        self.cause = t(b.cause)

    # ------------------------------------------------------------------ schedule

    def set_iteration(self, iteration: int) -> None:
        """Set the curriculum's iteration: theta, Prob_attach, kappa, adhesion, smoothing."""
        b, s = self.buf, self.schedule
        b.iteration.fill_(int(iteration))
        kcur.curriculum_values(
            b.iteration, s, b.sched_theta, b.sched_p, b.sched_kappa,
            b.sched_adhesion_on, b.sched_smooth_on,
        )  # fmt: skip
        if self.cfg.theta_deg is not None:
            b.sched_theta.fill_(math.radians(self.cfg.theta_deg))
            b.sched_adhesion_on.fill_(1)
        if self.cfg.p_attach is not None:
            b.sched_p.fill_(float(self.cfg.p_attach))
        kcur.broadcast_scalar(b.sched_theta, b.theta)
        if self._prob_attach_range_active(iteration):
            # worlds keep the value drawn at their last reset
            self._p_bounds.assign(np.asarray(self.cfg.p_attach_range, dtype=np.float32))
        else:
            kcur.broadcast_scalar(b.sched_p, b.prob_attach)
            if self._draws_prob_attach:
                kcur.broadcast_scalar(b.sched_p, self._p_bounds)
        kcur.broadcast_scalar(b.sched_adhesion_on, b.adhesion_on)
        # Gravity is a model property: rewrite it (outside any graph) only when theta moves.
        theta = (
            math.radians(self.cfg.theta_deg)
            if self.cfg.theta_deg is not None
            else float(theta_schedule(int(iteration), s))
        )
        if self.cfg.randomization.enabled:
            self.apply_model_randomization()
        if self._theta_applied is None or abs(theta - self._theta_applied) > 1e-7:
            kcur.gravity_from_theta(b.theta, self.model.gravity)
            self.solver.notify_model_changed(newton.ModelFlags.MODEL_PROPERTIES)
            self._theta_applied = theta
        self.iteration = int(iteration)

    @property
    def theta(self) -> float:
        return float(self._theta_applied or 0.0)

    def _prob_attach_range_active(self, iteration: int) -> bool:
        # a config with the range built the env with its draw (set_conditions only clears it)
        c = self.cfg.curriculum
        return (
            self.cfg.p_attach_range is not None
            and c.probabilistic
            and int(iteration) >= c.p_start
        )

    @property
    def prob_attach_rng(self) -> wp.array | None:
        """The per-world RNG states of the ``env.p_attach_range`` draws (None without it):
        a training checkpoint stores them beside the env's own."""
        return self._p_rng if self._draws_prob_attach else None

    @property
    def p_attach(self) -> float:
        """Prob_attach of the current iteration (with ``p_attach_range``, its midpoint)."""
        if self._prob_attach_range_active(self.iteration):
            low, high = self.cfg.p_attach_range
            return 0.5 * (float(low) + float(high))
        if self.cfg.p_attach is not None:
            return float(self.cfg.p_attach)
        return float(prob_attach_schedule(self.iteration, self.schedule))

    # ------------------------------------------------------------------ reset

    def set_conditions(
        self,
        theta_deg: float | None = None,
        p_attach: float | None = None,
        seed: int | None = None,
    ) -> None:
        """Pin the surface inclination [deg] and Prob_attach (None: follow the curriculum)
        and, with ``seed``, restart the env's random streams from it.

        The evaluation runner uses this to move one built env between conditions, so that
        every condition sees the same random streams; call :meth:`reset` afterwards.
        """
        if theta_deg is not None and not 0.0 <= float(theta_deg) <= 180.0:
            raise ValueError(f"theta_deg must be in [0, 180], got {theta_deg}")
        if p_attach is not None and not 0.0 <= float(p_attach) <= 1.0:
            raise ValueError(f"p_attach must be in [0, 1], got {p_attach}")
        self.cfg = dataclasses.replace(
            self.cfg,
            theta_deg=None if theta_deg is None else float(theta_deg),
            p_attach=None if p_attach is None else float(p_attach),
            # a pinned Prob_attach is every world's
            p_attach_range=self.cfg.p_attach_range if p_attach is None else None,
            seed=self.cfg.seed if seed is None else int(seed),
        )
        self.set_iteration(self.iteration)
        if seed is not None:
            krng.seed_rng(int(seed), self.buf.rng)
            if self._draws_prob_attach:
                krng.seed_rng(_prob_attach_seed(int(seed)), self._p_rng)

    def reset(self) -> torch.Tensor:
        """Reset every world; returns the observation tensor."""
        self.buf.reset_mask.fill_(1)
        with wp.ScopedDevice(self.device):
            self._reset_worlds()
            self.apply_model_randomization()
            self._observe()
        return self.obs

    def _reset_worlds(self) -> None:
        """Reset the worlds flagged in ``reset_mask`` (capturable: no host work)."""
        b, rl = self.buf, self.rl
        krng.uniform_fill(b.rng, b.u_reset)
        u_heading = b.u_reset[:, DOMAIN_UNIFORMS + 4 :]
        kst.reset_joint_state(
            b.reset_mask, self._template_q, rl.coords_per_world, rl.dofs_per_world,
            self.rl.nominal_height, self.cfg.sim.reset_yaw_range, u_heading,
            self.state_0.joint_q, self.state_0.joint_qd, b.qd_prev, b.fk_mask,
        )  # fmt: skip
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0,
                       mask=b.fk_mask)  # fmt: skip
        if self._draws_prob_attach:
            krng.uniform_fill(self._p_rng, self._p_uniform)
            kcur.draw_prob_attach(b.reset_mask, self._p_uniform_flat, self._p_bounds,
                                  b.prob_attach)  # fmt: skip
        krng.uniform_fill(b.rng, b.u_adhesion)
        kadh.adhesion_reset(self.adhesion, b.reset_mask, b.u_adhesion, b.prob_attach)
        kcmd.sample_commands(b.u_reset[:, DOMAIN_UNIFORMS:], b.reset_mask, self.command_ranges,
                             b.command)  # fmt: skip
        kdr.sample_domain(
            b.u_reset, b.reset_mask, self.dr_ranges, self.physics_dt, b.kp, b.kd, b.friction,
            b.noise_scale, b.delay_steps, b.ankle_kp, b.ankle_kd, b.ori_bias,
        )  # fmt: skip
        _reset_episode(b, self._nominal_q)
        self._write_model_params()
        wp.copy(b.first_step, b.reset_mask)
        # Clear MuJoCo's per-world solver memory (acceleration warm start, applied forces):
        # after a divergence it is NaN and would poison the reset world's next step.
        wp.launch(_solver_mask, dim=self.num_worlds, inputs=[b.reset_mask],
                  outputs=[b.solver_reset_mask])  # fmt: skip
        self.solver.reset(self.state_0, world_mask=b.solver_reset_mask, flags=0)

    def _write_model_params(self) -> None:
        """Write the reset worlds' gains and friction into the model arrays (capturable)."""
        b, act = self.buf, self.robot.actuator
        wp.launch(
            _write_model_params,
            dim=self.num_worlds,
            inputs=[b.reset_mask, b.kp, b.kd, act.kp_scale, act.kd_scale, b.ankle_kp, b.ankle_kd,
                    b.friction, self._qd_idx, self._ankle_dof, self._foot_shape],
            outputs=[b.kp_abs, b.kd_abs, self.model.joint_target_ke, self.model.joint_target_kd,
                     self.model.joint_stiffness, self.model.joint_damping,
                     self.model.shape_material_mu],
        )  # fmt: skip

    def apply_model_randomization(self) -> None:
        """Hand the model's per-world gains and friction to the solver.

        ``notify_model_changed`` reads back to the host, so it runs outside the step: at
        ``reset()``, at every ``set_iteration()`` (once per training iteration) and, with
        ``randomization.notify_every_step``, after every step. Between two notifications a
        world that reset keeps its previous episode's PD/ankle gains and friction in the
        solver (at most one rollout, 24 steps = 0.48 s, in training).
        """
        self.solver.notify_model_changed(
            newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES | newton.ModelFlags.SHAPE_PROPERTIES
        )

    # ------------------------------------------------------------------ step

    def step(
        self,
        actions: torch.Tensor | None = None,
        contact_prob: torch.Tensor | None = None,
        feedforward: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """Advance one control step.

        Args:
            actions: (W, 16) raw policy outputs (12 joint actions, 4 magnet commands);
                None = use what is already in ``self.actions``.
            contact_prob: (W, 4) estimator contact probability c~; None = use the
                simulator's (geometric) contact flag, the fallback for controllers
                without an estimator.
            feedforward: (W, 12) joint torques [N m] added to the PD torque (MPC).

        Returns ``(obs, reward, done, extras)``; ``extras['time_out']`` flags
        time-outs (for bootstrapping), ``extras['terms']`` the reward terms.
        """
        if actions is not None and actions.data_ptr() != self.actions.data_ptr():
            self.actions.copy_(actions)
        use_geometric = 1 if contact_prob is None else 0
        if contact_prob is not None and contact_prob.data_ptr() != self.contact_prob.data_ptr():
            self.contact_prob.copy_(contact_prob)
        use_ff = 0
        if feedforward is not None:
            use_ff = 1
            if feedforward.data_ptr() != self.feedforward.data_ptr():
                self.feedforward.copy_(feedforward)
        with wp.ScopedDevice(self.device):
            key = (use_geometric, use_ff)
            if self._capture:
                graph = self._graphs.get(key)
                if graph is None:
                    with wp.ScopedCapture() as capture:
                        self._step_body(use_geometric, use_ff)
                    graph = self._graphs[key] = capture.graph
                wp.capture_launch(graph)
            else:
                self._step_body(use_geometric, use_ff)
            if self.cfg.randomization.enabled and self.cfg.randomization.notify_every_step:
                self.apply_model_randomization()
        extras = {"time_out": self.time_out, "terms": self.terms, "factor": self.factor,
                  "fell": self.fell, "stuck": self.stuck, "cause": self.cause}  # fmt: skip
        return self.obs, self.reward, self.done, extras

    def _step_body(self, use_geometric: int, use_ff: int) -> None:
        b, _rl, sim = self.buf, self.rl, self.cfg.sim
        actions = b.actions
        # half a step of margin: ep_time counts whole control steps in float32 (< 0: none)
        settle = (sim.settle_steps - 0.5) * self.control_dt
        if sim.settle_steps > 0:
            # into a second buffer: the caller's actions stay as sampled
            wp.launch(_settled_actions, dim=(self.num_worlds, NUM_ACTIONS),
                      inputs=[b.actions, b.ep_time, settle],
                      outputs=[b.actions_settled])  # fmt: skip
            actions = b.actions_settled
        kst.process_actions(
            actions, self._nominal_q, sim.action_scale, sim.action_clip, b.act, b.act_prev,
            b.act_prev2, b.magnet, b.target, b.target_prev, b.target_hist,
        )  # fmt: skip
        if sim.swing_lift > 0.0 or sim.touchdown_press > 0.0:
            kgait.swing_lift_targets(b.gait_time, b.command, b.ep_time, settle, self._lift_dq,
                                     sim.swing_lift, b.target,
                                     press=sim.touchdown_press)  # fmt: skip
        if sim.swing_stride > 0.0:
            kgait.stride_targets(b.gait_time, b.command, b.ep_time, settle, self._hip,
                                 self._foot_nominal, self._leg_side, self._leg_dims,
                                 sim.swing_stride, b.target)  # fmt: skip
        magnet = b.magnet  # the command the adhesion model and the feed-forward receive
        if self.forced_release_worlds:
            kmag.forced_release(b.magnet, b.gait_time, self.control_dt, b.command, self._forced,
                                b.magnet_applied)  # fmt: skip
            magnet = b.magnet_applied
        if not use_ff and sim.gravity_feedforward:
            kff.gravity_feedforward(
                self.state_0.body_q, self.model.body_com, self.model.body_mass,
                self._ff_body_start, self.rl.bodies_per_world, self.model.gravity,
                self._foot_body, self._face_center, magnet, self.adhesion.attached,
                self._ff_hinge_body,
                self._ff_hinge_anchor, self._ff_hinge_axis, self.robot.actuator.effort_limit,
                b.feedforward,
            )  # fmt: skip
            use_ff = 1
        if use_ff:
            kst.write_feedforward(b.feedforward, self._qd_idx, self.robot.actuator.effort_limit,
                                  self.control.joint_f)  # fmt: skip
        else:
            b.feedforward.zero_()
            self.control.joint_f.zero_()
        for k in range(self.decimation):
            kst.delayed_targets(k, b.delay_steps, b.target, b.target_prev, self._q_idx,
                                self.control.joint_target_q, b.target_applied)  # fmt: skip
            krng.uniform_fill(b.rng, b.u_adhesion)
            self.state_0.clear_forces()
            kadh.adhesion_step(
                self.adhesion, self.adhesion_cfg, self.state_0.body_q, self.model.body_com,
                self._foot_body, self._face_points, self._face_weights, self._face_normal,
                magnet, b.contact_prob, use_geometric, b.u_adhesion, b.prob_attach,
                b.adhesion_on, self._patches, self._patch_world, self.physics_dt,
                self.state_0.body_f, self.state_0.body_qd, self.model.body_mass,
            )  # fmt: skip
            self.solver.step(self.state_0, self.state_1, self.control, None, self.physics_dt)
            self.state_0, self.state_1 = self.state_1, self.state_0
        wp.launch(_advance_time, dim=self.num_worlds, inputs=[self.control_dt],
                  outputs=[b.ep_time])  # fmt: skip
        kgait.advance_gait_time(b.gait_time, self.control_dt, self.adhesion.draw_ok,
                                self.adhesion.armed, sim.failed_foot_swings_next,
                                wait_touchdown=sim.swing_waits_for_touchdown)  # fmt: skip
        self._measure()
        kobs.gait_clock(b.gait_time, b.phase, b.swing)
        kst.estimate_torque(b.target_applied, b.meas["q"], b.meas["qd"], b.kp_abs, b.kd_abs,
                            b.feedforward, self.robot.actuator.effort_limit, b.tau)  # fmt: skip
        m = b.meas
        q_posture = self._stride_frame(feet=False)[0] if self._stride_relative else m["q"]
        phase = b.phase
        if self.cfg.reward.swing_hold:
            kmag.hold_swing_for_support(b.phase, self.adhesion.attached, b.reward_phase)
            phase = b.reward_phase
        contact = self.adhesion.contact
        clearance = self.cfg.reward.swing_clearance
        if clearance > 0.0:
            krew.swing_clearance_contact(phase, b.command, contact, self.adhesion.min_gap,
                                         clearance, b.reward_contact,
                                         self.reward_params.literal_reading)  # fmt: skip
            contact = b.reward_contact
        krew.compute_rewards(
            self.reward_params, m["base_lin_vel_h"], m["base_ang_vel_h"], m["base_up"],
            b.command, phase, m["foot_z"], m["foot_vel"], contact, q_posture,
            self._nominal_q, m["qd"], m["qdd"], b.tau, b.act, b.act_prev, b.act_prev2,
            b.magnet, b.sched_kappa, b.sched_smooth_on, b.terms, b.factor, b.reward,
        )  # fmt: skip
        kterm.check_termination(
            m["base_pos"], m["base_lin_vel_w"], self.model.gravity, m["base_up"],
            m["base_min_z"], m["finite"], self.adhesion.attached, b.command,
            b.all_attached_time, self.control_dt, b.ep_time, self._horizon,
            b.fell, b.stuck, b.time_out, b.done, b.cause, self.termination_params,
            b.release_time,
        )  # fmt: skip
        # a world that went non-finite earns nothing for that step (NaN would reach PPO)
        wp.launch(_zero_non_finite_reward, dim=self.num_worlds, inputs=[b.cause],
                  outputs=[b.reward, b.factor, b.terms])  # fmt: skip
        wp.copy(b.reset_mask, b.done)
        self._reset_worlds()
        self._observe()

    def _measure(self) -> None:
        b, _rl = self.buf, self.rl
        kst.measure(
            self.state_0.body_q, self.state_0.body_qd, self.model.body_com, self._base_body,
            self._foot_body, self._face_center, self._base_half, self.state_0.joint_q,
            self.state_0.joint_qd, self._q_idx, self._qd_idx, b.qd_prev, self.model.gravity,
            self.control_dt, b.meas,
        )  # fmt: skip
        wp.copy(b.qd_prev, b.meas["qd"])

    def _observe(self) -> None:
        """Observation of the current state; worlds in ``first_step`` start their filter."""
        b = self.buf
        # Reset worlds moved: measure again so the observation, the privileged state and
        # the estimator targets all describe the state the next action sees.
        self._measure()
        m = b.meas
        q, foot = self._stride_frame() if self._stride_relative else (m["q"], m["foot_pos_b"])
        kobs.reset_history(b.reset_mask, b.q_hist, q)
        kobs.reset_history(b.reset_mask, b.qd_hist, m["qd"])
        self._privileged()
        krng.uniform_fill(b.rng, b.u_noise)
        kobs.assemble_observations(
            self._obs_consts, q, m["qd"], b.target_hist, b.q_hist, b.qd_hist,
            m["gravity_b"], m["ang_vel_b"], foot, b.gait_time, b.command, b.u_noise,
            b.noise_scale, b.ori_bias, b.obs_filter, b.first_step, b.obs,
        )  # fmt: skip
        kobs.push_history(b.q_hist, q)
        kobs.push_history(b.qd_hist, m["qd"])
        b.first_step.zero_()
        # what a forced release of every world would let an always-ON command through: 0
        # in the swing window the next step's R_am judges, 1 elsewhere
        kmag.forced_release(self._magnet_on, b.gait_time, self.control_dt, b.command,
                            self._every_world, b.magnet_target)  # fmt: skip
        if self.cfg.observations.magnet_target_hold:
            kmag.hold_for_support(b.magnet_target, b.support, b.magnet_target)

    def _stride_frame(self, feet: bool = True) -> tuple[wp.array, wp.array]:
        """The measured joint positions and base-frame ankles less the offsets the stride
        gives the next step (``env.observations.stride_relative``): (W, 12), (W, 4) vec3
        (the ankles left as they were with ``feet`` False)."""
        b, sim = self.buf, self.cfg.sim
        settle = (sim.settle_steps - 0.5) * self.control_dt
        b.stride_dq.zero_()
        kgait.stride_targets(b.gait_time, b.command, b.ep_time, settle, self._hip,
                             self._foot_nominal, self._leg_side, self._leg_dims,
                             sim.swing_stride, b.stride_dq)  # fmt: skip
        if feet:
            kgait.stride_offsets(b.gait_time, b.command, b.ep_time, settle, self._foot_nominal,
                                 sim.swing_stride, b.stride_foot)  # fmt: skip
        m = b.meas
        wp.launch(_less_stride, dim=self.num_worlds,
                  inputs=[m["q"], b.stride_dq, m["foot_pos_b"], b.stride_foot, int(feet)],
                  outputs=[b.q_rel, b.foot_rel])  # fmt: skip
        return b.q_rel, b.foot_rel

    def _privileged(self) -> None:
        b, m = self.buf, self.buf.meas
        wp.launch(
            _assemble_privileged,
            dim=self.num_worlds,
            inputs=[m["base_lin_vel_h"], m["base_ang_vel_h"], m["foot_z"], self.adhesion.contact,
                    self.adhesion.attached, self.adhesion.force_n, b.reset_mask,
                    self.adhesion.epm_on, self.adhesion.draw_ok, self.adhesion_cfg.f0,
                    b.friction, b.kp, b.kd, b.ankle_kp, b.ankle_kd, m["gravity_b"],
                    b.all_attached_time, float(self.termination_params.stuck_time),
                    int(self.cfg.observations.critic_stuck_clock)],
            outputs=[b.privileged, b.estimator_target, b.support],
        )  # fmt: skip


# ---------------------------------------------------------------------- env glue kernels


@wp.kernel
def _advance_time(control_dt: float, ep_time: wp.array[wp.float32]):
    w = wp.tid()
    ep_time[w] = ep_time[w] + control_dt


_CAUSE_NON_FINITE = wp.constant(CAUSE_NON_FINITE)


@wp.kernel
def _solver_mask(reset: wp.array[wp.int32], mask: wp.array[wp.bool]):
    w = wp.tid()
    mask[w] = reset[w] != 0


@wp.kernel
def _zero_non_finite_reward(
    cause: wp.array[wp.int32],
    reward: wp.array[wp.float32],
    factor: wp.array[wp.float32],
    terms: wp.array2d[wp.float32],
):
    w = wp.tid()
    if cause[w] == _CAUSE_NON_FINITE:
        reward[w] = 0.0
        factor[w] = 0.0
        for k in range(terms.shape[1]):
            terms[w, k] = 0.0


@wp.kernel
def _reset_episode_kernel(
    mask: wp.array[wp.int32],
    ep_time: wp.array[wp.float32],
    gait_time: wp.array[wp.float32],
    all_attached_time: wp.array[wp.float32],
    release_time: wp.array[wp.float32],
    act: wp.array2d[wp.float32],
    act_prev: wp.array2d[wp.float32],
    act_prev2: wp.array2d[wp.float32],
    target: wp.array2d[wp.float32],
    target_prev: wp.array2d[wp.float32],
    target_hist: wp.array3d[wp.float32],
    nominal_q: wp.array[wp.float32],
):
    w = wp.tid()
    if mask[w] == 0:
        return
    ep_time[w] = 0.0
    gait_time[w] = 0.0
    all_attached_time[w] = 0.0
    release_time[w] = 0.0
    for k in range(12):
        act[w, k] = 0.0
        act_prev[w, k] = 0.0
        act_prev2[w, k] = 0.0
        target[w, k] = nominal_q[k]
        target_prev[w, k] = nominal_q[k]
        target_hist[w, 0, k] = nominal_q[k]
        target_hist[w, 1, k] = nominal_q[k]


def _reset_episode(b: StepBuffers, nominal_q: wp.array) -> None:
    wp.launch(
        _reset_episode_kernel,
        dim=b.reset_mask.shape[0],
        inputs=[b.reset_mask],
        outputs=[b.ep_time, b.gait_time, b.all_attached_time, b.release_time, b.act, b.act_prev,
                 b.act_prev2, b.target, b.target_prev, b.target_hist, nominal_q],
    )  # fmt: skip


@wp.kernel
def _write_model_params(
    mask: wp.array[wp.int32],
    kp: wp.array[wp.float32],
    kd: wp.array[wp.float32],
    kp_scale: float,
    kd_scale: float,
    ankle_kp: wp.array[wp.float32],
    ankle_kd: wp.array[wp.float32],
    friction: wp.array[wp.float32],
    qd_idx: wp.array2d[wp.int32],
    ankle_dof: wp.array2d[wp.int32],
    foot_shape: wp.array2d[wp.int32],
    kp_abs: wp.array[wp.float32],
    kd_abs: wp.array[wp.float32],
    joint_target_ke: wp.array[wp.float32],
    joint_target_kd: wp.array[wp.float32],
    joint_stiffness: wp.array[wp.float32],
    joint_damping: wp.array[wp.float32],
    shape_mu: wp.array[wp.float32],
):
    w = wp.tid()
    if mask[w] == 0:
        return
    kp_abs[w] = kp[w] * kp_scale
    kd_abs[w] = kd[w] * kd_scale
    for k in range(12):
        joint_target_ke[qd_idx[w, k]] = kp_abs[w]
        joint_target_kd[qd_idx[w, k]] = kd_abs[w]
    for k in range(ankle_dof.shape[1]):
        joint_stiffness[ankle_dof[w, k]] = ankle_kp[w]
        joint_damping[ankle_dof[w, k]] = ankle_kd[w]
    for j in range(foot_shape.shape[1]):
        shape_mu[foot_shape[w, j]] = friction[w]


@wp.kernel
def _less_stride(
    q: wp.array2d[wp.float32],
    dq: wp.array2d[wp.float32],
    foot: wp.array2d[wp.vec3],
    foot_offset: wp.array2d[wp.vec3],
    feet: int,
    q_rel: wp.array2d[wp.float32],
    foot_rel: wp.array2d[wp.vec3],
):
    w = wp.tid()
    for j in range(12):
        q_rel[w, j] = q[w, j] - dq[w, j]
    if feet != 0:
        for i in range(4):
            foot_rel[w, i] = foot[w, i] - foot_offset[w, i]


@wp.kernel
def _settled_actions(
    actions: wp.array2d[wp.float32],
    ep_time: wp.array[wp.float32],
    settle_time: float,
    settled: wp.array2d[wp.float32],
):
    w, j = wp.tid()
    a = actions[w, j]
    if j < 12 and ep_time[w] < settle_time:
        a = 0.0  # the joint action of the nominal pose; the magnet commands pass
    settled[w, j] = a


@wp.kernel
def _assemble_privileged(
    lin_vel_h: wp.array[wp.vec3],
    ang_vel_h: wp.array[wp.vec3],
    foot_z: wp.array2d[wp.float32],
    contact: wp.array2d[wp.int32],
    attached: wp.array2d[wp.int32],
    force_n: wp.array2d[wp.float32],
    reset_mask: wp.array[wp.int32],
    epm_on: wp.array2d[wp.int32],
    draw_ok: wp.array2d[wp.int32],
    f0: float,
    friction: wp.array[wp.float32],
    kp: wp.array[wp.float32],
    kd: wp.array[wp.float32],
    ankle_kp: wp.array[wp.float32],
    ankle_kd: wp.array[wp.float32],
    gravity_b: wp.array[wp.vec3],
    all_attached_time: wp.array[wp.float32],
    stuck_time: float,
    stuck_clock: int,
    priv: wp.array2d[wp.float32],
    est: wp.array2d[wp.float32],
    support: wp.array2d[wp.int32],
):
    w = wp.tid()
    v = lin_vel_h[w]
    om = ang_vel_h[w]
    g = gravity_b[w]
    for i in range(3):
        priv[w, i] = v[i]
        priv[w, 3 + i] = om[i]
        priv[w, 27 + i] = g[i]
        est[w, i] = v[i]
    for j in range(4):
        c = float(contact[w, j])
        att = float(attached[w, j])
        f = force_n[w, j] / f0
        if reset_mask[w] != 0:
            # the adhesion outputs are still the ended episode's last step; the robot was
            # placed flush on the surface, attached where its draw succeeded, no force yet
            c = 1.0
            att = float(epm_on[w, j] * draw_ok[w, j])
            f = 0.0
        priv[w, 6 + j] = foot_z[w, j]
        priv[w, 10 + j] = c
        priv[w, 14 + j] = att
        support[w, j] = int(att)
        priv[w, 18 + j] = f
        est[w, 3 + j] = foot_z[w, j]
        est[w, 7 + j] = c
    priv[w, 22] = friction[w]
    priv[w, 23] = kp[w]
    priv[w, 24] = kd[w]
    priv[w, 25] = ankle_kp[w] / 0.05
    priv[w, 26] = ankle_kd[w] / 0.001
    if stuck_clock != 0:
        priv[w, 30] = all_attached_time[w] / stuck_time
