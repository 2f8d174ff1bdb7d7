"""magwarp: RL wall climbing with electropermanent-magnet feet, on Warp and Newton.

Subpackages: ``magwarp.kernels`` (Warp kernels and their NumPy twins), ``magwarp.cli``
(the ``magwarp`` command) and ``magwarp.assets`` (robot model files). Importing this
package imports neither warp nor torch.
"""

from __future__ import annotations

from pathlib import Path

__version__ = "0.1.0"

# In a source checkout the subpackages live in sibling top-level folders (kernels/, cli/,
# assets/) that pyproject maps into the package on install. Extending __path__ makes
# `import magwarp.kernels` work from the repo root as well, without an install.
_repo_root = Path(__file__).resolve().parent.parent
if (_repo_root / "pyproject.toml").is_file() and (_repo_root / "kernels" / "__init__.py").is_file():
    __path__.append(str(_repo_root))  # type: ignore[name-defined]

__all__ = ["__version__"]
