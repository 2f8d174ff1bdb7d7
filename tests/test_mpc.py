"""The MPC baseline (magwarp.control): gait clock, SRB QP, leg kinematics, env and CLI runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from magwarp.kernels.reference.observations import GAIT_PERIOD

from magwarp.control.gait import (
    env_swing,
    min_jerk,
    since_touchdown,
    stride_scale,
    swing_mask,
    swing_position,
    time_to_touchdown,
)
from magwarp.control.kinematics import LegKinematics, matrix_to_rpy, quat_to_matrix, rot_z
from magwarp.control.srb import SRBMPC, SRBParams, discrete_dynamics
from magwarp.robot import leg_forward_kinematics, load_params

MASS = 8.0
INERTIA = ((0.12, 0.0, 0.0), (0.0, 0.21, 0.0), (0.0, 0.0, 0.29))
FEET = np.array([[-0.26, -0.15, 0.013], [0.07, -0.15, 0.013], [-0.26, 0.15, 0.013],
                 [0.07, 0.15, 0.013]])  # fmt: skip
COM = np.array([-0.095, 0.0, 0.135])


# --------------------------------------------------------------------------- gait clock


def _env_clock_times(steps: int, dt: float = 0.02) -> np.ndarray:
    """Episode times as the env accumulates them: float32 sums of float32(dt)."""
    t = np.zeros(steps, dtype=np.float32)
    for k in range(1, steps):
        t[k] = np.float32(t[k - 1] + np.float32(dt))
    return t


def test_env_swing_matches_the_env_gait_clock_kernel_bit_for_bit():
    import warp as wp
    from magwarp.kernels.observations import gait_clock

    t = _env_clock_times(181)  # 3 periods of 50 Hz control steps
    phase = wp.zeros((t.size, 4), dtype=wp.float32, device="cpu")
    swing = wp.zeros((t.size, 4), dtype=wp.int32, device="cpu")
    gait_clock(wp.array(t, dtype=wp.float32, device="cpu"), phase, swing)
    ours = env_swing(torch.from_numpy(t)).numpy()
    np.testing.assert_array_equal(ours, swing.numpy().astype(bool))
    # one leg at a time, 14-15 control steps per 0.3 s window, in the order FL, RL, FR, RR
    assert ours.sum(axis=1).max() == 1
    first = [int(np.argmax(ours[:, leg])) for leg in range(4)]
    assert np.argsort(first).tolist() == [3, 2, 1, 0]
    assert set(ours[:60].sum(axis=0).tolist()) <= {14, 15}


def test_float64_schedule_agrees_with_the_env_clock_away_from_window_edges():
    t = _env_clock_times(181).astype(np.float64)
    frac = (t[:, None] / GAIT_PERIOD + np.array([0.25, 0.5, 0.75, 1.0])) % 1.0
    edge = (np.abs(frac) < 1e-5) | (np.abs(frac - 0.25) < 1e-5) | (np.abs(frac - 1.0) < 1e-5)
    env = env_swing(torch.from_numpy(t.astype(np.float32))).numpy()
    np.testing.assert_array_equal(swing_mask(t)[~edge], env[~edge])
    # exact window boundaries count as stance, like the env's open interval (0, pi/2)
    assert not swing_mask(np.array([0.0, 0.3, 0.6, 0.9, 1.2])).any()
    assert not swing_mask(np.array(0.3))[3]  # FL's swing ends at t = 0.3 s
    assert swing_mask(np.array(0.15))[3] and not swing_mask(np.array(0.15))[:3].any()


def test_touchdown_timers():
    # at t = 0.1 s FL (leg 3) is 1/3 into its swing: 0.2 s to touchdown
    assert time_to_touchdown(np.array(0.1))[3] == pytest.approx(0.2)
    assert since_touchdown(np.array(0.35))[3] == pytest.approx(0.05)
    assert since_touchdown(np.array(0.1))[3] == pytest.approx(GAIT_PERIOD)  # swinging


def test_swing_trajectory_ends_and_lift():
    p0 = np.array([0.0, 0.0, 0.013])
    p1 = np.array([0.08, 0.02, 0.011])
    s = np.linspace(0.0, 1.0, 101)
    path = swing_position(p0, p1, s, height=0.03, hover=0.01, s_xy=0.75)
    np.testing.assert_allclose(path[0], p0, atol=1e-12)
    np.testing.assert_allclose(path[-1], p1, atol=1e-12)
    assert path[:, 2].max() > p0[2] + 0.025
    # straight descent after s_xy: tangential position fixed at the foothold
    np.testing.assert_allclose(path[s > 0.76][:, :2], np.broadcast_to(p1[:2], (24, 2)))
    assert min_jerk(np.array(0.5)) == pytest.approx(0.5)


def test_stride_scale_limits_the_stance_travel():
    neutral = FEET - np.array([0.0, 0.0, 0.15])
    cmd = np.array([[0.05, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.5]])
    k = stride_scale(cmd, neutral, 0.9, max_travel=0.1)
    assert k[0] == 1.0
    assert 0.9 * 0.5 * k[1] == pytest.approx(0.1)
    r = np.linalg.norm(neutral[:, :2], axis=1).max()
    assert 0.9 * 0.5 * k[2] * r == pytest.approx(0.1)


# --------------------------------------------------------------------------- kinematics


@pytest.fixture(scope="module")
def kin():
    return LegKinematics.from_params(load_params())


def test_fk_matches_the_robot_chain_and_ik_inverts_it(kin, rng):
    params = load_params()
    q = kin.nominal_q + rng.uniform(-0.3, 0.3, (6, 4, 3))
    p = kin.fk(q)
    ref = [[leg_forward_kinematics(params, i, q[b, i])[0] for i in range(4)] for b in range(6)]
    np.testing.assert_allclose(p, np.asarray(ref), atol=1e-12)
    np.testing.assert_allclose(kin.ik(p), q, atol=1e-9)
    # nominal pose: ankles at the nominal height above z = 0 minus the base height
    assert kin.fk(kin.nominal_q)[:, 2] == pytest.approx(params.foot.ankle_height - 0.15)


def test_jacobian_transpose_against_finite_differences(kin, rng):
    q = kin.nominal_q + rng.uniform(-0.3, 0.3, (5, 4, 3))
    jac = kin.jacobian(q)
    eps = 1e-6
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = eps
        fd = (kin.fk(q + dq) - kin.fk(q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[..., j], fd, atol=1e-8)
    # tau = -J^T f is the virtual work of a force f acting on the leg at the ankle
    f = rng.normal(size=(5, 4, 3)) * 30.0
    tau = -np.einsum("bfij,bfi->bfj", jac, f)
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = eps
        work = -(np.einsum("bfi,bfi->bf", f, kin.fk(q + dq) - kin.fk(q - dq))) / (2 * eps)
        np.testing.assert_allclose(tau[..., j], work, atol=1e-6)


def test_rotation_helpers(rng):
    rpy = rng.uniform(-0.5, 0.5, (4, 3))
    q = np.stack([_quat_xyzw(*a) for a in rpy])
    np.testing.assert_allclose(matrix_to_rpy(quat_to_matrix(q)), rpy, atol=1e-12)
    x_turned = rot_z(np.array(0.3)) @ [1.0, 0.0, 0.0]
    np.testing.assert_allclose(x_turned, [np.cos(0.3), np.sin(0.3), 0.0])


def _quat_xyzw(roll: float, pitch: float, yaw: float) -> np.ndarray:
    from magwarp.robot import quat_from_rpy

    w, x, y, z = quat_from_rpy((roll, pitch, yaw))
    return np.array([x, y, z, w])


# --------------------------------------------------------------------------- the QP


def _plan(gravity, **params):
    mpc = SRBMPC(SRBParams(mass=MASS, inertia_body=INERTIA, **params), num_worlds=1)
    N = mpc.N
    x0 = np.zeros(12)
    x0[3:6] = COM
    x_ref = np.tile(x0, (1, N, 1))
    r = np.broadcast_to(FEET - COM, (1, N, 4, 3)).copy()
    stance = np.ones((1, N, 4), dtype=bool)
    bounds = mpc.foot_bounds(stance, np.ones((1, N, 4)), seat_time=0.0, ramp_time=1e-6)
    g = np.asarray(gravity, dtype=np.float64)[None]
    # closed loop on the model itself: the force-rate cost starts from zero force, so
    # apply each first step, advance the SRB, and solve again until it settles
    x = x0[None].copy()
    for _ in range(60):
        forces, ok = mpc.solve(x, x_ref, np.eye(3)[None], r, bounds, g)
        assert ok.all()
        u0 = forces[:, 0].reshape(1, 12)
        mpc.u_applied = u0.copy()
        a_d, b_d, c_d = discrete_dynamics(mpc.p, np.zeros(1), mpc.inertia_world_inv(
            np.eye(3)[None]), r, g)  # fmt: skip
        x = np.einsum("wij,wj->wi", a_d, x) + np.einsum("wij,wj->wi", b_d[:, 0], u0) + c_d
    assert np.abs(x[0] - x0).max() < 1e-2  # held near its reference pose
    return mpc, forces[0]


def _assert_in_cone(mpc, forces, adhesion):
    p = mpc.p
    fn = forces[..., 2]
    assert np.all(fn >= -(adhesion - p.adhesion_margin) - 0.5)
    assert np.all(fn <= p.f_max + 0.5)
    for k in (0, 1):
        assert np.all(np.abs(forces[..., k]) <= p.mu * (fn + adhesion) + 0.5)


def test_qp_standing_on_the_floor_balances_gravity():
    mpc, forces = _plan((0.0, 0.0, -9.81))
    total = forces[0].sum(axis=0)
    np.testing.assert_allclose(total, [0.0, 0.0, MASS * 9.81], atol=0.02 * MASS * 9.81)
    assert np.all(forces[0][:, 2] > 0.0)  # every foot pushes
    _assert_in_cone(mpc, forces, mpc.p.adhesion_force)
    stats = mpc.stats()
    assert stats["qp_count"] == 60 and stats["solve_ms_median"] > 0.0


def test_qp_on_the_wall_holds_with_the_assumed_magnetic_pull():
    mpc, forces = _plan((-9.81, 0.0, 0.0))  # theta = 90 deg: gravity down the wall (-x)
    total = forces[0].sum(axis=0)
    np.testing.assert_allclose(total, [MASS * 9.81, 0.0, 0.0], atol=0.03 * MASS * 9.81)
    fn = forces[0][:, 2]
    # the weight's moment about the feet (COM 0.12 m off the wall) is held by pulling the
    # upper feet (x > COM) towards the wall and pressing the lower ones
    upper = FEET[:, 0] > COM[0]
    assert np.all(fn[upper] < -10.0) and np.all(fn[~upper] > 10.0)
    # the shear needed exceeds what friction alone could give these pushes
    assert np.abs(forces[0][:, 0]).sum() > mpc.p.mu * np.clip(fn, 0, None).sum()
    _assert_in_cone(mpc, forces, mpc.p.adhesion_force)


def test_qp_swing_feet_carry_no_force_and_seating_feet_are_not_pulled():
    mpc = SRBMPC(SRBParams(mass=MASS, inertia_body=INERTIA), num_worlds=2)
    N = mpc.N
    stance = np.ones((2, N, 4), dtype=bool)
    stance[:, :, 3] = False  # FL swings
    since = np.ones((2, N, 4))
    since[1, :, 1] = 0.0  # world 1: FR just touched down
    lo, hi, adh = mpc.foot_bounds(stance, since, seat_time=0.06, ramp_time=0.1)
    assert np.all(lo[:, :, 3] == 0) and np.all(hi[:, :, 3] == 0) and np.all(adh[:, :, 3] == 0)
    assert np.all(lo[1, :, 1] == 0) and np.all(adh[1, :, 1] == 0)
    assert np.all(lo[0, :, 1] == -(mpc.p.adhesion_force - mpc.p.adhesion_margin))
    x0 = np.zeros((2, 12))
    x0[:, 3:6] = COM
    r = np.broadcast_to(FEET - COM, (2, N, 4, 3)).copy()
    forces, ok = mpc.solve(x0, np.repeat(x0[:, None], N, axis=1), np.repeat(np.eye(3)[None], 2, 0),
                           r, (lo, hi, adh), np.array([[-9.81, 0, 0]] * 2))  # fmt: skip
    assert ok.all()
    np.testing.assert_allclose(forces[:, :, 3], 0.0, atol=1e-3)
    assert np.all(forces[1, :, 1, 2] >= -1e-3)  # the seating foot only pushes
    # the plan is warm-started from here on
    assert mpc.has_prev.all()


# --------------------------------------------------------------------------- env runs


@pytest.fixture(scope="module")
def wall_run():
    """Two worlds on the wall at p_attach = 1 for 2 s under fixed commands."""
    import dataclasses

    import warp as wp

    from magwarp.config import EnvConfig
    from magwarp.control.mpc import MPCController
    from magwarp.env import ClimbEnv

    cfg = EnvConfig(num_worlds=2, theta_deg=90.0, p_attach=1.0, seed=7)
    moving = dataclasses.replace(cfg.commands, standing_fraction=0.0)
    cfg = dataclasses.replace(cfg, commands=moving)
    env = ClimbEnv(cfg)
    ctrl = MPCController()
    ctrl.bind(env)
    env.reset()
    command = wp.to_torch(env.buf.command)
    command[:] = torch.tensor([[0.1, 0.0, 0.0], [-0.06, 0.06, 0.0]])
    t = wp.to_torch
    pos0 = t(env.buf.meas["base_pos"]).clone().numpy()
    yaw0 = matrix_to_rpy(quat_to_matrix(t(env.state_0.body_q).numpy()[env.rl.base_body, 3:]))
    ended = np.zeros(2, dtype=bool)
    magnet_vs_stance = []
    for _ in range(100):
        actions, contact_prob, ff = ctrl.act(env)
        assert contact_prob is None
        assert actions.shape == (2, 16) and ff.shape == (2, 12)
        env.step(actions, contact_prob=contact_prob, feedforward=ff)
        stance = t(env.buf.swing).numpy() == 0
        magnet_vs_stance.append((actions[:, 12:].numpy() >= 0.5, stance))
        ended |= env.done.numpy() != 0
    disp = t(env.buf.meas["base_pos"]).numpy() - pos0
    return {"ended": ended, "disp": disp, "yaw0": yaw0[:, 2], "command": command.numpy().copy(),
            "magnets": magnet_vs_stance, "ctrl": ctrl}  # fmt: skip


def test_mpc_keeps_every_robot_on_the_wall_and_moves_as_commanded(wall_run):
    assert not wall_run["ended"].any()
    for w in range(2):
        c, s = np.cos(wall_run["yaw0"][w]), np.sin(wall_run["yaw0"][w])
        d = wall_run["disp"][w]
        d_heading = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        v = wall_run["command"][w, :2]
        along = d_heading @ v / np.linalg.norm(v)
        assert along > 0.4 * np.linalg.norm(v) * 2.0, (w, d_heading, v)


def test_magnets_follow_the_schedule_only(wall_run):
    for magnet, stance in wall_run["magnets"]:
        assert np.all(magnet[stance])  # ON in every stance step
    off = sum(int((~m).sum()) for m, _ in wall_run["magnets"])
    assert off > 0  # and OFF during swings


def test_describe_reports_tuning_and_solve_times(wall_run):
    d = wall_run["ctrl"].describe()["mpc"]
    assert d["tuning"]["horizon"] == 10 and d["rate_hz"] == pytest.approx(50.0)
    assert d["qp"]["qp_count"] == 2 * 100
    assert 0.0 < d["qp"]["solve_ms_median"] <= d["qp"]["solve_ms_p99"]
    json.dumps(d, allow_nan=False)


def test_eval_cli_writes_a_valid_json(tmp_path):
    from magwarp.cli import app as app_mod
    from magwarp.cli import commands_eval

    from magwarp.evaluation.report import check_schema

    if not any(c.name == "eval" for c in app_mod.app.registered_commands):
        commands_eval.register(app_mod.app)
    out = tmp_path / "mpc.json"
    app_mod.main(["eval", "--controller", "mpc", "--episodes", "2", "--worlds", "2",
                  "--horizon", "0.6", "--p-attach", "1.0", "--device", "cpu",
                  "--json", str(out)])  # fmt: skip
    doc = json.loads(out.read_text())
    check_schema(doc)
    assert (doc["controller"], doc["label"]) == ("mpc", "MPC")
    assert doc["config"]["standing_command"] is False
    qp = doc["config"]["mpc"]["qp"]
    assert qp["qp_count"] > 0 and qp["solve_ms_p99"] >= qp["solve_ms_median"] > 0
    assert doc["results"][0]["episodes"] == 2
