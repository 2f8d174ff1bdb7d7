"""Per-slot RNG: range, determinism, independence of rows and calls, bit-exact twin."""

from __future__ import annotations

import os

import numpy as np
import warp as wp
from magwarp.kernels.random import seed_rng, seed_rng_ref, uniform_fill, uniform_fill_ref

DEV = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")  # cuda:0 on a GPU host


def draws(seed: int, n: int = 256, m: int = 8, calls: int = 3) -> list[np.ndarray]:
    state = wp.zeros(n, dtype=wp.uint32, device=DEV)
    out = wp.zeros((n, m), dtype=float, device=DEV)
    seed_rng(seed, state)
    res = []
    for _ in range(calls):
        uniform_fill(state, out)
        res.append(out.numpy().copy())
    return res


def test_range_and_mean():
    x = np.concatenate(draws(1, n=512, m=16, calls=2))
    assert x.min() >= 0.0 and x.max() < 1.0
    assert abs(x.mean() - 0.5) < 0.01
    assert abs(x.var() - 1.0 / 12.0) < 0.005


def test_determinism_and_freshness():
    a, b = draws(7), draws(7)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = draws(8)
    assert not np.array_equal(a[0], c[0])
    assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[1], a[2])
    rows = a[0]
    assert len({r.tobytes() for r in rows}) == rows.shape[0]  # different rows differ
    assert np.abs(np.corrcoef(rows[:, 0], rows[:, 1])[0, 1]) < 0.2


def test_twin_bit_exact():
    for seed in (0, 123, -5, 2**33 + 17):
        state = wp.zeros(100, dtype=wp.uint32, device=DEV)
        seed_rng(seed, state)
        ref_state = seed_rng_ref(seed, 100)
        np.testing.assert_array_equal(state.numpy(), ref_state)
        out = wp.zeros((100, 4), dtype=float, device=DEV)
        for _ in range(2):
            uniform_fill(state, out)
            ref_out, ref_state = uniform_fill_ref(ref_state, 4)
            np.testing.assert_array_equal(out.numpy(), ref_out)
            np.testing.assert_array_equal(state.numpy(), ref_state)
