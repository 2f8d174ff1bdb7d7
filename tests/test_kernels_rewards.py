"""Reward kernel (magwarp.kernels.rewards) vs its NumPy twin, hand-checked cases, and the
default variant's design properties (monotone in penalties, typical magnitudes)."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.reference import rewards as ref
from magwarp.kernels.reference.rewards import (
    PENALTY_TERMS,
    POSITIVE_TERMS,
    REWARD_TERMS,
    TERM_INDEX,
    RewardParams,
)
from magwarp.kernels.rewards import compute_rewards

DEVICE = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")  # cuda:0 on a GPU host
VARIANTS = {"default": RewardParams.default(), "literal": RewardParams.literal()}
IDX = TERM_INDEX

VEC3 = ("base_lin_vel", "base_ang_vel", "base_up", "command")
FOOT = ("phase", "foot_z", "magnet_act")
JOINT = ("q", "qd", "qdd", "tau", "act", "act_prev", "act_prev2")


def random_inputs(rng: np.random.Generator, w: int, scale: float = 1.0) -> dict:
    """Random per-world inputs; ``scale`` shrinks joint/foot motion (literal factor > 0)."""
    cmd = np.stack(
        [rng.uniform(-0.5, 0.5, w), rng.uniform(-0.3, 0.3, w), rng.uniform(-0.5, 0.5, w)], 1
    )
    cmd[rng.random(w) < 0.25] = 0.0
    up = rng.normal(size=(w, 3)) + np.array([0.0, 0.0, 2.0])
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    qn = rng.uniform(-0.5, 0.5, 12)
    d = {
        "base_lin_vel": rng.normal(0.0, 0.3, (w, 3)) * [1.0, 1.0, 0.3],
        "base_ang_vel": rng.normal(0.0, 0.5, (w, 3)),
        "base_up": up,
        "command": cmd,
        "phase": rng.uniform(-10.0, 30.0, (w, 4)),
        "foot_z": np.where(rng.random((w, 4)) < 0.3, 0.0, rng.uniform(0.0, 0.12, (w, 4))),
        "foot_vel": rng.normal(0.0, 0.3 * scale, (w, 4, 3)),
        "contact": (rng.random((w, 4)) < 0.6).astype(np.int32),
        "q_nominal": qn,
        "q": qn + rng.normal(0.0, 0.3 * scale, (w, 12)),
        "qd": rng.normal(0.0, 3.0 * scale, (w, 12)),
        "qdd": rng.normal(0.0, 150.0 * scale, (w, 12)),
        "tau": rng.normal(0.0, 8.0 * scale, (w, 12)),
        "act": rng.normal(0.0, 0.5 * scale, (w, 12)),
        "act_prev": rng.normal(0.0, 0.5 * scale, (w, 12)),
        "act_prev2": rng.normal(0.0, 0.5 * scale, (w, 12)),
        "magnet_act": rng.uniform(-0.2, 1.2, (w, 4)),
        "kappa": float(rng.uniform(0.0, 1.0)),
        "smooth_on": 1,
    }
    return d


def run_kernel(d: dict, params: RewardParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w = np.asarray(d["command"]).shape[0]

    def f32(name: str, dtype=wp.float32) -> wp.array:
        return wp.array(np.asarray(d[name], dtype=np.float32), dtype=dtype, device=DEVICE)

    args = {n: f32(n, wp.vec3) for n in VEC3}
    args.update({n: f32(n) for n in (*FOOT, *JOINT, "q_nominal")})
    args["foot_vel"] = wp.array(
        np.asarray(d["foot_vel"], dtype=np.float32).reshape(w, 4, 3), dtype=wp.vec3, device=DEVICE
    )
    args["contact"] = wp.array(np.asarray(d["contact"], dtype=np.int32), device=DEVICE)
    args["kappa"] = wp.array([d["kappa"]], dtype=wp.float32, device=DEVICE)
    args["smooth_on"] = wp.array([int(d["smooth_on"])], dtype=wp.int32, device=DEVICE)
    terms = wp.zeros((w, len(REWARD_TERMS)), dtype=wp.float32, device=DEVICE)
    factor = wp.zeros(w, dtype=wp.float32, device=DEVICE)
    total = wp.zeros(w, dtype=wp.float32, device=DEVICE)
    compute_rewards(params, **args, terms=terms, factor=factor, total=total)
    return terms.numpy(), factor.numpy(), total.numpy()


def run_ref(d: dict, params: RewardParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return ref.compute_rewards_ref(**d, params=params)


def one_world(**over) -> dict:
    """A nominal single world: standing still on flat ground, standing command, all feet down,
    every leg in stance (phase pi)."""
    d = {
        "base_lin_vel": np.zeros((1, 3)),
        "base_ang_vel": np.zeros((1, 3)),
        "base_up": np.array([[0.0, 0.0, 1.0]]),
        "command": np.zeros((1, 3)),
        "phase": np.full((1, 4), np.pi),
        "foot_z": np.zeros((1, 4)),
        "foot_vel": np.zeros((1, 4, 3)),
        "contact": np.ones((1, 4), dtype=np.int32),
        "q_nominal": np.zeros(12),
        "q": np.zeros((1, 12)),
        "qd": np.zeros((1, 12)),
        "qdd": np.zeros((1, 12)),
        "tau": np.zeros((1, 12)),
        "act": np.zeros((1, 12)),
        "act_prev": np.zeros((1, 12)),
        "act_prev2": np.zeros((1, 12)),
        "magnet_act": np.ones((1, 4)),
        "kappa": 1.0,
        "smooth_on": 1,
    }
    d.update({k: np.asarray(v, dtype=np.float64) if k != "contact" else v for k, v in over.items()})
    return d


# --------------------------------------------------------------------------- names


def test_term_names():
    assert REWARD_TERMS == (
        "lv", "av", "sc", "g", "fh", "fs", "fc", "o",
        "tau", "jp", "js", "ja", "as1", "as2", "bm", "am",
    )  # fmt: skip
    assert set(POSITIVE_TERMS) == {"lv", "av", "g", "fh", "sc"}
    assert set(PENALTY_TERMS) == set(REWARD_TERMS) - set(POSITIVE_TERMS)
    assert len(PENALTY_TERMS) == 11


def test_params_constructors():
    lit = RewardParams.literal()
    assert lit.variant == "literal" and lit.ja_scale == 0.003 and lit.as1_scale == 2.5
    assert lit.fh_k == 1.0 and lit.lv_k == 5.0 and lit.am_scale == 0.15
    assert RewardParams() == RewardParams.default() == RewardParams.from_variant("default")
    assert RewardParams.from_variant("literal") == lit
    with pytest.raises(ValueError):
        RewardParams(variant="paper")
    assert RewardParams().magnet_target == "clock" and lit.magnet_target == "contact"
    with pytest.raises(ValueError, match="magnet_target"):
        RewardParams(magnet_target="schedule")


# --------------------------------------------------------------------------- twin


@pytest.mark.parametrize("variant", ["default", "literal"])
@pytest.mark.parametrize("scale", [1.0, 0.05])
def test_kernel_matches_twin(variant: str, scale: float):
    rng = np.random.default_rng(7 if scale == 1.0 else 8)
    p = VARIANTS[variant]
    for smooth_on in (1, 0):
        d = random_inputs(rng, 400, scale)
        d["smooth_on"] = smooth_on
        tk, fk, rk = run_kernel(d, p)
        tr, fr, rr = run_ref(d, p)
        for name in REWARD_TERMS:
            j = IDX[name]
            np.testing.assert_allclose(
                tk[:, j], tr[:, j], rtol=2e-5, atol=2e-5, err_msg=f"term {name} ({variant})"
            )
        np.testing.assert_allclose(fk, fr, rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(rk, rr, rtol=1e-4, atol=1e-5)
    if scale < 1.0:
        # the small-motion draw must exercise the total, not just underflow to 0
        assert np.median(fr) > 0.05


@pytest.mark.parametrize("variant", ["default", "literal"])
@pytest.mark.parametrize("target", ["contact", "clock"])
def test_magnet_target_kernel_matches_twin(variant: str, target: str):
    """Both readings of R_am's c_i, under both variants, on random inputs."""
    rng = np.random.default_rng(11)
    p = dataclasses.replace(VARIANTS[variant], magnet_target=target)
    d = random_inputs(rng, 400, 0.05)
    tk, _, rk = run_kernel(d, p)
    tr, _, rr = run_ref(d, p)
    np.testing.assert_allclose(tk[:, IDX["am"]], tr[:, IDX["am"]], rtol=2e-5, atol=2e-5)
    np.testing.assert_allclose(rk, rr, rtol=1e-4, atol=1e-5)
    c = ref.magnet_target(d["phase"], d["contact"], d["command"], p)
    want = p.am_scale * ((c - d["magnet_act"]) ** 2).sum(1)
    np.testing.assert_allclose(tk[:, IDX["am"]], want, rtol=1e-5, atol=1e-6)


def test_magnet_target_clock_penalizes_a_held_foot_in_swing():
    """A foot in its swing window that keeps its magnet ON and stays on the wall: the printed
    reading (c = contact) does not penalize it, the clock reading does; in stance both agree.
    """
    phase = [[0.3, np.pi, np.pi, np.pi]]  # leg 0 in its swing window (0, pi/2)
    d = one_world(phase=phase, command=[[0.3, 0.0, 0.0]], magnet_act=np.ones((1, 4)))
    p = RewardParams.default()
    contact = dataclasses.replace(p, magnet_target="contact")
    t_clock, _, _ = run_kernel(d, p)
    t_contact, _, _ = run_kernel(d, contact)
    assert t_contact[0, IDX["am"]] == 0.0
    assert t_clock[0, IDX["am"]] == pytest.approx(p.am_scale)  # (0 - 1)^2 on leg 0 only
    released = dict(d, magnet_act=np.array([[0.0, 1.0, 1.0, 1.0]]))
    assert run_kernel(released, p)[0][0, IDX["am"]] == 0.0
    assert run_kernel(released, contact)[0][0, IDX["am"]] == pytest.approx(p.am_scale)
    # the standing command has no swing window in the default variant: all targets are 1
    standing = dict(d, command=np.zeros((1, 3)))
    assert run_kernel(standing, p)[0][0, IDX["am"]] == 0.0


def test_per_term_functions_are_the_columns():
    """Each public r_* twin equals its column of compute_rewards_ref."""
    rng = np.random.default_rng(3)
    d = random_inputs(rng, 50)
    p = RewardParams.default()
    terms, _, _ = run_ref(d, p)
    k, s = d["kappa"], d["smooth_on"]
    cols = {
        "lv": ref.r_lin_vel(d["base_lin_vel"], d["command"], k, p),
        "sc": ref.r_stand_contact(d["contact"], d["command"], p),
        "g": ref.r_gait(d["phase"], d["contact"], d["command"], p),
        "fc": ref.r_foot_clearance(
            d["phase"], d["foot_z"], d["foot_vel"], d["contact"], d["command"], p
        ),
        "as2": ref.r_action_smooth2(d["act"], d["act_prev"], d["act_prev2"], s, p),
        "bm": ref.r_base_motion(d["base_lin_vel"], d["base_ang_vel"], p),
    }
    for name, col in cols.items():
        np.testing.assert_allclose(terms[:, IDX[name]], col, rtol=1e-6, atol=1e-7)


# --------------------------------------------------------------------------- hand cases


@pytest.mark.parametrize("variant", ["default", "literal"])
@pytest.mark.parametrize("kappa", [0.0, 0.3, 1.0])
def test_perfect_tracking(variant: str, kappa: float):
    d = one_world(
        command=[[0.3, -0.1, 0.2]],
        base_lin_vel=[[0.3, -0.1, 0.0]],
        base_ang_vel=[[0.0, 0.0, 0.2]],
        kappa=kappa,
    )
    t, _, _ = run_kernel(d, VARIANTS[variant])
    assert t[0, IDX["lv"]] == pytest.approx(3.0 * (1.5 - 0.5 * kappa), rel=1e-6)
    assert t[0, IDX["av"]] == pytest.approx(3.0 * (1.5 - 0.5 * kappa), rel=1e-6)
    # 0.1 m/s error: literal width 5, default 25
    d["base_lin_vel"] = np.array([[0.2, -0.1, 0.0]])
    t, _, _ = run_kernel(d, VARIANTS[variant])
    k = 5.0 if variant == "literal" else 25.0
    expect = 3.0 * (1.5 - 0.5 * kappa) * np.exp(-k * 0.01)
    assert t[0, IDX["lv"]] == pytest.approx(expect, rel=1e-5)


@pytest.mark.parametrize("variant", ["default", "literal"])
def test_foot_height(variant: str):
    p = VARIANTS[variant]
    # leg 0 in swing (phi = pi/4), lifted to exactly 0.08 m: maximum R_fh
    d = one_world(
        command=[[0.2, 0.0, 0.0]],
        phase=[[np.pi / 4, np.pi, np.pi, np.pi]],
        foot_z=[[0.08, 0.0, 0.0, 0.0]],
        contact=np.array([[0, 1, 1, 1]], dtype=np.int32),
    )
    t, _, _ = run_kernel(d, p)
    assert t[0, IDX["fh"]] == pytest.approx(0.5, rel=1e-6)
    assert t[0, IDX["g"]] == pytest.approx(2.0)  # every g_i = +1
    assert t[0, IDX["fc"]] == pytest.approx(0.0, abs=1e-9)  # at target height
    d["foot_z"] = np.array([[0.04, 0.0, 0.0, 0.0]])
    t, _, _ = run_kernel(d, p)
    expect = 0.5 * np.exp(-p.fh_k * 0.04**2)
    assert t[0, IDX["fh"]] == pytest.approx(expect, rel=1e-5)
    if variant == "literal":
        assert t[0, IDX["fh"]] > 0.499  # the literal width hardly sees centimetres
    else:
        assert t[0, IDX["fh"]] == pytest.approx(0.5 * np.exp(-1.0), rel=1e-5)
    # foot swing on the ground: in contact during swing -> g_0 = -1
    d["foot_z"] = np.zeros((1, 4))
    d["contact"] = np.ones((1, 4), dtype=np.int32)
    t, _, _ = run_kernel(d, p)
    assert t[0, IDX["g"]] == pytest.approx(1.0)


def test_foot_clearance_value():
    # swing foot in the air at 0.03 m moving up at 0.25 m/s: 140 * 0.05^2 * 0.5
    fv = np.zeros((1, 4, 3))
    fv[0, 0, 2] = 0.25
    d = one_world(
        command=[[0.2, 0.0, 0.0]],
        phase=[[np.pi / 4 + 4 * np.pi, np.pi, np.pi, np.pi]],
        foot_z=[[0.03, 0.0, 0.0, 0.0]],
        foot_vel=fv,
        contact=np.array([[0, 1, 1, 1]], dtype=np.int32),
    )
    for p in VARIANTS.values():
        t, _, _ = run_kernel(d, p)
        assert t[0, IDX["fc"]] == pytest.approx(140.0 * 0.05**2 * 0.5, rel=1e-5)


def test_standing_contact():
    d = one_world()  # standing command, all four feet down
    for p in VARIANTS.values():
        t, _, _ = run_kernel(d, p)
        assert t[0, IDX["sc"]] == pytest.approx(2.0)
    walk = one_world(command=[[0.3, 0.0, 0.0]])
    t, _, _ = run_kernel(walk, RewardParams.default())
    assert t[0, IDX["sc"]] == 0.0
    t, _, _ = run_kernel(walk, RewardParams.literal())
    assert t[0, IDX["sc"]] == pytest.approx(-2.0)  # literal: -1 per foot when moving
    lifted = one_world(contact=np.array([[1, 0, 1, 1]], dtype=np.int32))
    for p in VARIANTS.values():
        t, _, _ = run_kernel(lifted, p)
        assert t[0, IDX["sc"]] == pytest.approx(1.0)


def test_standing_gates_swing_in_default_only():
    # standing command, leg 0 in its swing window but on the ground
    d = one_world(phase=[[np.pi / 4, np.pi, np.pi, np.pi]])
    t, _, _ = run_kernel(d, RewardParams.default())
    assert t[0, IDX["g"]] == pytest.approx(2.0)  # no leg in swing: all stance, all down
    assert t[0, IDX["fh"]] == pytest.approx(0.5)
    t, _, _ = run_kernel(d, RewardParams.literal())
    assert t[0, IDX["g"]] == pytest.approx(1.0)  # literal: the swing foot should be up
    assert t[0, IDX["fh"]] == pytest.approx(0.5 * np.exp(-(0.08**2)), rel=1e-6)


def test_phase_wraps():
    rng = np.random.default_rng(11)
    d = random_inputs(rng, 64)
    d2 = dict(d, phase=d["phase"] - 4.0 * np.pi)
    for p in VARIANTS.values():
        t1, _, _ = run_kernel(d, p)
        t2, _, _ = run_kernel(d2, p)
        for name in ("g", "fh", "fc"):
            np.testing.assert_allclose(t1[:, IDX[name]], t2[:, IDX[name]], rtol=1e-4, atol=1e-5)


def test_orientation_and_joint_position():
    a = np.radians(30.0)
    d = one_world(base_up=[[np.sin(a), 0.0, np.cos(a)]], q=[[0.1] * 12])
    t, _, _ = run_kernel(d, RewardParams.default())
    assert t[0, IDX["o"]] == pytest.approx(3.0 * a, rel=1e-5)
    assert t[0, IDX["jp"]] == pytest.approx(3.0 * 12 * 0.01, rel=1e-5)  # standing: alpha 3
    d["command"] = np.array([[0.0, 0.0, 0.1]])
    t, _, _ = run_kernel(d, RewardParams.default())
    assert t[0, IDX["jp"]] == pytest.approx(0.75 * 12 * 0.01, rel=1e-5)


def test_base_motion():
    rest = one_world()
    t, _, _ = run_kernel(rest, RewardParams.literal())
    assert t[0, IDX["bm"]] == pytest.approx(3.0)
    t, _, _ = run_kernel(rest, RewardParams.default())
    assert t[0, IDX["bm"]] == 0.0
    prev_lit, prev_def = 3.0, 0.0
    for wxy in (0.2, 0.5, 1.0, 2.0):
        d = one_world(base_ang_vel=[[wxy, 0.0, 0.0]], base_lin_vel=[[0.0, 0.0, 0.05]])
        lit = run_kernel(d, RewardParams.literal())[0][0, IDX["bm"]]
        dft = run_kernel(d, RewardParams.default())[0][0, IDX["bm"]]
        assert dft > prev_def and dft < 3.0  # default: a bounded, growing penalty
        if wxy >= 0.5:
            assert lit < prev_lit  # literal: shrinks with roll/pitch rate
        prev_lit, prev_def = lit, dft
    d = one_world(base_ang_vel=[[0.3, 0.4, 0.0]], base_lin_vel=[[0.0, 0.0, -0.1]])
    t, _, _ = run_kernel(d, RewardParams.default())
    assert t[0, IDX["bm"]] == pytest.approx(3.0 * (1.0 - np.exp(-(0.25 + 0.1))), rel=1e-5)


def test_smoothing_off_zeroes_as_terms():
    rng = np.random.default_rng(5)
    d = random_inputs(rng, 100)
    for p in VARIANTS.values():
        d["smooth_on"] = 1
        t_on, _, _ = run_kernel(d, p)
        d["smooth_on"] = 0
        t_off, _, _ = run_kernel(d, p)
        assert np.all(t_on[:, IDX["as1"]] > 0) and np.all(t_on[:, IDX["as2"]] > 0)
        assert np.all(t_off[:, IDX["as1"]] == 0) and np.all(t_off[:, IDX["as2"]] == 0)
        other = [IDX[n] for n in REWARD_TERMS if n not in ("as1", "as2")]
        np.testing.assert_array_equal(t_on[:, other], t_off[:, other])


def test_action_terms_values():
    act = np.zeros((1, 12))
    act[0, 0] = 0.4
    prev = np.zeros((1, 12))
    prev[0, 0] = 0.1
    prev2 = np.zeros((1, 12))
    prev2[0, 0] = 0.3
    d = one_world(act=act, act_prev=prev, act_prev2=prev2, magnet_act=[[0.5, 1.0, 1.0, 0.0]])
    t, _, _ = run_kernel(d, RewardParams.literal())
    assert t[0, IDX["as1"]] == pytest.approx(2.5 * 0.09, rel=1e-5)
    assert t[0, IDX["as2"]] == pytest.approx(1.2 * 0.25, rel=1e-5)
    assert t[0, IDX["am"]] == pytest.approx(0.15 * (0.25 + 1.0), rel=1e-5)


@pytest.mark.parametrize("variant", ["default", "literal"])
def test_total_is_product(variant: str):
    p = VARIANTS[variant]
    rng = np.random.default_rng(21)
    d = random_inputs(rng, 300, 0.05)
    t, f, r = run_kernel(d, p)
    pos = t[:, [IDX[n] for n in POSITIVE_TERMS]].astype(np.float64).sum(1)
    pen = t[:, [IDX[n] for n in PENALTY_TERMS]].astype(np.float64).sum(1)
    if variant == "default":
        pos = np.maximum(pos, 0.0)
    else:
        assert np.any(pos < 0)  # literal readings make P negative for some worlds
    np.testing.assert_allclose(f, np.exp(-0.2 * pen), rtol=1e-5)
    np.testing.assert_allclose(r, pos * np.exp(-0.2 * pen), rtol=1e-4, atol=1e-6)


def test_larger_penalty_never_raises_default_total():
    rng = np.random.default_rng(99)
    d = random_inputs(rng, 500, 0.05)
    growth = {
        "tau": lambda x: 1.5 * x,
        "qd": lambda x: 2.0 * x,
        "qdd": lambda x: 2.0 * x,
        "base_ang_vel": lambda x: x * [2.0, 2.0, 1.0],
    }
    for p, must_hold in ((RewardParams.default(), True), (RewardParams.literal(), False)):
        _, _, r0 = run_kernel(d, p)
        raised = False
        target = ref.magnet_target(d["phase"], d["contact"], d["command"], p)
        growth["magnet_act"] = lambda x, t=target: np.where(t != 0, x - 0.5, x + 0.5)
        for name, grow in growth.items():
            d1 = dict(d, **{name: grow(np.asarray(d[name]))})
            _, _, r1 = run_kernel(d1, p)
            if name == "base_ang_vel":  # also changes R_av; compare with R_av held fixed
                d1["base_ang_vel"][:, 2] = d["base_ang_vel"][:, 2]
                _, _, r1 = run_kernel(d1, p)
            raised |= bool(np.any(r1 > r0 + 1e-6))
            if must_hold:
                assert np.all(r1 <= r0 + 1e-6), name
        if not must_hold:
            assert raised  # the literal reward does reward a larger penalty somewhere


# --------------------------------------------------------------------------- scenario


def typical_walk(command=(0.3, 0.0, 0.0), kappa: float = 1.0) -> dict:
    """Documented 'typical' state of the 8 kg crawler mid-training (docs/rewards.md):

    command 0.3 m/s forward; base 0.22 m/s forward, 0.05 m/s sideways, 0.04 m/s along the
    normal; roll/pitch rates 0.25 / 0.2 rad/s, yaw-rate error 0.15 rad/s; 6 deg tilt.
    Gait T = 1.2 s: leg RR mid-swing (phi = pi/4) at 0.04 m rising at 0.3 m/s, the three
    stance feet in contact slipping 0.08 m/s. |q - q_nom|^2 = 0.56 rad^2; swing-leg joints
    4 rad/s and 200 rad/s^2, stance joints 0.8 rad/s and 50 rad/s^2 (50 Hz differences);
    torques 8 N m (stance joints) / 3 N m (swing); raw-action steps |da|^2 = 1.0 and
    |d2a|^2 = 2.0 (action_scale 0.5 rad, policy std ~0.2); magnet outputs 0.2 (swing) /
    0.75 (stance).
    """
    fv = np.zeros((1, 4, 3))
    fv[0, 1:, 0] = 0.08
    fv[0, 0, 2] = 0.3
    tilt = np.radians(6.0)
    qd = np.r_[np.full(3, 4.0), np.full(9, 0.8)]
    qdd = np.r_[np.full(3, 200.0), np.full(9, 50.0)]
    tau = np.r_[np.full(3, 3.0), np.full(9, 8.0)]
    a = np.full(12, np.sqrt(1.0 / 12))
    a2 = np.full(12, np.sqrt(2.0 / 12)) - a  # a - 2*0 + a2 has norm^2 2.0
    return one_world(
        command=[command],
        base_lin_vel=[[command[0] - 0.08, 0.05, 0.04]],
        base_ang_vel=[[0.25, 0.2, command[2] + 0.15]],
        base_up=[[np.sin(tilt), 0.0, np.cos(tilt)]],
        phase=[[np.pi / 4 + i * np.pi / 2 for i in range(4)]],
        foot_z=[[0.04, 0.0, 0.0, 0.0]],
        foot_vel=fv,
        contact=np.array([[0, 1, 1, 1]], dtype=np.int32),
        q=[np.full(12, np.sqrt(0.56 / 12))],
        qd=[qd],
        qdd=[qdd],
        tau=[tau],
        act=[a],
        act_prev=np.zeros((1, 12)),
        act_prev2=[a2],
        magnet_act=[[0.2, 0.75, 0.75, 0.75]],
        kappa=kappa,
    )


@pytest.mark.parametrize("kappa", [1.0, 0.0])
def test_typical_scenario_default_scales(kappa: float):
    t, f, r = run_kernel(typical_walk(kappa=kappa), RewardParams.default())
    assert 0.2 < f[0] < 0.95
    for name in PENALTY_TERMS:
        # each penalty moves the factor by >= 1 % and no single one dominates
        assert 0.05 <= t[0, IDX[name]] <= 1.0, (name, t[0, IDX[name]])
    assert r[0] > 0
    # literal constants on the same state: the factor collapses (R_ja alone ~ 280)
    t, f, _ = run_kernel(typical_walk(kappa=kappa), RewardParams.literal())
    assert t[0, IDX["ja"]] > 100 and f[0] < 1e-10


def test_default_prefers_walking_to_standing_still():
    """Averaged over the training command distribution, tracking the command with the
    typical walking penalties beats standing still (feet down, no motion)."""
    rng = np.random.default_rng(0)
    n = 2000
    cmd = np.stack(
        [rng.uniform(-0.5, 0.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.5, 0.5, n)], 1
    )
    base = typical_walk()
    walk = {k: (np.repeat(v, n, axis=0) if isinstance(v, np.ndarray) and k != "q_nominal"
                else v) for k, v in base.items()}  # fmt: skip
    walk["command"] = cmd
    walk["base_lin_vel"] = np.stack(
        [cmd[:, 0] - 0.08 * np.sign(cmd[:, 0]), cmd[:, 1] + 0.05, np.full(n, 0.04)], 1
    )
    walk["base_ang_vel"] = np.stack([np.full(n, 0.25), np.full(n, 0.2), cmd[:, 2] + 0.15], 1)
    still = dict(walk)
    still.update(
        base_lin_vel=np.zeros((n, 3)),
        base_ang_vel=np.zeros((n, 3)),
        foot_z=np.zeros((n, 4)),
        foot_vel=np.zeros((n, 4, 3)),
        contact=np.ones((n, 4), dtype=np.int32),
        q=np.zeros((n, 12)),
        qd=np.zeros((n, 12)),
        qdd=np.zeros((n, 12)),
        act_prev2=np.zeros((n, 12)),
        act=np.zeros((n, 12)),
        magnet_act=np.ones((n, 4)),
    )
    p = RewardParams.default()
    _, _, r_walk = run_ref(walk, p)
    _, _, r_still = run_ref(still, p)
    assert r_walk.mean() > 1.2 * r_still.mean()


def test_params_are_hashable_for_the_kernel_cache():
    p = dataclasses.replace(RewardParams.default(), fs_scale=5.0)
    q = dataclasses.replace(RewardParams.default(), fs_scale=5.0)
    assert hash(p) == hash(q)
    d = one_world(command=[[0.1, 0.0, 0.0]])
    fv = np.zeros((1, 4, 3))
    fv[0, :, 0] = 0.1
    d["foot_vel"] = fv
    t, _, _ = run_kernel(d, p)
    assert t[0, IDX["fs"]] == pytest.approx(5.0 * 4 * 0.01, rel=1e-5)


# ------------------------------------------------------------ env.reward.swing_clearance


@pytest.mark.parametrize(("seed", "variant"), [(0, "default"), (1, "default"), (2, "literal")])
def test_swing_clearance_contact_matches_its_twin_on_random_inputs(seed, variant):
    from magwarp.kernels.rewards import swing_clearance_contact

    rng = np.random.default_rng(seed)
    W, clearance = 400, 0.004
    phase = rng.uniform(-20.0, 20.0, (W, 4)).astype(np.float32)
    cmd = rng.uniform(-0.4, 0.4, (W, 3)).astype(np.float32)
    cmd[rng.random(W) < 0.25] = 0.0  # standing: no leg in swing
    contact = (rng.random((W, 4)) < 0.4).astype(np.int32)
    min_gap = rng.uniform(-0.001, 0.01, (W, 4)).astype(np.float32)
    params = VARIANTS[variant]
    want = ref.swing_clearance_contact_ref(phase, cmd, contact, min_gap, clearance, params)
    out = wp.zeros((W, 4), dtype=wp.int32, device=DEVICE)
    swing_clearance_contact(
        wp.array(phase, dtype=wp.float32, device=DEVICE),
        wp.array(cmd, dtype=wp.vec3, device=DEVICE),
        wp.array(contact, dtype=wp.int32, device=DEVICE),
        wp.array(min_gap, dtype=wp.float32, device=DEVICE),
        clearance,
        out,
        params.literal_reading,
    )
    np.testing.assert_array_equal(out.numpy(), want)
    # the meaning: only a low swing foot off the surface changes, to touching
    swing = ref.swing_mask(phase, cmd, params)
    changed = want != contact
    np.testing.assert_array_equal(changed, swing & (contact == 0) & (min_gap <= clearance))
    assert changed.any() and (swing & (contact == 0) & ~changed).any()


def test_swing_clearance_pays_r_gait_only_for_a_swing_above_the_clearance():
    params = RewardParams.default()
    walk = np.float32([[0.3, 0.0, 0.0]] * 3)
    quarter = np.float32(0.25 * np.pi)
    # RR in its swing window, the other three in stance and touching
    phase = np.array([[quarter, np.pi, 1.5 * np.pi, 0.75 * np.pi]] * 3, dtype=np.float32)
    contact = np.array([[0, 1, 1, 1]] * 3, dtype=np.int32)  # RR off the surface...
    min_gap = np.array([[0.001, 0, 0, 0], [0.0035, 0, 0, 0], [0.006, 0, 0, 0]], np.float32)
    judged = ref.swing_clearance_contact_ref(phase, walk, contact, min_gap, 0.004)
    g = ref.r_gait(phase, judged, walk, params)
    # ...by 1 mm and 3.5 mm (below the clearance: judged touching) and 6 mm (above)
    assert g.tolist() == [2 * params.g_scale, 2 * params.g_scale, 4 * params.g_scale]
    assert ref.r_gait(phase, contact, walk, params).tolist() == [4 * params.g_scale] * 3
