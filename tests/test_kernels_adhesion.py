"""EPM adhesion model: Warp kernel vs NumPy twin, and hand-checked behaviour."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.adhesion import (
    AdhesionState,
    adhesion_reset,
    adhesion_step,
    gap_force_params_wp,
    gap_force_wp,
)
from magwarp.kernels.reference.adhesion import (
    ALIGN_BINARY,
    LAW_EXPONENTIAL,
    LAW_RELUCTANCE,
    MODE_IDEAL,
    RULE_HARDWARE,
    STATE_FIELDS,
    AdhesionConfig,
    adhesion_reset_ref,
    adhesion_step_ref,
    face_sample_points,
    gap_force,
    gap_force_exponential,
    new_adhesion_state_ref,
)

DEV = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")  # cuda:0 on a GPU host
R_FACE = 0.031  # face radius [m]
H_FACE = 0.013  # face plane below the foot body origin [m]
DT = 2.5e-3
INT_FIELDS = [n for n, t in STATE_FIELDS if t is np.int32]


def face_in_body(k: int = 9) -> tuple[np.ndarray, np.ndarray]:
    pts, w = face_sample_points(R_FACE, k)
    return pts + np.array([0.0, 0.0, -H_FACE]), w


def quat_y(theta: float) -> np.ndarray:
    return np.array([0.0, np.sin(theta / 2), 0.0, np.cos(theta / 2)])


def pose_on_rim(tilt: float, x: float = 0.0, y: float = 0.0, lift: float = 0.0) -> np.ndarray:
    """Foot pose tilted about y with its lowest rim point ``lift`` above z = 0."""
    z = R_FACE * np.sin(tilt) + H_FACE * np.cos(tilt) + lift
    return np.concatenate([[x, y, z], quat_y(tilt)])


class Scene:
    """W worlds x 4 feet, bodies shuffled (plus unused bodies), all inputs as Warp arrays."""

    def __init__(self, W: int, k: int = 9, seed: int = 0, com=None):
        rng = np.random.default_rng(seed)
        self.W = W
        self.B = 4 * W + 3
        self.foot_body = (rng.permutation(self.B)[: 4 * W]).reshape(W, 4).astype(np.int32)
        self.body_com = (
            rng.uniform(-0.005, 0.005, (self.B, 3)) if com is None else np.tile(com, (self.B, 1))
        )
        self.pts, self.w = face_in_body(k)
        self.normal = np.array([0.0, 0.0, -1.0])
        self.state = AdhesionState(W, DEV)
        self.ref = new_adhesion_state_ref(W)
        self.body_q = np.tile(pose_on_rim(0.0, lift=0.02), (self.B, 1))
        self.patches = np.zeros((0, 4))
        self.patch_world = np.zeros(0, np.int32)
        self.body_qd = rng.normal(0.0, 0.05, (self.B, 6))
        self.body_mass = rng.uniform(0.1, 0.3, self.B)

    def set_feet(self, q: np.ndarray) -> None:
        self.body_q[self.foot_body.reshape(-1)] = np.asarray(q).reshape(-1, 7)

    def step(
        self,
        cfg: AdhesionConfig,
        magnet=1.0,
        cprob=1.0,
        use_geo: int = 0,
        u=0.0,
        prob=1.0,
        enabled=1,
        body_f0=None,
        dt: float = DT,
        check_twin: bool = True,
    ) -> tuple[dict, np.ndarray]:
        W = self.W
        full = lambda v, dt_: np.broadcast_to(np.asarray(v, dt_), (W, 4)).copy()  # noqa: E731
        magnet, cprob, u = full(magnet, np.float32), full(cprob, np.float32), full(u, np.float32)
        prob = np.broadcast_to(np.asarray(prob, np.float32), (W,)).copy()
        enabled = np.broadcast_to(np.asarray(enabled, np.int32), (W,)).copy()
        bf0 = np.zeros((self.B, 6)) if body_f0 is None else body_f0
        body_f = wp.array(bf0.astype(np.float32), dtype=wp.spatial_vector, device=DEV)
        adhesion_step(
            self.state,
            cfg,
            wp.array(self.body_q.astype(np.float32), dtype=wp.transform, device=DEV),
            wp.array(self.body_com.astype(np.float32), dtype=wp.vec3, device=DEV),
            wp.array(self.foot_body, dtype=wp.int32, device=DEV),
            wp.array(self.pts.astype(np.float32), dtype=wp.vec3, device=DEV),
            wp.array(self.w.astype(np.float32), dtype=float, device=DEV),
            wp.vec3(*self.normal),
            wp.array(magnet, dtype=float, device=DEV),
            wp.array(cprob, dtype=float, device=DEV),
            use_geo,
            wp.array(u, dtype=float, device=DEV),
            wp.array(prob, dtype=float, device=DEV),
            wp.array(enabled, dtype=wp.int32, device=DEV),
            wp.array(self.patches.astype(np.float32), dtype=wp.vec4, device=DEV),
            wp.array(self.patch_world, dtype=wp.int32, device=DEV),
            dt,
            body_f,
            wp.array(self.body_qd.astype(np.float32), dtype=wp.spatial_vector, device=DEV),
            wp.array(self.body_mass.astype(np.float32), dtype=float, device=DEV),
        )
        got = self.state.numpy()
        bf = body_f.numpy().astype(np.float64)
        if check_twin:
            self.ref, bf_ref = adhesion_step_ref(
                self.ref, cfg, self.body_q, self.body_com, self.foot_body, self.pts, self.w,
                self.normal, magnet, cprob, use_geo, u, prob, enabled, self.patches,
                self.patch_world, dt, bf0, self.body_qd, self.body_mass,
            )  # fmt: skip
            compare(got, self.ref, bf, bf_ref)
        return got, bf


def compare(got: dict, ref: dict, bf: np.ndarray, bf_ref: np.ndarray) -> None:
    for name in INT_FIELDS:
        np.testing.assert_array_equal(got[name], ref[name], err_msg=name)
    for name in ("switch_timer", "low_contact_timer"):
        np.testing.assert_array_equal(got[name], ref[name], err_msg=name)
    np.testing.assert_allclose(got["force_n"], ref["force_n"], rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(got["min_gap"], ref["min_gap"], atol=2e-7)
    np.testing.assert_allclose(got["tilt"], ref["tilt"], atol=2e-4)
    np.testing.assert_allclose(bf[:, :3], bf_ref[:, :3], rtol=1e-4, atol=2e-3)
    np.testing.assert_allclose(bf[:, 3:], bf_ref[:, 3:], rtol=1e-4, atol=1e-4)


# ----------------------------------------------------------------------------- gap law


def test_gap_law_values():
    assert gap_force(0.0) == pytest.approx(697.0)
    assert gap_force(-1e-3) == pytest.approx(697.0)  # penetration clamps to F0
    assert gap_force(1e-3) / 697.0 == pytest.approx(0.07, abs=0.002)
    assert gap_force_exponential(1e-3) / 697.0 == pytest.approx(0.07, abs=0.002)
    assert gap_force_exponential(0.0) == pytest.approx(697.0)
    g = np.linspace(0.0, 5e-3, 200)
    assert isinstance(gap_force(0.001), float)
    assert np.all(np.diff(gap_force(g)) < 0)
    assert np.all(np.diff(gap_force_exponential(g)) < 0)


def test_gap_force_wp_matches_twin():
    g = np.random.default_rng(1).uniform(-1e-3, 5e-3, 300).astype(np.float32)
    out = wp.zeros(300, dtype=float, device=DEV)
    for law in (LAW_RELUCTANCE, LAW_EXPONENTIAL):
        gap_force_wp(wp.array(g, dtype=float, device=DEV), out, law=law)
        ref = gap_force(g) if law == LAW_RELUCTANCE else gap_force_exponential(g)
        np.testing.assert_allclose(out.numpy(), ref, rtol=1e-5)


@pytest.mark.parametrize("law", [LAW_RELUCTANCE, LAW_EXPONENTIAL])
def test_gap_law_tape_gradient(law):
    rng = np.random.default_rng(2)
    g_np = rng.uniform(0.05e-3, 3e-3, 16)
    params_np = np.array([697.0, 0.36e-3, 0.376e-3])
    gaps = wp.array(g_np.astype(np.float32), dtype=float, device=DEV, requires_grad=True)
    params = wp.array(params_np.astype(np.float32), dtype=float, device=DEV, requires_grad=True)
    out = wp.zeros(16, dtype=float, device=DEV, requires_grad=True)
    tape = wp.Tape()
    with tape:
        gap_force_params_wp(gaps, params, out, law=law)
    tape.backward(grads={out: wp.ones(16, dtype=float, device=DEV)})

    def f(g, p):
        if law == LAW_RELUCTANCE:
            return gap_force(g, p[0], p[1])
        return gap_force_exponential(g, p[0], p[2])

    eps = 1e-8
    fd_g = (f(g_np + eps, params_np) - f(g_np - eps, params_np)) / (2 * eps)
    np.testing.assert_allclose(gaps.grad.numpy(), fd_g, rtol=2e-3)
    fd_p = []
    for j, h in enumerate([1e-3, 1e-9, 1e-9]):
        dp = np.zeros(3)
        dp[j] = h
        fd_p.append(np.sum(f(g_np, params_np + dp) - f(g_np, params_np - dp)) / (2 * h))
    np.testing.assert_allclose(params.grad.numpy(), fd_p, rtol=2e-3, atol=1e-3)
    # the scalar-parameter wrapper has the same gap gradient
    gaps2 = wp.array(g_np.astype(np.float32), dtype=float, device=DEV, requires_grad=True)
    out2 = wp.zeros(16, dtype=float, device=DEV, requires_grad=True)
    tape2 = wp.Tape()
    with tape2:
        gap_force_wp(gaps2, out2, law=law)
    tape2.backward(grads={out2: wp.ones(16, dtype=float, device=DEV)})
    np.testing.assert_allclose(gaps2.grad.numpy(), fd_g, rtol=2e-3)


def test_face_sample_points():
    for k in (1, 4, 5, 8, 9):
        pts, w = face_sample_points(R_FACE, k)
        assert pts.shape == (k, 3) and w.shape == (k,)
        assert w.sum() == pytest.approx(1.0)
        assert np.all(pts[:, 2] == 0.0)
        assert np.all(np.linalg.norm(pts[:, :2], axis=1) < R_FACE)
        assert np.allclose(np.sum(w[:, None] * pts, axis=0), 0.0, atol=1e-12)
        if k > 1:  # second moments of the disc: E[x^2] = E[y^2] = R^2 / 4
            assert np.sum(w * pts[:, 0] ** 2) == pytest.approx(R_FACE**2 / 4)
            assert np.sum(w * pts[:, 1] ** 2) == pytest.approx(R_FACE**2 / 4)


# ------------------------------------------------------------------ kernel vs twin, random


def random_state(W: int, rng: np.random.Generator) -> dict:
    st = new_adhesion_state_ref(W)
    for name in ("epm_on", "epm_cmd", "draw_ok", "armed"):
        st[name] = rng.integers(0, 2, (W, 4)).astype(np.int32)
    st["failed_count"] = rng.integers(0, 5, (W, 4)).astype(np.int32)
    st["switch_timer"] = (rng.integers(0, 3, (W, 4)) * np.float32(DT)).astype(np.float32)
    st["low_contact_timer"] = (rng.integers(0, 10, (W, 4)) * np.float32(DT)).astype(np.float32)
    return st


CONFIGS = {
    "default": AdhesionConfig(),
    "exponential": AdhesionConfig(law=LAW_EXPONENTIAL),
    "binary": AdhesionConfig(alignment=ALIGN_BINARY),
    "ideal": AdhesionConfig(mode=MODE_IDEAL),
    "hardware": AdhesionConfig(epm_rule=RULE_HARDWARE),
    "approach_limit": AdhesionConfig(approach_limit=True),
    "approach_limit_free_contact": AdhesionConfig(
        approach_limit=True, approach_limit_in_contact=False
    ),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_kernel_matches_twin_random(name):
    cfg = CONFIGS[name]
    rng = np.random.default_rng(10 + list(CONFIGS).index(name))
    W = 300
    sc = Scene(W, k=9, seed=3)
    init = random_state(W, rng)
    sc.state.assign(init)
    sc.ref = {k: v.copy() for k, v in init.items()}
    sc.patches = np.array([[-0.02, -0.05, 0.01, 0.05], [0.005, -0.01, 0.2, 0.0]])
    sc.patch_world = np.array([-1, 7], np.int32)
    # per-foot random walk of height (lowest rim point), tilt, yaw and xy
    lift = rng.uniform(-0.2e-3, 5e-3, (W, 4))
    tilt = rng.uniform(0.0, np.radians(4.0), (W, 4))
    yaw = rng.uniform(-np.pi, np.pi, (W, 4))
    xy = rng.uniform(-0.05, 0.05, (W, 4, 2))
    for _ in range(25):
        lift = np.clip(lift + rng.normal(0.0, 1.2e-3, (W, 4)), -0.3e-3, 6e-3)
        tilt = np.clip(tilt + rng.normal(0.0, np.radians(0.3), (W, 4)), 0.0, np.radians(5.0))
        xy = xy + rng.normal(0.0, 0.004, (W, 4, 2))
        q = np.zeros((W, 4, 7))
        for w in range(W):
            for i in range(4):
                p = pose_on_rim(tilt[w, i], *xy[w, i], lift=lift[w, i])
                qz = np.array([0.0, 0.0, np.sin(yaw[w, i] / 2), np.cos(yaw[w, i] / 2)])
                # yaw about world z after the tilt: q = qz * qy
                x1, y1, z1, w1 = qz
                x2, y2, z2, w2 = p[3:]
                p[3:] = [
                    w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                    w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                    w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                    w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                ]
                q[w, i] = p
        sc.set_feet(q)
        bf0 = rng.normal(0.0, 1.0, (sc.B, 6))
        got, _ = sc.step(
            cfg,
            magnet=rng.uniform(0, 1, (W, 4)) ** 0.5,
            cprob=rng.uniform(0, 1, (W, 4)) ** 0.5,
            use_geo=int(rng.integers(0, 2)),
            u=rng.uniform(0, 1, (W, 4)),
            prob=rng.choice([0.0, 0.5, 0.85, 1.0], W),
            enabled=rng.integers(0, 2, W) | (rng.uniform(size=W) < 0.7),
            body_f0=bf0,
        )
    # the walk must have exercised the machine
    assert got["touchdown_event"].sum() > 0 and got["attached"].sum() > 0
    assert got["force_n"].max() > 100.0


def test_reset_matches_twin():
    rng = np.random.default_rng(5)
    W = 200
    st = AdhesionState(W, DEV)
    init = random_state(W, rng)
    init["failed_event"] = rng.integers(0, 2, (W, 4)).astype(np.int32)
    st.assign(init)
    mask = rng.integers(0, 2, W).astype(np.int32)
    adhesion_reset(st, wp.array(mask, dtype=wp.int32, device=DEV))
    ref = adhesion_reset_ref(init, mask)
    got = st.numpy()
    for name in AdhesionState.FIELDS:
        np.testing.assert_array_equal(got[name], ref[name], err_msg=name)
    assert np.all(got["armed"][mask == 1] == 1) and np.all(got["epm_on"][mask == 1] == 0)
    np.testing.assert_array_equal(got["failed_count"][mask == 0], init["failed_count"][mask == 0])


def test_fresh_state():
    st = AdhesionState(3, DEV).numpy()
    for name in AdhesionState.FIELDS:
        expect = 1 if name == "armed" else 0
        assert np.all(st[name] == expect), name


# ----------------------------------------------------------------------- hand-checked cases


def attached_scene(W: int = 1, k: int = 9) -> Scene:
    """Feet marked attached (EPM on, draw ok, not armed) without stepping."""
    sc = Scene(W, k=k)
    init = new_adhesion_state_ref(W)
    for n in ("epm_on", "epm_cmd", "draw_ok"):
        init[n][:] = 1
    init["armed"][:] = 0
    sc.state.assign(init)
    sc.ref = init
    return sc


def test_flat_foot_1mm_gap_keeps_7_percent():
    sc = attached_scene()
    sc.set_feet(np.tile(pose_on_rim(0.0, lift=1e-3), (4, 1)))
    got, bf = sc.step(AdhesionConfig())
    assert np.all(got["contact"] == 0) and np.all(got["attached"] == 1)
    np.testing.assert_allclose(got["force_n"], 697.0 * 0.0701, rtol=0.01)
    for b in sc.foot_body[0]:
        assert bf[b, 2] == pytest.approx(-got["force_n"][0, 0], rel=1e-5)


def test_tilt_sweep_smooth_monotone():
    tilts = np.radians(np.linspace(0.0, 5.0, 501))  # 0.01 deg steps
    W = len(tilts)
    sc = attached_scene(W)
    sc.set_feet(np.stack([np.tile(pose_on_rim(t), (4, 1)) for t in tilts]))
    got, _ = sc.step(AdhesionConfig())
    f = got["force_n"][:, 0].astype(np.float64)
    assert f[0] == pytest.approx(697.0, rel=1e-5)
    d = np.diff(f)
    assert np.all(d < 0)
    # no jump: successive decrements change gradually (also across the flush threshold)
    assert np.all(np.abs(d[1:] / d[:-1] - 1.0) < 0.1)
    flush = got["flush"][:, 0]
    assert flush[0] == 1 and flush[-1] == 0 and np.all(np.diff(flush) <= 0)
    np.testing.assert_allclose(got["tilt"][:, 0], tilts, atol=2e-5)
    # documented retention at 1 degree (K = 9): 22.1 % of F0
    assert f[100] / 697.0 == pytest.approx(0.2207, abs=0.002)
    assert np.all(got["contact"][:, 0] == 1)


def test_binary_alignment_and_ideal_mode():
    tilts = np.radians([0.0, 0.3, 1.0, 3.0])
    lifts = [0.0, 0.0, 0.0, 1e-3]
    q = np.stack(
        [np.tile(pose_on_rim(t, lift=h), (4, 1)) for t, h in zip(tilts, lifts, strict=True)]
    )
    sc = attached_scene(4)
    sc.set_feet(q)
    got, _ = sc.step(AdhesionConfig(alignment=ALIGN_BINARY))
    np.testing.assert_allclose(got["force_n"][:, 0], [697.0, 697.0, 0.0, 0.0], atol=1e-3)
    sc = attached_scene(4)
    sc.set_feet(q)
    got, _ = sc.step(AdhesionConfig(mode=MODE_IDEAL))
    # ideal: F0 whenever any point is within contact_tol, regardless of tilt and gap
    np.testing.assert_allclose(got["force_n"][:, 0], [697.0, 697.0, 697.0, 0.0], atol=1e-3)


def test_patch_gives_zero_force_and_torque():
    sc = attached_scene(2)
    sc.set_feet(np.tile(pose_on_rim(0.0, x=0.5), (2, 4, 1)))
    sc.patches = np.array([[0.4, -1.0, 0.6, 1.0], [0.5, -1.0, 0.6, 1.0]])
    sc.patch_world = np.array([0, 1], np.int32)  # world 0: fully covered; world 1: half
    got, bf = sc.step(AdhesionConfig())
    assert np.all(got["force_n"][0] == 0.0)
    assert np.all(bf[sc.foot_body[0]] == 0.0)
    # world 1: the half x >= 0.5 is non-ferromagnetic -> less force, nonzero pitch torque
    assert 0.2 * 697.0 < got["force_n"][1, 0] < 0.8 * 697.0
    assert np.all(np.abs(bf[sc.foot_body[1], 4]) > 1.0)


def test_torque_single_off_centre_point():
    sc = attached_scene(1, k=1)
    sc.pts = np.array([[0.02, 0.01, -H_FACE]])
    com = np.array([0.001, -0.002, 0.003])
    sc.body_com[:] = com
    th = np.radians(10.0)
    quat = np.array([0.0, 0.0, np.sin(th / 2), np.cos(th / 2)])  # yaw 10 deg
    origin = np.array([0.1, -0.2, H_FACE + 0.2e-3])
    sc.set_feet(np.tile(np.concatenate([origin, quat]), (4, 1)))
    _, bf = sc.step(AdhesionConfig())
    rot = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    p = origin + rot @ sc.pts[0]
    c = origin + rot @ com
    f = np.array([0.0, 0.0, -gap_force(0.2e-3)])
    b = sc.foot_body[0, 0]
    np.testing.assert_allclose(bf[b, :3], f, rtol=1e-5)
    np.testing.assert_allclose(bf[b, 3:], np.cross(p - c, f), rtol=1e-4, atol=1e-5)


def touchdown_fraction(prob: float, W: int = 400) -> np.ndarray:
    sc = Scene(W)
    rng = np.random.default_rng(7)
    sc.set_feet(np.tile(pose_on_rim(0.0, lift=0.01), (W, 4, 1)))
    sc.step(AdhesionConfig(), u=rng.uniform(0, 1, (W, 4)), prob=prob)
    sc.set_feet(np.tile(pose_on_rim(0.0, lift=0.0), (W, 4, 1)))
    got, _ = sc.step(AdhesionConfig(), u=rng.uniform(0, 1, (W, 4)).astype(np.float32), prob=prob)
    assert np.all(got["touchdown_event"] == 1)
    return got["draw_ok"]


def test_prob_attach_extremes():
    assert np.all(touchdown_fraction(0.0) == 0)
    assert np.all(touchdown_fraction(1.0) == 1)
    frac = touchdown_fraction(0.85).mean()
    assert 0.82 < frac < 0.88


def test_failed_draw_lifecycle_and_hysteresis():
    cfg = AdhesionConfig()
    sc = Scene(1)

    def step_at(lift: float, u: float):
        sc.set_feet(np.tile(pose_on_rim(0.0, lift=lift), (4, 1)))
        return sc.step(cfg, u=u, prob=0.5)[0]

    st = step_at(0.0, 0.9)  # touchdown, failed draw
    assert np.all(st["touchdown_event"] == 1) and np.all(st["failed_event"] == 1)
    assert np.all(st["failed_count"] == 1) and np.all(st["draw_ok"] == 0)
    for lift in [0.0, 0.0, 1e-3, 2.5e-3, 0.2e-3, 2.9e-3, 0.0, 0.0, 0.0]:  # chatter in the band
        st = step_at(lift, 0.0)
        assert np.all(st["touchdown_event"] == 0) and np.all(st["force_n"] == 0.0)
        assert np.all(st["attached"] == 0) and np.all(st["epm_cmd"] == 0)
    assert np.all(st["failed_count"] == 1) and np.all(st["failed_event"] == 0)
    st = step_at(3.5e-3, 0.0)  # past the lift-off height: re-armed
    assert np.all(st["armed"] == 1)
    st = step_at(0.0, 0.0)  # new touchdown, successful draw
    assert np.all(st["touchdown_event"] == 1) and np.all(st["draw_ok"] == 1)
    assert np.all(st["force_n"] == 0.0)  # switching lag
    step_at(0.0, 0.9)
    st = step_at(0.0, 0.9)
    assert np.all(st["attached"] == 1)
    np.testing.assert_allclose(st["force_n"], 697.0, rtol=1e-5)
    # a foot that peels while attached keeps its state; the force follows the gap law
    st = step_at(1e-3, 0.9)
    assert np.all(st["attached"] == 1)
    np.testing.assert_allclose(st["force_n"], gap_force(1e-3), rtol=1e-4)


def test_switching_lag_two_steps():
    cfg = AdhesionConfig()
    sc = Scene(1)
    sc.set_feet(np.tile(pose_on_rim(0.0), (4, 1)))
    on = [sc.step(cfg, magnet=1.0)[0]["epm_on"][0, 0] for _ in range(4)]
    assert on == [0, 0, 1, 1]  # commanded at step 0, on 5 ms = 2 steps later
    off = [sc.step(cfg, magnet=0.0)[0]["epm_on"][0, 0] for _ in range(3)]
    assert off == [1, 1, 0]
    # a command that flips back before the lag has elapsed never switches, timer resets
    seq = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0]
    on = [sc.step(cfg, magnet=m)[0]["epm_on"][0, 0] for m in seq]
    assert on == [0, 0, 0, 0, 0, 0]
    assert sc.step(cfg, magnet=1.0)[0]["epm_on"][0, 0] == 1
    # zero switching time: immediate
    sc2 = Scene(1)
    sc2.set_feet(np.tile(pose_on_rim(0.0), (4, 1)))
    st = sc2.step(dataclasses.replace(cfg, switch_time=0.0))[0]
    assert np.all(st["epm_on"] == 1) and np.all(st["force_n"] > 690.0)


@pytest.mark.parametrize("rule", ["sim", "hardware"])
def test_epm_rules_on_contact_dropout(rule):
    cfg = AdhesionConfig(epm_rule=RULE_HARDWARE if rule == "hardware" else 0)
    sc = Scene(1)
    sc.set_feet(np.tile(pose_on_rim(0.0), (4, 1)))
    for _ in range(3):
        st = sc.step(cfg, cprob=1.0)[0]
    assert np.all(st["epm_on"] == 1)
    # estimator contact drops for 8 steps (0.020 s: not more than hw_release_time)
    cmds = [sc.step(cfg, cprob=0.2)[0]["epm_cmd"][0, 0] for _ in range(9)]
    if rule == "sim":
        assert cmds == [0] * 9
    else:
        assert cmds == [1] * 8 + [0]  # released once c~ < 0.5 lasted more than 0.02 s
    # hardware rule: a_magnet < 0.5 turns it off at once
    sc2 = Scene(1)
    sc2.set_feet(np.tile(pose_on_rim(0.0), (4, 1)))
    for _ in range(3):
        sc2.step(cfg)
    assert np.all(sc2.step(cfg, magnet=0.3)[0]["epm_cmd"] == 0)


def test_enabled_zero_runs_state_machine_without_force():
    cfg = AdhesionConfig()
    sc = Scene(2)
    sc.set_feet(np.tile(pose_on_rim(0.0), (2, 4, 1)))
    for _ in range(3):
        st, bf = sc.step(cfg, enabled=[0, 1])
    assert np.all(st["attached"] == 1) and np.all(st["epm_on"] == 1)
    assert np.all(st["force_n"][0] == 0.0) and np.all(bf[sc.foot_body[0]] == 0.0)
    np.testing.assert_allclose(st["force_n"][1], 697.0, rtol=1e-5)


def test_geometric_contact_fallback():
    cfg = AdhesionConfig()
    sc = Scene(1)
    sc.set_feet(np.tile(pose_on_rim(0.0), (4, 1)))
    for _ in range(3):
        st = sc.step(cfg, cprob=0.0, use_geo=0)[0]
    assert np.all(st["epm_cmd"] == 0)
    for _ in range(3):
        st = sc.step(cfg, cprob=0.0, use_geo=1)[0]
    assert np.all(st["attached"] == 1)


def test_reset_draws_again_on_surface():
    cfg = AdhesionConfig()
    sc = Scene(2)
    sc.set_feet(np.tile(pose_on_rim(0.0), (2, 4, 1)))
    sc.step(cfg, u=0.9, prob=0.5)  # all fail
    mask = np.array([1, 0], np.int32)
    adhesion_reset(sc.state, wp.array(mask, dtype=wp.int32, device=DEV))
    sc.ref = adhesion_reset_ref(sc.ref, mask)
    st = sc.step(cfg, u=0.1, prob=0.5)[0]
    np.testing.assert_array_equal(st["touchdown_event"], [[1] * 4, [0] * 4])
    np.testing.assert_array_equal(st["draw_ok"], [[1] * 4, [0] * 4])
    np.testing.assert_array_equal(st["failed_count"], [[0] * 4, [1] * 4])


def test_approach_limit_caps_pull_of_a_hovering_foot():
    """A foot at rest 1 mm off gets at most m g / dt^2; touching, it gets the full law."""
    cfg = AdhesionConfig(approach_limit=True, contact_tol=1.5e-3, approach_allowance=0.2e-3)
    sc = attached_scene()
    sc.body_qd[:] = 0.0
    sc.body_mass[:] = 0.2
    sc.set_feet(np.tile(pose_on_rim(0.0, lift=1.0e-3), (1, 4, 1)))
    for _ in range(3):
        got, _ = sc.step(cfg)
    cap = 0.2 * (1.0e-3 + cfg.approach_allowance) / DT**2
    assert cap < gap_force(1.0e-3)
    np.testing.assert_allclose(got["force_n"], cap, rtol=1e-3)
    sc.set_feet(np.tile(pose_on_rim(0.0, lift=-0.1e-3), (1, 4, 1)))
    got, _ = sc.step(cfg)
    np.testing.assert_allclose(got["force_n"], 697.0, rtol=1e-4)
    # approaching at the speed that closes the gap in one step: no pull at all
    sc.set_feet(np.tile(pose_on_rim(0.0, lift=1.0e-3), (1, 4, 1)))
    sc.body_qd[:, 2] = -(1.0e-3 + cfg.approach_allowance) / DT
    got, _ = sc.step(cfg)
    np.testing.assert_allclose(got["force_n"], 0.0, atol=1e-2)


def test_approach_limit_in_contact_off_keeps_the_pull_of_a_tilted_stance_foot():
    """A foot on its rim (tilted 1 deg, touching): the per-point cap takes most of the pull of
    its raised points; with approach_limit_in_contact=False it gets the plain gap law, while
    a hovering foot is capped either way."""
    # the allowance of the env before 2026-12-14, with which the cap peeled stance feet
    capped = AdhesionConfig(approach_limit=True, approach_allowance=0.5e-3)
    free = dataclasses.replace(capped, approach_limit_in_contact=False)
    plain = AdhesionConfig(approach_limit=False)

    def force(cfg, pose):
        sc = attached_scene()
        sc.body_qd[:] = 0.0
        sc.body_mass[:] = 0.2
        sc.set_feet(np.tile(pose, (1, 4, 1)))
        got, _ = sc.step(cfg)
        return got["force_n"][0], got["contact"][0]

    tilted = pose_on_rim(np.radians(1.0))
    f_cap, contact = force(capped, tilted)
    f_free, _ = force(free, tilted)
    f_plain, _ = force(plain, tilted)
    assert (contact == 1).all()
    np.testing.assert_allclose(f_free, f_plain, rtol=1e-5)
    assert (f_cap < 0.5 * f_plain).all()
    # today's 2 mm default leaves the tilted foot more of the law's pull
    f_default, _ = force(AdhesionConfig(approach_limit=True), tilted)
    assert (f_default > 1.5 * f_cap).all() and (f_default <= f_plain * (1 + 1e-6)).all()
    hover = pose_on_rim(0.0, lift=0.6e-3)  # just beyond the contact tolerance
    h_cap, h_contact = force(capped, hover)
    h_free, _ = force(free, hover)
    assert (h_contact == 0).all()
    np.testing.assert_allclose(h_free, h_cap, rtol=1e-6)
    assert (h_free < 0.5 * force(plain, hover)[0]).all()


def test_placed_reset_draws_immediately_and_matches_twin():
    rng = np.random.default_rng(9)
    W = 200
    state = AdhesionState(W, DEV)
    init = random_state(W, rng)
    state.assign(init)
    mask = rng.integers(0, 2, W).astype(np.int32)
    u = rng.uniform(0, 1, (W, 4)).astype(np.float32)
    prob = rng.choice([0.0, 0.85, 1.0], W).astype(np.float32)
    adhesion_reset(
        state,
        wp.array(mask, dtype=wp.int32, device=DEV),
        wp.array(u, dtype=float, device=DEV),
        wp.array(prob, dtype=float, device=DEV),
    )
    ref = adhesion_reset_ref(init, mask, u, prob)
    got = state.numpy()
    for name in INT_FIELDS:
        np.testing.assert_array_equal(got[name], ref[name], err_msg=name)
    reset = mask != 0
    assert (got["epm_on"][reset & (prob == 1.0)] == 1).all()
    assert (got["epm_on"][reset & (prob == 0.0)] == 0).all()
    assert (got["failed_count"][reset & (prob == 0.0)] == 1).all()
