"""Observation layout, clock, noise, filter and histories: Warp kernels vs NumPy twins."""

from __future__ import annotations

import os

import numpy as np
import pytest
import warp as wp
from magwarp.kernels import observations as K
from magwarp.kernels.reference import observations as R

DEV = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")  # cuda:0 on a GPU host
ALPHA = R.FILTER_ALPHA


def _wp(a: np.ndarray, dtype=wp.float32) -> wp.array:
    return wp.array(np.ascontiguousarray(a), dtype=dtype, device=DEV)


def _inputs(rng: np.random.Generator, w: int, h: int) -> dict[str, np.ndarray]:
    g = rng.normal(size=(w, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return {
        "q": rng.uniform(-1.5, 1.5, (w, 12)),
        "qd": rng.uniform(-10, 10, (w, 12)),
        "target_hist": rng.uniform(-1.5, 1.5, (w, 2, 12)),
        "q_hist": rng.uniform(-1.5, 1.5, (w, h, 12)),
        "qd_hist": rng.uniform(-10, 10, (w, h, 12)),
        "gravity_b": g,
        "ang_vel_b": rng.uniform(-3, 3, (w, 3)),
        "foot_pos_b": rng.uniform(-0.3, 0.3, (w, 4, 3)),
        "ep_time": rng.uniform(0.0, 20.0, w),
        "command": rng.uniform(-0.5, 0.5, (w, 3)),
    }


_VEC3 = ("gravity_b", "ang_vel_b", "command")


def _to_wp(inp: dict[str, np.ndarray]) -> dict[str, wp.array]:
    out = {}
    for k, v in inp.items():
        if k in _VEC3 or k == "foot_pos_b":
            out[k] = _wp(v.astype(np.float32), wp.vec3)
        else:
            out[k] = _wp(v.astype(np.float32))
    return out


def _f32(inp: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: v.astype(np.float32) for k, v in inp.items()}


# ----------------------------------------------------------------------------- layout


def test_layout_sizes_offsets():
    lay = R.observation_layout(3)
    p, a = lay.proprio, lay.actor
    assert p.names == (
        "q", "qd", "target_hist", "q_hist", "qd_hist", "gravity_b", "ang_vel_b",
        "foot_pos_b", "clock", "command",
    )  # fmt: skip
    assert a.names[:8] == p.names[:8] and a.names[8] == "estimator" and a.names[9:] == p.names[8:]
    offsets = {"q": 0, "qd": 12, "target_hist": 24, "q_hist": 48, "qd_hist": 84,
               "gravity_b": 120, "ang_vel_b": 123, "foot_pos_b": 126, "clock": 138,
               "command": 146}  # fmt: skip
    assert {n: p.offset(n) for n in p.names} == offsets
    assert p.size == lay.proprio_size == 149
    assert a.size == lay.actor_size == 160
    assert a.offset("estimator") == lay.estimator_offset == 138
    assert a.offset("clock") == 149 and a.offset("command") == 157
    assert lay.n_noise == 12 + 12 + 36 + 36 + 3 + 3 + 12
    assert p.noisy_blocks == {"q": 0.1, "qd": 0.5, "q_hist": 0.1, "qd_hist": 0.5,
                              "gravity_b": 0.05, "ang_vel_b": 0.1, "foot_pos_b": 0.015}  # fmt: skip
    assert set(a.filtered_blocks) == set(p.names) - {"clock", "command"}
    m = p.filtered_mask()
    assert m[:138].all() and not m[138:].any()
    assert R.observation_layout(5).proprio_size == 149 + 2 * 12 * 2


def test_layout_hash_stable_and_sensitive():
    lay = R.observation_layout()
    # pinned: change it only together with a deliberate layout change (checkpoints carry it)
    assert lay.hash() == "b955c8ff622d5b5a"
    R.observation_layout.cache_clear()
    assert R.observation_layout(3).hash() == lay.hash()
    hashes = {R.observation_layout(h).hash() for h in (1, 2, 3, 4)}
    assert len(hashes) == 4
    assert R.observation_layout(3, alpha=0.5).hash() != lay.hash()
    assert len(lay.hash()) == 16 and int(lay.hash(), 16) >= 0


def test_insert_estimator():
    lay = R.observation_layout()
    prop = np.arange(lay.proprio_size, dtype=float)[None].repeat(2, 0)
    est = -np.arange(1, 12, dtype=float)[None].repeat(2, 0)
    act = lay.insert_estimator(prop, est)
    assert act.shape == (2, lay.actor_size)
    np.testing.assert_array_equal(act[:, lay.actor.slice("estimator")], est)
    np.testing.assert_array_equal(
        act[:, lay.actor.slice("clock")], prop[:, lay.proprio.slice("clock")]
    )
    np.testing.assert_array_equal(act[:, lay.actor.slice("q")], prop[:, lay.proprio.slice("q")])


# ----------------------------------------------------------------------------- clock


def test_clock_hand_values():
    c0 = R.clock_obs(R.gait_phase(0.0))[0]
    # phi = pi/2, pi, 3pi/2, 2pi
    np.testing.assert_allclose(c0, [1, 0, 0, -1, -1, 0, 0, 1], atol=1e-12)
    c3 = R.clock_obs(R.gait_phase(0.3))[0]
    # phi = pi, 3pi/2, 2pi, 5pi/2
    np.testing.assert_allclose(c3, [0, -1, -1, 0, 0, 1, 1, 0], atol=1e-12)

    t = _wp(np.array([0.0, 0.3], np.float32))
    ph = wp.zeros((2, 4), dtype=wp.float32, device=DEV)
    sw = wp.zeros((2, 4), dtype=wp.int32, device=DEV)
    K.gait_clock(t, ph, sw)
    clock = R.clock_obs(ph.numpy().astype(np.float64))
    np.testing.assert_allclose(clock[0], c0, atol=1e-6)
    np.testing.assert_allclose(clock[1], c3, atol=1e-6)


def test_swing_window_is_a_crawl():
    t = (np.arange(12000) + 0.5) * (1.2 / 12000)  # one period, avoiding boundaries
    sw = R.in_swing(R.gait_phase(t))
    assert (sw.sum(axis=1) == 1).all()  # exactly one leg at a time
    np.testing.assert_allclose(sw.mean(axis=0), 0.25, atol=1e-3)
    # order of swings from t = 0: FL (3), RL (2), FR (1), RR (0), each for T/4 = 0.3 s
    leg = sw.argmax(axis=1)
    for k, expected in enumerate((3, 2, 1, 0)):
        assert (leg[(t > 0.3 * k) & (t < 0.3 * (k + 1))] == expected).all()


def test_gait_clock_kernel_vs_twin(rng):
    t = rng.uniform(0, 30, 500).astype(np.float32)
    ph = wp.zeros((500, 4), dtype=wp.float32, device=DEV)
    sw = wp.zeros((500, 4), dtype=wp.int32, device=DEV)
    K.gait_clock(_wp(t), ph, sw)
    ref = R.gait_phase(t.astype(np.float64))
    got = ph.numpy().astype(np.float64)
    assert ((got >= 0) & (got < 2 * np.pi + 1e-6)).all()
    np.testing.assert_allclose(R.clock_obs(got), R.clock_obs(ref), atol=2e-5)
    wrapped = R.wrap_phase(ref)
    away = (
        np.minimum(np.abs(wrapped - 0.5 * np.pi), np.minimum(wrapped, 2 * np.pi - wrapped)) > 1e-4
    )
    np.testing.assert_array_equal(sw.numpy()[away].astype(bool), R.in_swing(ref)[away])


# ----------------------------------------------------------------------------- histories


def test_push_and_reset_history_hand():
    buf = np.arange(2 * 3 * 12, dtype=np.float32).reshape(2, 3, 12)
    new = np.full((2, 12), -1.0, np.float32)
    b = _wp(buf)
    K.push_history(b, _wp(new))
    exp = R.push_history(buf, new)
    np.testing.assert_array_equal(exp[:, 0], new)
    np.testing.assert_array_equal(exp[:, 1:], buf[:, :2])
    np.testing.assert_array_equal(b.numpy(), exp)
    val = np.full((2, 12), 7.0, np.float32)
    mask = np.array([0, 1], np.int32)
    K.reset_history(_wp(mask, wp.int32), b, _wp(val))
    exp2 = R.reset_history(mask, exp, val)
    np.testing.assert_array_equal(exp2[0], exp[0])
    assert (exp2[1] == 7.0).all()
    np.testing.assert_array_equal(b.numpy(), exp2)


# ----------------------------------------------------------------------------- assembly


class _Runner:
    """Runs the Warp kernel and the twin side by side over several steps."""

    def __init__(self, w: int, h: int = 3):
        self.lay = R.observation_layout(h)
        self.consts = K.ObservationConstants.create(self.lay, DEV)
        self.w = w
        p = self.lay.proprio_size
        self.filt_wp = wp.zeros((w, p), dtype=wp.float32, device=DEV)
        self.obs_wp = wp.zeros((w, p), dtype=wp.float32, device=DEV)
        self.filt_np = np.zeros((w, p))

    def step(self, inp, noise_u, noise_scale, ori_bias, reset):
        a = _to_wp(inp)
        K.assemble_observations(
            self.consts, a["q"], a["qd"], a["target_hist"], a["q_hist"], a["qd_hist"],
            a["gravity_b"], a["ang_vel_b"], a["foot_pos_b"], a["ep_time"], a["command"],
            _wp(noise_u.astype(np.float32)), _wp(noise_scale.astype(np.float32)),
            _wp(ori_bias.astype(np.float32), wp.vec3), self.filt_wp,
            _wp(reset.astype(np.int32), wp.int32), self.obs_wp,
        )  # fmt: skip
        f = _f32(inp)
        obs, self.filt_np = R.assemble_observations(
            self.lay, f["q"], f["qd"], f["target_hist"], f["q_hist"], f["qd_hist"],
            f["gravity_b"], f["ang_vel_b"], f["foot_pos_b"], f["ep_time"], f["command"],
            noise_u.astype(np.float32), noise_scale.astype(np.float32),
            ori_bias.astype(np.float32), self.filt_np, reset,
        )  # fmt: skip
        return self.obs_wp.numpy(), obs


def test_assemble_kernel_vs_twin_many_steps(rng):
    w, h = 300, 3
    run = _Runner(w, h)
    noise_scale = rng.uniform(0.0, 2.0, w)
    ori_bias = rng.uniform(-0.05, 0.05, (w, 3))
    inp = _inputs(rng, w, h)
    qh_wp, qh_np = _wp(inp["q_hist"].astype(np.float32)), inp["q_hist"].astype(np.float32)
    for step in range(15):
        reset = np.ones(w, np.int32) if step == 0 else (rng.uniform(size=w) < 0.1).astype(np.int32)
        fresh = _inputs(rng, w, h)
        inp = {k: (fresh[k] if k != "q_hist" else qh_np) for k in fresh}
        noise_u = rng.uniform(size=(w, run.lay.n_noise))
        got, exp = run.step(inp, noise_u, noise_scale, ori_bias, reset)
        np.testing.assert_allclose(got, exp, atol=2e-5, rtol=1e-5)
        np.testing.assert_allclose(run.filt_wp.numpy(), got, atol=0)
        # the kernel's history shift, with resets, against the twin's
        q_new = inp["q"].astype(np.float32)
        K.reset_history(_wp(reset, wp.int32), qh_wp, _wp(q_new))
        K.push_history(qh_wp, _wp(q_new))
        qh_np = R.push_history(R.reset_history(reset, qh_np, q_new), q_new)
        np.testing.assert_array_equal(qh_wp.numpy(), qh_np)
    # the filter did something: a world without a reset differs from its raw observation
    assert np.abs(got - R.raw_observation(run.lay, **_f32(inp))).max() > 0.1


def test_foot_pos_flat_layout_accepted(rng):
    w = 8
    lay = R.observation_layout()
    consts = K.ObservationConstants.create(lay, DEV)
    inp = _inputs(rng, w, 3)
    a = _to_wp(inp)
    outs = []
    for fp in (a["foot_pos_b"], _wp(inp["foot_pos_b"].reshape(w, 12).astype(np.float32))):
        obs = wp.zeros((w, lay.proprio_size), dtype=wp.float32, device=DEV)
        filt = wp.zeros_like(obs)
        K.assemble_observations(
            consts, a["q"], a["qd"], a["target_hist"], a["q_hist"], a["qd_hist"],
            a["gravity_b"], a["ang_vel_b"], fp, a["ep_time"], a["command"],
            wp.zeros((w, lay.n_noise), dtype=wp.float32, device=DEV),
            wp.zeros(w, dtype=wp.float32, device=DEV), wp.zeros(w, dtype=wp.vec3, device=DEV),
            filt, wp.ones(w, dtype=wp.int32, device=DEV), obs,
        )  # fmt: skip
        outs.append(obs.numpy())
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_allclose(
        outs[0][:, lay.proprio.slice("foot_pos_b")], inp["foot_pos_b"].reshape(w, 12), atol=1e-6
    )


def test_noise_within_bounds_and_present(rng):
    w = 400
    run = _Runner(w)
    lay = run.lay
    inp = _inputs(rng, w, 3)
    scale = np.full(w, 1.0)
    clean = R.raw_observation(lay, **_f32(inp))
    noise_u = rng.uniform(size=(w, lay.n_noise))
    got, _ = run.step(inp, noise_u, scale, np.zeros((w, 3)), np.ones(w, np.int32))
    dev = np.abs(got - clean)
    for name, amp in lay.proprio.noisy_blocks.items():
        if name == "gravity_b":
            continue
        d = dev[:, lay.proprio.slice(name)]
        assert d.max() <= amp * (1 + 1e-4) + 1e-5, name
        assert d.max() > 0.95 * amp, name  # noise is really applied at full amplitude
    g = got[:, lay.proprio.slice("gravity_b")]
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-5)
    # adding p (|p| <= 0.05 sqrt 3) to a unit vector tilts it by at most asin(|p|)
    cosang = np.sum(g * inp["gravity_b"].astype(np.float32), axis=1)
    tilt = np.arccos(np.clip(cosang, -1, 1))
    assert tilt.max() < np.arcsin(0.05 * np.sqrt(3)) + 1e-3
    assert tilt.max() > 0.03  # the direction really is perturbed
    for name in ("target_hist", "clock", "command"):
        assert dev[:, lay.proprio.slice(name)].max() < 2e-5, name
    # half the scale, half the deviation (gravity is renormalised, hence not linear)
    run2 = _Runner(w)
    got2, _ = run2.step(inp, noise_u, 0.5 * scale, np.zeros((w, 3)), np.ones(w, np.int32))
    lin = np.ones(lay.proprio_size, bool)
    lin[lay.proprio.slice("gravity_b")] = False
    np.testing.assert_allclose((got2 - clean)[:, lin], 0.5 * (got - clean)[:, lin], atol=1e-4)


def test_zero_noise_scale_gives_exact_filtered_signal(rng):
    w, h = 64, 3
    run = _Runner(w, h)
    lay = run.lay
    expected = None
    for step in range(6):
        inp = _inputs(rng, w, h)
        reset = np.full(w, int(step == 0), np.int32)
        noise_u = rng.uniform(size=(w, lay.n_noise))
        got, _ = run.step(inp, noise_u, np.zeros(w), np.zeros((w, 3)), reset)
        # independent construction of the clean vector
        raw = np.concatenate(
            [inp["q"], inp["qd"], inp["target_hist"].reshape(w, 24), inp["q_hist"].reshape(w, -1),
             inp["qd_hist"].reshape(w, -1), inp["gravity_b"], inp["ang_vel_b"],
             inp["foot_pos_b"].reshape(w, 12),
             R.clock_obs(R.gait_phase(inp["ep_time"].astype(np.float32).astype(np.float64))),
             inp["command"]], axis=1,
        )  # fmt: skip
        if expected is None:
            expected = raw
        else:
            expected = np.concatenate(
                [(1 - ALPHA) * expected[:, :138] + ALPHA * raw[:, :138], raw[:, 138:]], axis=1
            )
        np.testing.assert_allclose(got, expected, atol=3e-5)


def test_filter_step_response():
    w = 4
    run = _Runner(w)
    lay = run.lay
    zeros = {k: np.zeros_like(v) for k, v in _inputs(np.random.default_rng(0), w, 3).items()}
    zeros["gravity_b"][:] = (0.0, 0.0, -1.0)
    ones = {k: np.ones_like(v) for k, v in zeros.items()}
    ones["gravity_b"][:] = (0.0, 0.0, -1.0)
    ones["ep_time"][:] = 0.0
    noise = np.zeros((w, lay.n_noise))
    run.step(zeros, noise, np.zeros(w), np.zeros((w, 3)), np.ones(w, np.int32))
    no_reset = np.zeros(w, np.int32)
    for n in range(1, 8):
        got, exp = run.step(ones, noise, np.zeros(w), np.zeros((w, 3)), no_reset)
        target = 1.0 - (1.0 - ALPHA) ** n
        for name in ("q", "qd", "target_hist", "q_hist", "qd_hist", "ang_vel_b", "foot_pos_b"):
            np.testing.assert_allclose(got[:, lay.proprio.slice(name)], target, atol=1e-6)
        np.testing.assert_allclose(got[:, lay.proprio.slice("command")], 1.0, atol=0)
        np.testing.assert_allclose(exp, got, atol=1e-6)
    # a reset sets the filter to the raw value at once
    got, _ = run.step(zeros, noise, np.zeros(w), np.zeros((w, 3)), np.ones(w, np.int32))
    np.testing.assert_allclose(got[:, :120], 0.0, atol=0)


def test_gravity_bias_tilts_direction():
    w = 3
    run = _Runner(w)
    lay = run.lay
    inp = {k: np.zeros_like(v) for k, v in _inputs(np.random.default_rng(0), w, 3).items()}
    inp["gravity_b"][:] = (0.0, 0.0, -1.0)
    bias = np.array([[0.05, 0.0, 0.0], [0.0, -0.05, 0.0], [0.0, 0.0, 0.05]])
    got, exp = run.step(inp, np.zeros((w, lay.n_noise)), np.zeros(w), bias, np.ones(w, np.int32))
    g = got[:, lay.proprio.slice("gravity_b")]
    n = np.hypot(1.0, 0.05)
    np.testing.assert_allclose(g[0], [0.05 / n, 0, -1 / n], atol=1e-6)
    np.testing.assert_allclose(g[1], [0, -0.05 / n, -1 / n], atol=1e-6)
    np.testing.assert_allclose(g[2], [0, 0, -1], atol=1e-6)  # along g: no tilt
    np.testing.assert_allclose(exp, got, atol=1e-6)


def test_shape_checks():
    lay = R.observation_layout(3)
    consts = K.ObservationConstants.create(lay, DEV)
    w = 2
    z = lambda *s: wp.zeros(s, dtype=wp.float32, device=DEV)  # noqa: E731
    v = lambda *s: wp.zeros(s, dtype=wp.vec3, device=DEV)  # noqa: E731
    with pytest.raises(ValueError):
        K.assemble_observations(
            consts, z(w, 12), z(w, 12), z(w, 2, 12), z(w, 2, 12), z(w, 2, 12), v(w), v(w),
            v(w, 4), z(w), v(w), z(w, lay.n_noise), z(w), v(w), z(w, lay.proprio_size),
            wp.zeros(w, dtype=wp.int32, device=DEV), z(w, lay.proprio_size),
        )  # fmt: skip
