"""python -m magwarp.control.tune: the MPC baseline with changed tuning (docs/mpc.md)."""

from __future__ import annotations

import json

import pytest

from magwarp.control import tune
from magwarp.errors import ConfigError

FORWARD = ["--env", "commands.vx=0.3,0.3", "--env", "commands.vy=0,0",
           "--env", "commands.wz=0,0"]  # fmt: skip


def test_overrides_are_typed_and_checked():
    got = tune.parse_overrides(["max_travel=0.2", "compliant_descent=false", "magnet_on_steps=2"])
    assert got == {"max_travel": 0.2, "compliant_descent": False, "magnet_on_steps": 2}
    with pytest.raises(ConfigError, match="key one of"):
        tune.parse_overrides(["nope=1"])
    with pytest.raises(ConfigError, match="max_travel"):
        tune.parse_overrides(["max_travel=fast"])


def _speed(tmp_path, travel: float) -> dict:
    out = tmp_path / f"t{travel}.json"
    rc = tune.main(["--episodes", "2", "--horizon", "1.6", "--set", f"max_travel={travel}",
                    *FORWARD, "--json", str(out)])  # fmt: skip
    assert rc == 0
    return json.loads(out.read_text())


def test_stance_travel_caps_the_forward_speed(tmp_path, capsys):
    slow, fast = _speed(tmp_path, 0.02), _speed(tmp_path, 0.2)
    assert slow["set"] == {"max_travel": 0.02}
    gain = [d["result"]["tracking"]["gain"] for d in (slow, fast)]
    assert gain[0]["vy"] is None and gain[0]["wz"] is None  # the fixed forward command
    assert gain[0]["vx"] < 0.3 < gain[1]["vx"]  # measured 0.10 and 0.65
    assert "tracking gain vx" in capsys.readouterr().out


@pytest.mark.parametrize("args", [["--set", "nope=1"], ["--env", "commands.nope=1"],
                                  ["--episodes", "0"]])  # fmt: skip
def test_bad_input_exit_2(args, capsys):
    assert tune.main(args) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "CUDA" not in ln]
    assert len(err) == 1 and err[0].startswith("magwarp: error:"), err
