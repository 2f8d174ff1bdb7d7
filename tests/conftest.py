"""Shared pytest setup: a stable Warp kernel cache and quiet module loading."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("WARP_CACHE_PATH", str(Path(__file__).resolve().parent.parent / ".warpcache"))


@pytest.fixture(scope="session", autouse=True)
def _warp_quiet():
    try:
        import warp as wp
    except ImportError:  # pragma: no cover - warp is a hard dependency
        yield
        return
    wp.config.quiet = True
    wp.init()
    yield


@pytest.fixture
def rng():
    """A seeded NumPy generator."""
    import numpy as np

    return np.random.default_rng(1234)


@pytest.fixture
def torch_one_thread():
    """Run torch on one thread (bit-reproducible learner tests on the 2-core CI box)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def load_script(name: str):
    """Import ``scripts/NAME.py`` as a module (the scripts are not a package)."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
