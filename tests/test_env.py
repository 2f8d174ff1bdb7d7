"""Physics outcomes of the Newton climbing env on CPU (DESIGN.md section 3, issue 2)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp
from magwarp.kernels.reference.observations import observation_layout

from magwarp.config import CommandSettings, EnvConfig, RandomizationSettings, SimConfig
from magwarp.env import ClimbEnv
from magwarp.errors import ConfigError

HOLD_S = 3.0


def make_env(worlds: int = 4, **kw) -> ClimbEnv:
    kw.setdefault("commands", CommandSettings(standing_fraction=1.0))
    cfg = EnvConfig(num_worlds=worlds, randomization=RandomizationSettings(enabled=False), **kw)
    return ClimbEnv(cfg)


def hold_actions(env: ClimbEnv, magnets: float) -> torch.Tensor:
    a = torch.zeros(env.num_worlds, 16)
    a[:, 12:] = magnets
    return a


def base_pos(env: ClimbEnv) -> np.ndarray:
    return env.buf.meas["base_pos"].numpy().copy()


def run(env: ClimbEnv, actions: torch.Tensor, seconds: float, on_step=None) -> np.ndarray:
    done_any = np.zeros(env.num_worlds, bool)
    for _ in range(round(seconds / env.control_dt)):
        env.step(actions)
        done_any |= env.done.numpy() != 0
        if on_step is not None:
            on_step(env)
    return done_any


def test_floor_stand_16_worlds():
    env = make_env(16, theta_deg=0.0, p_attach=1.0)
    nominal = env.rl.nominal_height
    heights = []
    done = run(env, hold_actions(env, 0.0), HOLD_S, lambda e: heights.append(base_pos(e)[:, 2]))
    heights = np.array(heights)
    assert not done.any()
    assert np.isfinite(heights).all()
    assert np.abs(heights - nominal).max() < 0.01


def test_wall_hold_with_magnets_on_stays():
    """Held by its magnets on the wall, the robot sags into its joint PD once (static
    compliance, < 2 cm) and then stays within 1 cm for 3 s."""
    env = make_env(4, theta_deg=90.0, p_attach=1.0)
    placed = base_pos(env)
    actions = hold_actions(env, 1.0)
    done = run(env, actions, 0.5)
    settled = base_pos(env)
    assert np.linalg.norm(settled - placed, axis=-1).max() < 0.02
    moved = []
    done |= run(env, actions, HOLD_S,
                lambda e: moved.append(np.linalg.norm(base_pos(e) - settled, axis=-1)))  # fmt: skip
    assert not done.any()
    assert np.max(moved) < 0.01
    assert env.adhesion.attached.numpy().all()
    assert env.adhesion.force_n.numpy().min() > 690.0


def test_wall_with_magnets_off_falls_within_1s():
    env = make_env(4, theta_deg=90.0, p_attach=1.0)
    p0 = base_pos(env)
    done = run(env, hold_actions(env, 0.0), 1.0)
    fell = done | (np.linalg.norm(base_pos(env) - p0, axis=-1) > 0.1)
    assert fell.all()
    assert (env.adhesion.force_n.numpy() == 0).all()


@pytest.mark.parametrize("p", [0.0, 1.0])
def test_prob_attach_extremes(p):
    env = make_env(8, theta_deg=0.0, p_attach=p)
    attached = np.zeros((8, 4), bool)

    def watch(e):
        attached[:] |= e.adhesion.attached.numpy() != 0

    run(env, hold_actions(env, 1.0), 0.2, watch)
    assert (env.adhesion.armed.numpy() == 0).all()  # every foot on the surface drew at reset
    if p == 0.0:
        assert not attached.any()
        assert env.adhesion.failed_count.numpy().min() >= 1
    else:
        assert attached.all()
        assert env.adhesion.failed_count.numpy().max() == 0


def test_patch_under_every_foot_gives_no_force_and_the_robot_falls():
    adhesion = dataclasses.replace(EnvConfig().adhesion, patches="-1:-1:1:1")
    env = make_env(2, theta_deg=90.0, p_attach=1.0, adhesion=adhesion)
    p0 = base_pos(env)
    done = run(env, hold_actions(env, 1.0), 1.0)
    assert (env.adhesion.force_n.numpy() == 0).all()
    assert (done | (np.linalg.norm(base_pos(env) - p0, axis=-1) > 0.1)).all()


def test_magnet_switched_off_does_not_launch_the_foot():
    """Release all magnets of a robot held on the floor: no foot jumps off the surface."""
    env = make_env(2, theta_deg=0.0, p_attach=1.0)
    run(env, hold_actions(env, 1.0), 0.5)
    peak = []
    run(env, hold_actions(env, 0.0), 0.3,
        lambda e: peak.append(e.buf.meas["foot_z"].numpy().max()))  # fmt: skip
    assert max(peak) < 2e-3  # face-centre height above the surface [m]


def test_penetration_under_full_magnetic_load_is_small():
    env = make_env(2, theta_deg=0.0, p_attach=1.0)
    run(env, hold_actions(env, 1.0), 0.5)
    assert env.adhesion.force_n.numpy().min() > 690.0
    assert env.adhesion.min_gap.numpy().min() > -1.0e-3  # less than 1 mm


def test_a_reset_world_reports_its_new_episode_to_the_estimator_and_critic():
    """The step that ends a fall resets the world: the estimator targets and the privileged
    contact/attachment then describe the robot placed on the wall, not the fall."""
    for p_attach in (1.0, 0.0):
        env = make_env(2, theta_deg=90.0, p_attach=p_attach)
        seen = []

        def grab(e, seen=seen):
            if (e.done != 0).any():
                seen.append((e.done.clone(), e.estimator_target.clone(), e.privileged.clone(),
                             e.adhesion.draw_ok.numpy().copy()))  # fmt: skip

        run(env, hold_actions(env, 0.0), 1.5, grab)  # magnets off: it falls
        assert seen, "the robot did not fall"
        done, est, priv, draw = seen[0]
        w = done.numpy() != 0
        assert (est[w, 7:11] == 1).all()  # every foot is on the surface again
        assert (priv[w, 10:14] == 1).all()
        np.testing.assert_array_equal(priv[w, 14:18].numpy(), draw[w].astype(np.float32))
        assert (priv[w, 14:18] == float(p_attach)).all()
        np.testing.assert_allclose(est[w, 3:7].numpy(), 0.0, atol=1e-3)  # foot heights


def test_tensors_share_memory_with_warp_arrays():
    env = make_env(2, theta_deg=0.0)
    b = env.buf
    pairs = [(env.obs, b.obs), (env.reward, b.reward), (env.done, b.done),
             (env.privileged, b.privileged), (env.estimator_target, b.estimator_target),
             (env.terms, b.terms), (env.actions, b.actions)]  # fmt: skip
    for tensor, array in pairs:
        assert tensor.data_ptr() == array.ptr
    env.step(hold_actions(env, 1.0))
    np.testing.assert_array_equal(env.obs.numpy(), b.obs.numpy())
    b.reward.fill_(3.5)
    assert torch.all(env.reward == 3.5)


def test_observation_layout_and_finite_outputs():
    env = make_env(3, theta_deg=45.0)
    layout = observation_layout(3)
    assert env.obs.shape == (3, layout.proprio_size)
    for _ in range(5):
        obs, rew, _done, extras = env.step(hold_actions(env, 1.0))
    assert torch.isfinite(obs).all() and torch.isfinite(rew).all()
    assert extras["terms"].shape == (3, 16)
    assert torch.isfinite(env.privileged).all() and torch.isfinite(env.estimator_target).all()


def test_time_out_is_flagged_separately_and_resets():
    cfg = dataclasses.replace(SimConfig(), episode_length_s=0.2)
    env = make_env(2, theta_deg=0.0, sim=cfg)
    seen = []
    run(env, hold_actions(env, 1.0), 0.3,
        lambda e: seen.append((e.done.clone(), e.time_out.clone())))  # fmt: skip
    steps = round(0.2 / env.control_dt)
    d, t = seen[steps - 1]
    assert torch.all(d == 1) and torch.all(t == 1)
    assert env.buf.ep_time.numpy().max() < 0.2


def test_gravity_follows_theta():
    env = make_env(2, theta_deg=90.0)
    g = env.model.gravity.numpy()[:2]
    np.testing.assert_allclose(g, [[-9.81, 0, 0]] * 2, atol=1e-5)
    wp.synchronize()


def test_adhesion_approach_settings_reach_the_kernel_config():
    from magwarp.config import AdhesionSettings
    from magwarp.env import adhesion_config
    from magwarp.errors import ConfigError

    def kernel_cfg(**kw):
        return adhesion_config(EnvConfig(adhesion=dataclasses.replace(AdhesionSettings(), **kw)))

    default = kernel_cfg()
    assert default.approach_limit and default.approach_limit_in_contact
    assert default.approach_allowance == pytest.approx(2e-3)
    got = kernel_cfg(approach_allowance=0.5e-3, approach_limit_in_contact=False)
    assert got.approach_allowance == pytest.approx(0.5e-3) and not got.approach_limit_in_contact
    with pytest.raises(ConfigError, match="approach_allowance"):
        kernel_cfg(approach_allowance=-1e-3)


def test_flat_adhesion_turns_the_forces_on_in_phase_1():
    from magwarp.config import CurriculumSettings

    for flat_adhesion in (False, True):
        env = make_env(2, curriculum=CurriculumSettings(flat_adhesion=flat_adhesion))
        env.set_iteration(0)
        assert env.buf.adhesion_on.numpy().tolist() == [int(flat_adhesion)] * 2
        env.set_iteration(1201)  # the paper's phase 2: on either way
        assert env.buf.adhesion_on.numpy().tolist() == [1, 1]


def test_reward_scale_overrides_reach_the_reward_kernel():
    """penalty_k = 0 turns the multiplicative factor into exactly 1; the default is < 1."""
    from magwarp.config import RewardSettings

    factors = {}
    for k in (None, 0.0):
        env = make_env(4, theta_deg=0.0, p_attach=1.0, reward=RewardSettings(penalty_k=k))
        run(env, hold_actions(env, 0.0), 0.1)
        factors[k] = env.factor.numpy().copy()
    assert np.all(factors[0.0] == 1.0)
    assert np.all(factors[None] < 1.0)


def test_jp_moving_override_scales_the_posture_term_under_walking_commands():
    """Under moving commands R_jp is alpha_jp |q - q_nom|^2 with alpha = jp_moving: 0 gives
    exactly 0, and the same rollout with half the weight gives half the term."""
    from magwarp.kernels.reference.rewards import TERM_INDEX

    from magwarp.config import RewardSettings

    jp = {}
    for alpha in (0.75, 0.375, 0.0):
        env = make_env(2, theta_deg=0.0, p_attach=1.0, commands=CommandSettings(
            standing_fraction=0.0), reward=RewardSettings(jp_moving=alpha))  # fmt: skip
        actions = hold_actions(env, 1.0)
        actions[:, :12] = 0.4  # a pose away from q_nom
        run(env, actions, 0.2)
        jp[alpha] = env.terms.numpy()[:, TERM_INDEX["jp"]].copy()
    assert np.all(jp[0.75] > 1e-3)
    np.testing.assert_array_equal(jp[0.0], 0.0)
    np.testing.assert_allclose(jp[0.375], 0.5 * jp[0.75], rtol=1e-5)


@pytest.mark.parametrize("min_release", [0.0, 0.1])
def test_magnet_blips_escape_the_stuck_rule_only_without_a_minimum_release(min_release):
    """On the wall under a walking command, one foot's magnet is switched off for one
    control step every second. With the paper's rule (0) each blip restarts the 5 s
    all-attached timer, so 5.5 s pass without "stuck"; with a 0.1 s minimum release the
    blips do not count and the episode ends stuck after 5 s."""
    from magwarp.config import TerminationSettings

    env = make_env(
        2, theta_deg=90.0, p_attach=1.0,
        commands=CommandSettings(standing_fraction=0.0),
        termination=TerminationSettings(min_release_time=min_release),
    )  # fmt: skip
    assert env.termination_params.min_release_time == min_release
    on, blip = hold_actions(env, 1.0), hold_actions(env, 1.0)
    blip[:, 12] = 0.0
    steps_per_s = round(1.0 / env.control_dt)
    stuck_at, fell = [], False
    for k in range(round(5.5 / env.control_dt)):
        env.step(blip if k % steps_per_s == steps_per_s // 2 else on)
        fell |= bool(env.fell.numpy().any())
        if env.stuck.numpy().all():
            stuck_at.append(k * env.control_dt)
    assert not fell
    if min_release == 0.0:
        assert stuck_at == []
    else:
        assert len(stuck_at) == 1 and 4.9 < stuck_at[0] < 5.1


def test_critic_stuck_clock_is_the_last_privileged_entry():
    from magwarp.config import ObservationSettings
    from magwarp.env import PRIVILEGED_SIZE

    assert make_env(1).privileged.shape[1] == PRIVILEGED_SIZE
    env = make_env(2, theta_deg=90.0, p_attach=1.0,
                   observations=ObservationSettings(critic_stuck_clock=True))  # fmt: skip
    assert env.privileged.shape[1] == PRIVILEGED_SIZE + 1
    run(env, hold_actions(env, 1.0), 1.0)
    clock = env.privileged[:, -1].numpy()
    np.testing.assert_allclose(clock, env.buf.all_attached_time.numpy() / 5.0, rtol=1e-6)
    assert (clock > 0.15).all()  # ~1 s of the 5 s attached


def test_forced_release_switches_the_swing_magnet_off_in_the_marked_worlds_only():
    """On the wall under walking commands, every magnet commanded ON, half the worlds forced.
    World 0's swing foot comes off in its clock window while the policy's command stays ON
    for the reward; holding the nominal pose (no three-leg stance) it falls within one gait
    period. World 1 keeps four magnets and stays."""
    from magwarp.kernels.reference.magnets import clock_swing_f32

    from magwarp.config import ExplorationSettings

    env = make_env(
        2, theta_deg=90.0, p_attach=1.0,
        commands=CommandSettings(standing_fraction=0.0),
        exploration=ExplorationSettings(forced_release=0.5),
    )  # fmt: skip
    assert env.forced_release_worlds == 1
    on = hold_actions(env, 1.0)
    fell_at = []
    for k in range(round(1.2 / env.control_dt)):
        t_next = env.buf.ep_time.numpy() + np.float32(env.control_dt)
        env.step(on)
        swing = clock_swing_f32(t_next)
        applied = env.buf.magnet_applied.numpy()
        assert (env.buf.magnet.numpy() == 1.0).all()  # the policy's command, for R_am
        assert env.adhesion.attached.numpy()[1].all() and not env.done.numpy()[1]
        if fell_at:
            continue
        np.testing.assert_array_equal(applied[0], np.where(swing[0], 0.0, 1.0))
        if 0.04 < t_next[0] < 0.3:  # FL's window: its foot is off, the other three hold
            np.testing.assert_array_equal(env.adhesion.attached.numpy()[0], [1, 1, 1, 0])
        if env.fell.numpy()[0]:
            fell_at.append(k * env.control_dt)
    assert len(fell_at) == 1 and 0.3 < fell_at[0] < 1.2


def test_magnet_target_is_what_the_next_step_lets_an_on_command_through():
    """``magnet_target`` after a reset or step is the clock's stance indicator for the next
    action (the forced release of an always-ON command applies exactly it), standing
    worlds included, across episode resets."""
    from magwarp.config import ExplorationSettings
    from magwarp.rl.magnet_head import clock_magnet_target

    env = make_env(
        4, theta_deg=90.0, p_attach=1.0,
        sim=dataclasses.replace(SimConfig(), episode_length_s=0.4),
        commands=CommandSettings(standing_fraction=0.5),
        exploration=ExplorationSettings(forced_release=1.0),
    )  # fmt: skip
    on = hold_actions(env, 1.0)
    seen_swing = seen_reset = False
    for _ in range(round(0.6 / env.control_dt)):
        target = env.magnet_target.clone().numpy()
        t_next = env.buf.ep_time.numpy() + np.float32(env.control_dt)
        np.testing.assert_array_equal(target, clock_magnet_target(t_next, env.buf.command.numpy()))
        env.step(on)
        np.testing.assert_array_equal(env.buf.magnet_applied.numpy(), target)
        seen_swing |= bool((target == 0.0).any())
        seen_reset |= bool(env.done.numpy().any())
    assert seen_swing and seen_reset


def test_held_magnet_target_waits_for_support_and_is_the_clock_when_every_foot_holds():
    """``env.observations.magnet_target_hold``: with every draw failed (p_attach 0) no leg
    has support, so the held target is ON everywhere; with every draw successful it is the
    clock's target; in between it is the twin of the privileged state's attachment."""
    from magwarp.kernels.reference.magnets import hold_for_support_ref

    from magwarp.config import ObservationSettings
    from magwarp.rl.magnet_head import clock_magnet_target

    obs = ObservationSettings(magnet_target_hold=True)
    walk = CommandSettings(standing_fraction=0.0)
    for p_attach in (0.0, 1.0, 0.6):
        env = make_env(16, theta_deg=90.0, p_attach=p_attach, commands=walk, observations=obs)
        env.reset()
        on = hold_actions(env, 1.0)
        seen_hold = False
        for _ in range(round(0.5 / env.control_dt)):
            t_next = env.buf.ep_time.numpy() + np.float32(env.control_dt)
            clock = clock_magnet_target(t_next, env.buf.command.numpy())
            target = env.magnet_target.clone().numpy()
            attached = env.privileged[:, 14:18].numpy()
            np.testing.assert_array_equal(env.buf.support.numpy(), attached)
            np.testing.assert_array_equal(target, hold_for_support_ref(clock, attached))
            if p_attach == 0.0:
                assert (target == 1.0).all()
            if p_attach == 1.0 and not env.done.numpy().any():
                np.testing.assert_array_equal(target, clock)
            seen_hold |= bool(((clock == 0.0) & (target == 1.0)).any())
            env.step(on)
        assert seen_hold == (p_attach < 1.0)


def test_swing_hold_judges_a_swing_as_stance_without_support_and_changes_nothing_with_it():
    """``env.reward.swing_hold``: with every draw failed (p_attach 0) no leg has support, so
    no leg is in swing for the reward and R_fh is its full weight at every step; without
    the hold the swing windows ask for lifted feet. With every draw successful the terms
    are those of the run without the hold, to the bit."""
    from magwarp.kernels.reference.rewards import TERM_INDEX

    from magwarp.config import RewardSettings

    walk = CommandSettings(standing_fraction=0.0)
    fh = TERM_INDEX["fh"]
    fh_scale = np.float32(RewardSettings().params().fh_scale)
    terms = {}
    for p_attach in (0.0, 1.0):
        for hold in (True, False):
            env = make_env(8, theta_deg=90.0, p_attach=p_attach, commands=walk,
                           reward=RewardSettings(swing_hold=hold))  # fmt: skip
            env.reset()
            on = hold_actions(env, 1.0)
            rows = []
            for _ in range(round(0.4 / env.control_dt)):  # FL's and RL's swing windows
                env.step(on)
                rows.append(env.terms.clone().numpy())
            terms[p_attach, hold] = np.stack(rows)
    np.testing.assert_array_equal(terms[0.0, True][..., fh], fh_scale)
    assert (terms[0.0, False][..., fh] < fh_scale).any()
    np.testing.assert_array_equal(terms[1.0, True], terms[1.0, False])


def test_failed_foot_swings_next_moves_the_clock_to_the_failed_foot_and_its_observation():
    """``env.sim.failed_foot_swings_next``: a world whose FR placement draw failed starts in
    FR's swing window (the clock observation, the swing flags and the gait time with it);
    a world with four good draws keeps the paper's clock, and so does either world
    without the option, bit for bit."""
    from magwarp.kernels.reference.magnets import clock_swing_f32
    from magwarp.kernels.reference.observations import clock_obs, gait_phase

    times = {}
    for on in (True, False):
        sim = dataclasses.replace(SimConfig(), failed_foot_swings_next=on)
        env = make_env(2, theta_deg=90.0, p_attach=1.0, sim=sim)
        env.reset()
        ok = env.adhesion.draw_ok.numpy()
        ok[0, 1] = 0  # FR's placement draw failed
        wp.copy(env.adhesion.draw_ok, wp.array(ok, dtype=wp.int32, device=env.device))
        env.step(hold_actions(env, 1.0))
        gait, ep = env.buf.gait_time.numpy(), env.buf.ep_time.numpy()
        times[on] = gait.copy()
        clock = env.obs.numpy()[:, env.layout.proprio.slice("clock")]
        np.testing.assert_allclose(clock, clock_obs(gait_phase(gait)), atol=1e-5)
        np.testing.assert_array_equal(env.buf.swing.numpy() != 0, clock_swing_f32(gait))
        assert gait[1] == ep[1]
    assert times[False][0] == times[False][1] == pytest.approx(0.02)
    assert times[True][0] == pytest.approx(0.62) and clock_swing_f32(times[True])[0].tolist() == [
        False, True, False, False]


def test_settle_steps_hold_the_nominal_pose_at_an_episode_start_and_pass_the_magnets():
    """``env.sim.settle_steps``: the first control step of every episode drives the PD
    targets to the nominal pose whatever the joint actions; later steps follow them, the
    magnet commands always pass, and the caller's action tensor is left as given."""
    env = make_env(3, theta_deg=0.0, sim=dataclasses.replace(SimConfig(), settle_steps=1,
                                                            episode_length_s=0.1))
    env.reset()
    nominal = env._nominal_q.numpy()
    a = torch.full((env.num_worlds, 16), 0.3)
    a[:, 12:] = torch.tensor([1.0, 0.0, 1.0, 0.25])
    starts = 0
    for _ in range(12):
        first = env.buf.ep_time.numpy() < 0.5 * env.control_dt
        env.step(a)
        target = env.buf.target.numpy()
        assert (a[:, :12] == 0.3).all()  # the caller's actions, untouched
        np.testing.assert_allclose(env.buf.magnet.numpy(), np.tile([1.0, 0.0, 1.0, 0.25], (3, 1)))
        done = env.done.numpy()
        for w in range(env.num_worlds):
            if done[w]:
                continue  # the reset put the targets back to the nominal pose
            if first[w]:
                np.testing.assert_allclose(target[w], nominal, atol=1e-6)
            else:
                np.testing.assert_allclose(target[w], nominal + 0.15, atol=1e-6)
        starts += int(first.sum())
    assert starts >= 2 * env.num_worlds  # the first episode and the one after a time-out
    with pytest.raises(ConfigError, match="settle_steps"):
        SimConfig(settle_steps=-1)


def test_evaluation_never_forces_a_release():
    from magwarp.config import ExplorationSettings
    from magwarp.errors import ConfigError
    from magwarp.evaluation.runner import EvalOptions, eval_env_config

    trained = dataclasses.replace(EnvConfig(), exploration=ExplorationSettings(0.5))
    cfg = eval_env_config(trained, EvalOptions(episodes=2), False, 90.0, 1.0)
    assert cfg.exploration.forced_release == 0.0
    with pytest.raises(ConfigError, match="forced_release"):
        ExplorationSettings(forced_release=1.5)


def test_swing_clearance_judges_a_low_swing_foot_as_touching_in_the_env_reward():
    """``env.reward.swing_clearance``: the env's R_g is the twin's R_g of the contact flags
    in which every swing-window foot at most 4 mm above the surface touches, step by step
    under random joint actions (some swing feet hover below 4 mm off the surface)."""
    from magwarp.kernels.reference.rewards import (
        TERM_INDEX,
        r_gait,
        swing_clearance_contact_ref,
    )

    from magwarp.config import RewardSettings

    reward = RewardSettings(swing_clearance=0.004)
    env = make_env(16, theta_deg=0.0, commands=CommandSettings(standing_fraction=0.0),
                   reward=reward)  # fmt: skip
    env.reset()
    params = reward.params()
    gen = torch.Generator().manual_seed(0)
    changed = 0
    for _ in range(round(0.8 / env.control_dt)):
        a = torch.rand(env.num_worlds, 16, generator=gen) * 1.2 - 0.6
        a[:, 12:] = 0.0
        env.step(a)
        live = env.done.numpy() == 0
        contact, gap = env.adhesion.contact.numpy(), env.adhesion.min_gap.numpy()
        phase, command = env.buf.phase.numpy(), env.buf.command.numpy()
        judged = swing_clearance_contact_ref(phase, command, contact, gap, 0.004)
        want = r_gait(phase, judged, command, params)
        got = env.terms.numpy()[:, TERM_INDEX["g"]]
        np.testing.assert_allclose(got[live], want[live], rtol=0, atol=1e-6)
        changed += int((judged != contact)[live].sum())
    assert changed > 0


def test_swing_clearance_out_of_range_is_a_config_error():
    from magwarp.config import RewardSettings

    with pytest.raises(ConfigError, match="swing_clearance"):
        make_env(1, reward=RewardSettings(swing_clearance=-0.001))


def test_swing_lift_steps_each_foot_past_the_liftoff_height_and_the_robot_stays():
    """``env.sim.swing_lift``: on the wall (with the gravity feed-forward, so that nominal
    joint actions hold the robot on three legs), the swing magnet off and no lift, no foot
    rises past the 3 mm lift-off height; with a 2 cm lift every foot does in its window
    (so its next touchdown draws again) and lands, and the robot stays on the wall."""
    peaks = {}
    for lift in (0.0, 0.02):
        sim = dataclasses.replace(SimConfig(), swing_lift=lift, gravity_feedforward=True)
        env = make_env(2, theta_deg=90.0, p_attach=1.0, sim=sim,
                       commands=CommandSettings(standing_fraction=0.0))  # fmt: skip
        env.reset()
        peak = np.zeros((2, 4))
        rearmed = np.zeros((2, 4), bool)
        done = np.zeros(2, bool)
        for _ in range(round(1.3 / env.control_dt)):
            a = hold_actions(env, 1.0)
            a[:, 12:] = 1.0 - torch.from_numpy(env.buf.swing.numpy().astype(np.float32))
            env.step(a)
            peak = np.maximum(peak, env.adhesion.min_gap.numpy())
            rearmed |= env.adhesion.armed.numpy() != 0
            done |= env.done.numpy() != 0
        assert not done.any()
        peaks[lift] = peak
        if lift > 0.0:
            assert rearmed.all()
            # a cycle later every foot but the one in its window again is held
            assert env.adhesion.attached.numpy().sum() >= 6
    assert peaks[0.0].max() < 2e-3
    assert peaks[0.02].min() > 3e-3


def test_touchdown_press_seats_the_landed_feet_flat_and_the_robot_stays():
    """``env.sim.touchdown_press``: the gait priors walk the robot on the wall (lift 2 cm,
    stride 6 cm, the feed-forward, the swing magnet off). Without the press some feet spend
    part of their first quarter-cycle of stance on their rim (not flush, less force); with
    a 1 cm press the landing leg pushes them flat: nearly all flush, more magnetic force,
    and the robot stays."""
    from magwarp.kernels.reference.observations import clock_fraction_f32

    stats = {}
    for press in (0.0, 0.01):
        sim = dataclasses.replace(SimConfig(), swing_lift=0.02, swing_stride=0.06,
                                  gravity_feedforward=True, touchdown_press=press)  # fmt: skip
        env = make_env(4, theta_deg=90.0, p_attach=1.0, sim=sim,
                       commands=CommandSettings(standing_fraction=0.0))  # fmt: skip
        env.reset()
        flush, force, done = [], [], np.zeros(4, bool)
        for _ in range(round(3.6 / env.control_dt)):
            a = hold_actions(env, 1.0)
            a[:, 12:] = 1.0 - torch.from_numpy(env.buf.swing.numpy().astype(np.float32))
            env.step(a)
            done |= env.done.numpy() != 0
            frac = clock_fraction_f32(env.buf.gait_time.numpy())  # (4, 4) legs' cycle fraction
            landed = (frac >= 0.25) & (frac < 0.5) & (env.adhesion.attached.numpy() != 0)
            flush.extend(env.adhesion.flush.numpy()[landed])
            force.extend(env.adhesion.force_n.numpy()[landed])
        assert not done.any()
        stats[press] = (np.mean(flush), np.mean(force), len(flush))
    assert min(n for _, _, n in stats.values()) > 100
    assert stats[0.01][0] >= 0.98 and stats[0.01][0] > stats[0.0][0] + 0.02, stats
    assert stats[0.01][1] > stats[0.0][1] + 10.0, stats


def test_with_the_touchdown_wait_no_swing_opens_while_another_foot_is_in_the_air():
    """``env.sim.swing_waits_for_touchdown``: a noisy walk of the swing priors on the wall
    (joint noise of std 0.1, which leaves swings short) never opens a leg's swing window
    while another foot is still in the air, and the clock does wait; without the rule it
    opens windows over feet in the air."""
    from magwarp.kernels.reference.gait import swing_window_f32

    opened_over_air = {}
    for wait in (False, True):
        sim = dataclasses.replace(SimConfig(), swing_lift=0.02, swing_stride=0.06,
                                  gravity_feedforward=True, swing_waits_for_touchdown=wait)
        env = make_env(8, theta_deg=90.0, p_attach=1.0, sim=sim,
                       commands=CommandSettings(standing_fraction=0.0))  # fmt: skip
        env.reset()
        g = torch.Generator().manual_seed(3)
        count, held, alive = 0, 0, np.ones(8, bool)
        for _ in range(round(2.4 / env.control_dt)):
            t_old = env.buf.gait_time.numpy().copy()
            a = hold_actions(env, 1.0)
            a[:, :12] += 0.1 * torch.randn(8, 12, generator=g)
            a[:, 12:] = 1.0 - torch.from_numpy(env.buf.swing.numpy().astype(np.float32))
            env.step(a)
            armed = env.adhesion.armed.numpy() != 0  # as the clock's advance saw it
            t = env.buf.gait_time.numpy()
            k = swing_window_f32(t)
            opens = (k != swing_window_f32(t_old)) & (t_old > 0.0) & (t > t_old) & alive
            others = armed.copy()
            others[np.arange(8), 3 - k] = False
            count += int((opens & others.any(axis=1)).sum())
            held += int(((t == t_old) & alive).sum())
            alive &= env.done.numpy() == 0
        opened_over_air[wait] = count
        if wait:
            assert held > 0
    assert opened_over_air[True] == 0
    assert opened_over_air[False] > 0


def test_swing_stride_walks_the_robot_on_the_wall_at_the_commanded_velocity():
    """``env.sim.swing_stride``: on the wall, nominal joint actions with the swing magnet
    off and a 2 cm lift step in place; with the stride as well the robot walks at the
    commanded heading-frame velocity and yaw rate (all within the cap), and stays."""
    commands = CommandSettings(vx=(0.1, 0.1), vy=(0.05, 0.05), wz=(0.2, 0.2),
                               standing_fraction=0.0)  # fmt: skip
    mean_vel = {}
    for stride in (0.0, 0.06):
        sim = dataclasses.replace(SimConfig(), swing_lift=0.02, swing_stride=stride,
                                  gravity_feedforward=True)  # fmt: skip
        env = make_env(2, theta_deg=90.0, p_attach=1.0, sim=sim, commands=commands)
        env.reset()
        vel, done = [], np.zeros(2, bool)
        for i in range(round(3.6 / env.control_dt)):
            a = hold_actions(env, 1.0)
            a[:, 12:] = 1.0 - torch.from_numpy(env.buf.swing.numpy().astype(np.float32))
            env.step(a)
            done |= env.done.numpy() != 0
            if i * env.control_dt >= 1.2:  # after the stride's one-period ramp
                lin, ang = env.buf.meas["base_lin_vel_h"], env.buf.meas["base_ang_vel_h"]
                vel.append(np.concatenate([lin.numpy()[:, :2], ang.numpy()[:, 2:]], axis=1))
        assert not done.any()
        mean_vel[stride] = np.mean(vel, axis=0)  # (2, 3): vx, vy, wz
    assert np.abs(mean_vel[0.0]).max() < 0.03
    np.testing.assert_allclose(mean_vel[0.06], [[0.1, 0.05, 0.2]] * 2, atol=0.04)


def test_stride_relative_posture_penalty_measures_the_posture_about_the_stride():
    """``env.observations.stride_relative``: R_jp is alpha |q - q_nominal - dq_stride|^2,
    dq_stride the twin's stride of the next step at the step's end (gait and episode time
    after the step), step by step on the wall while the stride walks the robot."""
    from magwarp.kernels.reference.gait import stride_targets_ref
    from magwarp.kernels.reference.rewards import TERM_INDEX, r_joint_pos

    from magwarp.config import ObservationSettings
    from magwarp.control.kinematics import LegKinematics

    sim = dataclasses.replace(SimConfig(), swing_lift=0.02, swing_stride=0.06,
                              gravity_feedforward=True)  # fmt: skip
    env = make_env(3, theta_deg=90.0, p_attach=1.0, sim=sim,
                   commands=CommandSettings(standing_fraction=0.0),
                   observations=ObservationSettings(stride_relative=True))  # fmt: skip
    hip, foot, side, dims = LegKinematics.from_params(env.robot).stride_geometry()
    params = env.cfg.reward.params()
    q_nom = env.rl.nominal_q
    settle = (sim.settle_steps - 0.5) * env.control_dt
    env.reset()
    moved = 0.0
    for _ in range(60):
        a = hold_actions(env, 1.0)
        a[:, 12:] = 1.0 - torch.from_numpy(env.buf.swing.numpy().astype(np.float32))
        env.step(a)
        live = env.done.numpy() == 0
        q, command = env.buf.meas["q"].numpy(), env.buf.command.numpy()
        dq = stride_targets_ref(env.buf.gait_time.numpy(), command, env.buf.ep_time.numpy(),
                                settle, hip, foot, side, dims, 0.06,
                                np.zeros_like(q))  # fmt: skip
        want = r_joint_pos(q - dq, q_nom, command, params)
        got = env.terms.numpy()[:, TERM_INDEX["jp"]]
        np.testing.assert_allclose(got[live], want[live], rtol=1e-4, atol=1e-6)
        moved = max(moved, float(np.abs(dq).max()))
    assert moved > 0.05  # the stride moved the reference, not only the nominal pose


def test_swing_stride_out_of_range_is_a_config_error():
    with pytest.raises(ConfigError, match="swing_stride"):
        SimConfig(swing_stride=0.3)


def test_swing_lift_out_of_range_is_a_config_error():
    with pytest.raises(ConfigError, match="swing_lift"):
        SimConfig(swing_lift=0.2)


def _wall_curriculum(**kw):
    from magwarp.config import CurriculumSettings

    return CurriculumSettings(flat_end=0, theta_ramp=1, p_start=10, p_ramp=1, **kw)


def test_prob_attach_range_draws_each_world_its_own_probability_and_its_failures_follow():
    env = make_env(64, theta_deg=0.0, p_attach_range=(0.0, 1.0), curriculum=_wall_curriculum())
    assert (env.buf.prob_attach.numpy() == 1.0).all()  # before p_start: the schedule's
    env.set_iteration(10)
    env.reset()
    p = env.buf.prob_attach.numpy().copy()
    assert ((p >= 0.0) & (p <= 1.0)).all() and len(np.unique(p)) > 50
    assert env.p_attach == pytest.approx(0.5)
    run(env, hold_actions(env, 1.0), 0.2)
    failed = env.adhesion.failed_count.numpy().sum(axis=1)
    # four draws per world at the reset: the unlikely worlds fail far more often
    assert failed[p < 0.25].mean() > 2.0 and failed[p > 0.75].mean() < 1.0
    env.set_iteration(11)  # a new iteration keeps each world's draw until its reset
    np.testing.assert_array_equal(env.buf.prob_attach.numpy(), p)


def test_prob_attach_range_is_off_without_probabilistic_adhesion_and_when_pinned():
    def env_at(iteration, **kw):
        cfg = EnvConfig(
            num_worlds=16, theta_deg=0.0, p_attach_range=(0.0, 0.5),
            commands=CommandSettings(standing_fraction=1.0),
            randomization=RandomizationSettings(enabled=False), curriculum=_wall_curriculum(**kw),
        )  # fmt: skip
        return ClimbEnv(cfg, iteration=iteration)

    assert (env_at(20, probabilistic=False).buf.prob_attach.numpy() == 1.0).all()
    env = env_at(20)
    assert env.buf.prob_attach.numpy().max() <= 0.5
    env.set_conditions(p_attach=0.85, seed=3)  # what magwarp eval does
    env.reset()
    np.testing.assert_allclose(env.buf.prob_attach.numpy(), 0.85, atol=1e-7)
    assert env.p_attach == pytest.approx(0.85)


def test_evaluation_turns_the_prob_attach_range_off_and_bad_ranges_are_config_errors():
    from magwarp.evaluation.runner import EvalOptions, eval_env_config

    trained = dataclasses.replace(EnvConfig(), p_attach_range=(0.7, 1.0))
    cfg = eval_env_config(trained, EvalOptions(episodes=2), False, 90.0, 1.0)
    assert cfg.p_attach_range is None
    for bad in ((0.9, 0.8), (-0.1, 0.5), (0.5, 1.2)):
        with pytest.raises(ConfigError, match="p_attach_range"):
            make_env(1, p_attach_range=bad)
