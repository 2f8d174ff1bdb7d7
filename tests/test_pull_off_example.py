"""docs/examples/pull_off.py: tape gradients through a Newton pull-off simulation agree with
central finite differences (final height and detachment time w.r.t. the gap scale g0)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parent.parent / "docs" / "examples" / "pull_off.py"


def load_example():
    spec = importlib.util.spec_from_file_location("magwarp_pull_off_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(module)
    return module


def test_pull_off_gradients_match_finite_differences():
    ex = load_example()
    scene = ex.PullOff()
    out = ex.main(scene, verbose=False)
    # the foot lets go only once the ramp has exceeded the zero-gap force F0
    assert out["detach_time_s"] > scene.f0 / scene.pull_rate
    assert out["detach_time_s"] < scene.duration
    # a larger g0 holds longer: later detachment, lower end height
    assert out["dfinal_dg0_tape"] < 0.0 < out["dtdetach_dg0_tape"]
    assert out["dfinal_dg0_tape"] == pytest.approx(out["dfinal_dg0_fd"], rel=0.02)
    assert out["dtdetach_dg0_tape"] == pytest.approx(out["dtdetach_dg0_fd"], rel=0.02)
