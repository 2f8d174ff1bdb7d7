"""Velocity-command sampling: Warp kernel vs NumPy twin, ranges, standing fraction, mask."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
import warp as wp
from magwarp.kernels import commands as K
from magwarp.kernels.reference import commands as R

DEV = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")  # cuda:0 on a GPU host


def _run(u: np.ndarray, mask: np.ndarray, ranges: R.CommandRanges, init: float = 9.0):
    w = u.shape[0]
    cmd = wp.full(w, wp.vec3(init, init, init), dtype=wp.vec3, device=DEV)
    K.sample_commands(
        wp.array(u.astype(np.float32), dtype=wp.float32, device=DEV),
        wp.array(mask.astype(np.int32), dtype=wp.int32, device=DEV),
        ranges,
        cmd,
    )
    ref = R.sample_commands(u, mask, ranges, np.full((w, 3), init, np.float32))
    return cmd.numpy(), ref


def test_kernel_vs_twin_ranges_mask(rng):
    w = 600
    u = rng.uniform(size=(w, R.COMMAND_UNIFORMS))
    mask = (rng.uniform(size=w) < 0.7).astype(np.int32)
    r = R.CommandRanges()
    got, ref = _run(u, mask, r)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-7)
    m = mask != 0
    assert (got[~m] == 9.0).all()
    c = got[m]
    for k, (lo, hi) in enumerate((r.vx, r.vy, r.wz)):
        assert c[:, k].min() >= lo and c[:, k].max() <= hi
        assert c[:, k].max() - c[:, k].min() > 0.9 * (hi - lo)
    standing = u[m, 0] < r.standing_fraction
    assert (c[standing] == 0.0).all()
    assert (np.abs(c[~standing]).sum(axis=1) > 0).all()
    np.testing.assert_allclose(c[~standing, 1], -0.3 + 0.6 * u[m][~standing, 2], atol=1e-6)


def test_hand_values():
    u = np.array([[0.05, 0.0, 0.5, 0.75], [0.5, 0.0, 0.5, 0.75]])
    got, _ = _run(u, np.ones(2, np.int32), R.CommandRanges(standing_fraction=0.1))
    np.testing.assert_allclose(got[0], [0.0, 0.0, 0.0], atol=0)
    np.testing.assert_allclose(got[1], [-0.5, 0.0, 0.25], atol=1e-7)


def test_standing_fraction_statistics(rng):
    w = 4000
    u = rng.uniform(size=(w, R.COMMAND_UNIFORMS))
    for frac in (0.0, 0.1, 0.3):
        got, _ = _run(u, np.ones(w, np.int32), replace(R.CommandRanges(), standing_fraction=frac))
        stand = (got == 0.0).all(axis=1).mean()
        # binomial std at 4000 draws is <= 0.0073
        assert abs(stand - frac) < 0.025, (frac, stand)
    got, _ = _run(u, np.ones(w, np.int32), replace(R.CommandRanges(), standing_fraction=1.0))
    assert (got == 0.0).all()


def test_validation():
    with pytest.raises(ValueError):
        R.CommandRanges(standing_fraction=1.5)
    with pytest.raises(ValueError):
        R.CommandRanges(vx=(0.5, -0.5))
