"""scripts/: branch_run.sh (a new run folder from a checkpoint kept in another run's tarball) and
placement_probe.py (falls by failed placement draws)."""

from __future__ import annotations

import subprocess
import tarfile
from pathlib import Path

import pytest
from conftest import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "branch_run.sh"


def _source_run(tmp_path: Path) -> Path:
    run = tmp_path / "src" / "run_full2"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text('{"preset": "gpu"}\n')
    rows = ["iteration,phase,mean_reward"] + [f"{k},1,0.{k}" for k in range(12)]
    (run / "metrics.csv").write_text("\n".join(rows) + "\n")
    (run / "checkpoints" / "iter_000010.pt").write_bytes(b"ten")
    (run / "checkpoints" / "last.pt").write_bytes(b"twelve")
    tgz = tmp_path / "run_full2.tgz"
    with tarfile.open(tgz, "w:gz") as tar:
        tar.add(run, arcname="run_full2")
    return tgz


def _branch(tgz: Path, ckpt: str, tmp_path: Path) -> Path:
    """Run branch_run.sh into tmp_path/cache and unpack the new run folder."""
    cache = tmp_path / "cache"
    subprocess.run(["bash", str(SCRIPT), str(tgz), ckpt, "noprob", str(cache)],
                   check=True, capture_output=True)  # fmt: skip
    with tarfile.open(cache / "run_noprob.tgz") as tar:
        tar.extractall(tmp_path / "out", filter="data")
    return tmp_path / "out" / "run_noprob"


def test_branch_keeps_config_checkpoint_and_earlier_metrics(tmp_path):
    tgz = _source_run(tmp_path)
    new = _branch(tgz, "iter_000010.pt", tmp_path)
    assert (new / "checkpoints" / "last.pt").read_bytes() == b"ten"
    assert (new / "config.json").read_text() == '{"preset": "gpu"}\n'
    rows = (new / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,") and [r.split(",")[0] for r in rows[1:]] == [
        str(k) for k in range(10)
    ]


def test_branch_finds_the_checkpoint_in_the_keep_tarball_beside_the_run(tmp_path):
    """scripts/gpu_train.sh brings KEEP checkpoints back in keep_NAME.tgz, apart from the run."""
    tgz = _source_run(tmp_path)
    run = tmp_path / "src" / "run_full2"
    (run / "checkpoints" / "iter_000010.pt").unlink()
    with tarfile.open(tgz, "w:gz") as tar:
        tar.add(run, arcname="run_full2")
    (run / "checkpoints" / "iter_000006.pt").write_bytes(b"six")
    with tarfile.open(tmp_path / "keep_full2.tgz", "w:gz") as tar:
        name = "run_full2/checkpoints/iter_000006.pt"
        tar.add(run / "checkpoints" / "iter_000006.pt", arcname=name)
    new = _branch(tgz, "iter_000006.pt", tmp_path)
    assert (new / "checkpoints" / "last.pt").read_bytes() == b"six"
    assert len((new / "metrics.csv").read_text().splitlines()) == 1 + 6


@pytest.mark.parametrize("which", ["missing tarball", "missing checkpoint"])
def test_branch_bad_input_exit_2(tmp_path, which):
    tgz = _source_run(tmp_path)
    args = ([str(tmp_path / "nope.tgz"), "iter_000010.pt"] if which == "missing tarball"
            else [str(tgz), "iter_000999.pt"])  # fmt: skip
    r = subprocess.run(["bash", str(SCRIPT), *args, "x", str(tmp_path / "c")],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().startswith("branch_run:") and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "c" / "run_x.tgz").exists()


# --------------------------------------------------------------------------- placement probe


def _placement_probe():
    return load_script("placement_probe")


@pytest.mark.parametrize("contact", ["estimator", "sim"])
def test_placement_probe_groups_the_starts_by_failed_draws(contact):
    mod = _placement_probe()
    none = mod.probe("pretrained", 4, 0.0, 0.3, contact)
    # p_attach 0: every foot fails its placement draw, and no magnet holds the robot
    assert none["by_failed_placement_draws"]["4"] == {"episodes": 4, "fell": 4}
    assert none["fell"] == 4
    assert len(none["fall_times_s"]) == 4 and min(none["fall_times_s"]) > 0.0
    assert max(none["fall_times_s"]) <= 0.3 + 1e-6
    assert sum(none["falls_by_leg_in_swing"].values()) == 4
    all_ok = mod.probe("pretrained", 4, 1.0, 0.1, contact)
    assert all_ok["by_failed_placement_draws"]["0"]["episodes"] == 4
    assert all(g["episodes"] == 0 for g in all_ok["by_single_failed_foot"].values())
    assert all_ok["liftoff_height_mm"] == 3.0
    tops = all_ok["swing_top_mm_quartiles"]
    assert list(tops) == ["RR", "FR", "RL", "FL"]
    # 0.1 s of the first window, FL's: only FL has swung, and no foot sinks 1 mm
    assert all(-1.0 < q[0] <= q[1] <= q[2] < 80.0 for q in tops.values())
    assert all(q == [0.0, 0.0, 0.0] for leg, q in tops.items() if leg != "FL")
    steps = all_ok["swing_window_steps"]
    assert steps["FL"]["steps"] > 0 and all(g["steps"] == 0 for leg, g in steps.items()
                                            if leg != "FL")  # fmt: skip
    assert 0.0 <= steps["FL"]["epm_on"] <= 1.0 and 0.0 <= steps["FL"]["in_contact"] <= 1.0


def test_placement_probe_bad_input_exit_2(capsys):
    assert _placement_probe().main(["--worlds", "0"]) == 2
    assert "placement_probe:" in capsys.readouterr().err
    assert _placement_probe().main(["--worlds", "2", "--set", "sim.no_such_key=1"]) == 2
    err = capsys.readouterr().err
    assert "placement_probe:" in err and len(err.strip().splitlines()) == 1


def test_placement_probe_times_the_single_failed_foots_redraw(tmp_path):
    mod = _placement_probe()
    res = mod.probe("pretrained", 16, 0.7, 1.0, "estimator", overrides=("sim.settle_steps=2",))
    assert res["overrides"] == ["sim.settle_steps=2"]
    singles = res["by_single_failed_foot"].values()
    assert sum(g["episodes"] for g in singles) > 0  # 16 starts at 0.7: ~6 with one failure
    for g in singles:
        assert 0 <= g["attached_later"] <= g["episodes"]
        when = g["median_first_attach_s"]
        assert (when is None) == (g["attached_later"] == 0)
        assert when is None or 0.0 < when <= 1.0


def test_placement_probe_of_the_hold_controller_sees_no_swing_lift_off():
    res = _placement_probe().probe("pretrained", 3, 1.0, 0.3, "sim", controller="hold")
    assert res["controller"] == "hold" and res["policy"] is None
    assert res["fell"] == 0
    # the hold controller keeps every foot down: no swing clears the contact tolerance
    assert all(q[2] < 0.5 for q in res["swing_top_mm_quartiles"].values())
    # 0.3 s: the clock's first window is FL's, and the hold controller keeps FL's magnet on
    # and its foot down through it
    steps = res["swing_window_steps"]
    assert steps["FL"]["steps"] > 0 and steps["FL"]["epm_on"] == steps["FL"]["in_contact"] == 1
    assert all(g["steps"] == 0 for leg, g in steps.items() if leg != "FL")


def test_average_checkpoints_script_averages_a_run_folders_last_checkpoints(tmp_path, capsys):
    import torch

    from magwarp.rl import OnPolicyRunner, PPOConfig, ToyVecEnv, load_checkpoint, save_checkpoint

    cfg = PPOConfig(num_steps_per_env=4, num_mini_batches=1, num_learning_epochs=1,
                    actor_hidden=(8,), critic_hidden=(8,), estimator_hidden=(8,))  # fmt: skip
    runner = OnPolicyRunner(ToyVecEnv(num_worlds=4, obs_dim=3, seed=0), cfg, seed=0)
    for i in range(3):
        runner.learn(i, i + 1)
        save_checkpoint(tmp_path / "run" / "checkpoints" / f"iter_{i + 1:06d}.pt", runner, {})
    mod = load_script("average_checkpoints")
    out = tmp_path / "avg.pt"
    assert mod.main([str(tmp_path / "run"), "--last", "2", "--out", str(out)]) == 0
    avg = load_checkpoint(out)
    assert avg["extra"]["averaged_from"] == [2, 3]
    two = [load_checkpoint(tmp_path / "run" / "checkpoints" / f"iter_{i:06d}.pt") for i in (2, 3)]
    want = (two[0]["actor_critic"]["log_std"] + two[1]["actor_critic"]["log_std"]) / 2
    torch.testing.assert_close(avg["actor_critic"]["log_std"], want)
    assert "averaged 2 checkpoints (iterations 2..3)" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args",
    [["RUN", "--last", "5"], ["RUN", "--last", "1"], ["RUN"], ["missing.pt", "x.pt"],
     ["RUN/checkpoints/iter_000001.pt"]],
)  # fmt: skip
def test_average_checkpoints_script_bad_input_exit_2(tmp_path, capsys, args):
    from magwarp.rl import OnPolicyRunner, PPOConfig, ToyVecEnv, save_checkpoint

    cfg = PPOConfig(num_steps_per_env=4, num_mini_batches=1, num_learning_epochs=1,
                    actor_hidden=(8,), critic_hidden=(8,), estimator_hidden=(8,))  # fmt: skip
    runner = OnPolicyRunner(ToyVecEnv(num_worlds=4, obs_dim=3, seed=0), cfg, seed=0)
    runner.learn(0, 1)
    save_checkpoint(tmp_path / "RUN" / "checkpoints" / "iter_000001.pt", runner, {})
    mod = load_script("average_checkpoints")
    argv = [str(tmp_path / a) if a[0].isupper() or a.endswith(".pt") else a for a in args]
    assert mod.main([*argv, "--out", str(tmp_path / "avg.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    assert not (tmp_path / "avg.pt").exists()
