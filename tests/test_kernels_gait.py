"""The gait time (kernels.gait): the Warp kernel against its NumPy twin on random inputs,
and what it does to the clock (CPU)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.gait import advance_gait_time
from magwarp.kernels.reference.gait import advance_gait_time_ref, failed_draw, swing_window_f32
from magwarp.kernels.reference.magnets import clock_swing_f32

wp.config.quiet = True

DT = 0.02
RR, FR, RL, FL = range(4)


def _kernel(t, draw_ok, armed, failed_first, dt=DT):
    g = wp.array(np.asarray(t, dtype=np.float32), dtype=wp.float32, device="cpu")
    advance_gait_time(g, dt, wp.array(draw_ok, dtype=wp.int32, device="cpu"),
                      wp.array(armed, dtype=wp.int32, device="cpu"), failed_first)  # fmt: skip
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
