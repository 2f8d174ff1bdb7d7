"""Curriculum schedules and per-world gravity: paper breakpoints, kernel vs twin, ablations."""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.curriculum import (
    broadcast_scalar,
    curriculum_values,
    draw_prob_attach,
    gravity_from_theta,
)
from magwarp.kernels.reference.curriculum import (
    CurriculumSchedule,
    adhesion_enabled,
    curriculum_phase,
    draw_prob_attach_ref,
    gravity_vector,
    kappa_schedule,
    prob_attach_schedule,
    smoothness_enabled,
    theta_schedule,
)

DEV = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")  # cuda:0 on a GPU host
S = CurriculumSchedule()
PI2 = math.pi / 2

# t: (theta, Prob_attach, kappa, adhesion on, smoothness on), from the paper's equations
BREAKPOINTS = {
    0: (0.0, 1.0, 1.0, 0, 0),
    1000: (0.0, 1.0, 1.0, 0, 1),
    1200: (0.0, 1.0, 1.0, 0, 1),
    1201: (PI2 / 20000, 1.0, 0.99975, 1, 1),
    11200: (PI2 / 2, 1.0, 0.99975**10000, 1, 1),
    21200: (PI2, 1.0, 0.99975**20000, 1, 1),
    28100: (PI2, 0.925, 0.99975**26900, 1, 1),
    35000: (PI2, 0.85, 0.99975**33800, 1, 1),
    40000: (PI2, 0.85, 0.99975**38800, 1, 1),
}


class Values:
    def __init__(self):
        self.it = wp.zeros(1, dtype=wp.int32, device=DEV)
        self.f = [wp.zeros(1, dtype=float, device=DEV) for _ in range(3)]
        self.i = [wp.zeros(1, dtype=wp.int32, device=DEV) for _ in range(2)]

    def __call__(self, t: int, s: CurriculumSchedule) -> tuple:
        self.it.fill_(t)
        curriculum_values(self.it, s, *self.f, *self.i)
        return tuple(a.numpy()[0].item() for a in self.f + self.i)


@pytest.mark.parametrize("t", list(BREAKPOINTS))
def test_breakpoints_twin_and_kernel(t):
    theta, p, kappa, adh, smooth = BREAKPOINTS[t]
    assert theta_schedule(t, S) == pytest.approx(theta, abs=1e-12)
    assert prob_attach_schedule(t, S) == pytest.approx(p, abs=1e-12)
    assert kappa_schedule(t, S) == pytest.approx(kappa, rel=1e-12)
    assert adhesion_enabled(t, S) == adh
    assert smoothness_enabled(t, S) == smooth
    got = Values()(t, S)
    assert got[0] == pytest.approx(theta, abs=2e-7)
    assert got[1] == pytest.approx(p, abs=1e-6)
    assert got[2] == pytest.approx(kappa, rel=2e-6)
    assert got[3:] == (adh, smooth)


def test_known_numbers():
    assert kappa_schedule(11200, S) == pytest.approx(0.08206, abs=1e-5)
    assert math.degrees(theta_schedule(11200, S)) == pytest.approx(45.0)
    assert curriculum_phase(np.array([0, 1200, 1201, 21200, 21201]), S).tolist() == [1, 1, 2, 2, 3]


def test_kernel_matches_twin_random():
    rng = np.random.default_rng(0)
    vals = Values()
    schedules = [
        S,
        dataclasses.replace(S, curriculum=False),
        dataclasses.replace(S, probabilistic=False),
        dataclasses.replace(S, flat_adhesion=True),
        CurriculumSchedule(flat_end=50, theta_ramp=300, p_start=350, p_ramp=200, p_final=0.8,
                           kappa_base=0.99, kappa_start=50, smooth_start=40),
    ]  # fmt: skip
    for s in schedules:
        ts = rng.integers(0, 45000, 60)
        twin = np.stack(
            [
                theta_schedule(ts, s),
                prob_attach_schedule(ts, s),
                kappa_schedule(ts, s),
                adhesion_enabled(ts, s),
                smoothness_enabled(ts, s),
            ],
            axis=1,
        )
        got = np.array([vals(int(t), s) for t in ts])
        np.testing.assert_allclose(got[:, :2], twin[:, :2], atol=2e-6)
        np.testing.assert_allclose(got[:, 2], twin[:, 2], rtol=2e-6, atol=1e-30)
        np.testing.assert_array_equal(got[:, 3:], twin[:, 3:])


def test_ablations():
    no_cur = dataclasses.replace(S, curriculum=False)
    t = np.array([0, 500, 1200, 21200, 28100, 40000])
    np.testing.assert_allclose(theta_schedule(t, no_cur), PI2)
    np.testing.assert_array_equal(adhesion_enabled(t, no_cur), 1)
    np.testing.assert_array_equal(smoothness_enabled(t, no_cur), 1)
    np.testing.assert_allclose(prob_attach_schedule(t, no_cur), prob_attach_schedule(t, S))
    np.testing.assert_allclose(kappa_schedule(t, no_cur), kappa_schedule(t, S))
    no_prob = dataclasses.replace(S, probabilistic=False)
    np.testing.assert_allclose(prob_attach_schedule(t, no_prob), 1.0)
    np.testing.assert_allclose(theta_schedule(t, no_prob), theta_schedule(t, S))
    assert Values()(0, no_cur)[0] == pytest.approx(PI2)
    assert Values()(35000, no_prob)[1] == 1.0


def test_gravity():
    g = 9.81
    np.testing.assert_allclose(gravity_vector(0.0), [0, 0, -g], atol=1e-12)
    np.testing.assert_allclose(gravity_vector(PI2), [-g, 0, 0], atol=1e-12)
    np.testing.assert_allclose(gravity_vector(math.pi), [0, 0, g], atol=1e-12)
    theta = np.array([0.0, PI2, math.pi, 0.3], np.float32)
    out = wp.array(np.full((5, 3), 7.0, np.float32), dtype=wp.vec3, device=DEV)  # W + global
    gravity_from_theta(wp.array(theta, dtype=float, device=DEV), out, g)
    got = out.numpy()
    np.testing.assert_allclose(got[:4], gravity_vector(theta.astype(np.float64), g), atol=2e-6)
    np.testing.assert_array_equal(got[4], [7.0, 7.0, 7.0])  # global entry untouched
    assert np.allclose(np.linalg.norm(got[:4], axis=1), g)


def test_broadcast_scalar():
    src = wp.array([0.625], dtype=float, device=DEV)
    dst = wp.zeros(7, dtype=float, device=DEV)
    broadcast_scalar(src, dst)
    np.testing.assert_array_equal(dst.numpy(), 0.625)
    srci = wp.array([3], dtype=wp.int32, device=DEV)
    dsti = wp.zeros(5, dtype=wp.int32, device=DEV)
    broadcast_scalar(srci, dsti)
    np.testing.assert_array_equal(dsti.numpy(), 3)


def test_flat_adhesion_turns_only_the_forces_on_in_phase_1():
    flat = dataclasses.replace(S, flat_adhesion=True)
    t = np.array([0, 500, 1200, 1201, 21200, 40000])
    np.testing.assert_array_equal(adhesion_enabled(t, flat), 1)
    np.testing.assert_array_equal(adhesion_enabled(t, S), [0, 0, 0, 1, 1, 1])
    for f in (theta_schedule, prob_attach_schedule, kappa_schedule, smoothness_enabled):
        np.testing.assert_allclose(f(t, flat), f(t, S))
    assert curriculum_phase(t, flat).tolist() == curriculum_phase(t, S).tolist()
    assert Values()(0, flat)[3] == 1 and Values()(0, S)[3] == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_draw_prob_attach_matches_twin_on_random_inputs(seed):
    rng = np.random.default_rng(seed)
    w = 257
    mask = (rng.random(w) < 0.4).astype(np.int32)
    u = rng.random(w).astype(np.float32)
    low, high = sorted(rng.random(2).astype(np.float32))
    before = rng.random(w).astype(np.float32)
    out = wp.array(before, dtype=float, device=DEV)
    draw_prob_attach(
        wp.array(mask, dtype=wp.int32, device=DEV),
        wp.array(u, dtype=float, device=DEV),
        wp.array([low, high], dtype=float, device=DEV),
        out,
    )
    want = draw_prob_attach_ref(mask, u, low, high, before)
    np.testing.assert_allclose(out.numpy(), want, rtol=0, atol=1e-7)
    got = out.numpy()
    np.testing.assert_array_equal(got[mask == 0], before[mask == 0])  # untouched
    assert ((got[mask != 0] >= low) & (got[mask != 0] <= high)).all()


def test_draw_prob_attach_with_equal_bounds_pins_every_flagged_world():
    mask = np.array([1, 0, 1, 1], np.int32)
    out = wp.array(np.full(4, 0.3, np.float32), dtype=float, device=DEV)
    draw_prob_attach(
        wp.array(mask, dtype=wp.int32, device=DEV),
        wp.array(np.array([0.1, 0.9, 0.5, 0.99], np.float32), dtype=float, device=DEV),
        wp.array([0.85, 0.85], dtype=float, device=DEV),
        out,
    )
    np.testing.assert_allclose(out.numpy(), [0.85, 0.3, 0.85, 0.85], atol=1e-7)
