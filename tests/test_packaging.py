"""Packaging: the folder mapping works from the source tree, an editable install and a wheel."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _run(code: str, cwd: Path, env: dict | None = None, flags: tuple[str, ...] = ()) -> str:
    proc = subprocess.run(
        [sys.executable, *flags, "-c", textwrap.dedent(code)],
        cwd=cwd,
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_import_from_repo_root_without_site_packages():
    # -S: no site-packages at all, so only the source tree can provide magwarp.kernels
    out = _run(
        "import magwarp.kernels, magwarp.cli, magwarp.assets; print(magwarp.kernels.__file__)",
        cwd=REPO,
        flags=("-S",),
    )
    assert Path(out.strip()) == REPO / "kernels" / "__init__.py"


BLOCK = """
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("warp", "torch", "newton"):
            raise ImportError(f"{name} is blocked in this test")
sys.meta_path.insert(0, _Block())
"""


def test_gap_force_twin_needs_neither_warp_nor_torch():
    out = _run(
        BLOCK
        + """
from magwarp.kernels import gap_force
import magwarp, numpy as np
f = gap_force(1.0e-3)
assert abs(f / 697.0 - 0.0698) < 2e-3, f
assert np.allclose(gap_force(np.array([0.0, -1.0])), 697.0)
import magwarp.kernels.reference.observations, magwarp.kernels.reference.rewards
assert "warp" not in sys.modules and "torch" not in sys.modules
print("ok")
""",
        cwd=REPO,
    )
    assert out.strip().endswith("ok")


@pytest.fixture(scope="module")
def wheel_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(out), str(REPO)],
        check=True, capture_output=True, timeout=600,
    )  # fmt: skip
    return out


def test_wheel_contains_the_mapped_packages_and_assets(wheel_dir):
    (whl,) = wheel_dir.glob("magwarp-*.whl")
    names = set(zipfile.ZipFile(whl).namelist())
    for required in (
        "magwarp/__init__.py",
        "magwarp/env.py",
        "magwarp/rl/ppo.py",
        "magwarp/evaluation/metrics.py",
        "magwarp/train.py",
        "magwarp/kernels/__init__.py",
        "magwarp/kernels/adhesion.py",
        "magwarp/kernels/reference/adhesion.py",
        "magwarp/cli/app.py",
        "magwarp/cli/__main__.py",
        "magwarp/assets/robot.toml",
        "magwarp/assets/marvel.xml",
        "magwarp/assets/foot.obj",
    ):
        assert required in names, required
    assert not any(n.startswith(("tests/", "kernels/", "cli/")) for n in names)


def test_installed_wheel_runs_outside_the_repo(wheel_dir, tmp_path):
    (whl,) = wheel_dir.glob("magwarp-*.whl")
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
         str(whl)],
        check=True, capture_output=True, timeout=600,
    )  # fmt: skip
    work = tmp_path / "elsewhere"
    work.mkdir()
    out = _run(
        f"""
import magwarp, magwarp.kernels
from pathlib import Path
assert Path(magwarp.__file__).is_relative_to({str(target)!r}), magwarp.__file__
assert Path(magwarp.kernels.__file__).is_relative_to({str(target)!r})
from magwarp.assets import asset_path
assert asset_path("marvel.xml").is_file()
import torch
from magwarp.config import EnvConfig
from magwarp.env import ClimbEnv
env = ClimbEnv(EnvConfig(num_worlds=1, theta_deg=0.0))
env.step(torch.zeros(1, 16))
assert torch.isfinite(env.obs).all()
from magwarp.cli.app import main
main(["version"])
""",
        cwd=work,
        env={"PYTHONPATH": str(target)},
    )
    assert out.strip().endswith(magwarp_version())


def magwarp_version() -> str:
    import magwarp

    return magwarp.__version__


def test_console_script_and_module_entry_point():
    proc = subprocess.run(
        [sys.executable, "-m", "magwarp.cli", "version"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and proc.stdout.strip() == magwarp_version()
