"""Per-episode domain randomization: Warp kernel vs NumPy twin, ranges, mask, nominal values."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
import warp as wp
from magwarp.kernels import randomization as K
from magwarp.kernels.reference import randomization as R

DEV = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")  # cuda:0 on a GPU host
DT = 2.5e-3
FIELDS = ("kp", "kd", "friction", "noise_scale", "delay_steps", "ankle_kp", "ankle_kd", "ori_bias")


def _alloc(w: int, fill: float = -9.0) -> dict[str, wp.array]:
    out = {}
    for f in FIELDS:
        if f == "delay_steps":
            out[f] = wp.full(w, -9, dtype=wp.int32, device=DEV)
        elif f == "ori_bias":
            out[f] = wp.full(w, wp.vec3(fill, fill, fill), dtype=wp.vec3, device=DEV)
        else:
            out[f] = wp.full(w, fill, dtype=wp.float32, device=DEV)
    return out


def _run(u: np.ndarray, mask: np.ndarray, ranges: R.RandomizationRanges, dt: float = DT):
    w = u.shape[0]
    arrs = _alloc(w)
    K.sample_domain(
        wp.array(u.astype(np.float32), dtype=wp.float32, device=DEV),
        wp.array(mask.astype(np.int32), dtype=wp.int32, device=DEV),
        ranges,
        dt,
        **arrs,
    )
    before = R.DomainSample(
        *(np.full(w, -9.0, np.float32) for _ in range(4)),
        np.full(w, -9, np.int32),
        np.full(w, -9.0, np.float32),
        np.full(w, -9.0, np.float32),
        np.full((w, 3), -9.0, np.float32),
    )
    ref = R.sample_domain(u, mask, ranges, dt, before)
    return {f: a.numpy() for f, a in arrs.items()}, ref


def test_kernel_vs_twin_and_ranges(rng):
    w = 500
    u = rng.uniform(size=(w, R.DOMAIN_UNIFORMS))
    mask = (rng.uniform(size=w) < 0.6).astype(np.int32)
    r = R.RandomizationRanges(noise_scale=(0.5, 1.5))
    got, ref = _run(u, mask, r)
    for f in FIELDS:
        # atol: float32 cancellation in lo + (hi - lo) u near 0 (ori_bias), FMA on CUDA
        np.testing.assert_allclose(got[f], getattr(ref, f), rtol=2e-6, atol=1e-8, err_msg=f)
    m = mask != 0
    for f, rng_ in (("kp", r.kp_scale), ("kd", r.kd_scale), ("friction", r.friction),
                    ("noise_scale", r.noise_scale), ("ankle_kp", r.ankle_kp),
                    ("ankle_kd", r.ankle_kd), ("ori_bias", r.ori_bias)):  # fmt: skip
        v = got[f][m]
        assert v.min() >= rng_[0] and v.max() <= rng_[1], f
        # the draws cover the range (not stuck at one value)
        assert v.max() - v.min() > 0.9 * (rng_[1] - rng_[0]), f
    # hand-checked draw: u = 0.25 -> kp 0.45, friction 0.35, ankle_kd 0.00075
    np.testing.assert_allclose(got["kp"][m], 0.4 + 0.2 * u[m, R.COL_KP], rtol=1e-6)
    u1 = np.full((1, R.DOMAIN_UNIFORMS), 0.25)
    g1, _ = _run(u1, np.ones(1), r)
    np.testing.assert_allclose([g1["kp"][0], g1["friction"][0], g1["ankle_kd"][0]],
                               [0.45, 0.35, 0.00075], rtol=1e-6)  # fmt: skip


def test_mask_respected(rng):
    w = 300
    u = rng.uniform(size=(w, R.DOMAIN_UNIFORMS))
    mask = (rng.uniform(size=w) < 0.5).astype(np.int32)
    got, _ = _run(u, mask, R.RandomizationRanges())
    off = mask == 0
    for f in FIELDS:
        assert (got[f][off] == -9).all(), f
        assert (got[f][~off] != -9).all(), f


def test_disabled_gives_nominal(rng):
    w = 50
    u = rng.uniform(size=(w, R.DOMAIN_UNIFORMS))
    r = R.RandomizationRanges(enabled=False)
    got, ref = _run(u, np.ones(w, np.int32), r)
    np.testing.assert_allclose(got["kp"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(got["kd"], 0.15, rtol=1e-6)
    np.testing.assert_allclose(got["friction"], 0.4, rtol=1e-6)
    np.testing.assert_allclose(got["noise_scale"], 1.0, rtol=1e-6)
    np.testing.assert_allclose(got["ankle_kp"], 0.05, rtol=1e-6)
    np.testing.assert_allclose(got["ankle_kd"], 0.001, rtol=1e-6)
    assert (got["delay_steps"] == 0).all() and (got["ori_bias"] == 0).all()
    nom = R.nominal_domain(w, R.RandomizationRanges(), DT)
    for f in FIELDS:
        np.testing.assert_allclose(got[f], getattr(nom, f), rtol=1e-6, err_msg=f)
        np.testing.assert_allclose(getattr(ref, f), getattr(nom, f), rtol=1e-6, err_msg=f)


def test_delay_rounding_to_physics_steps(rng):
    w = 2000
    u = rng.uniform(size=(w, R.DOMAIN_UNIFORMS))
    got, ref = _run(u, np.ones(w, np.int32), R.RandomizationRanges(), DT)
    d = got["delay_steps"]
    assert set(np.unique(d).tolist()) == {0, 1, 2, 3}
    np.testing.assert_array_equal(d, ref.delay_steps)
    delay_s = 0.008 * u[:, R.COL_DELAY]
    assert (np.abs(d * DT - delay_s) <= 0.5 * DT + 1e-7).all()
    # 0 steps for delay < 1.25 ms: 1.25/8 of the draws
    assert abs((d == 0).mean() - 1.25 / 8) < 0.03
    np.testing.assert_array_equal(
        R.delay_to_steps([0.0, 0.00124, 0.00126, 0.008], DT), [0, 0, 1, 3]
    )
    np.testing.assert_array_equal(R.delay_to_steps([0.0049, 0.0051], 5e-3), [1, 1])


def test_ranges_validation():
    with pytest.raises(ValueError):
        R.RandomizationRanges(friction=(0.5, 0.3))
    with pytest.raises(ValueError):
        R.RandomizationRanges(action_delay_s=(-0.001, 0.008))
    assert replace(R.RandomizationRanges(), enabled=False).friction == (0.3, 0.5)
