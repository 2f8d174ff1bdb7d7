"""`magwarp eval` end to end on the CPU: hold on the wall, the JSON contract, bad input.

The hold runs use 4 episodes on 4 worlds with a 1.5 s horizon; one module fixture runs
them once (p_attach 1.0 and 0.0 in one call, one env) for all the checks.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from magwarp.cli import app as app_mod
from magwarp.cli import commands_eval

from magwarp.config import to_dict
from magwarp.errors import MagwarpError
from magwarp.evaluation.report import RESULT_KEYS, TOP_KEYS, check_schema
from magwarp.evaluation.runner import EvalOptions, make_controller, validate

HORIZON = 1.5


def _main(args: list[str]) -> None:
    if not any(c.name == "eval" for c in app_mod.app.registered_commands):
        commands_eval.register(app_mod.app)
    app_mod.main(args)


def _strict_loads(text: str):
    def bad(name):
        raise ValueError(f"non-strict JSON constant {name}")

    return json.loads(text, parse_constant=bad)


@pytest.fixture(scope="module")
def hold_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    _main([
        "eval", "--controller", "hold", "--episodes", "4", "--worlds", "4",
        "--horizon", str(HORIZON), "--p-attach", "1.0,0.0", "--theta", "90", "--seed", "3",
        "--json", str(out / "hold.json"), "--markdown", str(out / "hold.md"),
    ])  # fmt: skip
    text = (out / "hold.json").read_text()
    return _strict_loads(text), (out / "hold.md").read_text()


def test_hold_on_the_wall_keeps_every_episode_at_p1_and_loses_every_one_at_p0(hold_run):
    doc, _ = hold_run
    kept, lost = doc["results"]
    assert (kept["p_attach"], lost["p_attach"]) == (1.0, 0.0)
    assert kept["episodes"] == lost["episodes"] == 4
    assert kept["early_termination_rate"] == 0.0
    assert kept["terminations"] == {"fell": 0, "stuck": 0}
    assert kept["avg_walking_time"] == {"mean": pytest.approx(HORIZON), "std": pytest.approx(0)}
    assert kept["adhesion_failures"] == 0
    assert kept["retention"]["mean"] == pytest.approx(1.0)
    assert all(v == {"mean": None, "std": None, "n": 0} for v in kept["recovery_rate"].values())
    assert lost["early_termination_rate"] == 1.0
    assert lost["terminations"] == {"fell": 4, "stuck": 0}
    assert lost["avg_walking_time"]["mean"] < 0.5
    assert lost["retention"]["mean"] == 0.0
    # every foot fails its placement draw at t = 0 and the robot falls within 1.2 s
    assert lost["adhesion_failures"] == 16
    assert lost["recovery_rate"]["1.2"] == {"mean": 0.0, "std": 0.0, "n": 4}
    # T_hor - dT < 0: no failure is counted at 2.4 or 3.6 s
    assert lost["recovery_rate"]["2.4"]["mean"] is None
    assert lost["recovery_rate"]["3.6"]["n"] == 0
    # the diagnostics: every placement draw failed at p 0, none at p 1; the hold stands
    # still on the wall under its standing command (no gain) and falls off at p 0
    assert kept["placement_failures"]["0"] == {"episodes": 4, "early_terminated": 0}
    assert lost["placement_failures"]["4"] == {"episodes": 4, "early_terminated": 4}
    assert kept["tracking"]["gain"] == {"vx": None, "vy": None, "wz": None}
    assert kept["tracking"]["speed"]["mean"] < 0.02
    assert lost["tracking"]["speed"]["mean"] > 0.1
    # no foot lifts off past the lift-off height, so no touchdown is counted
    assert kept["touchdown_tilt"]["count"] == 0 and kept["touchdown_tilt"]["mean_deg"] is None


def test_gait_prior_walks_on_the_wall_where_the_hold_stands(tmp_path):
    """``--controller gait``: the swing lift and stride with nominal joint actions and the
    clock's magnets walk on the wall at p_attach 1.0 under the moving commands, towards
    the command (a positive tracking gain on every axis), and end no episode early."""
    _main(["eval", "--controller", "gait", "--episodes", "4", "--worlds", "4", "--horizon", "3",
           "--p-attach", "1.0", "--json", str(tmp_path / "gait.json")])  # fmt: skip
    doc = _strict_loads((tmp_path / "gait.json").read_text())
    (res,) = doc["results"]
    assert doc["config"]["env"]["sim"]["swing_stride"] == 0.06
    assert res["early_termination_rate"] == 0.0
    assert res["tracking"]["speed"]["mean"] > 0.05
    assert min(res["tracking"]["gain"].values()) > 0.1


def test_swing_feet_land_more_tilted_on_the_wall_than_on_the_floor(tmp_path):
    """The touchdown diagnostic sees the passive ankle: the swing leaves the gait prior's
    feet tilted on the floor as well, and on the wall gravity pulls the foot's mass, below
    the ankle, along the surface, where the 0.05 N m/rad spring lets it hang further."""
    out = tmp_path / "td.json"
    _main(["eval", "--controller", "gait", "--episodes", "4", "--worlds", "4", "--horizon", "2",
           "--theta", "0,90", "--p-attach", "1.0", "--json", str(out)])  # fmt: skip
    floor, wall = (r["touchdown_tilt"] for r in _strict_loads(out.read_text())["results"])
    # a 1.2 s clock over 2 s: each of 4 feet of 4 worlds lands once or twice
    assert 16 <= floor["count"] <= 40 and 16 <= wall["count"] <= 40
    assert wall["mean_deg"] > floor["mean_deg"] + 3.0
    assert wall["tilted_fraction"] > floor["tilted_fraction"]


def test_json_schema_and_config(hold_run):
    doc, _ = hold_run
    check_schema(doc)
    assert tuple(doc) == TOP_KEYS
    assert all(tuple(r) == RESULT_KEYS for r in doc["results"])
    assert (doc["label"], doc["controller"], doc["seed"]) == ("hold", "hold", 3)
    cfg = doc["config"]
    assert cfg["episodes"] == 4 and cfg["worlds"] == 4 and cfg["batches"] == 1
    assert cfg["env"]["adhesion"]["mode"] == "realistic"
    assert cfg["env"]["commands"]["standing_fraction"] == 1.0  # hold: the standing command
    assert cfg["env"]["sim"]["episode_length_s"] == HORIZON


def test_markdown_output(hold_run):
    _, md = hold_run
    assert "**Results with p_attach = 1.0**" in md and "**Results with p_attach = 0.0**" in md
    assert "| hold | " in md and "Recovery ΔT=1.2s (%)" in md


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--controller", "hold", "--p-attach", "1.5"], "outside [0, 1]"),
        (["--controller", "hold", "--p-attach", "-0.1,1"], "outside [0, 1]"),
        (["--controller", "hold", "--p-attach", "high"], "not a number"),
        (["--controller", "hold", "--theta", "200"], "outside [0, 180]"),
        (["--controller", "hold", "--patches", "0:0:1"], "x0:y0:x1:y1"),
        (["--controller", "hold", "--patches", "0:0:a:1"], "expected numbers"),
        (["--controller", "hold", "--patches", "0:0:0:1"], "zero area"),
        (["--controller", "dance"], "unknown controller"),
        (["--policy", "missing.pt"], "checkpoint not found"),
        ([], "nothing to evaluate"),
        (["--controller", "hold", "--policy", "a.pt"], "not both"),
        (["--controller", "hold", "--set", "p_attach=0.5"], "--p-attach"),
        (["--controller", "hold", "--set", "adhesion.mode=ideal"], "realistic"),
        (["--controller", "hold", "--set", "no.such=1"], "unknown config key"),
        (["--controller", "hold", "--episodes", "0"], "--episodes"),
        (["--controller", "hold", "--horizon", "1.013"], "control steps"),
        (["--controller", "hold", "--device", "tpu"], "unknown device"),
        (["--controller", "hold", "--magnets", "sky"], "--magnets"),
        (["--controller", "hold", "--actions", "noisy"], "--actions"),
        (["--controller", "hold", "--actions", "sampled"], "needs a --policy"),
        (["--controller", "hold", "--joint-noise", "-0.1"], "--joint-noise must be in"),
        (["--controller", "hold", "--joint-noise", "nan"], "--joint-noise must be in"),
        (["--controller", "mpc", "--set", "sim.failed_foot_swings_next=true"], "the MPC's gait"),
        (["--controller", "mpc", "--set", "sim.swing_waits_for_touchdown=true"], "the MPC's gait"),
        (["--controller", "mpc", "--set", "sim.swing_lift=0.02"], "plans its own swings"),
        (["--controller", "mpc", "--set", "sim.swing_stride=0.05"], "plans its own footholds"),
        (["--controller", "mpc", "--set", "sim.touchdown_press=0.01"], "plans its own touchdowns"),
        (["--controller", "hold", "--set", "sim.touchdown_press=0.05"], "touchdown_press must"),
        (["--controller", "hold", "--set", "sim.swing_stride=0.5"], "swing_stride must be in"),
        (["--controller", "hold", "--set", "sim.swing_lift=0.5"], "swing_lift must be in"),
    ],
)
def test_bad_input_is_one_line_with_exit_2(args, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        _main(["eval", "--episodes", "1", "--horizon", "0.1", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    err = [line for line in err if "CUDA" not in line]  # Warp's own start-up warning
    assert len(err) == 1 and err[0].startswith("magwarp: error:"), err
    assert needle in err[0]


def test_mpc_without_its_extra_is_one_line_with_exit_2(monkeypatch, capsys):
    """qpsolvers missing (None in sys.modules blocks its import): the MPC names the extra."""
    import sys

    from magwarp.errors import MissingExtraError, require_extra

    monkeypatch.setitem(sys.modules, "qpsolvers", None)
    with pytest.raises(MissingExtraError, match=r"qpsolvers.*magwarp\[mpc\]") as info:
        require_extra("mpc", "the MPC baseline", "numpy", "qpsolvers")
    assert isinstance(info.value, ImportError) and "numpy" not in str(info.value)
    with pytest.raises(SystemExit) as exc:
        _main(["eval", "--controller", "mpc", "--episodes", "1", "--horizon", "0.1"])
    assert exc.value.code == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "CUDA" not in line]
    assert len(err) == 1 and "pip install 'magwarp[mpc]'" in err[0], err


def test_option_checks_without_the_env():
    validate(EvalOptions(controller="hold"))
    with pytest.raises(MagwarpError, match="--worlds"):
        validate(EvalOptions(worlds=0))
    assert EvalOptions(episodes=100).num_worlds == 64
    assert EvalOptions(episodes=10).num_worlds == 10
    assert make_controller("hold", None).standing


def _toy_checkpoint(path: Path) -> Path:
    """A real learner checkpoint with the env's dimensions, from an untrained runner."""
    from magwarp.kernels.reference.observations import observation_layout

    from magwarp.env import PRIVILEGED_SIZE
    from magwarp.rl import OnPolicyRunner, PPOConfig, ToyVecEnv, save_checkpoint
    from magwarp.train import TrainConfig

    cfg = TrainConfig()
    layout = observation_layout(cfg.env.observations.history, cfg.env.observations.filter_alpha)
    env = ToyVecEnv(
        num_worlds=2, obs_dim=layout.proprio_size, privileged_dim=PRIVILEGED_SIZE,
        estimator_offset=layout.estimator_offset,
    )  # fmt: skip
    small = PPOConfig(actor_hidden=(32,), critic_hidden=(32,), estimator_hidden=(32,))
    runner = OnPolicyRunner(env, small, seed=0)
    saved = {"preset": "smoke", "ablation": "full", "config": to_dict(cfg)}
    extra = {"obs_layout_hash": layout.hash(), "config": json.dumps(saved, default=str)}
    return save_checkpoint(path, runner, extra)


def test_policy_checkpoint_runs_through_the_same_command(tmp_path):
    ckpt = _toy_checkpoint(tmp_path / "toy.pt")
    out = tmp_path / "policy.json"
    _main([
        "eval", "--policy", str(ckpt), "--episodes", "2", "--horizon", "0.2",
        "--p-attach", "0.85", "--json", str(out),
    ])  # fmt: skip
    doc = _strict_loads(out.read_text())
    check_schema(doc)
    assert (doc["controller"], doc["label"]) == ("policy", "full")
    assert doc["config"]["policy"] == str(ckpt) and doc["config"]["worlds"] == 2
    assert doc["config"]["env"]["commands"]["standing_fraction"] == 0.0
    (r,) = doc["results"]
    assert r["episodes"] == 2 and r["p_attach"] == 0.85
    assert 0.0 < r["avg_walking_time"]["mean"] <= 0.2 + 1e-9


def test_clock_magnets_replace_only_the_magnet_commands():
    import numpy as np
    import torch
    import warp as wp

    from magwarp.evaluation.runner import ClockMagnets

    swing = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]], dtype=np.int32)

    class Env:
        class buf:  # mimics ClimbEnv.buf
            pass

    env = Env()
    env.buf.swing = wp.array(swing, dtype=wp.int32, device="cpu")

    class Inner:
        name, standing, default_label = "policy", False, "full"

        def base_env_config(self):
            return None

        def bind(self, env):
            self.bound = True

        def describe(self):
            return {"policy": "x.pt"}

        def act(self, env):
            return torch.full((3, 16), 0.7), torch.full((3, 4), 0.9)

    inner = Inner()
    c = ClockMagnets(inner)
    c.bind(env)
    actions, prob = c.act(env)
    assert inner.bound and c.default_label == "full + clock magnets"
    torch.testing.assert_close(actions[:, :12], torch.full((3, 12), 0.7))
    torch.testing.assert_close(actions[:, 12:], torch.from_numpy(1.0 - swing).float())
    torch.testing.assert_close(prob, torch.full((3, 4), 0.9))
    assert c.describe() == {"policy": "x.pt", "magnets": "clock"}


@pytest.mark.parametrize(
    ("option", "value", "label"),
    [("magnets", "clock", "full + clock magnets"),
     ("actions", "sampled-magnets", "full + sampled-magnets actions")],
)  # fmt: skip
def test_policy_diagnostic_options_end_to_end(tmp_path, option, value, label):
    ckpt = _toy_checkpoint(tmp_path / "toy.pt")
    out = tmp_path / "diag.json"
    _main([
        "eval", "--policy", str(ckpt), "--episodes", "2", "--horizon", "0.2",
        "--p-attach", "1.0", f"--{option}", value, "--json", str(out),
    ])  # fmt: skip
    doc = _strict_loads(out.read_text())
    check_schema(doc)
    assert doc["label"] == label and doc["config"][option] == value


def _sampling_pair(mode: str, seed: int):
    import torch

    from magwarp.evaluation.runner import PolicyController, SampledActions
    from magwarp.rl.networks import ActorCritic

    class Inner(PolicyController):
        def __init__(self):  # no checkpoint: a fixed mean and a real capped distribution
            self.name, self.standing, self.default_label = "policy", False, "full"
            self.policy = torch.nn.Module()
            self.policy.actor_critic = ActorCritic(
                8, 8, 16, (8,), (8,), init_std=0.3, magnet_init_std=0.5, magnet_max_std=0.1
            )

        def bind(self, env):
            pass

        def describe(self):
            return {"policy": "x.pt"}

        def act(self, env):
            return torch.full((4000, 16), 0.7), torch.full((4000, 4), 0.9)

    c = SampledActions(Inner(), mode, seed)
    c.bind(None)
    return c, c.inner.policy.actor_critic.action_std().detach()


@pytest.mark.parametrize("mode", ["sampled", "sampled-magnets"])
def test_sampled_actions_draw_from_the_capped_training_distribution(mode):
    import torch

    c, std = _sampling_pair(mode, seed=5)
    actions, prob = c.act(None)
    noise = actions - 0.7
    torch.testing.assert_close(prob, torch.full((4000, 4), 0.9))
    torch.testing.assert_close(noise.std(dim=0)[12:], std[12:], rtol=0.06, atol=0.0)
    assert float(std[12]) == pytest.approx(0.1)  # the magnet cap is the std in use
    if mode == "sampled":
        torch.testing.assert_close(noise.std(dim=0)[:12], std[:12], rtol=0.06, atol=0.0)
    else:
        assert torch.equal(actions[:, :12], torch.full((4000, 12), 0.7))
    assert c.describe() == {"policy": "x.pt", "actions": mode}
    assert c.default_label == f"full + {mode} actions"
    again, _ = _sampling_pair(mode, seed=5)
    other, _ = _sampling_pair(mode, seed=6)
    assert torch.equal(again.act(None)[0], actions)
    assert not torch.equal(other.act(None)[0], actions)


def test_joint_noise_adds_seeded_white_noise_to_the_joint_actions_only():
    import torch

    from magwarp.evaluation.runner import JointNoise

    class Inner:
        name, standing, default_label = "gait", False, "gait prior"

        def describe(self):
            return {"controller": "gait"}

        def act(self, env):
            return torch.full((4000, 16), 0.2), torch.full((4000, 4), 0.9)

    def noisy(seed):
        return JointNoise(Inner(), 0.05, seed)

    c = noisy(3)
    actions, prob = c.act(None)
    noise = actions[:, :12] - 0.2
    torch.testing.assert_close(noise.std(dim=0), torch.full((12,), 0.05), rtol=0.06, atol=0.0)
    assert float(noise.mean().abs()) < 0.002
    assert torch.equal(actions[:, 12:], torch.full((4000, 4), 0.2))  # magnets pass
    torch.testing.assert_close(prob, torch.full((4000, 4), 0.9))
    second, _ = c.act(None)
    assert not torch.equal(second, actions)  # a fresh draw every step
    assert torch.equal(noisy(3).act(None)[0], actions)  # reproducible from the seed
    assert not torch.equal(noisy(4).act(None)[0], actions)
    assert c.describe() == {"controller": "gait", "joint_noise": 0.05}
    assert c.default_label == "gait prior + joint noise 0.05"


def test_joint_noise_end_to_end_on_the_gait_prior(tmp_path):
    out = tmp_path / "noise.json"
    _main(["eval", "--controller", "gait", "--episodes", "2", "--horizon", "0.2",
           "--p-attach", "1.0", "--joint-noise", "0.05", "--json", str(out)])  # fmt: skip
    doc = _strict_loads(out.read_text())
    check_schema(doc)
    assert doc["config"]["joint_noise"] == 0.05
    assert doc["label"].endswith("+ joint noise 0.05")


def test_evaluation_uses_the_papers_stuck_rule_whatever_trained():
    import dataclasses

    from magwarp.config import EnvConfig, TerminationSettings
    from magwarp.errors import ConfigError
    from magwarp.evaluation.runner import EvalOptions, eval_env_config

    trained = dataclasses.replace(EnvConfig(), termination=TerminationSettings(0.1))
    cfg = eval_env_config(trained, EvalOptions(episodes=2), False, 90.0, 1.0)
    assert cfg.termination.min_release_time == 0.0
    asked = EvalOptions(episodes=2, overrides=("termination.min_release_time=0.2",))
    assert eval_env_config(trained, asked, False, 90.0, 1.0).termination.min_release_time == 0.2
    with pytest.raises(ConfigError, match="min_release_time"):
        TerminationSettings(min_release_time=-0.1)


def test_evaluation_solves_to_the_librarys_cap_whatever_trained():
    import dataclasses

    from magwarp.config import EnvConfig, SimConfig
    from magwarp.evaluation.runner import EvalOptions, eval_env_config

    trained = dataclasses.replace(EnvConfig(), sim=SimConfig(solver_iterations=15))
    cfg = eval_env_config(trained, EvalOptions(episodes=2), False, 90.0, 1.0)
    assert cfg.sim.solver_iterations == SimConfig().solver_iterations == 100
    asked = EvalOptions(episodes=2, overrides=("sim.solver_iterations=30",))
    assert eval_env_config(trained, asked, False, 90.0, 1.0).sim.solver_iterations == 30
