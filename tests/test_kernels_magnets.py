"""Magnet training aids (forced release, held target, held swing): the Warp kernels
against their NumPy twins (random inputs, CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.magnets import forced_release, hold_for_support, hold_swing_for_support
from magwarp.kernels.reference.magnets import (
    clock_swing_f32,
    forced_release_ref,
    hold_for_support_ref,
    hold_swing_for_support_ref,
)
from magwarp.kernels.reference.observations import GAIT_PERIOD, gait_phase, in_swing
from magwarp.kernels.reference.rewards import RewardParams, r_foot_height, r_gait, swing_mask

wp.config.quiet = True


def _kernel(magnet, ep_time, lead, command, forced):
    W = len(ep_time)
    out = wp.zeros((W, 4), dtype=wp.float32, device="cpu")
    forced_release(
        wp.array(magnet, dtype=wp.float32, device="cpu"),
        wp.array(ep_time, dtype=wp.float32, device="cpu"),
        lead,
        wp.array(command, dtype=wp.vec3, device="cpu"),
        wp.array(forced, dtype=wp.int32, device="cpu"),
        out,
    )
    return out.numpy()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forced_release_matches_its_twin_on_random_inputs(seed):
    rng = np.random.default_rng(seed)
    W = 257
    magnet = rng.uniform(-1.0, 2.0, (W, 4)).astype(np.float32)
    ep_time = rng.uniform(0.0, 30.0, W).astype(np.float32)
    # window boundaries exactly (multiples of T/4) and just off them
    ep_time[:8] = np.float32(GAIT_PERIOD / 4) * np.arange(8, dtype=np.float32)
    ep_time[8:16] = np.nextafter(ep_time[:8], np.float32(np.inf))
    command = rng.uniform(-0.3, 0.3, (W, 3)).astype(np.float32)
    command[rng.random(W) < 0.2] = 0.0  # standing
    forced = (rng.random(W) < 0.6).astype(np.int32)
    got = _kernel(magnet, ep_time, 0.02, command, forced)
    want = forced_release_ref(magnet, ep_time, 0.02, command, forced)
    np.testing.assert_array_equal(got, want)
    # the twin's meaning: forced, walking, in the clock's swing window -> 0; else unchanged
    swing = clock_swing_f32(ep_time + np.float32(0.02))
    walking = np.any(command != 0.0, axis=1)
    off = swing & (forced != 0)[:, None] & walking[:, None]
    assert off.any() and (~off).any()
    np.testing.assert_array_equal(want[off], 0.0)
    np.testing.assert_array_equal(want[~off], magnet[~off])


def test_clock_swing_f32_is_the_clocks_swing_window():
    t = np.random.default_rng(3).uniform(0.0, 20.0, 500)
    t = t[np.abs(np.mod(t, GAIT_PERIOD / 4) - GAIT_PERIOD / 8) < GAIT_PERIOD / 8 - 1e-4]
    np.testing.assert_array_equal(clock_swing_f32(t), in_swing(gait_phase(t)).astype(bool))
    # exactly one leg swings at a time; FL first (0 - 0.3 s)
    assert (clock_swing_f32(t).sum(axis=1) == 1).all()
    assert clock_swing_f32(np.array([0.1])).tolist() == [[False, False, False, True]]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("min_support", [3, 2])
def test_hold_for_support_matches_its_twin_on_random_inputs(seed, min_support):
    rng = np.random.default_rng(seed)
    W = 300
    target = (rng.random((W, 4)) < 0.75).astype(np.float32)
    support = (rng.random((W, 4)) < 0.8).astype(np.int32) * rng.integers(1, 3, (W, 4))
    want = hold_for_support_ref(target, support, min_support)
    tw = wp.array(target, dtype=wp.float32, device="cpu")
    out = wp.zeros((W, 4), dtype=wp.float32, device="cpu")
    hold_for_support(tw, wp.array(support, dtype=wp.int32, device="cpu"), out, min_support)
    np.testing.assert_array_equal(out.numpy(), want)
    # in place gives the same
    hold_for_support(tw, wp.array(support, dtype=wp.int32, device="cpu"), tw, min_support)
    np.testing.assert_array_equal(tw.numpy(), want)
    # the twin's meaning: ON stays ON; an OFF turns ON iff fewer than min_support others hold
    others = (support != 0).sum(1, keepdims=True) - (support != 0)
    flipped = (target == 0.0) & (want == 1.0)
    np.testing.assert_array_equal(flipped, (target == 0.0) & (others < min_support))
    np.testing.assert_array_equal(want[target == 1.0], 1.0)
    assert flipped.any() and ((target == 0.0) & (want == 0.0)).any()


def test_hold_for_support_keeps_the_swing_leg_on_when_a_stance_foot_failed():
    target = np.array([[1, 1, 1, 0]] * 3, dtype=np.float32)  # FL swings
    support = np.array([[1, 1, 1, 0], [1, 0, 1, 1], [1, 1, 1, 1]], dtype=np.int32)
    want = hold_for_support_ref(target, support)
    assert want.tolist() == [[1, 1, 1, 0], [1, 1, 1, 1], [1, 1, 1, 0]]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("min_support", [3, 2])
def test_hold_swing_for_support_matches_its_twin_on_random_inputs(seed, min_support):
    rng = np.random.default_rng(seed)
    W = 300
    phase = rng.uniform(-20.0, 20.0, (W, 4)).astype(np.float32)
    support = (rng.random((W, 4)) < 0.8).astype(np.int32) * rng.integers(1, 3, (W, 4))
    want = hold_swing_for_support_ref(phase, support, min_support)
    pw = wp.array(phase, dtype=wp.float32, device="cpu")
    out = wp.zeros((W, 4), dtype=wp.float32, device="cpu")
    sw = wp.array(support, dtype=wp.int32, device="cpu")
    hold_swing_for_support(pw, sw, out, min_support)
    np.testing.assert_array_equal(out.numpy(), want)
    hold_swing_for_support(pw, sw, pw, min_support)  # in place gives the same
    np.testing.assert_array_equal(pw.numpy(), want)
    # the meaning, through the reward's own swing test: a swing leg leaves its window iff
    # fewer than min_support of the others hold; stance legs and the rest are untouched
    params = RewardParams.default()
    walk = np.tile(np.float32([0.3, 0.0, 0.0]), (W, 1))
    swing = swing_mask(phase, walk, params)
    others = (support != 0).sum(1, keepdims=True) - (support != 0)
    held = swing & (others < min_support)
    np.testing.assert_array_equal(swing_mask(want, walk, params), swing & ~held)
    np.testing.assert_array_equal(want[~held], phase[~held])
    assert held.any() and (swing & ~held).any()


def test_hold_swing_keeps_the_swing_leg_down_in_the_gait_terms_when_a_stance_foot_failed():
    half = np.float32(0.25 * np.pi)  # mid-window
    phase = np.array([[np.pi, 1.5 * np.pi, 0.5 * np.pi + 0.1, half]] * 2, dtype=np.float32)
    support = np.array([[1, 0, 1, 1], [1, 1, 1, 0]], dtype=np.int32)  # FR failed / FL itself
    held = hold_swing_for_support_ref(phase, support)
    params = RewardParams.default()
    walk = np.tile(np.float32([0.3, 0.0, 0.0]), (2, 1))
    foot_z = np.zeros((2, 4), dtype=np.float32)  # every foot down
    contact = np.ones((2, 4), dtype=np.int32)
    # FL swings with FR unattached: judged as stance, so its feet-down contact earns R_g
    assert swing_mask(held, walk, params).tolist() == [[False] * 4, [False, False, False, True]]
    assert r_gait(held, contact, walk, params)[0] == 4 * params.g_scale
    assert r_gait(phase, contact, walk, params)[0] == 2 * params.g_scale
    assert r_foot_height(held, foot_z, walk, params)[0] == np.float32(params.fh_scale)
    # FL's own failed draw does not hold FL: it must step to draw again
    np.testing.assert_array_equal(held[1], phase[1])
