"""scripts/reward_probe.py: the training reward of a controller on the wall (diagnostic)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import load_script


@pytest.fixture(scope="module")
def probe_mod():
    return load_script("reward_probe")


def test_mpc_without_feedforward_drops_the_torques(probe_mod):
    calls = []

    class Inner:
        def bind(self, env):
            calls.append(env)

        def act(self, env):
            return "actions", "contact", "torques"

    wrapped = probe_mod._NoFeedforward(Inner())
    wrapped.bind("env")
    assert calls == ["env"] and wrapped.act("env") == ("actions", "contact")


def test_static_equilibrium_balances_weight_and_moment(probe_mod):
    rng = np.random.default_rng(3)
    r = rng.normal(0.0, 0.2, (5, 4, 3))
    stance = np.ones((5, 4), dtype=bool)
    stance[np.arange(5), rng.integers(0, 4, 5)] = False  # one leg in swing
    weight = rng.normal(0.0, 80.0, (5, 3))
    f = probe_mod.static_equilibrium_forces(r, stance, weight)
    assert np.all(f[~stance] == 0.0)
    np.testing.assert_allclose(f.sum(1), weight, atol=1e-9)
    np.testing.assert_allclose(np.cross(r, f).sum(1), 0.0, atol=1e-9)


def test_static_mpc_runs(probe_mod):
    doc = probe_mod.probe("mpc-static-ff", "pretrained", None, 2, 0.06, 1.0)
    assert doc["controller"] == "mpc-static-ff" and doc["mean_episode_steps"] == pytest.approx(3.0)
    assert doc["gravity_feedforward"] is False
    doc = probe_mod.probe("mpc-no-ff", "pretrained", None, 2, 0.06, 1.0, gravity_feedforward=True)
    assert doc["gravity_feedforward"] is True


def test_probe_reports_reward_terms_of_the_policy_env(probe_mod, tmp_path, capsys):
    out = tmp_path / "p.json"
    rc = probe_mod.main(["--controller", "mpc", "--worlds", "2", "--seconds", "0.06",
                         "--iteration", "600", "--json", str(out)])  # fmt: skip
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc == json.loads(capsys.readouterr().out)
    assert doc["iteration"] == 600 and doc["worlds"] == 2
    assert doc["mean_episode_steps"] == pytest.approx(3.0)  # 0.06 s of 20 ms steps, no fall
    assert len(doc["terms_per_step"]) == 16 and doc["terms_per_step"]["g"] > 0
    # the return is the per-step mean times the steps taken
    assert doc["mean_return"] == pytest.approx(doc["mean_reward_per_step"] * 3.0, rel=1e-9)


def test_action_noise_and_estimator_contact_change_the_run_reproducibly(probe_mod):
    def run(noise, contact="controller"):
        return probe_mod.probe("mpc", "pretrained", None, 2, 0.1, 1.0, action_noise=noise,
                               contact_source=contact)  # fmt: skip

    clean, noisy, again = run(0.0), run(0.5), run(0.5)
    assert noisy["action_noise"] == 0.5 and clean["action_noise"] == 0.0
    assert noisy["mean_reward_per_step"] != clean["mean_reward_per_step"]
    assert noisy["mean_reward_per_step"] == again["mean_reward_per_step"]  # seeded noise
    est = run(0.0, "estimator")
    assert est["contact"] == "estimator" and clean["contact"] == "controller"
    assert clean["deepest_attached_foot_mm"] >= 0.0 and clean["overrides"] == []
    over = probe_mod.probe("mpc", "pretrained", None, 2, 0.1, 1.0,
                           overrides=("adhesion.approach_limit=false",))  # fmt: skip
    assert over["overrides"] == ["adhesion.approach_limit=false"]
    assert over["mean_reward_per_step"] != clean["mean_reward_per_step"]
    fast = probe_mod.probe("mpc", "pretrained", None, 2, 0.1, 1.0,
                           mpc_overrides=("max_travel=0.3",))  # fmt: skip
    assert fast["mpc_overrides"] == ["max_travel=0.3"] and clean["mpc_overrides"] == []
    assert fast["mean_reward_per_step"] != clean["mean_reward_per_step"]
    floor = probe_mod.probe("mpc", "pretrained", None, 2, 0.1, 1.0, theta_deg=0.0)
    assert floor["theta_deg"] == 0.0 and clean["theta_deg"] == 90.0
    assert floor["mean_reward_per_step"] != clean["mean_reward_per_step"]


@pytest.mark.parametrize("args", [["--worlds", "0"], ["--iteration", "-1"],
                                  ["--policy", "/nonexistent.pt"], ["--controller", "x"],
                                  ["--seconds", "0.013"], ["--action-noise", "-1"],
                                  ["--contact", "x"], ["--set", "adhesion.nope=1"],
                                  ["--theta", "200"], ["--mpc-set", "nope=1"]])  # fmt: skip
def test_bad_input_exit_2(probe_mod, args, capsys):
    assert probe_mod.main(args) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "CUDA" not in ln]
    assert len(err) == 1 and err[0].startswith("reward_probe: error:"), err
