"""The policy that ships with magwarp: ``--policy pretrained``.

The Full policy (three-phase curriculum, probabilistic adhesion, realistic model) trained
with ``magwarp train --preset gpu`` (on one GPU, then continued on the CPU, with the
swing lift and the gait rule in its config) is committed as ``assets/pretrained/full.pt``
and its ONNX export as ``assets/pretrained/full.onnx`` (docs/results.md says how they
were trained and what they score).
"""

from __future__ import annotations

from pathlib import Path

from magwarp.errors import MagwarpError

PRETRAINED_DIR = Path(__file__).resolve().parent.parent / "assets" / "pretrained"


class PretrainedMissingError(MagwarpError):
    """The pretrained files are not in this installation."""


def _assets_dir() -> Path:
    if PRETRAINED_DIR.is_dir():
        return PRETRAINED_DIR
    from importlib import resources

    return Path(str(resources.files("magwarp.assets") / "pretrained"))


def _existing(name: str) -> Path:
    path = _assets_dir() / name
    if not path.is_file():
        raise PretrainedMissingError(f"pretrained policy file {name} is not installed ({path})")
    return path


def pretrained_checkpoint() -> Path:
    """Path of the shipped Full policy checkpoint (``.pt``)."""
    return _existing("full.pt")


def pretrained_onnx() -> Path:
    """Path of the shipped Full policy's ONNX export."""
    return _existing("full.onnx")
