"""The MuJoCo C backend (magwarp.native_solver) against MuJoCo Warp, on the CPU."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp

from magwarp.config import CommandSettings, EnvConfig, RandomizationSettings, SimConfig
from magwarp.env import ClimbEnv, resolve_backend
from magwarp.errors import ConfigError
from magwarp.robot import build_scene, load_params, make_native_solver, make_solver

DT = 0.0025


def _drop(native: bool, steps: int, threads: int = 1) -> np.ndarray:
    """Three worlds dropped from 2 cm with different PD gains and gravity; base (x, y, z)
    every 25 steps."""
    import newton

    params = load_params()
    model = build_scene(3, params).finalize(device="cpu")
    ke = model.joint_target_ke.numpy().reshape(3, -1)
    ke[1, 6:] *= 0.5  # world 1: softer hinges
    model.joint_target_ke.assign(ke.reshape(-1))
    g = model.gravity.numpy()
    g[2] = (-4.0, 0.0, -8.9)  # world 2: a tilted surface
    model.gravity.assign(g)
    options = dict(iterations=15, ls_iterations=50)
    if native:
        solver = make_native_solver(model, params, threads=threads, **options)
    else:
        solver = make_solver(model, params, **options)
    solver.notify_model_changed(
        newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES | newton.ModelFlags.MODEL_PROPERTIES
    )
    s0, s1, control = model.state(), model.state(), model.control()
    q = model.joint_q.numpy()
    q[2::35] += 0.02
    s0.joint_q.assign(q)
    newton.eval_fk(model, s0.joint_q, s0.joint_qd, s0)
    solver.reset(s0)
    control.joint_target_q.assign(model.joint_target_q)
    trace = []
    for k in range(steps):
        s0.clear_forces()
        solver.step(s0, s1, control, None, DT)
        s0, s1 = s1, s0
        if k % 25 == 24:
            trace.append(s0.joint_q.numpy().reshape(3, 35)[:, :3].copy())
    return np.array(trace)


def test_native_steps_match_mujoco_warp_with_per_world_gains_and_gravity():
    warp_trace = _drop(False, 150)
    native_trace = _drop(True, 150)
    # the worlds differ (the parameters reached each world's copy) ...
    assert np.abs(native_trace[-1, 0] - native_trace[-1, 1]).max() > 1e-3
    assert np.abs(native_trace[-1, 0] - native_trace[-1, 2]).max() > 1e-3
    # ... and each follows MuJoCo Warp's trajectory to 0.5 mm (float32 against float64;
    # the tilted world slides, where rounding grows)
    np.testing.assert_allclose(native_trace, warp_trace, atol=5e-4)


def test_a_world_mujoco_finds_unstable_comes_back_nan_and_the_others_step_on():
    """MuJoCo C resets a world whose velocity blows up to ``qpos0`` and warns; the solver
    hands it back NaN (what MuJoCo Warp gives), so that the env ends it."""
    import newton

    params = load_params()
    model = build_scene(3, params).finalize(device="cpu")
    solver = make_native_solver(model, params)
    s0, s1, control = model.state(), model.state(), model.control()
    qd = s0.joint_qd.numpy()
    qd[30 + 8] = 1e12  # world 1, a hinge
    s0.joint_qd.assign(qd)
    newton.eval_fk(model, s0.joint_q, s0.joint_qd, s0)
    control.joint_target_q.assign(model.joint_target_q)
    solver.step(s0, s1, control, None, DT)
    q = s1.joint_q.numpy().reshape(3, 35)
    assert np.isnan(q[1]).any()
    assert np.isfinite(q[[0, 2]]).all()


def test_threads_step_the_same_worlds():
    np.testing.assert_array_equal(_drop(True, 50, threads=2), _drop(True, 50, threads=1))


def _env(backend: str, theta: float = 90.0, worlds: int = 4, **kw) -> ClimbEnv:
    return ClimbEnv(EnvConfig(
        num_worlds=worlds, theta_deg=theta, p_attach=1.0, device="cpu",
        commands=CommandSettings(standing_fraction=1.0),
        randomization=RandomizationSettings(enabled=kw.pop("randomize", False)),
        sim=SimConfig(backend=backend, **kw),
    ))  # fmt: skip


def _hold(env: ClimbEnv, magnets: float, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    a = torch.zeros(env.num_worlds, 16)
    a[:, 12:] = magnets
    p0 = env.buf.meas["base_pos"].numpy().copy()
    done = np.zeros(env.num_worlds, bool)
    for _ in range(round(seconds / env.control_dt)):
        env.step(a)
        done |= env.done.numpy() != 0
    moved = np.linalg.norm(env.buf.meas["base_pos"].numpy() - p0, axis=-1)
    return done, moved


def test_native_env_holds_on_the_wall_with_magnets_on_and_falls_with_them_off():
    env = _env("mujoco_c")
    assert env.backend == "mujoco_c" and not env._capture
    done, moved = _hold(env, 1.0, 2.0)
    assert not done.any() and moved.max() < 0.03
    assert env.adhesion.attached.numpy().all()
    env = _env("mujoco_c")
    done, moved = _hold(env, 0.0, 1.0)
    assert (done | (moved > 0.1)).all()


def test_native_env_observes_what_the_mujoco_warp_env_observes():
    """Same seed, randomized gains and friction, 1 s held on the wall: the two backends'
    bases and observations agree. (MuJoCo Warp's float32 solve sometimes stops after one
    iteration where MuJoCo C takes six, so single worlds drift by a fraction of a mm.)"""
    ends = []
    for backend in ("mujoco_warp", "mujoco_c"):
        env = _env(backend, randomize=True)
        done, moved = _hold(env, 1.0, 1.0)
        assert not done.any() and moved.min() > 0.005  # they sag into the PD under load
        ends.append((env.buf.meas["base_pos"].numpy().copy(), env.obs.clone().numpy()))
    np.testing.assert_allclose(ends[1][0], ends[0][0], atol=1e-3)
    np.testing.assert_allclose(ends[1][1], ends[0][1], atol=5e-3)


def test_native_reset_restarts_only_the_masked_worlds():
    env = _env("mujoco_c", theta=0.0)
    template = env.model.joint_q.numpy().reshape(4, 35)
    moved = template.copy()
    moved[:, 0] += 0.1  # every world 10 cm along x
    state = env.model.state()
    state.joint_q.assign(moved.reshape(-1))
    env.solver.reset(state)
    for d in env.solver.mj_datas:
        d.qacc_warmstart[:] = 1.0
    state.joint_q.assign(template.reshape(-1))
    env.solver.reset(state, world_mask=wp.array([1, 0, 1, 0, 0], dtype=wp.bool))
    x = np.array([d.qpos[0] for d in env.solver.mj_datas])
    np.testing.assert_allclose(x, template[:, 0] + [0.0, 0.1, 0.0, 0.1], atol=1e-6)
    warm = np.array([d.qacc_warmstart.max() for d in env.solver.mj_datas])
    np.testing.assert_array_equal(warm, [0.0, 1.0, 0.0, 1.0])


def test_backend_choice_and_errors():
    assert resolve_backend("auto", "cpu") == "mujoco_c"
    assert resolve_backend("auto", "cuda:0") == "mujoco_warp"
    assert resolve_backend("mujoco_warp", "cpu") == "mujoco_warp"
    with pytest.raises(ConfigError, match="backend must be one of"):
        resolve_backend("physx", "cpu")
    with pytest.raises(ConfigError, match="CPU only"):
        resolve_backend("mujoco_c", "cuda:0")
    with pytest.raises(ConfigError, match="backend_threads"):
        _env("mujoco_c", backend_threads=0)


def test_a_low_solver_cap_on_mujoco_c_is_warned_about(caplog):
    def build(iterations: int) -> list[str]:
        caplog.clear()
        cfg = EnvConfig(num_worlds=1, device="cpu", sim=SimConfig(solver_iterations=iterations))
        with caplog.at_level("WARNING", logger="magwarp.env"):
            ClimbEnv(cfg)
        return [r.getMessage() for r in caplog.records if r.name == "magwarp.env"]

    assert any("sim.solver_iterations=15 on MuJoCo C" in m for m in build(15))
    assert build(100) == []


@pytest.mark.parametrize("prints", [False, True])
def test_solver_cap_prints_only_when_asked(capfd, prints):
    """A cap of one iteration stops every solve of a robot on the wall; MuJoCo Warp prints a
    line for each only with sim.solver_cap_prints."""
    env = _env("mujoco_warp", worlds=2, solver_iterations=1, solver_cap_prints=prints)
    capfd.readouterr()
    _hold(env, 1.0, 0.1)
    wp.synchronize()
    out = capfd.readouterr().out
    assert ("iterations limit reached" in out) == prints
