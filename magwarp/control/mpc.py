"""The paper's comparison controller: convex SRB MPC with a crawl gait (DESIGN.md section 7).

Every control step (50 Hz) and world, :class:`MPCController`

1. reads the robot's state from the env's arrays (base pose and twist, whole-body COM and
   its velocity from every body, joint angles; gravity, the episode time and the velocity
   command) -- and nothing about adhesion: no contact flag, no attachment state, no
   magnetic force. It assumes every stance foot holds (perfect adhesion);
2. takes the stance/swing schedule of the env's gait clock (``gait.env_swing``: one leg at a
   time, T = 1.2 s), plans Raibert footholds and minimum-jerk swing trajectories;
3. solves one QP (``srb.SRBMPC``) for the foot forces over the horizon;
4. maps the first step's forces to stance torques ``tau = -J^T R^T f`` (feed-forward into
   the env) and sets joint PD targets by inverse kinematics: stance legs track where the
   foot will be relative to the *reference* base pose a short lead time ahead, swing
   legs track their trajectory;
5. commands the magnets ON in stance (and in the last ``magnet_on_steps`` control steps of a
   swing, so the EPM engages as the foot touches) and OFF in swing, by the schedule only.

The env receives no contact probability (``None``): its adhesion model then uses the
simulator's contact flag for recognition, as for every estimator-free controller.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from magwarp.config import EnvConfig
from magwarp.control.gait import (
    SWING_FRACTION,
    env_swing,
    raibert_foothold,
    since_touchdown,
    stride_scale,
    swing_mask,
    swing_position,
    swing_progress,
    time_to_touchdown,
)
from magwarp.control.kinematics import LegKinematics, matrix_to_rpy, quat_to_matrix, rot_z
from magwarp.control.srb import SRBMPC, SRBParams
from magwarp.errors import ConfigError
from magwarp.kernels.reference.observations import GAIT_PERIOD


@dataclass(frozen=True)
class MPCConfig:
    """Tuning of the MPC baseline (docs/mpc.md explains every value)."""

    horizon: int = 10
    dt: float = 0.02
    """MPC step [s] (= the control step, so a warm start shifts by exactly one step)."""
    solve_every: int = 1
    """Control steps per QP solve (1 = 50 Hz); in between, the plan's forces are held."""
    q_weights: tuple[float, ...] = SRBParams.q_weights
    r_weight: float = SRBParams.r_weight
    r_delta: float = SRBParams.r_delta
    mu: float = SRBParams.mu
    adhesion_force: float = SRBParams.adhesion_force
    adhesion_margin: float = SRBParams.adhesion_margin
    f_max: float = SRBParams.f_max
    eps_abs: float = SRBParams.eps_abs
    eps_rel: float = SRBParams.eps_rel
    max_iter: int = SRBParams.max_iter
    force_unit: float = SRBParams.force_unit
    state_unit: float = SRBParams.state_unit
    swing_height: float = 0.03
    """Apex of the swing foot above the surface [m]."""
    swing_hover: float = 0.01
    """The swing foot finishes its tangential motion this high above the foothold [m] and
    then descends straight onto it."""
    swing_xy_end: float = 0.75
    """Fraction of the trajectory spent on the tangential motion (the rest descends)."""
    touchdown_depth: float = 0.002
    """The swing trajectory ends this far below the flush ankle height [m] (sure contact)."""
    swing_end: float = 0.95
    """Fraction of the swing window after which the trajectory is at its touchdown point:
    the rest of the window absorbs the joint PD's tracking lag."""
    seat_time: float = 0.06
    """After a scheduled touchdown, the MPC assumes no adhesion for this long [s] and makes
    the leg press (``seat_force``) so the whole EPM face seats on the surface."""
    pull_ramp_time: float = 0.1
    """After seating, the pull a stance foot may carry grows to its limit over this [s]."""
    seat_force: float = 0.0
    """Least normal push of a seating foot [N] (its magnet is not assumed to hold yet)."""
    start_time: float = 0.1
    """At an episode start the placed magnets are left to seat: no pull for this long [s]."""
    seat_depth: float = 0.003
    """Seating feet's PD target lies this far below the flush ankle height [m]."""
    stance_depth: float = 0.001
    """Stance targets keep the ankle at most this far below flush [m]."""
    max_yaw_rate: float = 0.25
    """Commanded yaw rates are clipped to this [rad/s]: an attached foot's passive ankle
    twists with the body's yaw and springs back at lift-off, tilting the swinging foot."""
    raibert_fraction: float = 0.0
    """Fraction of Raibert's half-stance offset (v T/2) applied to footholds: 0 lands every
    foot at its neutral point, where its shank holds it flat (docs/mpc.md)."""
    uphill_shift: float = 0.035
    """Footholds move this far against gravity's tangential part (scaled by its share of g)
    [m]: a swinging foot sags ~0.25 rad on its passive ankle on a wall, and this leg
    geometry tilts it back by about 7 rad per metre of offset."""
    max_travel: float = 0.1
    """Longest distance a stance foot may travel relative to the base [m]; commands that
    need more are scaled down."""
    raibert_k: float = 0.03
    """Foothold feedback on the velocity error [s]."""
    max_step_offset: float = 0.04
    """Largest foothold offset from the neutral point [m] (leg workspace)."""
    stance_lead: float = 0.028
    """Stance PD target lead [s]: half a control step plus Kd/Kp of the nominal gains."""
    swing_lead: float = 0.03
    """Swing PD target lead [s] (tracking lag of the joint PD)."""
    compliant_descent: bool = True
    """During the final descent the swing leg's tangential target is the ankle's measured
    position (no tangential stiffness), so a foot landing on its rim rolls flat."""
    magnet_on_steps: int = 3
    """The magnet is commanded ON this many control steps before the end of the swing
    window (the env switches it on only once the face touches: "ON at touchdown"), so a
    foot that lands flat a little early seats while it is not yet loaded."""


def mpc_env_config(cfg: EnvConfig) -> EnvConfig:
    """``cfg`` with the policy-side gait options off: the MPC plans its own swings on the
    episode time, so a policy's ``sim.swing_lift``, ``sim.touchdown_press``,
    ``sim.swing_stride``, ``sim.failed_foot_swings_next`` and
    ``sim.swing_waits_for_touchdown`` (which :meth:`MPCController.bind` refuses) do not
    apply to it."""
    sim = dataclasses.replace(cfg.sim, swing_lift=0.0, touchdown_press=0.0, swing_stride=0.0,
                              failed_foot_swings_next=False,
                              swing_waits_for_touchdown=False)  # fmt: skip
    return dataclasses.replace(cfg, sim=sim)


class MPCController:
    """Controller protocol of ``magwarp.evaluation.runner`` for ``--controller mpc``."""

    name = "mpc"
    standing = False
    default_label = "MPC"

    def __init__(self, config: MPCConfig | None = None):
        self.cfg = config or MPCConfig()
        self.env = None
        self.act_times: list[float] = []

    def base_env_config(self) -> EnvConfig:
        return EnvConfig()

    # ------------------------------------------------------------------ binding

    def bind(self, env) -> None:
        if env.cfg.sim.failed_foot_swings_next:
            raise ConfigError("sim.failed_foot_swings_next moves the env's clock; the MPC's "
                              "gait follows the episode time: leave it off for the MPC")
        if env.cfg.sim.swing_waits_for_touchdown:
            raise ConfigError("sim.swing_waits_for_touchdown holds the env's clock; the MPC's "
                              "gait follows the episode time: leave it off for the MPC")
        if env.cfg.sim.swing_lift > 0.0:
            raise ConfigError("sim.swing_lift adds a swing to a policy's targets; the MPC "
                              "plans its own swings: leave it at 0 for the MPC")
        if env.cfg.sim.touchdown_press > 0.0:
            raise ConfigError("sim.touchdown_press adds a press to a policy's targets; the "
                              "MPC plans its own touchdowns: leave it at 0 for the MPC")
        if env.cfg.sim.swing_stride > 0.0:
            raise ConfigError("sim.swing_stride adds a stride to a policy's targets; the MPC "
                              "plans its own footholds: leave it at 0 for the MPC")
        c = self.cfg
        self.env = env
        self.W = W = env.num_worlds
        self.device = env.actions.device
        self.control_dt = float(env.control_dt)
        rl = env.rl
        self.bpw = int(rl.bodies_per_world)
        if np.any(rl.base_body != np.arange(W) * self.bpw):
            raise RuntimeError("the MPC expects world-major bodies with the base first")
        self.foot_local = np.asarray(rl.foot_bodies[0] - rl.base_body[0])
        self.kin = LegKinematics.from_params(env.robot)
        self.nominal_q = np.asarray(rl.nominal_q, dtype=np.float64).reshape(4, 3)
        self.action_scale = float(env.cfg.sim.action_scale)
        self.action_clip = float(env.cfg.sim.action_clip)
        self.effort_limit = float(env.robot.actuator.effort_limit)
        self.ankle_flush = float(env.robot.foot.ankle_height)
        self.base_height = float(rl.nominal_height)
        self.stance_time = GAIT_PERIOD * (1.0 - SWING_FRACTION)
        self.mass_b = env.model.body_mass.numpy()[: self.bpw].astype(np.float64)
        self.com_b = env.model.body_com.numpy()[: self.bpw].astype(np.float64)
        inertia_b = env.model.body_inertia.numpy()[: self.bpw].astype(np.float64)
        self.mass = float(self.mass_b.sum())
        # composite inertia and COM at the nominal pose (the env's state after its reset)
        q = self._body_q()[0]
        rot = quat_to_matrix(q[:, 3:])
        com_w = q[:, :3] + np.einsum("bij,bj->bi", rot, self.com_b)
        com = (self.mass_b[:, None] * com_w).sum(0) / self.mass
        r0t = rot[0].T
        d = (com_w - com) @ r0t.T
        r_rel = np.einsum("ij,bjk->bik", r0t, rot)
        i_tot = np.einsum("bij,bjk,blk->il", r_rel, inertia_b, r_rel)
        i_tot = i_tot + np.einsum("b,bij->ij", self.mass_b,
                                  np.einsum("bk,bk->b", d, d)[:, None, None] * np.eye(3)
                                  - d[:, :, None] * d[:, None, :])  # fmt: skip
        self.inertia = i_tot
        self.com_height = float(com[2])
        self.neutral_b = self.kin.fk(self.nominal_q)  # (4, 3) ankle, base frame
        params = SRBParams(
            mass=self.mass, inertia_body=tuple(map(tuple, i_tot.tolist())), horizon=c.horizon,
            dt=c.dt, q_weights=tuple(c.q_weights), r_weight=c.r_weight, r_delta=c.r_delta, mu=c.mu,
            adhesion_force=c.adhesion_force, adhesion_margin=c.adhesion_margin, f_max=c.f_max,
            eps_abs=c.eps_abs, eps_rel=c.eps_rel, max_iter=c.max_iter, force_unit=c.force_unit,
            state_unit=c.state_unit,
        )  # fmt: skip
        self.mpc = SRBMPC(params, W)
        self.liftoff = np.zeros((W, 4, 3))
        self.foothold = np.zeros((W, 4, 3))
        self.prev_swing = np.zeros((W, 4), dtype=bool)
        self.last_time = np.full(W, np.inf)
        self.plan = np.zeros((W, c.horizon, 4, 3))
        self.plan_age = np.zeros(W, dtype=np.int64)
        self.act_times = []

    def _body_q(self) -> np.ndarray:
        import warp as wp

        bq = wp.to_torch(self.env.state_0.body_q).detach().cpu().numpy().astype(np.float64)
        return bq.reshape(self.W, self.bpw, 7)

    def _body_qd(self) -> np.ndarray:
        import warp as wp

        bqd = wp.to_torch(self.env.state_0.body_qd).detach().cpu().numpy().astype(np.float64)
        return bqd.reshape(self.W, self.bpw, 6)

    # ------------------------------------------------------------------ describe

    def describe(self) -> dict[str, Any]:
        stats = self.mpc.stats() if self.env is not None else {}
        t = np.asarray(self.act_times) * 1e3
        step: dict[str, float | int] = {}
        if t.size:
            step = {
                "step_ms_median": float(np.median(t)),
                "step_ms_p99": float(np.percentile(t, 99)),
                "worlds": int(self.W),
            }
        model = {
            "mass": getattr(self, "mass", None),
            "inertia": getattr(self, "inertia", np.zeros((3, 3))).tolist(),
            "com_height": getattr(self, "com_height", None),
        }
        return {
            "mpc": {
                "tuning": dataclasses.asdict(self.cfg),
                "rate_hz": 1.0 / (self.control_dt * self.cfg.solve_every) if self.env else None,
                "model": model,
                "feedback": "none on contact or attachment (perfect adhesion assumed)",
                "qp": stats,
                "controller_step": step,
            }
        }

    # ------------------------------------------------------------------ act

    def act(self, env) -> tuple[torch.Tensor, None, torch.Tensor]:
        t_start = time.perf_counter()
        c, W, kin = self.cfg, self.W, self.kin
        buf = env.buf
        import warp as wp

        ep_time_t = wp.to_torch(buf.ep_time)
        t = ep_time_t.detach().cpu().numpy().astype(np.float64)
        cmd = wp.to_torch(buf.command).detach().cpu().numpy().astype(np.float64)
        gravity = wp.to_torch(env.model.gravity)[:W].detach().cpu().numpy().astype(np.float64)
        qj = wp.to_torch(buf.meas["q"]).detach().cpu().numpy().astype(np.float64).reshape(W, 4, 3)
        bq, bqd = self._body_q(), self._body_qd()

        # ---- state
        rot_all = quat_to_matrix(bq[:, :, 3:])
        rot = rot_all[:, 0]
        p_base = bq[:, 0, :3]
        omega = bqd[:, 0, 3:]
        com_w = bq[:, :, :3] + np.einsum("wbij,bj->wbi", rot_all, self.com_b)
        com = np.einsum("b,wbi->wi", self.mass_b, com_w) / self.mass
        v_com = np.einsum("b,wbi->wi", self.mass_b, bqd[:, :, :3]) / self.mass
        rpy = matrix_to_rpy(rot)
        yaw = rpy[:, 2]
        ankle_w = bq[:, self.foot_local, :3]  # (W, 4, 3)

        # ---- resets (episode time did not advance): forget per-episode memory
        fresh = ~(t > self.last_time + 0.5 * self.control_dt)
        self.last_time = t
        if fresh.any():
            self.mpc.reset(fresh)
            self.liftoff[fresh] = ankle_w[fresh]
            self.prev_swing[fresh] = False
            self.plan_age[fresh] = c.solve_every  # solve now

        # ---- schedule: the env clock at the end of the coming step, then the horizon
        t_next = ep_time_t.to(torch.float32) + torch.tensor(self.control_dt, dtype=torch.float32)
        swing0 = env_swing(t_next.cpu()).numpy()
        starts = swing0 & ~self.prev_swing
        self.liftoff[starts] = ankle_w[starts]
        self.prev_swing = swing0
        ks = np.arange(c.horizon)
        t_h = t[:, None] + self.control_dt + ks[None, :] * c.dt
        stance_h = ~swing_mask(t_h)
        stance_h[:, 0] = ~swing0
        since_h = since_touchdown(t_h)
        since_h[:, 0] = np.where(swing0, GAIT_PERIOD, since_h[:, 0])
        seat0 = since_h[:, 0] < c.seat_time

        # ---- command, scaled down to what the footholds can reach, in the surface frame
        cmd = cmd.copy()
        cmd[:, 2] = np.clip(cmd[:, 2], -c.max_yaw_rate, c.max_yaw_rate)
        cmd = cmd * stride_scale(cmd, self.neutral_b, self.stance_time, c.max_travel)[:, None]
        wz = cmd[:, 2]
        v_ref_now = np.einsum("wij,wj->wi", rot_z(yaw), np.c_[cmd[:, :2], np.zeros(W)])

        # ---- footholds of swing legs (Raibert), at the predicted touchdown
        dt_td = time_to_touchdown(t)  # (W, 4)
        yaw_td = yaw[:, None] + wz[:, None] * dt_td
        base_td = p_base[:, None, :] + v_ref_now[:, None, :] * dt_td[..., None]
        g_t = gravity.copy()
        g_t[:, 2] = 0.0
        shift = -c.uphill_shift * g_t / 9.81
        hold = raibert_foothold(base_td, yaw_td, self.neutral_b, v_ref_now, v_com, wz,
                                self.stance_time, c.raibert_k, c.max_step_offset,
                                c.raibert_fraction, shift)  # fmt: skip
        hold[..., 2] = self.ankle_flush - c.touchdown_depth
        self.foothold[swing0] = hold[swing0]

        # ---- MPC
        if np.any(self.plan_age >= c.solve_every):
            bounds = self.mpc.foot_bounds(stance_h, since_h, c.seat_time, c.pull_ramp_time,
                                          c.seat_force, t_h < c.start_time)  # fmt: skip
            self._solve(rpy, com, omega, v_com, rot, yaw, wz, cmd, ankle_w, swing0, bounds,
                        gravity)  # fmt: skip
        f0 = self.plan[np.arange(W), np.minimum(self.plan_age, c.horizon - 1)]
        self.plan_age += 1
        f0 = np.where(swing0[..., None], 0.0, f0)
        self.mpc.u_applied = f0.reshape(W, 12).copy()

        # ---- joint targets
        # stance: where the ankle will be relative to the *reference* base pose (nominal
        # height, level, commanded motion) a lead time ahead: the stiff joint PD then
        # holds the body near its nominal pose, the MPC forces do the rest
        lead = c.stance_lead
        base_ref = p_base + v_ref_now * lead
        base_ref[:, 2] = self.base_height
        rot_ref = rot_z(yaw + wz * lead)
        st_w = ankle_w.copy()
        depth = np.where(seat0 & ~swing0, c.seat_depth, c.stance_depth)
        st_w[..., 2] = np.minimum(st_w[..., 2], self.ankle_flush - depth)
        st_b = np.einsum("wji,wfj->wfi", rot_ref, st_w - base_ref[:, None, :])
        s = np.minimum(swing_progress(t + c.swing_lead) / c.swing_end, 1.0)
        sw_w = swing_position(self.liftoff, self.foothold, s, c.swing_height, c.swing_hover,
                              c.swing_xy_end)  # fmt: skip
        if c.compliant_descent:
            # tangentially compliant descent: a foot meeting the surface on its rim can roll
            # flat (the ankle slides over) instead of jamming on its edge
            descending = (s > c.swing_xy_end)[..., None] & (np.arange(3) < 2)
            sw_w = np.where(descending, ankle_w, sw_w)
        sw_b = np.einsum("wji,wfj->wfi", rot, sw_w - p_base[:, None, :])
        target_b = np.where(swing0[..., None], sw_b, st_b)
        q_target = kin.ik(target_b)

        # ---- stance torques
        jac = kin.jacobian(qj)  # (W, 4, 3, 3)
        f_b = np.einsum("wji,wfj->wfi", rot, f0)
        tau = -np.einsum("wfji,wfj->wfi", jac, f_b)
        tau = np.clip(tau, -self.effort_limit, self.effort_limit).reshape(W, 12)

        # ---- actions
        joint = np.clip((q_target - self.nominal_q).reshape(W, 12) / self.action_scale,
                        -self.action_clip, self.action_clip)  # fmt: skip
        late = time_to_touchdown(t) <= c.magnet_on_steps * self.control_dt + 1e-6
        magnet = (~swing0) | (swing0 & late)
        actions = np.concatenate([joint, magnet.astype(np.float64)], axis=1)
        out_a = torch.as_tensor(actions, dtype=torch.float32).to(self.device)
        out_ff = torch.as_tensor(tau, dtype=torch.float32).to(self.device)
        self.act_times.append(time.perf_counter() - t_start)
        return out_a, None, out_ff

    def _solve(self, rpy, com, omega, v_com, rot, yaw, wz, cmd, ankle_w, swing0, bounds,
               gravity) -> None:  # fmt: skip
        c, W = self.cfg, self.W
        N, h = c.horizon, c.dt
        k = np.arange(1, N + 1)
        yaw_k = yaw[:, None] + wz[:, None] * k[None, :] * h  # (W, N)
        v_body = np.c_[cmd[:, :2], np.zeros(W)]
        v_ref = np.einsum("wkij,wj->wki", rot_z(yaw_k), v_body)  # (W, N, 3) at steps 1..N
        v_mid = np.einsum("wkij,wj->wki", rot_z(yaw_k - 0.5 * wz[:, None] * h), v_body)
        p_ref = com[:, None, :] + np.cumsum(v_mid * h, axis=1)
        p_ref[..., 2] = self.com_height
        x_ref = np.zeros((W, N, 12))
        x_ref[..., 2] = yaw_k
        x_ref[..., 3:6] = p_ref
        x_ref[..., 8] = wz[:, None]
        x_ref[..., 9:12] = v_ref
        x0 = np.concatenate([rpy, com, omega, v_com], axis=1)
        # foot positions: stance legs where they are, swing legs at their footholds
        feet = np.where(swing0[..., None], self.foothold, ankle_w)
        starts = np.concatenate([com[:, None, :], p_ref[:, :-1]], axis=1)
        com_mid = 0.5 * (starts + p_ref)  # COM at the middle of each MPC step
        r = feet[:, None, :, :] - com_mid[:, :, None, :]
        self.plan, _ = self.mpc.solve(x0, x_ref, rot, r, bounds, gravity)
        self.plan_age[:] = 0


__all__ = ["MPCConfig", "MPCController"]
