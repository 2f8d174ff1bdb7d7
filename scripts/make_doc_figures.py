"""Draw the documentation figures into docs/img/ from the NumPy twins.

    python scripts/make_doc_figures.py            # -> docs/img/gap_law.png
    python scripts/make_doc_figures.py --out DIR

Needs matplotlib (the `plot` extra). tests/test_docs.py runs it into a temporary folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on CI machines

import matplotlib.pyplot as plt
import numpy as np
from magwarp.kernels.reference.adhesion import (
    AdhesionConfig,
    gap_force,
    gap_force_exponential,
)

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "docs" / "img"


def gap_law_figure(path: Path) -> Path:
    """F(g)/F0 of both gap laws with the model's thresholds, linear and log scale."""
    cfg = AdhesionConfig()
    gap = np.linspace(0.0, 3.5e-3, 701)
    reluctance = 100.0 * gap_force(gap, cfg.f0, cfg.g0) / cfg.f0
    exponential = 100.0 * gap_force_exponential(gap, cfg.f0, cfg.lam) / cfg.f0
    gap_mm = gap * 1e3

    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    for ax, log in zip(axes, (False, True), strict=True):
        ax.plot(gap_mm, reluctance, label=f"reluctance F0/(1+g/g0)², g0 = {cfg.g0 * 1e3:.2f} mm")
        ax.plot(gap_mm, exponential, "--",
                label=f"exponential F0·exp(−g/λ), λ = {cfg.lam * 1e3:.3f} mm")  # fmt: skip
        ax.plot([1.0], [100.0 * gap_force(1e-3, cfg.f0, cfg.g0) / cfg.f0], "ko",
                label="paper Fig. 3: 7 % at 1 mm")  # fmt: skip
        ax.axvline(cfg.contact_tol * 1e3, color="0.5", lw=0.8, ls=":")
        ax.axvline(cfg.liftoff_height * 1e3, color="0.5", lw=0.8, ls="-.")
        ax.set_xlabel("air gap g [mm]")
        ax.set_ylabel("holding force [% of F0]")
        ax.grid(True, alpha=0.3)
        if log:
            ax.set_yscale("log")
            ax.set_ylim(5e-3, 150.0)
            ax.set_title("log scale")
        else:
            ax.set_ylim(0.0, 105.0)
            ax.set_title(f"F0 = {cfg.f0:.0f} N")
    axes[0].text(cfg.contact_tol * 1e3 + 0.05, 90.0, "contact_tol", fontsize=8, color="0.3")
    axes[0].text(cfg.liftoff_height * 1e3 - 0.05, 90.0, "liftoff_height", fontsize=8,
                 color="0.3", ha="right")  # fmt: skip
    axes[0].legend(fontsize=7, loc="center right")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return path


def make_figures(out: Path = DEFAULT_OUT) -> list[Path]:
    """Every documentation figure, written under ``out``."""
    return [gap_law_figure(Path(out) / "gap_law.png")]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    args = parser.parse_args(argv)
    for path in make_figures(args.out):
        print(path)


if __name__ == "__main__":
    main()
