"""magwarp.deploy: the runtime without warp/torch, its EPM rules and observation state, and
sim-to-sim: the ONNX policy driven through the runtime matches the torch policy in the env.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from magwarp.cli.app import main
from magwarp.kernels.reference.observations import observation_layout
from test_export import random_checkpoint, torch_outputs

from magwarp.deploy import ClimbRuntime, EpmRule, Measurement

REPO = Path(__file__).resolve().parent.parent
TOL = 1e-5
BLOCK = """
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("warp", "torch", "newton"):
            raise ImportError(f"{name} is blocked in this test")
sys.meta_path.insert(0, _Block())
"""


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    root = tmp_path_factory.mktemp("deploy")
    ckpt = random_checkpoint(root / "toy.pt", seed=1)
    main(["export", "--policy", str(ckpt), "--out", str(root / "toy.onnx")])
    return {"ckpt": ckpt, "onnx": root / "toy.onnx", "root": root}


def _measurements(steps: int, batch: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        g = rng.standard_normal((batch, 3))
        out.append({
            "q": rng.uniform(-1, 1, (batch, 12)), "qd": rng.uniform(-3, 3, (batch, 12)),
            "gravity_b": g / np.linalg.norm(g, axis=1, keepdims=True),
            "ang_vel_b": rng.uniform(-1, 1, (batch, 3)),
            "foot_pos_b": rng.uniform(-0.2, 0.2, (batch, 4, 3)),
            "command": rng.uniform(-0.5, 0.5, (batch, 3)),
        })  # fmt: skip
    return out


def _drive(runtime: ClimbRuntime, meas: list[dict], reset_at: int) -> dict[str, np.ndarray]:
    rows: dict[str, list] = {"obs": [], "actions": [], "targets": [], "on": [], "pulses": []}
    for k, m in enumerate(meas):
        if k == reset_at:
            runtime.reset(np.array([True, False]))
        o = runtime.step(Measurement(**m))
        for key, v in (("obs", o.obs), ("actions", o.actions), ("targets", o.joint_targets),
                       ("on", o.magnet_on), ("pulses", o.pulses)):  # fmt: skip
            rows[key].append(v)
    return {k: np.stack(v) for k, v in rows.items()}


def test_runtime_runs_without_warp_or_torch_and_computes_the_policy(model, tmp_path):
    meas = _measurements(8, 2)
    np.savez(tmp_path / "meas.npz", **{f"{k}_{i}": v for i, m in enumerate(meas)
                                       for k, v in m.items()})  # fmt: skip
    code = BLOCK + textwrap.dedent(f"""
        import numpy as np
        from magwarp.deploy import ClimbRuntime, Measurement
        data = np.load({str(tmp_path / "meas.npz")!r})
        names = ("q", "qd", "gravity_b", "ang_vel_b", "foot_pos_b", "command")
        rt = ClimbRuntime({str(model["onnx"])!r}, num_robots=2, epm_rule="hardware")
        out = {{"obs": [], "actions": [], "targets": [], "on": [], "pulses": []}}
        for k in range(8):
            if k == 5:
                rt.reset(np.array([True, False]))
            o = rt.step(Measurement(**{{n: data[f"{{n}}_{{k}}"] for n in names}}))
            for key, v in (("obs", o.obs), ("actions", o.actions), ("targets", o.joint_targets),
                           ("on", o.magnet_on), ("pulses", o.pulses)):
                out[key].append(v)
        np.savez({str(tmp_path / "out.npz")!r}, **{{k: np.stack(v) for k, v in out.items()}})
        assert not any(m.split(".")[0] in ("warp", "torch", "newton") for m in sys.modules)
        print("ok")
    """)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=300, env=env)  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-2000:]
    sub = dict(np.load(tmp_path / "out.npz"))
    here = _drive(ClimbRuntime(model["onnx"], 2, epm_rule="hardware"), meas, reset_at=5)
    for key in here:
        assert np.array_equal(sub[key], here[key]), key
    # the ONNX actions are the torch policy's for the runtime's observations
    want = torch_outputs(model["ckpt"], here["obs"].reshape(-1, here["obs"].shape[-1]))
    assert np.abs(here["actions"].reshape(-1, 16) - want["actions"]).max() <= TOL
    # joint targets = nominal + 0.5 clip(a, +-4), except on an episode's settle step
    # (the first step of both robots, robot 0's step after its reset at k = 5): nominal
    rt = ClimbRuntime(model["onnx"], 2)
    assert rt.info.settle_steps == 1
    expect = rt.info.nominal_q + 0.5 * np.clip(here["actions"][..., :12], -4, 4)
    expect[0, :] = rt.info.nominal_q
    expect[5, 0] = rt.info.nominal_q
    assert np.allclose(here["targets"], expect, atol=1e-6)
    assert not np.allclose(here["targets"][0], here["targets"][1], atol=1e-3)


def test_runtime_observation_state_filter_history_clock_and_targets(model):
    layout = observation_layout()
    sl = layout.proprio.slices
    rt = ClimbRuntime(model["onnx"], 2)
    meas = _measurements(3, 2, seed=5)
    o1 = rt.step(Measurement(**meas[0]))
    o2 = rt.step(Measurement(**meas[1]))
    q1, q2 = meas[0]["q"], meas[1]["q"]
    # first step: raw values, history filled with the current q, targets nominal, clock 0
    assert np.allclose(o1.obs[:, sl["q"]], q1, atol=1e-6)
    assert np.allclose(o1.obs[:, sl["q_hist"]], np.tile(q1, 3), atol=1e-6)
    assert np.allclose(o1.obs[:, sl["target_hist"]], np.tile(rt.info.nominal_q, 2), atol=1e-6)
    assert np.allclose(o1.obs[:, sl["clock"]][:, 0::2], np.sin(0.5 * np.pi * np.arange(1, 5)))
    # second step: low-pass (alpha 0.35) on filtered blocks, raw clock and command
    a = 0.35
    assert np.allclose(o2.obs[:, sl["q"]], (1 - a) * q1 + a * q2, atol=1e-6)
    o3 = rt.step(Measurement(**meas[2]))
    hist3 = np.concatenate([q2, q1, q1], axis=1)  # q at t-1, t-2, t-3, newest first
    assert np.allclose(o3.obs[:, sl["q_hist"]], (1 - a) * o2.obs[:, sl["q_hist"]] + a * hist3,
                       atol=1e-6)  # fmt: skip
    targets = (1 - a) * np.tile(rt.info.nominal_q, 2) + a * np.concatenate(
        [o1.joint_targets, np.broadcast_to(rt.info.nominal_q, (2, 12))], axis=1
    )
    assert np.allclose(o2.obs[:, sl["target_hist"]], targets, atol=1e-6)
    phase = 2 * np.pi * 0.02 / 1.2 + 0.5 * np.pi * np.arange(1, 5)
    assert np.allclose(o2.obs[:, sl["clock"]][:, 1::2], np.cos(phase), atol=1e-6)
    assert np.allclose(o2.obs[:, sl["command"]], meas[1]["command"], atol=1e-6)


def test_epm_rules_sim_and_hardware():
    c = [0.9, 0.3, 0.3, 0.3, 0.9, 0.9, 0.9]  # contact probability of one foot, per step
    a = [1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 1.0]  # magnet command
    runs = {}
    for rule in ("sim", "hardware"):
        epm = EpmRule(1, rule, dt=0.02, release_time=0.02)
        epm.reset(on=False)
        ons, pulses = [], []
        for ck, ak in zip(c, a, strict=True):
            on, p = epm.step(np.full((1, 4), ak), np.full((1, 4), ck))
            ons.append(int(on[0, 0]))
            pulses.append(int(p[0, 0]))
        runs[rule] = (ons, pulses)
    assert runs["sim"] == ([1, 0, 0, 0, 1, 0, 1], [1, -1, 0, 0, 1, -1, 1])
    # hardware: ON holds through one 20 ms step of low contact, drops once it is > 20 ms;
    # a magnet command below 0.5 releases at once
    assert runs["hardware"] == ([1, 1, 0, 0, 1, 0, 1], [1, 0, -1, 0, 1, -1, 1])
    with pytest.raises(Exception, match="EPM rule"):
        EpmRule(1, "sometimes")


def _env_and_controllers(model, overrides=(), horizon_s=0.3):
    from magwarp.env import ClimbEnv
    from magwarp.evaluation.onnx_controller import OnnxController
    from magwarp.evaluation.runner import (
        EvalOptions,
        PolicyController,
        check_device,
        eval_env_config,
        set_condition,
    )

    pc, oc = PolicyController(model["ckpt"]), OnnxController(model["onnx"])
    # 0.3 s episodes: every world resets (time-out or fall) several times in 50 steps
    opts = EvalOptions(episodes=3, horizon_s=horizon_s, worlds=3, seed=1,
                       overrides=tuple(overrides))  # fmt: skip
    check_device("cpu")
    env = ClimbEnv(eval_env_config(pc.base_env_config(), opts, False, 90.0, 1.0))
    pc.bind(env)
    oc.bind(env)
    set_condition(env, 90.0, 1.0)
    return env, pc, oc


@pytest.mark.parametrize("rule", ["sim", "hardware"])
def test_sim_to_sim_runtime_matches_the_torch_policy_step_by_step(model, rule, torch_one_thread):
    import warp as wp

    env, pc, oc = _env_and_controllers(model, [f"adhesion.epm_rule={rule}"])
    env.reset()
    epm_cmd = wp.to_torch(env.adhesion.epm_cmd)
    diff = {"actions": 0.0, "contact": 0.0, "obs": 0.0}
    resets = epm_mismatch = rule_matters = 0
    for _ in range(50):
        actions, contact = oc.act(env)  # from the raw signals, not env.obs
        with torch.inference_mode():
            a_ref, c_ref = pc.act(env)  # from env.obs
        diff["actions"] = max(diff["actions"], float((actions - a_ref).abs().max()))
        diff["contact"] = max(diff["contact"], float((contact - c_ref).abs().max()))
        diff["obs"] = max(diff["obs"], float(np.abs(oc.last.obs - env.obs.numpy()).max()))
        env.step(actions, contact_prob=contact)
        live = env.done.numpy() == 0  # an ended world is reset (magnets placed ON)
        resets += int((~live).sum())
        epm_mismatch += int((epm_cmd.numpy()[live] != oc.last.magnet_on[live]).sum())
        memoryless = (contact.numpy() >= 0.5) & (actions.numpy()[:, 12:] >= 0.5)
        rule_matters += int((memoryless[live] != oc.last.magnet_on[live]).sum())
    assert diff["actions"] <= TOL and diff["contact"] <= TOL and diff["obs"] <= TOL, diff
    assert epm_mismatch == 0  # the runtime's EPM command is the env's, foot by foot
    assert resets >= 3
    assert (rule_matters > 0) == (rule == "hardware")


def _clock_lead(env, oc, steps: int) -> tuple[float, list[np.ndarray]]:
    """Step ``env`` with the ONNX runtime's actions: the largest gap between the runtime's
    observation and the env's, and each step's gait time less episode time (W,)."""
    diff, lead = 0.0, []
    for _ in range(steps):
        actions, contact = oc.act(env)  # from the raw signals, not env.obs
        diff = max(diff, float(np.abs(oc.last.obs - env.obs.numpy()).max()))
        env.step(actions, contact_prob=contact)
        lead.append(env.buf.gait_time.numpy() - env.buf.ep_time.numpy())
    return diff, lead


def test_sim_to_sim_runtime_follows_the_envs_gait_time_when_a_failed_foot_swings_next(
    model, torch_one_thread
):
    """``sim.failed_foot_swings_next`` at p_attach 0.6: the env's clock jumps in some worlds,
    and the runtime, told the failed draws as pad_failed, observes the same clock."""
    from magwarp.evaluation.runner import set_condition

    env, _pc, oc = _env_and_controllers(model, ["sim.failed_foot_swings_next=true"])
    assert oc.runtime.failed_foot_swings_next
    set_condition(env, 90.0, 0.6)
    env.reset()
    diff, lead = _clock_lead(env, oc, 50)
    assert diff <= TOL
    assert sum(int((d > 0.1).sum()) for d in lead) > 0  # the rule moved the clock ahead


def test_runtime_gait_rule_needs_the_pads_and_moves_the_clock_to_a_failed_pad(model):
    from magwarp.deploy import DeployError

    layout = observation_layout()
    clock = layout.proprio.slices["clock"]
    rt = ClimbRuntime(model["onnx"], 2, failed_foot_swings_next=True)
    assert not ClimbRuntime(model["onnx"], 2).failed_foot_swings_next  # the export's default
    meas = _measurements(3, 2, seed=3)
    with pytest.raises(DeployError, match="pad_failed"):
        rt.step(Measurement(**meas[0]))
    failed = np.array([[False, True, False, False], [False] * 4])
    rt.reset()
    o1 = rt.step(Measurement(**meas[0], pad_failed=failed))  # the first step: clock 0
    o2 = rt.step(Measurement(**meas[1], pad_failed=failed))
    assert np.allclose(o1.obs[:, clock][:, 0::2], np.sin(0.5 * np.pi * np.arange(1, 5)))
    for robot, t in ((0, 0.62), (1, 0.02)):  # FR failed: robot 0 jumps to FR's window
        phase = 2 * np.pi * t / 1.2 + 0.5 * np.pi * np.arange(1, 5)
        assert np.allclose(o2.obs[robot, clock][0::2], np.sin(phase), atol=1e-5)
    assert rt.time.tolist() == pytest.approx([0.04, 0.04])  # the settle clock is not moved
    with pytest.raises(DeployError, match=r"\(2, 4\)"):
        rt.step(Measurement(**meas[2], pad_failed=failed[:1]))


def test_sim_to_sim_runtime_follows_the_envs_clock_when_swings_wait_for_touchdown(
    model, torch_one_thread
):
    """``sim.swing_waits_for_touchdown`` with the swing lift: the env's clock holds in some
    worlds, and the runtime, told the feet in the air as pad_airborne, observes the same
    clock."""
    from magwarp.evaluation.runner import set_condition

    overrides = ["sim.swing_waits_for_touchdown=true", "sim.swing_lift=0.04"]
    env, _pc, oc = _env_and_controllers(model, overrides, horizon_s=3.0)
    assert oc.runtime.swing_waits_for_touchdown
    set_condition(env, 0.0, 1.0)  # on the floor, where the untrained policy stands
    env.reset()
    diff, lead = _clock_lead(env, oc, 150)
    assert diff <= TOL
    assert sum(int((d < -0.01).sum()) for d in lead) > 0  # the wait held the clock back


def test_runtime_touchdown_wait_needs_the_pads_and_holds_the_clock_for_a_pad_in_the_air(model):
    from magwarp.kernels.reference.gait import swing_window_f32

    from magwarp.deploy import DeployError

    rt = ClimbRuntime(model["onnx"], 2, swing_waits_for_touchdown=True)
    assert not ClimbRuntime(model["onnx"], 2).swing_waits_for_touchdown  # the export's default
    meas = _measurements(20, 2, seed=4)
    with pytest.raises(DeployError, match="pad_airborne"):
        rt.step(Measurement(**meas[0]))
    rt.reset()
    air = np.zeros((2, 4), dtype=bool)
    for k in range(20):
        air[0, 0] = k >= 1  # robot 0's RR pad is in the air from the second step on
        rt.step(Measurement(**meas[k], pad_airborne=air.copy()))
    # robot 0 holds at the end of FL's window (window 0), robot 1 went on into RL's
    assert swing_window_f32(rt.gait_time).tolist() == [0, 1]
    assert rt.gait_time[0] < 0.3 < rt.gait_time[1]
    assert rt.time.tolist() == pytest.approx([0.4, 0.4])  # the episode time is not held
    with pytest.raises(DeployError, match=r"\(2, 4\)"):
        rt.step(Measurement(**meas[0], pad_airborne=air[:1]))


def test_independent_rollouts_of_onnx_and_torch_agree(model, torch_one_thread):
    from magwarp.evaluation.runner import set_condition

    env, pc, oc = _env_and_controllers(model)
    runs = []
    for controller in (pc, oc):
        set_condition(env, 90.0, 1.0)
        env.reset()
        steps = []
        for _ in range(50):
            with torch.inference_mode():
                actions, contact = controller.act(env)
            steps.append(actions.clone().numpy())
            env.step(actions, contact_prob=contact)
        runs.append(np.stack(steps))
    # float32 differences (<= 1e-5 per step) pass through contact physics for 50 steps.
    # A touchdown that one rollout crosses a physics step before the other desyncs that
    # world for a few steps (onnxruntime 1.32: one world, 4 of 50 steps, up to 2e-2);
    # the rollouts must agree elsewhere and have re-converged by the end.
    per_world_step = np.abs(runs[0] - runs[1]).max(axis=2)
    agree = per_world_step <= 1e-3
    assert agree.mean(axis=0).min() >= 0.9, per_world_step.max(axis=0)
    assert agree[-10:].all(), per_world_step[-10:].max(axis=0)
    assert np.abs(runs[0]).max() > 0.5


def test_eval_cli_runs_the_onnx_export(model, tmp_path, capsys):
    from magwarp.evaluation.report import check_schema

    docs = {}
    for kind in ("ckpt", "onnx"):
        out = tmp_path / f"{kind}.json"
        main(["eval", "--policy", str(model[kind]), "--episodes", "2", "--horizon", "0.2",
              "--p-attach", "0.85", "--json", str(out)])  # fmt: skip
        docs[kind] = json.loads(out.read_text())
        check_schema(docs[kind])
    onnx_doc, pt_doc = docs["onnx"], docs["ckpt"]
    assert onnx_doc["controller"] == "policy" and onnx_doc["label"] == "full"
    assert onnx_doc["config"]["policy_format"] == "onnx"
    assert onnx_doc["config"]["env"] == pt_doc["config"]["env"]
    (r_o,), (r_t,) = onnx_doc["results"], pt_doc["results"]
    assert r_o["terminations"] == r_t["terminations"]
    assert r_o["adhesion_failures"] == r_t["adhesion_failures"]
    assert abs(r_o["vel_rmse"]["mean"] - r_t["vel_rmse"]["mean"]) < 1e-3


def test_missing_or_broken_onnx_file_is_one_line(model, tmp_path, capsys):
    (tmp_path / "broken.onnx").write_bytes(b"\x00not onnx")
    for path, needle in ((tmp_path / "missing.onnx", "not found"),
                         (tmp_path / "broken.onnx", "cannot load")):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            main(["eval", "--policy", str(path), "--episodes", "1"])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and len(err.splitlines()) == 1 and needle in err, err


@pytest.mark.parametrize(
    ("sim", "relative"),
    [({"swing_lift": 0.02}, False), ({"swing_lift": 0.02, "swing_stride": 0.06}, False),
     ({"swing_lift": 0.02, "swing_stride": 0.06}, True),
     ({"swing_lift": 0.02, "swing_stride": 0.06, "touchdown_press": 0.01}, True)],
    ids=["lift", "lift+stride", "lift+stride, relative", "lift+stride+press, relative"],
)  # fmt: skip
def test_runtime_adds_the_envs_swing_priors_to_its_joint_targets(sim, relative, tmp_path,
                                                                  torch_one_thread):  # fmt: skip
    """A policy trained with ``sim.swing_lift`` (and ``sim.swing_stride``, observed with
    ``observations.stride_relative`` or not): its export carries them, and the runtime's
    joint targets are the env's, priors included, step by step (so its observations are
    the env's too)."""
    ckpt = random_checkpoint(tmp_path / "prior.pt", seed=2,
                             observations={"stride_relative": relative}, **sim)  # fmt: skip
    main(["export", "--policy", str(ckpt), "--out", str(tmp_path / "prior.onnx")])
    model = {"ckpt": ckpt, "onnx": tmp_path / "prior.onnx"}
    env, _pc, oc = _env_and_controllers(model)
    info = oc.runtime.info
    assert env.cfg.sim.swing_lift == info.swing_lift == 0.02
    assert env.cfg.sim.swing_stride == info.swing_stride == sim.get("swing_stride", 0.0)
    assert env.cfg.sim.touchdown_press == info.touchdown_press == sim.get("touchdown_press", 0.0)
    assert env.cfg.observations.stride_relative == info.stride_relative == relative
    env.reset()
    nominal = info.nominal_q
    diff, lifted, obs_diff = 0.0, 0, 0.0
    for _ in range(50):
        actions, contact = oc.act(env)
        obs_diff = max(obs_diff, float(np.abs(oc.last.obs - env.obs.numpy()).max()))
        env.step(actions, contact_prob=contact)
        live = env.done.numpy() == 0  # an ended world's targets are reset
        got = oc.last.joint_targets[live]
        diff = max(diff, float(np.abs(got - env.buf.target.numpy()[live]).max(initial=0.0)))
        plain = nominal + 0.5 * np.clip(oc.last.actions[live, :12], -4, 4)
        settling = np.all(got == nominal, axis=1)  # the settle step: nominal, no prior
        lifted += int(((np.abs(got - plain) > 1e-3).any(axis=1) & ~settling).sum())
    assert diff <= TOL and obs_diff <= TOL, (diff, obs_diff)
    assert lifted > 20  # the prior is there, not only equal on both sides
