"""wp.Tape gradients of the adhesion and reward kernels vs central finite differences.

The continuous kernels are generic over the float type; the checks run them in float64
(tape gradient vs a central difference of the same kernel, tight tolerances), then check
that the float32 instantiation the env uses gives the same gradients to float32 precision.
Discrete pieces (attach draw, thresholds, swing window, contact flags) must have zero
gradient. See docs/differentiable.md.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.adhesion import (
    AdhesionState,
    adhesion_step,
    face_wrench_wp,
    gap_force_params_wp,
    gap_force_wp,
    gap_params_array,
    rim_poses_wp,
    scale_points_wp,
)
from magwarp.kernels.reference.adhesion import (
    ALIGN_BINARY,
    LAW_EXPONENTIAL,
    LAW_RELUCTANCE,
    MODE_IDEAL,
    AdhesionConfig,
    face_sample_points,
    transform_points,
)
from magwarp.kernels.reference.rewards import REWARD_TERMS, RewardParams
from magwarp.kernels.rewards import COEFF_NAMES, compute_rewards, reward_coeffs

DEV = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")
LAWS = [LAW_RELUCTANCE, LAW_EXPONENTIAL]
PARAMS = np.array([697.0, 0.36e-3, 0.376e-3])
R_FACE, H_FACE = 0.031, 0.013
F64, F32 = wp.float64, wp.float32
VEC3 = {F64: wp.vec3d, F32: wp.vec3f}
XFORM = {F64: wp.transformd, F32: wp.transformf}
SPATIAL = {F64: wp.spatial_vectord, F32: wp.spatial_vectorf}


def arr(x, dtype, grad: bool = True) -> wp.array:
    return wp.array(np.asarray(x), dtype=dtype, device=DEV, requires_grad=grad)


def assert_directional(
    loss: Callable[[dict[str, np.ndarray]], float],
    x: dict[str, np.ndarray],
    grads: dict[str, np.ndarray],
    scales: dict[str, float | np.ndarray],
    rng: np.random.Generator,
    h: float = 1e-6,
    rtol: float = 1e-6,
) -> None:
    """For every input, <tape grad, v> equals the central difference of ``loss`` along v."""
    for name, scale in scales.items():
        v = rng.normal(size=x[name].shape) * scale
        plus = {**x, name: x[name] + h * v}
        minus = {**x, name: x[name] - h * v}
        fd = (loss(plus) - loss(minus)) / (2.0 * h)
        an = float(np.sum(grads[name] * v))
        assert an == pytest.approx(fd, rel=rtol, abs=1e-9 * (abs(fd) + 1.0)), name


# ------------------------------------------------------------------------------ gap law


@pytest.mark.parametrize("law", LAWS)
def test_gap_law_gradients_match_central_differences(law):
    rng = np.random.default_rng(3)
    gaps = np.concatenate([rng.uniform(0.02e-3, 3e-3, 30), rng.uniform(-1e-3, -1e-5, 6)])
    n = gaps.size
    cot = rng.normal(size=n)

    def run(g: np.ndarray, p: np.ndarray, dtype=F64) -> tuple[wp.array, wp.array, wp.array]:
        ga, pa = arr(g, dtype), arr(p, dtype)
        out = wp.zeros(n, dtype=dtype, device=DEV, requires_grad=True)
        tape = wp.Tape()
        with tape:
            gap_force_params_wp(ga, pa, out, law=law)
        tape.backward(grads={out: arr(cot, dtype, grad=False)})
        return out, ga, pa

    _, ga, pa = run(gaps, PARAMS)
    g_grad, p_grad = ga.grad.numpy(), pa.grad.numpy()

    def f(g, p):
        return run(g, p)[0].numpy()

    h = 1e-10  # [m]; gaps stay > 1e-5 m from the kink at 0
    fd_g = (f(gaps + h, PARAMS) - f(gaps - h, PARAMS)) / (2 * h) * cot
    np.testing.assert_allclose(g_grad, fd_g, rtol=1e-6, atol=1e-6)
    assert np.all(g_grad[gaps < 0] == 0.0)  # clamped gap: F0 whatever the penetration
    for j in range(3):
        dp = np.zeros(3)
        dp[j] = 1e-6 * PARAMS[j]
        fd = np.sum(cot * (f(gaps, PARAMS + dp) - f(gaps, PARAMS - dp))) / (2 * dp[j])
        assert p_grad[j] == pytest.approx(fd, rel=1e-6, abs=1e-9), j
    assert p_grad[2 if law == LAW_RELUCTANCE else 1] == 0.0  # the other law's parameter

    # the float32 instantiation (the env's) has the same gradients to float32 precision
    _, ga32, pa32 = run(gaps, PARAMS, F32)
    np.testing.assert_allclose(ga32.grad.numpy(), g_grad, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(pa32.grad.numpy(), p_grad, rtol=1e-4)
    # the scalar-parameter wrapper: same gap gradient
    ga2 = arr(gaps, F64)
    out2 = wp.zeros(n, dtype=F64, device=DEV, requires_grad=True)
    tape = wp.Tape()
    with tape:
        gap_force_wp(ga2, out2, *PARAMS[:2], law=law, lam=PARAMS[2])
    tape.backward(grads={out2: arr(cot, F64, grad=False)})
    np.testing.assert_allclose(ga2.grad.numpy(), g_grad, rtol=1e-12)


# ------------------------------------------------------------------------ face wrench


def quat_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    av, aw, bv, bw = a[:3], a[3], b[:3], b[3]
    return np.concatenate([aw * bv + bw * av + np.cross(av, bv), [aw * bw - av @ bv]])


def face_scene(W: int, seed: int, tilt_deg: tuple[float, float] = (0.0, 3.0)) -> dict:
    """W worlds x 4 feet near the surface (tilts in ``tilt_deg``, some points penetrating)."""
    rng = np.random.default_rng(seed)
    B = 4 * W + 2
    pts, w = face_sample_points(R_FACE, 9)
    pts = pts + np.array([0.0, 0.0, -H_FACE])
    q = np.zeros((B, 7))
    for b in range(B):
        yaw = quat_axis_angle(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi))
        tilt = quat_axis_angle(
            rng.normal(size=3) * [1, 1, 0] + [0, 0, 1e-9], np.radians(rng.uniform(*tilt_deg))
        )
        q[b, 3:] = quat_mul(tilt, yaw)
        q[b, :2] = rng.uniform(-0.1, 0.1, 2)
        # lowest point of the face between 0.1 mm inside and 1.5 mm above the surface
        z0 = transform_points(np.concatenate([[0, 0, 0], q[b, 3:]]), pts)[:, 2].min()
        q[b, 2] = -z0 + rng.uniform(-0.1e-3, 1.5e-3)
    return {
        "body_q": q,
        "body_com": rng.uniform(-0.004, 0.004, (B, 3)),
        "face_points": pts,
        "face_weights": w,
        "params": PARAMS.copy(),
        "foot_body": rng.permutation(B)[: 4 * W].reshape(W, 4).astype(np.int32),
        "active": (rng.random((W, 4)) < 0.8).astype(np.int32),
        "cot_f": rng.normal(size=(B, 6)) * [1, 1, 1, 30, 30, 30],
        "cot_n": rng.normal(size=(W, 4)),
    }


FACE_INPUTS = ("body_q", "body_com", "face_points", "face_weights", "params")


def run_face(sc: dict, x: dict, law: int, dtype=F64, tape_it: bool = True):
    a = {
        "body_q": arr(x["body_q"], XFORM[dtype]),
        "body_com": arr(x["body_com"], VEC3[dtype]),
        "face_points": arr(x["face_points"], VEC3[dtype]),
        "face_weights": arr(x["face_weights"], dtype),
        "params": arr(x["params"], dtype),
    }
    B, (W, F) = x["body_q"].shape[0], sc["foot_body"].shape
    body_f = wp.zeros(B, dtype=SPATIAL[dtype], device=DEV, requires_grad=True)
    force_n = wp.zeros((W, F), dtype=dtype, device=DEV, requires_grad=True)
    tape = wp.Tape()
    with tape:
        face_wrench_wp(
            a["body_q"],
            a["body_com"],
            wp.array(sc["foot_body"], dtype=wp.int32, device=DEV),
            a["face_points"],
            a["face_weights"],
            a["params"],
            body_f,
            force_n,
            law=law,
            active=wp.array(sc["active"], dtype=wp.int32, device=DEV),
        )
    loss = float(np.sum(sc["cot_f"] * body_f.numpy()) + np.sum(sc["cot_n"] * force_n.numpy()))
    grads = {}
    if tape_it:
        tape.backward(
            grads={
                body_f: arr(sc["cot_f"], SPATIAL[dtype], False),
                force_n: arr(sc["cot_n"], dtype, False),
            }
        )
        grads = {n: a[n].grad.numpy().reshape(x[n].shape) for n in FACE_INPUTS}
    return loss, grads, body_f.numpy(), force_n.numpy()


@pytest.mark.parametrize("law", LAWS)
def test_face_force_and_torque_gradients_match_central_differences(law):
    sc = face_scene(3, seed=11 + law)
    x = {n: sc[n] for n in FACE_INPUTS}
    _, grads, bf, fn = run_face(sc, x, law)
    assert np.all(fn[sc["active"] == 0] == 0.0) and np.all(fn[sc["active"] == 1] > 0.0)

    def loss(xx):
        return run_face(sc, xx, law, tape_it=False)[0]

    scales = {
        "body_q": np.array([1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2]),
        "body_com": 1e-3,
        "face_points": 1e-3,
        "face_weights": 0.1,
        "params": PARAMS,
    }
    assert_directional(loss, x, grads, scales, np.random.default_rng(5))
    # bodies of inactive feet and unused bodies get no gradient
    used = sc["foot_body"][sc["active"] == 1]
    idle = np.setdiff1d(np.arange(x["body_q"].shape[0]), used)
    assert idle.size > 0 and np.all(grads["body_q"][idle] == 0.0)
    # the float32 instantiation agrees (float32 precision)
    _, g32, bf32, _ = run_face(sc, x, law, dtype=F32)
    np.testing.assert_allclose(bf32, bf, rtol=1e-4, atol=1e-3)
    for name in ("body_q", "params"):
        top = np.abs(grads[name]).max()
        np.testing.assert_allclose(g32[name], grads[name], rtol=2e-3, atol=2e-3 * top)


@pytest.mark.parametrize("law", LAWS)
def test_tilted_face_pipeline_gradients(law):
    """scale_points_wp -> rim_poses_wp -> face_wrench_wp (the fit's model): d/d R, gaps, tilts."""
    rng = np.random.default_rng(17)
    n = 12
    x = {
        "gaps": rng.uniform(0.0, 2e-3, n),
        "tilts": np.radians(rng.uniform(0.2, 3.0, n)),
        "radius": np.array([0.031]),
    }
    unit, w = face_sample_points(1.0, 9)
    cot = rng.normal(size=(n, 1))

    def run(xx, tape_it=True):
        a = {k: arr(v, F64) for k, v in xx.items()}
        pts = wp.zeros(9, dtype=wp.vec3d, device=DEV, requires_grad=True)
        poses = wp.zeros(n, dtype=wp.transformd, device=DEV, requires_grad=True)
        body_f = wp.zeros(n, dtype=wp.spatial_vectord, device=DEV, requires_grad=True)
        force = wp.zeros((n, 1), dtype=F64, device=DEV, requires_grad=True)
        tape = wp.Tape()
        with tape:
            scale_points_wp(arr(unit, wp.vec3d, False), a["radius"], pts)
            rim_poses_wp(a["gaps"], a["tilts"], a["radius"], poses)
            face_wrench_wp(
                poses,
                wp.zeros(n, dtype=wp.vec3d, device=DEV),
                wp.array(np.arange(n, dtype=np.int32).reshape(n, 1), device=DEV),
                pts,
                arr(w, F64, False),
                arr(PARAMS, F64, False),
                body_f,
                force,
                law=law,
            )
        if tape_it:
            tape.backward(grads={force: arr(cot, F64, False)})
        return float(np.sum(cot * force.numpy())), {k: a[k].grad.numpy() for k in a}, poses

    _, grads, poses = run(x)
    # the lowest rim point (x = R on the face) sits at the requested gap
    q = poses.numpy()
    rim = transform_points(q, np.tile([0.031, 0.0, 0.0], (n, 1)))
    np.testing.assert_allclose(rim[:, 2], x["gaps"], atol=1e-12)
    assert_directional(
        lambda xx: run(xx, False)[0], x, grads, {"gaps": 1e-3, "tilts": 1e-2, "radius": 1e-2}, rng
    )
    assert abs(grads["radius"][0]) > 0.0


# ------------------------------------------------------- adhesion_step: the state machine


class StepScene:
    """One float32 adhesion_step on 2 worlds with attached feet, every float input taped."""

    def __init__(self, cfg: AdhesionConfig, seed: int = 2, tilt_deg=(0.0, 3.0)):
        self.cfg = cfg
        self.sc = face_scene(2, seed, tilt_deg)
        self.sc["active"][:] = 1
        B = self.sc["body_q"].shape[0]
        rng = np.random.default_rng(seed)
        qd = np.zeros((B, 6))
        qd[:, 2] = rng.uniform(-0.3, -0.1, B)  # moving towards the surface
        qd[:, 3:] = rng.normal(0.0, 0.5, (B, 3))
        self.x = {
            "body_qd": qd,
            "body_mass": rng.uniform(0.15, 0.25, B),
            "magnet": np.ones((2, 4)),
            "cprob": np.ones((2, 4)),
            "uniforms": rng.uniform(0, 0.5, (2, 4)),
            "prob": np.full(2, 0.7),
        }
        self.state = AdhesionState(2, DEV)
        ones = np.ones((2, 4), np.int32)
        self.saved = {"epm_on": ones, "epm_cmd": ones, "draw_ok": ones, "armed": 0 * ones}

    def run(self, x: dict, patches=None, patch_world=None, backward=None):
        sc = self.sc
        patches = np.zeros((0, 4)) if patches is None else patches
        patch_world = np.zeros(0) if patch_world is None else patch_world
        self.state.assign(self.saved)
        a = {
            "body_q": arr(sc["body_q"], wp.transformf),
            "body_qd": arr(x["body_qd"], wp.spatial_vectorf),
            "body_mass": arr(x["body_mass"], F32),
            "magnet": arr(x["magnet"], F32),
            "cprob": arr(x["cprob"], F32),
            "uniforms": arr(x["uniforms"], F32),
            "prob": arr(x["prob"], F32),
        }
        B = sc["body_q"].shape[0]
        body_f = wp.zeros(B, dtype=wp.spatial_vectorf, device=DEV, requires_grad=True)
        tape = wp.Tape()
        with tape:
            adhesion_step(
                self.state,
                self.cfg,
                a["body_q"],
                arr(sc["body_com"], wp.vec3f),
                wp.array(sc["foot_body"], dtype=wp.int32, device=DEV),
                arr(sc["face_points"], wp.vec3f),
                arr(sc["face_weights"], F32),
                wp.vec3(0.0, 0.0, -1.0),
                a["magnet"],
                a["cprob"],
                0,
                a["uniforms"],
                a["prob"],
                wp.ones(2, dtype=wp.int32, device=DEV),
                wp.array(patches, dtype=wp.vec4, device=DEV),
                wp.array(patch_world, dtype=wp.int32, device=DEV),
                2.5e-3,
                body_f,
                a["body_qd"],
                a["body_mass"],
            )
        if backward is not None:
            cot_f, cot_n = backward
            tape.backward(
                grads={
                    body_f: arr(cot_f, wp.spatial_vectorf, False),
                    self.state.force_n: arr(cot_n, F32, False),
                }
            )
        # copies: on the CPU .numpy() is a view that the next step overwrites
        st = {k: v.copy() for k, v in self.state.numpy().items()}
        return a, body_f.numpy().astype(np.float64), st


def test_adhesion_step_gradients_and_zero_by_design_for_draw_and_thresholds():
    step = StepScene(AdhesionConfig())
    sc = step.sc
    a, bf, st = step.run(step.x, backward=(sc["cot_f"], sc["cot_n"]))
    assert np.all(st["attached"] == 1)
    # the draw (uniforms, Prob_attach) and the command thresholds (a_magnet, c~)
    for name in ("uniforms", "prob", "magnet", "cprob"):
        assert np.all(a[name].grad.numpy() == 0.0), name
    # the pose gradient is the face wrench's (float64 reference, float32 precision)
    _, ref, bf64, _ = run_face(sc, {n: sc[n] for n in FACE_INPUTS}, LAW_RELUCTANCE)
    np.testing.assert_allclose(bf, bf64, rtol=1e-4, atol=1e-3)
    g = a["body_q"].grad.numpy()
    np.testing.assert_allclose(g, ref["body_q"], rtol=2e-3, atol=2e-3 * np.abs(g).max())


def test_approach_cap_gradients_wrt_velocity_and_mass():
    """The speculative cap is linear in the twist and the mass: float32 differences work."""
    # a small allowance, so that the cap binds for most feet of this scene
    step = StepScene(AdhesionConfig(approach_limit=True, approach_allowance=0.5e-3))
    sc = step.sc
    cot_n = np.random.default_rng(4).normal(size=(2, 4))
    a, _, _ = step.run(step.x, backward=(0.0 * sc["cot_f"], cot_n))
    capped = step.run(step.x)[2]["force_n"] < run_face(sc, dict(sc), 0, F32, False)[3] - 1.0
    assert capped.sum() >= 4  # the cap binds for most feet
    for name, h in (("body_qd", 1e-3), ("body_mass", 1e-3)):
        v = np.random.default_rng(9).normal(size=step.x[name].shape)
        if name == "body_qd":
            v[:, :2] = 0.0  # tangential velocity does not close the gap
        up = step.run({**step.x, name: step.x[name] + h * v})[2]["force_n"]
        dn = step.run({**step.x, name: step.x[name] - h * v})[2]["force_n"]
        fd = float(np.sum(cot_n * (up.astype(np.float64) - dn)) / (2 * h))
        an = float(np.sum(a[name].grad.numpy().reshape(v.shape) * v))
        assert an == pytest.approx(fd, rel=2e-2), name
        assert abs(an) > 1.0


@pytest.mark.parametrize("mode", ["binary", "ideal"])
def test_thresholded_force_modes_have_zero_force_gradient(mode):
    """Binary alignment / ideal mode: the force is F0 gated by a flag, so d(force)/d(pose) = 0;
    the torque still follows the points' lever arms."""
    cfg = (
        AdhesionConfig(alignment=ALIGN_BINARY)
        if mode == "binary"
        else AdhesionConfig(mode=MODE_IDEAL)
    )
    step = StepScene(cfg, seed=5)
    flat = step.sc["body_q"].copy()
    flat[:, 3:] = [0.0, 0.0, 0.0, 1.0]
    flat[:, 2] = H_FACE + 0.2e-3  # flush (every point within the 0.5 mm tolerance)
    step.sc["body_q"] = flat
    sc = step.sc
    a, _, st = step.run(step.x, backward=(0.0 * sc["cot_f"], sc["cot_n"]))
    assert np.all(st["force_n"] == pytest.approx(697.0))
    assert np.all(a["body_q"].grad.numpy() == 0.0)
    a, _, _ = step.run(step.x, backward=(sc["cot_f"] * [0, 0, 0, 1, 1, 1], 0.0 * sc["cot_n"]))
    assert np.abs(a["body_q"].grad.numpy()).max() > 1.0


def test_points_in_a_patch_have_no_force_and_no_gradient():
    step = StepScene(AdhesionConfig(), seed=6)
    sc = step.sc
    a, _, st = step.run(
        step.x,
        patches=np.array([[-1.0, -1.0, 1.0, 1.0]]),
        patch_world=np.array([0]),
        backward=(sc["cot_f"], sc["cot_n"]),
    )
    g = a["body_q"].grad.numpy()
    assert np.all(st["force_n"][0] == 0.0) and np.all(st["force_n"][1] > 0.0)
    assert np.all(g[sc["foot_body"][0]] == 0.0)
    assert np.all(np.abs(g[sc["foot_body"][1]]).max(axis=1) > 0.0)


def test_min_gap_and_tilt_outputs_are_differentiable():
    # tilts of 1-3 deg: the differences below must not cross the cusp of the angle at 0
    step = StepScene(AdhesionConfig(), seed=3, tilt_deg=(1.0, 3.0))
    step.state = AdhesionState(2, DEV, requires_grad=True)
    sc = step.sc
    rng = np.random.default_rng(0)
    cot = {"min_gap": rng.normal(size=(2, 4)), "tilt": rng.normal(size=(2, 4))}
    a, _, _ = step.run(step.x)
    tape = wp.Tape()
    bq = arr(sc["body_q"], wp.transformf)
    step.state.assign(step.saved)
    with tape:
        adhesion_step(
            step.state,
            step.cfg,
            bq,
            arr(sc["body_com"], wp.vec3f),
            wp.array(sc["foot_body"], dtype=wp.int32, device=DEV),
            arr(sc["face_points"], wp.vec3f),
            arr(sc["face_weights"], F32),
            wp.vec3(0.0, 0.0, -1.0),
            a["magnet"],
            a["cprob"],
            0,
            a["uniforms"],
            a["prob"],
            wp.ones(2, dtype=wp.int32, device=DEV),
            wp.zeros(0, dtype=wp.vec4, device=DEV),
            wp.zeros(0, dtype=wp.int32, device=DEV),
            2.5e-3,
            wp.zeros(sc["body_q"].shape[0], dtype=wp.spatial_vectorf, device=DEV),
        )
    tape.backward(
        grads={
            step.state.min_gap: arr(cot["min_gap"], F32, False),
            step.state.tilt: arr(cot["tilt"], F32, False),
        }
    )
    g = bq.grad.numpy().astype(np.float64)
    np.testing.assert_allclose(g[sc["foot_body"], 2], cot["min_gap"], rtol=1e-6)  # dz = 1
    base = sc["body_q"].copy()
    v = rng.normal(size=base.shape) * [0, 0, 0, 1, 1, 1, 1]
    h = 1e-4

    def loss(q):
        sc["body_q"] = q
        out = step.run(step.x)[2]
        return sum(float(np.sum(c * out[n].astype(np.float64))) for n, c in cot.items())

    fd = (loss(base + h * v) - loss(base - h * v)) / (2 * h)
    sc["body_q"] = base
    assert float(np.sum(g * v)) == pytest.approx(fd, rel=1e-2)


def test_gap_params_array_feeds_adhesion_step():
    """adhesion_step(params=...) uses the array's numbers and returns their gradient."""
    step = StepScene(AdhesionConfig(), seed=8)
    sc = step.sc
    x = {n: sc[n] for n in FACE_INPUTS}
    p = gap_params_array(AdhesionConfig(f0=650.0, g0=0.4e-3), device=DEV)
    step.state.assign(step.saved)
    body_f = wp.zeros(sc["body_q"].shape[0], dtype=wp.spatial_vectorf, device=DEV)
    tape = wp.Tape()
    with tape:
        adhesion_step(
            step.state,
            AdhesionConfig(),
            arr(sc["body_q"], wp.transformf, False),
            arr(sc["body_com"], wp.vec3f, False),
            wp.array(sc["foot_body"], dtype=wp.int32, device=DEV),
            arr(sc["face_points"], wp.vec3f, False),
            arr(sc["face_weights"], F32, False),
            wp.vec3(0.0, 0.0, -1.0),
            wp.ones((2, 4), dtype=F32, device=DEV),
            wp.ones((2, 4), dtype=F32, device=DEV),
            0,
            wp.zeros((2, 4), dtype=F32, device=DEV),
            wp.ones(2, dtype=F32, device=DEV),
            wp.ones(2, dtype=wp.int32, device=DEV),
            wp.zeros(0, dtype=wp.vec4, device=DEV),
            wp.zeros(0, dtype=wp.int32, device=DEV),
            2.5e-3,
            body_f,
            params=p,
        )
    tape.backward(grads={step.state.force_n: arr(sc["cot_n"], F32, False)})
    sc64 = {**sc, "cot_f": 0.0 * sc["cot_f"], "active": np.ones((2, 4), np.int32)}
    x["params"] = np.array([650.0, 0.4e-3, 0.376e-3])
    _, ref, _, fn = run_face(sc64, x, LAW_RELUCTANCE)
    np.testing.assert_allclose(step.state.force_n.numpy(), fn, rtol=1e-4)
    np.testing.assert_allclose(p.grad.numpy(), ref["params"], rtol=1e-3, atol=1e-6)


# ------------------------------------------------------------------------------ rewards

R_VEC3 = ("base_lin_vel", "base_ang_vel", "base_up", "command")
R_FLOAT = (
    "phase",
    "foot_z",
    "q",
    "q_nominal",
    "qd",
    "qdd",
    "tau",
    "act",
    "act_prev",
    "act_prev2",
    "magnet_act",
    "kappa",
)
OUTPUTS = (*REWARD_TERMS, "factor", "total")


def reward_inputs(rng: np.random.Generator, w: int, literal: bool) -> dict[str, np.ndarray]:
    """Random inputs in the smooth interior of every term (no kinks within the FD step)."""
    s = 0.3 if literal else 1.0  # literal penalties are large: keep the factor > 0
    cmd = np.stack(
        [rng.uniform(-0.5, 0.5, w), rng.uniform(-0.3, 0.3, w), rng.uniform(-0.5, 0.5, w)], 1
    )
    cmd[::3] = 0.0  # standing worlds
    up = rng.normal(size=(w, 3)) * [0.2, 0.2, 0.0] + [0.0, 0.0, 1.0]
    qn = rng.uniform(-0.5, 0.5, 12)
    return {
        "base_lin_vel": rng.normal(0.0, 0.3, (w, 3)),
        "base_ang_vel": rng.normal(0.0, 0.5, (w, 3)),
        "base_up": up / np.linalg.norm(up, axis=1, keepdims=True),
        "command": cmd,
        # phases away from the swing-window edges (0, pi/2 mod 2 pi)
        "phase": rng.choice([0.7, 2.5, 4.0, 5.5], (w, 4)) + rng.uniform(-0.3, 0.3, (w, 4)),
        "foot_z": rng.uniform(0.0, 0.12, (w, 4)),
        "foot_vel": rng.normal(0.0, 0.3, (w, 4, 3)) * s,
        "contact": (rng.random((w, 4)) < 0.5).astype(np.int32),
        "q_nominal": qn,
        "q": qn + rng.normal(0.0, 0.3 * s, (w, 12)),
        "qd": rng.normal(0.0, 3.0 * s, (w, 12)),
        "qdd": rng.normal(0.0, 150.0 * (0.02 if literal else 1.0), (w, 12)),
        "tau": rng.normal(0.0, 8.0 * s, (w, 12)),
        "act": rng.normal(0.0, 0.5 * s, (w, 12)),
        "act_prev": rng.normal(0.0, 0.5 * s, (w, 12)),
        "act_prev2": rng.normal(0.0, 0.5 * s, (w, 12)),
        "magnet_act": rng.uniform(-0.2, 1.2, (w, 4)),
        "kappa": np.array([rng.uniform(0.0, 1.0)]),
    }


def run_rewards(
    d: dict,
    params: RewardParams,
    coeffs: np.ndarray | None,
    dtype=F64,
    cot: dict | None = None,
    smooth_on: int = 1,
):
    """Outputs (dict name -> (W,)) and, with cotangents, the gradients of every input."""
    w = d["command"].shape[0]
    v3 = VEC3[dtype]
    a = {n: arr(d[n], v3) for n in R_VEC3}
    a.update({n: arr(d[n], dtype) for n in R_FLOAT})
    a["foot_vel"] = arr(d["foot_vel"], v3)
    ca = None
    if coeffs is not None:
        ca = reward_coeffs(params, dtype, device=DEV)
        ca.assign(np.asarray(coeffs)[None, :])
    terms = wp.zeros((w, len(REWARD_TERMS)), dtype=dtype, device=DEV, requires_grad=True)
    factor = wp.zeros(w, dtype=dtype, device=DEV, requires_grad=True)
    total = wp.zeros(w, dtype=dtype, device=DEV, requires_grad=True)
    tape = wp.Tape()
    with tape:
        compute_rewards(
            params,
            *(a[n] for n in R_VEC3),
            a["phase"],
            a["foot_z"],
            a["foot_vel"],
            wp.array(d["contact"], dtype=wp.int32, device=DEV),
            a["q"],
            a["q_nominal"],
            a["qd"],
            a["qdd"],
            a["tau"],
            a["act"],
            a["act_prev"],
            a["act_prev2"],
            a["magnet_act"],
            a["kappa"],
            wp.array([smooth_on], dtype=wp.int32, device=DEV),
            terms,
            factor,
            total,
            coeffs=ca,
        )
    t = terms.numpy()
    out = {n: t[:, i] for i, n in enumerate(REWARD_TERMS)}
    out["factor"], out["total"] = factor.numpy(), total.numpy()
    if cot is None:
        return out, None
    grads = {}
    for name, c in cot.items():
        tape.zero()
        if name in REWARD_TERMS:
            ct = np.zeros((w, len(REWARD_TERMS)))
            ct[:, REWARD_TERMS.index(name)] = c
            tape.backward(grads={terms: arr(ct, dtype, False)})
        else:
            tape.backward(grads={{"factor": factor, "total": total}[name]: arr(c, dtype, False)})
        g = {n: a[n].grad.numpy().reshape(np.shape(d[n])).copy() for n in a}
        if ca is not None:
            g["coeffs"] = ca.grad.numpy().reshape(-1).copy()
        grads[name] = g
    return out, grads


def coeff_values(params: RewardParams) -> np.ndarray:
    return np.array([getattr(params, n) for n in COEFF_NAMES], dtype=np.float64)


@pytest.fixture(scope="module", params=["default", "literal"])
def reward_case(request):
    params = RewardParams.from_variant(request.param)
    rng = np.random.default_rng(21)
    d = reward_inputs(rng, 9, params.literal_reading)
    cot = {n: rng.normal(size=9) for n in OUTPUTS}
    coeffs = coeff_values(params)
    out, grads = run_rewards(d, params, coeffs, cot=cot)
    return params, d, cot, coeffs, out, grads


def test_reward_coefficient_array_matches_params(reward_case):
    params, d, _, _, out, _ = reward_case
    by_value, _ = run_rewards(d, params, None)
    for n in OUTPUTS:
        np.testing.assert_array_equal(out[n], by_value[n])
    assert out["factor"].min() > 1e-3  # the FD checks below see every penalty


@pytest.mark.parametrize("term", OUTPUTS)
def test_reward_input_gradients_match_central_differences(reward_case, term):
    params, d, cot, coeffs, _, grads = reward_case
    standing = np.all(d["command"] == 0.0, axis=1)

    def loss(x):
        return float(np.sum(cot[term] * run_rewards(x, params, coeffs)[0][term]))

    scales = {
        n: 1.0
        for n in (
            *R_VEC3,
            "foot_z",
            "q",
            "q_nominal",
            "qd",
            "act",
            "act_prev",
            "act_prev2",
            "magnet_act",
            "kappa",
        )
    }
    scales.update({"qdd": 100.0, "tau": 10.0, "foot_z": 0.05, "foot_vel": 0.3})
    # a standing command is exact zero: perturb only the moving worlds' commands
    scales["command"] = np.where(standing[:, None], 0.0, 1.0)
    assert_directional(loss, d, grads[term], scales, np.random.default_rng(7), rtol=1e-6)


def test_reward_coefficient_gradients_match_central_differences(reward_case):
    params, d, cot, coeffs, _, grads = reward_case
    for term in OUTPUTS:
        g = grads[term]["coeffs"]
        for j, name in enumerate(COEFF_NAMES):
            h = 1e-6 * max(abs(coeffs[j]), 1e-3)
            up, dn = coeffs.copy(), coeffs.copy()
            up[j] += h
            dn[j] -= h
            fd = np.sum(
                cot[term]
                * (run_rewards(d, params, up)[0][term] - run_rewards(d, params, dn)[0][term])
            ) / (2 * h)
            assert g[j] == pytest.approx(fd, rel=1e-6, abs=1e-9 * (1 + abs(fd))), (term, name)


def test_reward_discrete_inputs_have_zero_gradient(reward_case):
    """Swing window (phase), standing command, contact flags: piecewise constant by design."""
    params, d, _, _, _, grads = reward_case
    for term in OUTPUTS:
        assert np.all(grads[term]["phase"] == 0.0), term
    for term in ("sc", "g"):  # functions of contact flags, swing and standing only
        for name, g in grads[term].items():
            if name != "coeffs":  # (their scale is continuous)
                assert np.all(g == 0.0), (term, name)
    # smoothing off: R_as1, R_as2 are 0 with zero gradient
    rng = np.random.default_rng(1)
    cot = {"as1": rng.normal(size=9), "as2": rng.normal(size=9)}
    out, g = run_rewards(d, params, None, cot=cot, smooth_on=0)
    for term in cot:
        assert np.all(out[term] == 0.0)
        assert all(np.all(v == 0.0) for v in g[term].values())


def test_reward_gradients_are_finite_at_kinks():
    """Upright base (tilt 0), a foot with v_z = 0 in R_fc, v_z = 0 in R_bm: finite, 0 there."""
    params = RewardParams.default()
    rng = np.random.default_rng(2)
    d = reward_inputs(rng, 3, False)
    d["base_up"][:] = [0.0, 0.0, 1.0]
    d["foot_vel"][:, :, 2] = 0.0
    d["base_lin_vel"][:, 2] = 0.0
    d["contact"][:] = 0
    cot = {n: np.ones(3) for n in ("o", "fc", "bm", "total")}
    _, grads = run_rewards(d, params, None, cot=cot)
    for term, g in grads.items():
        for name, v in g.items():
            assert np.all(np.isfinite(v)), (term, name)
    assert np.all(grads["o"]["base_up"] == 0.0)
    assert np.all(grads["fc"]["foot_vel"][:, :, 2] == 0.0)


def test_reward_float32_gradients_match_float64(reward_case):
    """The env's float32 instantiation is differentiable too (float32 precision)."""
    params, d, cot, coeffs, out, grads = reward_case
    out32, g32 = run_rewards(d, params, coeffs, dtype=F32, cot={"total": cot["total"]})
    np.testing.assert_allclose(out32["total"], out["total"], rtol=1e-4, atol=1e-5)
    for name, g in grads["total"].items():
        top = np.abs(g).max()
        np.testing.assert_allclose(
            g32["total"][name], g, rtol=1e-3, atol=1e-3 * top + 1e-7, err_msg=name
        )
