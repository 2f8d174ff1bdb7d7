"""`magwarp bench`: the three timed loops, the JSON schema, bad input (issue 6)."""

from __future__ import annotations

import json

import pytest
import torch
from magwarp.cli import app as app_module
from magwarp.cli import commands_bench

from magwarp.bench import bench_worlds, card_name, parse_worlds, physics_step_fn
from magwarp.errors import ConfigError

KEYS = ("worlds", "physics_steps_per_s", "env_steps_per_s", "env_policy_steps_per_s", "ratio")


def _main(argv: list[str]) -> None:
    """The CLI with `bench` registered (until cli/app.py registers it itself)."""
    register = app_module._register

    def both() -> None:
        register()
        if "bench" not in {c.name for c in app_module.app.registered_commands}:
            commands_bench.register(app_module.app)

    app_module._register = both
    try:
        app_module.main(argv)
    finally:
        app_module._register = register


def test_parse_worlds():
    assert parse_worlds("16, 64,") == [16, 64]
    for bad in ("", "a", "16,-1", "0"):
        with pytest.raises(ConfigError):
            parse_worlds(bad)


def test_card_name_cpu_reads_the_model():
    name = card_name("cpu")
    assert name and "logical CPUs" in name


@pytest.mark.parametrize("backend", ["mujoco_warp", "mujoco_c"])
def test_physics_graph_advances_the_state_without_swapping_the_env(backend):
    from magwarp.config import CommandSettings, EnvConfig, SimConfig
    from magwarp.env import ClimbEnv

    env = ClimbEnv(EnvConfig(num_worlds=2, theta_deg=0.0, p_attach=1.0,
                             commands=CommandSettings(standing_fraction=1.0),
                             sim=SimConfig(backend=backend)))  # fmt: skip
    assert env._capture == (backend == "mujoco_warp")  # MuJoCo C steps eagerly
    s0, s1 = env.state_0, env.state_1
    step = physics_step_fn(env)
    before = s0.joint_q.numpy().copy()
    step()
    assert env.state_0 is s0 and env.state_1 is s1
    after = s0.joint_q.numpy()
    assert (after != before).any()  # 8 substeps from the reset pose move the robot
    assert torch.isfinite(torch.from_numpy(after)).all()


def test_bench_worlds_reports_three_rates():
    r = bench_worlds(2, "cpu", steps=2, warmup=1)
    assert r.worlds == 2 and r.steps == 2
    for v in (r.physics_steps_per_s, r.env_steps_per_s, r.env_policy_steps_per_s):
        assert v > 0
    assert r.ratio == pytest.approx(r.env_steps_per_s / r.physics_steps_per_s)
    assert r.physics_substeps_per_s == pytest.approx(8 * r.physics_steps_per_s)
    assert r.policy_ms_per_step > 0
    assert r.sync is None  # CPU: no CUDA sync check


def test_solver_load_counts_the_substeps_at_the_cap():
    """MuJoCo Warp (the CUDA backend, where every world waits for the slowest): a robot on
    its feet keeps the solver busy, so at a cap of one iteration every sampled substep's
    slowest world stops there; at the library's 100 none does."""
    over = ["sim.backend=mujoco_warp"]
    r = bench_worlds(2, "cpu", steps=3, warmup=1, overrides=[*over, "sim.solver_iterations=1"])
    assert r.solver_load == {"cap": 1.0, "slowest_mean": 1.0, "capped_fraction": 1.0}
    r = bench_worlds(2, "cpu", steps=3, warmup=1, overrides=over)
    assert r.solver_load["cap"] == 100 and r.solver_load["capped_fraction"] == 0.0
    assert 1.0 <= r.solver_load["slowest_mean"] < 100


def test_cli_writes_json(tmp_path, capsys):
    path = tmp_path / "bench.json"
    _main(["bench", "--device", "cpu", "--worlds", "1,2", "--steps", "1", "--warmup", "1",
           "--json", str(path)])  # fmt: skip
    out = capsys.readouterr().out
    assert "env/physics" in out and "world-steps/s" in out
    doc = json.loads(path.read_text())
    assert doc["device"] == "cpu" and doc["card"] == card_name("cpu")
    assert [r["worlds"] for r in doc["results"]] == [1, 2]
    for r in doc["results"]:
        for k in KEYS:
            assert k in r
        assert r["ratio"] == pytest.approx(r["env_steps_per_s"] / r["physics_steps_per_s"])


def test_bench_with_trained_policy_runs_it_in_its_training_env(tmp_path, capsys, monkeypatch):
    """--policy: (c) is the checkpoint in its training env; the JSON names it and --set."""
    import magwarp.bench as bench

    seen = {}
    real = bench.trained_policy

    def spy(path):
        ctl = real(path)
        seen["ctl"] = ctl
        return ctl

    monkeypatch.setattr(bench, "trained_policy", spy)
    path = tmp_path / "bench.json"
    _main(["bench", "--worlds", "2", "--steps", "1", "--warmup", "1", "--theta", "90",
           "--policy", "pretrained", "--explore", "--set", "sim.solver_iterations=7",
           "--json", str(path)])  # fmt: skip
    out = capsys.readouterr().out
    assert "policy pretrained" in out and "mean / max over worlds" in out
    doc = json.loads(path.read_text())
    assert doc["policy"] == "pretrained" and doc["set"] == ["sim.solver_iterations=7"]
    r = doc["results"][0]
    assert r["policy"] == "pretrained"
    for k in ("physics", "env", "env_policy"):
        # the override reached the solver: no world ran more than 7 iterations
        assert 1 <= r["solver_iterations"][k] <= r["solver_iterations_max"][k] <= 7
    load = r["solver_load"]
    # MuJoCo C reads 0 for a world whose last substep had no constraint to solve
    assert load["cap"] == 7 and 0 <= load["slowest_mean"] <= 7
    assert 0.0 <= load["capped_fraction"] <= 1.0 and "at the cap of 7" in out
    ctl = seen["ctl"]
    assert ctl.policy is not None  # bound to the benchmarked env
    from magwarp.pretrained import pretrained_checkpoint
    from magwarp.rl import load_checkpoint
    from magwarp.rl.ppo import PPOConfig

    ckpt = load_checkpoint(pretrained_checkpoint(), map_location="cpu")
    saved = json.loads(ckpt["extra"]["config"])
    cap = saved["config"]["ppo"]["magnet_max_std"]  # the checkpoint's, not PPOConfig's default
    assert cap is not None and cap != PPOConfig().magnet_max_std
    assert ctl.policy.actor_critic.magnet_max_std == ctl.ppo.magnet_max_std == cap


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--worlds", "-1"], ">= 1"),
        (["--worlds", "4,x"], "comma-separated integers"),
        (["--steps", "0"], "--steps"),
        (["--device", "tpu"], "unknown device"),
        (["--json", "/nonexistent-dir/b.json"], "does not exist"),
        (["--set", "no.such=1"], "unknown config key"),
        (["--policy", "/nonexistent/x.pt"], "not found"),
        pytest.param(
            ["--device", "cuda"],
            "no CUDA",
            marks=pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is present"),
        ),
    ],
)
def test_bad_input_one_line_exit_2(args, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        _main(["bench", "--steps", "1", *args] if "--steps" not in args else ["bench", *args])
    assert exc.value.code == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "CUDA" not in ln
           or ln.startswith("magwarp:")]  # fmt: skip
    assert len(err) == 1 and err[0].startswith("magwarp: error:"), err
    assert needle in err[0]
