"""The fitted-parameter file that `--set adhesion.file=PATH` feeds into the env's adhesion model."""

from __future__ import annotations

import dataclasses

import pytest

from magwarp.adhesion_params import load_adhesion_file
from magwarp.config import EnvConfig
from magwarp.env import adhesion_config
from magwarp.errors import ConfigError


def test_file_values_reach_the_kernel_config(tmp_path):
    f = tmp_path / "fit.toml"
    f.write_text('law = "exponential"\nf0_n = 650.0\nlambda_mm = 0.4\n')
    cfg = EnvConfig(adhesion=dataclasses.replace(EnvConfig().adhesion, file=str(f)))
    a = adhesion_config(cfg)
    assert a.law == 1 and a.f0 == pytest.approx(650.0) and a.lam == pytest.approx(0.4e-3)


@pytest.mark.parametrize(
    "text", ["", 'law = "magic"\n', "f0_n = -1\n", "not toml ="],
)
def test_bad_files_are_config_errors(tmp_path, text):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError):
        load_adhesion_file(f)
    with pytest.raises(ConfigError):
        load_adhesion_file(tmp_path / "missing.toml")
