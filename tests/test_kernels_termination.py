"""Termination kernel (magwarp.kernels.termination) vs its NumPy twin and hand cases."""

from __future__ import annotations

import os

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.reference import termination as ref
from magwarp.kernels.reference.termination import TerminationParams
from magwarp.kernels.termination import check_termination

DEVICE = os.environ.get("MAGWARP_TEST_DEVICE", "cpu")  # cuda:0 on a GPU host
G = 9.81


def gravity(theta: float, w: int = 1) -> np.ndarray:
    """g(theta) = R_y(theta) (0, 0, -9.81) (DESIGN.md section 1)."""
    return np.tile([-G * np.sin(theta), 0.0, -G * np.cos(theta)], (w, 1))


def nominal(w: int = 1, theta: float = 0.0) -> dict:
    """A robot standing still at its nominal height: z 0.15 m, up = +z, zero velocity."""
    return {
        "base_pos": np.tile([0.1, -0.2, 0.15], (w, 1)),
        "base_lin_vel": np.zeros((w, 3)),
        "gravity": gravity(theta, w),
        "base_up": np.tile([0.0, 0.0, 1.0], (w, 1)),
        "base_min_z": np.full(w, 0.11),
        "state_finite": np.ones(w, dtype=np.int32),
        "attached": np.ones((w, 4), dtype=np.int32),
        "command": np.tile([0.3, 0.0, 0.0], (w, 1)),
        "all_attached_time": np.zeros(w),
        "dt": 0.02,
        "episode_time": np.full(w, 1.0),
        "horizon": 10.0,
    }


class Kernel:
    """Device arrays for one batch; ``step`` runs the kernel (timer kept on device)."""

    def __init__(self, d: dict, params: TerminationParams | None = None):
        self.params = params
        w = np.asarray(d["base_pos"]).shape[0]

        def arr(name: str, dtype) -> wp.array:
            np_dtype = np.int32 if dtype == wp.int32 else np.float32
            return wp.array(np.asarray(d[name], dtype=np_dtype), dtype=dtype, device=DEVICE)

        self.a = {n: arr(n, wp.vec3) for n in ("base_pos", "base_lin_vel", "gravity", "base_up")}
        self.a["command"] = arr("command", wp.vec3)
        self.a["base_min_z"] = arr("base_min_z", wp.float32)
        self.a["episode_time"] = arr("episode_time", wp.float32)
        self.a["all_attached_time"] = arr("all_attached_time", wp.float32)
        self.a["state_finite"] = arr("state_finite", wp.int32)
        self.a["attached"] = arr("attached", wp.int32)
        d.setdefault("release_time", np.zeros(w))
        self.release = arr("release_time", wp.float32)
        self.out = {
            n: wp.zeros(w, dtype=wp.int32, device=DEVICE)
            for n in ("fell", "stuck", "time_out", "done", "cause")
        }
        self.dt, self.horizon = d["dt"], d["horizon"]

    def step(self) -> dict:
        check_termination(
            **self.a, dt=self.dt, horizon=self.horizon, **self.out, params=self.params,
            release_time=self.release,
        )  # fmt: skip
        r = {n: a.numpy() for n, a in self.out.items()}
        r["all_attached_time"] = self.a["all_attached_time"].numpy()
        r["release_time"] = self.release.numpy()
        return r


def run_kernel(d: dict, params: TerminationParams | None = None) -> dict:
    return Kernel(d, params).step()


def run_ref(d: dict, params: TerminationParams | None = None) -> ref.TerminationResult:
    return ref.check_termination_ref(**d, params=params)


# --------------------------------------------------------------------------- twin


@pytest.mark.parametrize("seed", [0, 1])
def test_kernel_matches_twin(seed: int):
    rng = np.random.default_rng(seed)
    w = 500
    up = rng.normal(size=(w, 3)) + np.array([0.0, 0.0, 1.5])
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    theta = rng.uniform(0.0, np.pi, w)
    g = np.stack([-G * np.sin(theta), np.zeros(w), -G * np.cos(theta)], 1)
    g[:10] = 0.0  # zero gravity: the speed test is skipped
    pos = np.c_[rng.normal(0, 1, (w, 2)), rng.uniform(0.0, 0.5, w)]
    pos[rng.random(w) < 0.02, 1] = np.nan
    cmd = rng.uniform(-0.5, 0.5, (w, 3))
    cmd[rng.random(w) < 0.3] = 0.0
    att = (rng.random((w, 4)) < 0.9).astype(np.int32)
    d = {
        "base_pos": pos,
        "base_lin_vel": rng.normal(0.0, 1.0, (w, 3)),
        "gravity": g,
        "base_up": up,
        "base_min_z": rng.uniform(-0.01, 0.2, w),
        "state_finite": (rng.random(w) > 0.03).astype(np.int32),
        "attached": att,
        "command": cmd,
        "all_attached_time": rng.uniform(4.0, 6.0, w),
        "dt": 0.02,
        "episode_time": rng.uniform(0.0, 12.0, w),
        "horizon": 10.0,
        "release_time": rng.choice([0.0, 0.02, 0.04, 0.06, 0.08, 0.1], w),
    }
    params = (
        TerminationParams()
        if seed == 0
        else TerminationParams(max_tilt=1.0, stuck_time=4.5, min_release_time=0.1)
    )
    k = run_kernel(d, params)
    r = run_ref(d, params)
    for name in ("fell", "stuck", "time_out", "done", "cause"):
        np.testing.assert_array_equal(k[name], getattr(r, name), err_msg=name)
    np.testing.assert_array_equal(k["all_attached_time"], r.all_attached_time)
    np.testing.assert_array_equal(k["release_time"], r.release_time)
    if seed == 1:  # the minimum release both restarts some timers and keeps others
        gap = np.any(att == 0, axis=1)
        kept = gap & (r.all_attached_time > 0)
        assert kept.any() and (gap & (r.all_attached_time == 0)).any()
    # the draw exercises every cause
    assert set(np.unique(r.cause)) == set(range(8))
    flags = r.fell + r.stuck + r.time_out
    np.testing.assert_array_equal(flags, r.done)  # exclusive flags
    np.testing.assert_array_equal(np.isin(r.cause, ref.FELL_CAUSES), r.fell != 0)


# --------------------------------------------------------------------------- hand cases


@pytest.mark.parametrize("theta", [0.0, np.pi / 2, np.pi])
def test_nominal_standing_robot_never_terminates(theta: float):
    d = nominal(4, theta)
    d["command"][1] = 0.0  # one standing command
    r = run_kernel(d)
    assert not r["done"].any() and not r["cause"].any()
    np.testing.assert_allclose(r["all_attached_time"], 0.02)


def _cause_of(d: dict) -> int:
    k = run_kernel(d)
    r = run_ref(d)
    assert k["cause"][0] == r.cause[0]
    assert k["done"][0] == 1 and k["fell"][0] == (1 if k["cause"][0] <= 5 else 0)
    return int(k["cause"][0])


def test_each_cause():
    d = nominal()
    d["base_lin_vel"] = np.array([[0.0, 0.0, -1.6]])  # floor: falling along -z
    assert _cause_of(d) == ref.CAUSE_FALL_SPEED
    d = nominal(theta=np.pi / 2)  # wall: gravity along -x; sliding down at 1.6 m/s
    d["base_lin_vel"] = np.array([[-1.6, 0.0, 0.0]])
    assert _cause_of(d) == ref.CAUSE_FALL_SPEED
    d = nominal()
    d["base_pos"][0, 2] = 0.41
    d["base_min_z"][0] = 0.37
    assert _cause_of(d) == ref.CAUSE_HEIGHT
    d = nominal()
    a = np.radians(95.0)
    d["base_up"] = np.array([[np.sin(a), 0.0, np.cos(a)]])
    assert _cause_of(d) == ref.CAUSE_TILT
    d = nominal()
    d["base_min_z"][0] = 0.0005
    assert _cause_of(d) == ref.CAUSE_BASE_CONTACT
    d = nominal()
    d["state_finite"][0] = 0
    assert _cause_of(d) == ref.CAUSE_NON_FINITE
    d = nominal()
    d["base_lin_vel"] = np.array([[np.inf, 0.0, 0.0]])
    assert _cause_of(d) == ref.CAUSE_NON_FINITE
    d = nominal()
    d["all_attached_time"][0] = 5.0
    assert _cause_of(d) == ref.CAUSE_STUCK
    d = nominal()
    d["episode_time"][0] = 10.0
    assert _cause_of(d) == ref.CAUSE_TIME_OUT


def test_below_thresholds_is_no_termination():
    d = nominal()
    d["base_lin_vel"] = np.array([[0.0, 0.0, -1.4]])
    d["base_pos"][0, 2] = 0.39
    a = np.radians(85.0)
    d["base_up"] = np.array([[0.0, np.sin(a), np.cos(a)]])
    d["base_min_z"][0] = 0.002
    d["all_attached_time"][0] = 4.9
    d["episode_time"][0] = 9.99
    assert run_kernel(d)["done"][0] == 0
    # moving away from gravity (pushing off the floor upward) is not "falling"
    d = nominal()
    d["base_lin_vel"] = np.array([[0.0, 0.0, 3.0]])
    assert run_kernel(d)["done"][0] == 0


def test_priority_non_finite_first_and_fell_beats_stuck_and_time_out():
    d = nominal()
    d["state_finite"][0] = 0
    d["base_pos"][0, 2] = 1.0
    d["all_attached_time"][0] = 9.0
    d["episode_time"][0] = 20.0
    r = run_kernel(d)
    assert r["cause"][0] == ref.CAUSE_NON_FINITE
    assert (r["fell"][0], r["stuck"][0], r["time_out"][0]) == (1, 0, 0)
    d = nominal()
    d["all_attached_time"][0] = 9.0
    d["episode_time"][0] = 20.0
    r = run_kernel(d)
    assert r["cause"][0] == ref.CAUSE_STUCK
    assert (r["fell"][0], r["stuck"][0], r["time_out"][0]) == (0, 1, 0)


def test_stuck_timer_accumulates_and_resets():
    d = nominal(2)
    d["command"][1] = 0.0  # world 1 stands: never stuck
    k = Kernel(d)
    for _ in range(240):  # 4.8 s with all four attached
        r = k.step()
        assert not r["stuck"].any()
    np.testing.assert_allclose(r["all_attached_time"], 4.8, rtol=1e-4)
    # world 0 lifts one foot for one step: its timer resets
    k.a["attached"].assign(np.array([[1, 1, 0, 1], [1, 1, 1, 1]], dtype=np.int32))
    r = k.step()
    assert r["all_attached_time"][0] == 0.0 and r["all_attached_time"][1] > 4.8
    k.a["attached"].assign(np.ones((2, 4), dtype=np.int32))
    for _ in range(240):
        r = k.step()
    assert not r["stuck"].any()  # world 0 restarted at 0; world 1 is standing
    assert r["all_attached_time"][1] > 9.0
    for _ in range(20):
        r = k.step()
    assert r["stuck"][0] == 1 and r["cause"][0] == ref.CAUSE_STUCK
    assert r["stuck"][1] == 0 and r["done"][1] == 0


@pytest.mark.parametrize("backend", ["kernel", "twin"])
def test_min_release_time_ignores_short_gaps(backend: str):
    """With a 0.1 s minimum release a 1-step magnet blip does not restart the timer, a
    5-step release does; the paper's rule (0) restarts it on the blip."""
    blip = np.array([[1, 0, 1, 1]], dtype=np.int32)
    four = np.ones((1, 4), dtype=np.int32)

    def timers(min_release: float, gaps: list[int]) -> list[float]:
        """The all-attached timer after 1 s attached, then each gap followed by 1 s."""
        d = nominal(1)
        params = TerminationParams(min_release_time=min_release)
        k = Kernel(d, params)
        state = {"t": np.zeros(1), "r": np.zeros(1)}

        def step(att: np.ndarray) -> float:
            if backend == "kernel":
                k.a["attached"].assign(att)
                return float(k.step()["all_attached_time"][0])
            res = ref.check_termination_ref(
                **{**d, "attached": att, "all_attached_time": state["t"],
                   "release_time": state["r"]}, params=params,
            )  # fmt: skip
            state["t"], state["r"] = res.all_attached_time, res.release_time
            return float(res.all_attached_time[0])

        out = []
        for _ in range(50):
            t = step(four)
        out.append(t)
        for n in gaps:
            for _ in range(n):
                step(blip)
            for _ in range(50):
                t = step(four)
            out.append(t)
        return out

    # 1.0 s, then a 1-step blip (+1 s), then 4 steps (+1 s), then 5 steps (restart)
    np.testing.assert_allclose(timers(0.1, [1, 4, 5]), [1.0, 2.02, 3.1, 1.0], rtol=1e-4)
    np.testing.assert_allclose(timers(0.0, [1, 4, 5]), [1.0, 1.0, 1.0, 1.0], rtol=1e-4)


def test_min_release_time_needs_the_state():
    d = nominal(1)
    d["attached"] = np.array([[1, 0, 1, 1]], dtype=np.int32)
    params = TerminationParams(min_release_time=0.1)
    with pytest.raises(ValueError, match="release_time"):
        ref.check_termination_ref(**{k: v for k, v in d.items() if k != "release_time"},
                                  params=params)  # fmt: skip
    k = Kernel(d, params)
    with pytest.raises(ValueError, match="release_time"):
        check_termination(**k.a, dt=k.dt, horizon=k.horizon, **k.out, params=params)
    # the default rule runs without it (a scratch array), as before
    r = run_ref({kk: v for kk, v in d.items() if kk != "release_time"})
    assert r.all_attached_time[0] == 0.0


def test_fell_cause_ref_shared_function():
    d = nominal(3)
    d["base_pos"][1, 2] = 0.5
    d["base_min_z"][2] = -0.01
    c = ref.fell_cause_ref(
        d["base_pos"], d["base_lin_vel"], d["gravity"], d["base_up"], d["base_min_z"],
        d["state_finite"],
    )  # fmt: skip
    np.testing.assert_array_equal(c, [0, ref.CAUSE_HEIGHT, ref.CAUSE_BASE_CONTACT])


def test_params_validation():
    with pytest.raises(ValueError):
        TerminationParams(stuck_time=0.0)
    with pytest.raises(ValueError):
        TerminationParams(max_tilt=4.0)
    with pytest.raises(ValueError):
        TerminationParams(min_release_time=-0.1)
