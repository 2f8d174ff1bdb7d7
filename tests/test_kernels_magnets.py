"""Forced magnet release: the Warp kernel against its NumPy twin (random inputs, CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.magnets import forced_release, hold_for_support
from magwarp.kernels.reference.magnets import (
    clock_swing_f32,
    forced_release_ref,
    hold_for_support_ref,
)
from magwarp.kernels.reference.observations import GAIT_PERIOD, gait_phase, in_swing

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
