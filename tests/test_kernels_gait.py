"""The gait time (kernels.gait): the Warp kernel against its NumPy twin on random inputs,
and what it does to the clock (CPU)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.gait import advance_gait_time, stride_targets, swing_lift_targets
from magwarp.kernels.reference.gait import (
    advance_gait_time_ref,
    failed_draw,
    leg_ik,
    lift_profile_ref,
    stride_offset_ref,
    stride_targets_ref,
    swing_lift_targets_ref,
    swing_window_f32,
)
from magwarp.kernels.reference.magnets import clock_swing_f32

wp.config.quiet = True

DT = 0.02
RR, FR, RL, FL = range(4)


def _kernel(t, draw_ok, armed, failed_first, dt=DT, wait_touchdown=False):
    g = wp.array(np.asarray(t, dtype=np.float32), dtype=wp.float32, device="cpu")
    advance_gait_time(g, dt, wp.array(draw_ok, dtype=wp.int32, device="cpu"),
                      wp.array(armed, dtype=wp.int32, device="cpu"), failed_first,
                      wait_touchdown=wait_touchdown)  # fmt: skip
    return g.numpy()


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("failed_first", [False, True])
def test_advance_gait_time_matches_its_twin_on_random_inputs(seed, failed_first):
    rng = np.random.default_rng(seed)
    W = 1500
    # times on the control grid (window edges included), off it, and episode starts
    t = np.concatenate([rng.integers(0, 500, W // 3) * np.float32(DT),
                        rng.uniform(0.0, 12.0, W // 3), np.zeros(W - 2 * (W // 3))])  # fmt: skip
    t = t.astype(np.float32)
    draw_ok = (rng.random((W, 4)) < 0.7).astype(np.int32)
    armed = (rng.random((W, 4)) < 0.5).astype(np.int32)
    dt = float(rng.choice([DT, 0.013]))
    got = _kernel(t, draw_ok, armed, failed_first, dt)
    want = advance_gait_time_ref(t, dt, draw_ok, armed, failed_first)
    np.testing.assert_array_equal(got, want)
    plain = t + np.float32(dt)
    jumped = got != plain
    if not failed_first:
        assert not jumped.any()
        return
    assert jumped.sum() > 50
    # every jump lands in the window of a failed foot, whole quarter-cycles ahead
    failed = failed_draw(draw_ok, armed)
    legs = 3 - swing_window_f32(got[jumped])
    assert failed[jumped, legs].all()
    quarters = (got[jumped] - plain[jumped]) / np.float32(0.3)
    np.testing.assert_allclose(quarters, np.round(quarters), atol=1e-3)
    assert set(np.round(quarters).astype(int)) <= {1, 2, 3}


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("failed_first", [False, True])
def test_the_touchdown_wait_matches_its_twin_and_holds_only_for_a_foot_in_the_air(
    seed, failed_first
):
    rng = np.random.default_rng(seed)
    W = 1500
    # a third of the worlds one step before a window's end, where the wait can act
    edge = rng.integers(1, 40, W // 3) * np.float32(0.3) - np.float32(0.5 * DT)
    t = np.concatenate([edge, rng.uniform(0.0, 12.0, W // 3),
                        np.zeros(W - 2 * (W // 3))]).astype(np.float32)  # fmt: skip
    draw_ok = (rng.random((W, 4)) < 0.7).astype(np.int32)
    armed = (rng.random((W, 4)) < 0.3).astype(np.int32)
    got = _kernel(t, draw_ok, armed, failed_first, DT, wait_touchdown=True)
    want = advance_gait_time_ref(t, DT, draw_ok, armed, failed_first, wait_touchdown=True)
    np.testing.assert_array_equal(got, want)
    held = got == t
    assert held.sum() > 100
    assert not held[t == 0.0].any()  # an episode's start never waits
    # each held world was about to open a window while another foot was in the air
    free = advance_gait_time_ref(t, DT, draw_ok, armed, failed_first)
    opening = 3 - swing_window_f32(free[held])
    others = armed[held].astype(bool)
    others[np.arange(held.sum()), opening] = False
    assert others.any(axis=1).all()
    # and every world that advanced did so as without the wait
    np.testing.assert_array_equal(got[~held], free[~held])


def test_the_clock_holds_at_a_window_end_until_the_foot_in_the_air_lands():
    """FL swings in the first window; it is still in the air at the window's end, so RL's
    window does not open: the gait time stays until FL touches down, then goes on."""
    draw_ok, armed = np.ones((1, 4), np.int32), np.zeros((1, 4), np.int32)
    t = np.zeros(1, dtype=np.float32)
    times = []
    for k in range(40):
        armed[0, FL] = 1 if 1 <= k < 25 else 0  # lifted at step 1, lands at step 25
        t = _kernel(t, draw_ok, armed, True, wait_touchdown=True)
        times.append(float(t[0]))
    times = np.array(times, dtype=np.float32)
    window = swing_window_f32(times)  # window 0 is FL's swing, window 1 RL's
    assert (window[:25] == 0).all()  # held in FL's window while FL is up
    held = times[14]
    assert held < 0.3 and (times[14:25] == held).all()
    assert window[25] == 1 and times[25] == pytest.approx(held + DT)  # it lands: RL's opens
    assert np.diff(times[25:]).min() == pytest.approx(DT, abs=1e-5)


def _walk(draw_ok, armed, steps, failed_first=True, on_step=None):
    """Gait times of one world over ``steps`` control steps from an episode start."""
    t = np.zeros(1, dtype=np.float32)
    times = []
    for k in range(steps):
        t = _kernel(t, draw_ok, armed, failed_first)
        times.append(float(t[0]))
        if on_step is not None:
            on_step(k, t, draw_ok, armed)
    return np.array(times, dtype=np.float32)


def test_without_failures_or_without_the_option_the_gait_time_is_the_episode_time_bit_for_bit():
    ep = np.zeros(1, dtype=np.float32)
    want = []
    for _ in range(130):
        ep = ep + np.float32(DT)  # the env's _advance_time, in float32
        want.append(ep[0])
    ok, placed = np.ones((1, 4), np.int32), np.zeros((1, 4), np.int32)
    np.testing.assert_array_equal(_walk(ok, placed, 130), np.float32(want))
    one_failed = np.array([[1, 0, 1, 1]], np.int32)
    np.testing.assert_array_equal(_walk(one_failed, placed, 130, failed_first=False),
                                  np.float32(want))  # fmt: skip


def test_a_failed_placement_swings_first_and_the_gait_goes_on_once_it_holds():
    """FR's reset draw failed: the first step jumps to FR's window (FL's comes first on the
    paper's clock); once FR has lifted and drawn again, the order is the clock's again."""
    draw_ok = np.array([[1, 0, 1, 1]], np.int32)
    armed = np.zeros((1, 4), np.int32)

    def fr_steps(k, t, draw_ok, armed):
        if clock_swing_f32(t)[0, FR]:
            armed[0, FR] = 1  # lifted past the lift-off height
        elif armed[0, FR]:
            draw_ok[0, FR], armed[0, FR] = 1, 0  # touched down again and held

    times = _walk(draw_ok, armed, 60, on_step=fr_steps)
    swing = clock_swing_f32(times)
    assert swing[0, FR] and times[0] == pytest.approx(0.62)
    order = [int(np.argmax(s)) for s in swing if s.any()]
    changes = [order[0]] + [b for a, b in itertools.pairwise(order) if b != a]
    assert changes == [FR, RR, FL, RL]
    assert np.diff(times).min() == pytest.approx(DT, abs=1e-5)  # no jump after the redraw


def test_the_swinging_foot_failed_or_a_failure_mid_window_does_not_cut_a_swing():
    # FL's own draw failed: FL swings first anyway, no jump
    fl_failed = np.array([[1, 1, 1, 0]], np.int32)
    np.testing.assert_allclose(_walk(fl_failed, np.zeros((1, 4), np.int32), 1), [DT])
    # RR fails in the middle of FL's window: the jump waits for the window's end
    draw_ok, armed = np.ones((1, 4), np.int32), np.zeros((1, 4), np.int32)

    def rr_fails(k, t, draw_ok, armed):
        if k == 5:
            draw_ok[0, RR] = 0

    times = _walk(draw_ok, armed, 20, on_step=rr_fails)
    plain = np.cumsum(np.full(20, DT, np.float32), dtype=np.float32)
    first = int(np.argmax(times != plain))
    assert 0.3 <= plain[first] <= 0.3 + 1.01 * DT  # FL's window ran to its end
    assert clock_swing_f32(times[first:first + 1])[0, RR]  # then RR's, not RL's
    # a foot that has lifted since its failed draw (armed) is not a failed foot
    lifted = _walk(np.array([[0, 1, 1, 1]], np.int32), np.array([[1, 0, 0, 0]], np.int32), 1)
    np.testing.assert_allclose(lifted, [DT])


def _lift_kernel(t, command, ep_time, settle, dq, height, target, press=0.0):
    cpu = "cpu"
    out = wp.array(np.asarray(target, dtype=np.float32), dtype=wp.float32, device=cpu)
    swing_lift_targets(
        wp.array(np.asarray(t, dtype=np.float32), dtype=wp.float32, device=cpu),
        wp.array(np.asarray(command, dtype=np.float32), dtype=wp.vec3, device=cpu),
        wp.array(np.asarray(ep_time, dtype=np.float32), dtype=wp.float32, device=cpu),
        settle, wp.array(np.asarray(dq, dtype=np.float32), dtype=wp.float32, device=cpu),
        height, out, press=press,
    )  # fmt: skip
    return out.numpy()


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("pressed", [False, True], ids=["lift", "lift+press"])
def test_swing_lift_targets_matches_its_twin_on_random_inputs(seed, pressed):
    rng = np.random.default_rng(seed)
    W = 800
    t = rng.uniform(0.0, 12.0, W).astype(np.float32)
    command = rng.uniform(-0.3, 0.3, (W, 3)).astype(np.float32)
    command[rng.random(W) < 0.2] = 0.0
    ep_time = rng.uniform(0.0, 0.1, W).astype(np.float32)
    dq = rng.normal(0.0, 5.0, 12).astype(np.float32)
    target = rng.normal(0.0, 0.5, (W, 12)).astype(np.float32)
    height = float(rng.uniform(0.005, 0.04))
    press = 0.0
    if pressed:  # a press alone or with a lift
        height = float(rng.choice([0.0, height]))
        press = float(rng.uniform(0.002, 0.02))
    got = _lift_kernel(t, command, ep_time, 0.01, dq, height, target, press=press)
    want = swing_lift_targets_ref(t, command, ep_time, 0.01, dq, height, target, press=press)
    np.testing.assert_allclose(got, want, atol=1e-5)
    moved = np.abs(got - target).reshape(W, 4, 3).max(axis=2) > 1e-7  # (W, 4)
    # one leg lifts at a time; a press also holds the leg that landed last: two at most
    assert moved.sum(axis=1).max() == (2 if pressed else 1)
    # only moving worlds past the settle time, and some do
    assert not moved[~np.any(command != 0.0, axis=1)].any()
    assert not moved[ep_time < 0.01].any()
    assert moved.sum() > W // 4


def test_touchdown_press_profile_reaches_its_depth_at_touchdown_and_lets_go_in_stance():
    frac = np.linspace(0.0, 0.999, 4000)
    z = lift_profile_ref(frac, 0.02, press=0.01)
    plain = lift_profile_ref(frac, 0.02)
    u = frac * 4.0
    # the first half of the swing is the plain bump; the second aims deeper
    np.testing.assert_allclose(z[u <= 0.5], plain[u <= 0.5])
    assert np.all(z[(u > 0.55) & (u < 1.0)] < plain[(u > 0.55) & (u < 1.0)])
    # continuous through the touchdown, at the full depth there, and 0 from mid-stance on
    edge = np.argmin(np.abs(u - 1.0))
    np.testing.assert_allclose(z[edge], -0.01, atol=1e-4)
    assert np.abs(np.diff(z)).max() < 1e-4
    assert np.all(z[(u > 1.0) & (u < 2.0)] < 0.0)
    np.testing.assert_array_equal(z[u >= 2.0], 0.0)


def test_swing_lift_raises_the_swing_ankle_by_the_height_at_mid_swing():
    from magwarp.control.kinematics import LegKinematics
    from magwarp.robot import load_params

    kin = LegKinematics.from_params(load_params())
    q_nom = kin.nominal_q.reshape(12).astype(np.float32)
    # mid-swing of each leg: leg l swings in window 3 - l of the 1.2 s cycle
    t = np.array([(3 - leg + 0.5) * 0.3 for leg in range(4)], dtype=np.float32)
    command = np.tile(np.array([0.1, 0.0, 0.0], dtype=np.float32), (4, 1))
    got = _lift_kernel(t, command, np.ones(4), 0.0, kin.lift_direction(), 0.02,
                       np.tile(q_nom, (4, 1)))  # fmt: skip
    for leg in range(4):
        rise = kin.fk(got[leg].reshape(4, 3)) - kin.fk(kin.nominal_q)
        np.testing.assert_allclose(rise[leg, 2], 0.02, atol=5e-4)
        assert np.abs(rise[leg, :2]).max() < 2e-3
        others = np.delete(np.arange(4), leg)
        np.testing.assert_allclose(rise[others], 0.0, atol=1e-6)


def _legs():
    from magwarp.control.kinematics import LegKinematics
    from magwarp.robot import load_params

    return LegKinematics.from_params(load_params())


def _stride_kernel(t, command, ep_time, settle, half_stride, target):
    cpu = "cpu"
    hip, foot, side, dims = _legs().stride_geometry()
    out = wp.array(np.asarray(target, dtype=np.float32), dtype=wp.float32, device=cpu)
    stride_targets(
        wp.array(np.asarray(t, dtype=np.float32), dtype=wp.float32, device=cpu),
        wp.array(np.asarray(command, dtype=np.float32), dtype=wp.vec3, device=cpu),
        wp.array(np.asarray(ep_time, dtype=np.float32), dtype=wp.float32, device=cpu),
        settle, wp.array(hip.astype(np.float32), dtype=wp.vec3, device=cpu),
        wp.array(foot.astype(np.float32), dtype=wp.vec3, device=cpu),
        wp.array(side.astype(np.float32), dtype=wp.float32, device=cpu), dims, half_stride, out,
    )  # fmt: skip
    return out.numpy()


def test_leg_ik_inverts_the_forward_kinematics_on_random_reachable_poses():
    kin = _legs()
    rng = np.random.default_rng(0)
    q = kin.nominal_q + rng.uniform(-0.4, 0.4, (500, 4, 3))
    p = kin.fk(q)
    back = leg_ik(p, kin.hip, kin.side, kin.offset, kin.thigh, kin.shank, kin.knee_sign)
    np.testing.assert_allclose(kin.fk(back), p, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stride_targets_matches_its_twin_on_random_inputs(seed):
    rng = np.random.default_rng(seed)
    W = 800
    t = rng.uniform(0.0, 12.0, W).astype(np.float32)
    command = (rng.uniform(-1.0, 1.0, (W, 3)) * [0.5, 0.3, 0.5]).astype(np.float32)
    command[rng.random(W) < 0.2] = 0.0
    ep_time = rng.uniform(0.0, 2.0, W).astype(np.float32)
    target = rng.normal(0.0, 0.5, (W, 12)).astype(np.float32)
    half = float(rng.uniform(0.02, 0.12))
    hip, foot, side, dims = _legs().stride_geometry()
    got = _stride_kernel(t, command, ep_time, 0.01, half, target)
    want = stride_targets_ref(t, command, ep_time, 0.01, hip, foot, side, dims, half, target)
    np.testing.assert_allclose(got, want, atol=2e-5)
    moved = np.abs(got - target).max(axis=1) > 1e-6
    assert not moved[~np.any(command != 0.0, axis=1)].any()
    assert not moved[ep_time < 0.01].any()
    assert moved.mean() > 0.5


def test_stride_moves_each_ankle_back_over_its_stance_by_the_commanded_distance():
    """Forward kinematics of the stride's targets: in the plane, each ankle sits at the
    twin's offset; over a stance it moves back by (v + wz x r) * 0.75 T (uncapped) or by
    twice the cap, and its height never changes."""
    kin = _legs()
    foot = kin.stride_geometry()[1]
    q_nom = np.tile(kin.nominal_q.reshape(12), (1, 1)).astype(np.float32)
    command = np.array([[0.1, 0.05, 0.2]], np.float32)
    steps = np.arange(0.0, 4.8, 0.02, dtype=np.float32)
    path = []
    for t in steps:
        got = _stride_kernel([t], command, [t + 1.3], 0.01, 0.15, q_nom)
        path.append(kin.fk(got.reshape(4, 3).astype(np.float64)))
    path = np.array(path)  # (steps, 4, 3)
    np.testing.assert_allclose(path[..., 2] - foot[None, :, 2], 0.0, atol=2e-5)
    want = stride_offset_ref(steps, np.repeat(command, len(steps), 0), steps + 1.3, 0.01, foot,
                             0.15)  # fmt: skip
    np.testing.assert_allclose(path[..., :2] - foot[None, :, :2], want, atol=2e-5)
    vel = np.stack([command[0, 0] - command[0, 2] * foot[:, 1],
                    command[0, 1] + command[0, 2] * foot[:, 0]], axis=-1)  # fmt: skip
    span = path[..., :2].max(axis=0) - path[..., :2].min(axis=0)
    np.testing.assert_allclose(span, np.abs(vel) * 0.75 * 1.2, rtol=2e-3, atol=1e-5)
    # capped: a fast command's stride is twice the cap, by norm
    fast = np.array([[0.5, 0.0, 0.0]], np.float32)
    capped = [kin.fk(_stride_kernel([t], fast, [t + 1.3], 0.01, 0.04, q_nom).reshape(4, 3)
                     .astype(np.float64)) for t in steps]  # fmt: skip
    span = np.ptp(np.array(capped)[..., 0], axis=0)
    np.testing.assert_allclose(span, 0.08, rtol=2e-3)
