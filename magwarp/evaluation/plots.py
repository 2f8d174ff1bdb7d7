"""PNG figures of ``magwarp report``: learning curves (paper Fig. 4), per-leg traces (Fig. 6).

matplotlib (the ``plot`` extra) is imported inside the drawing functions with the Agg
backend, so importing this module needs only NumPy. Readers validate their input and
raise one-line :class:`MetricsCsvError` / :class:`PlotDependencyError` (MagwarpError).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from magwarp.errors import MagwarpError
from magwarp.evaluation.trace import LEGS, Trace

REQUIRED_COLUMNS: tuple[str, ...] = ("iteration", "theta_deg", "p_attach", "mean_reward")
"""metrics.csv columns a learning curve needs (``magwarp train``, docs/training.md)."""

THETA_WALL_DEG = 90.0
MERGE_FRACTION = 0.01
"""Phase boundaries closer than this fraction of the iteration span are drawn as one."""

SMOOTH_FRACTION = 0.02
"""Moving-average window of the drawn curve, as a fraction of the rows (the raw curve is
drawn faintly behind it)."""


class MetricsCsvError(MagwarpError):
    """A training metrics CSV that is missing or lacks the columns of a learning curve."""


class PlotDependencyError(MagwarpError):
    """matplotlib is not installed."""


# --------------------------------------------------------------------------- metrics CSV


@dataclass
class Boundary:
    iteration: float
    label: str


@dataclass
class Curve:
    """One training run's metrics: ``columns[name]`` float arrays (NaN for empty cells)."""

    path: Path
    columns: dict[str, np.ndarray]
    label: str = ""
    boundaries: list[Boundary] = field(default_factory=list)

    @property
    def iteration(self) -> np.ndarray:
        return self.columns["iteration"]


def read_metrics_csv(path: str | os.PathLike, label: str | None = None) -> Curve:
    """Read a ``magwarp train`` metrics.csv; MetricsCsvError unless it has the columns."""
    path = Path(path)
    if not path.is_file():
        raise MetricsCsvError(f"{path}: no such metrics CSV")
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            header = [c.strip() for c in reader.fieldnames or []]
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise MetricsCsvError(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise MetricsCsvError(
            f"{path}: not a magwarp train metrics.csv: missing column(s) {', '.join(missing)}"
        )
    if not rows:
        raise MetricsCsvError(f"{path}: no rows")
    cols: dict[str, np.ndarray] = {}
    for name in header:
        vals = np.full(len(rows), np.nan)
        for i, row in enumerate(rows):
            cell = (row.get(name) or "").strip()
            if not cell:
                continue
            try:
                vals[i] = float(cell)
            except ValueError:
                if name in REQUIRED_COLUMNS:
                    raise MetricsCsvError(
                        f"{path}: line {i + 2}: {name} = {cell!r} is not a number"
                    ) from None
        cols[name] = vals
    for name in ("iteration", "theta_deg", "p_attach"):
        if not np.isfinite(cols[name]).all():
            raise MetricsCsvError(f"{path}: column {name} has empty or non-finite values")
    order = np.argsort(cols["iteration"], kind="stable")
    cols = {k: v[order] for k, v in cols.items()}
    curve = Curve(path=path, columns=cols, label=label or default_label(path))
    curve.boundaries = phase_boundaries(cols["iteration"], cols["theta_deg"], cols["p_attach"])
    return curve


def default_label(path: Path) -> str:
    """The run folder's name for ``<run>/metrics.csv``, else the file's stem."""
    return path.parent.name if path.name == "metrics.csv" and path.parent.name else path.stem


def phase_boundaries(
    iteration: np.ndarray, theta_deg: np.ndarray, p_attach: np.ndarray
) -> list[Boundary]:
    """The curriculum's transitions, from the logged schedule values.

    The first iteration with theta > 0 (phase 1 -> 2), the first with theta >= 90 deg
    (theta ramp done) and the first with p_attach < 1 (adhesion failures begin). A
    transition at the first logged row is not one (the run started there, e.g. a fixed
    theta); boundaries closer than MERGE_FRACTION of the iteration span to an earlier
    one are merged into it (the default schedules start the p_attach ramp one iteration
    after theta reaches 90 deg).
    """
    it = np.asarray(iteration, dtype=np.float64)
    th = np.asarray(theta_deg, dtype=np.float64)
    p = np.asarray(p_attach, dtype=np.float64)
    if it.size == 0:
        return []
    span = max(float(it[-1] - it[0]), 1.0)
    found: list[Boundary] = []
    for mask, label in (
        (th > 1e-6, "θ > 0°"),
        (th >= THETA_WALL_DEG - 1e-3, "θ = 90°"),
        (p < 1.0 - 1e-9, "p_attach < 1"),
    ):
        idx = np.flatnonzero(mask)
        if idx.size == 0 or idx[0] == 0:
            continue
        x = float(it[idx[0]])
        near = [b for b in found if abs(b.iteration - x) <= MERGE_FRACTION * span]
        if near:
            near[0].label += ", " + label
        else:
            found.append(Boundary(x, label))
    return sorted(found, key=lambda b: b.iteration)


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average ignoring NaN (NaN where the window holds no value)."""
    y = np.asarray(y, dtype=np.float64)
    if window <= 1 or y.size == 0:
        return y
    ok = np.isfinite(y)
    kernel = np.ones(window)
    num = np.convolve(np.where(ok, y, 0.0), kernel, mode="same")
    den = np.convolve(ok.astype(np.float64), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.maximum(den, 1e-12), np.nan)


def success_rate(curve: Curve) -> np.ndarray | None:
    """Episodes that reached the time-out / episodes ended, per iteration (NaN without
    ended episodes); None when the CSV lacks ``episodes`` or ``termination/time_out``."""
    c = curve.columns
    if "episodes" not in c or "termination/time_out" not in c:
        return None
    n = c["episodes"]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, c["termination/time_out"] / np.where(n > 0, n, 1.0), np.nan)


# --------------------------------------------------------------------------- drawing


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise PlotDependencyError(
            "matplotlib is needed for the figures: pip install 'magwarp[plot]'"
        ) from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> Path:
    from magwarp.evaluation.report import OutputError

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=150)
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from None
    return path


def plot_learning_curves(curves: Sequence[Curve], path: str | os.PathLike) -> Path:
    """Mean reward per iteration of each run with its phase boundaries as dashed lines;
    below it, when every CSV has the columns, the episode success rate (time-outs / ended
    episodes). One run: black boundaries and Phase 1/2/3 labels, as in the paper's Fig. 4;
    several: each run's boundaries in its curve's colour."""
    plt = _pyplot()
    rates = [success_rate(c) for c in curves]
    show_rate = all(r is not None for r in rates)
    nrows = 2 if show_rate else 1
    fig, axes = plt.subplots(nrows, 1, figsize=(8, 3.2 * nrows + 0.4), sharex=True, squeeze=False)
    axes = axes[:, 0]
    single = len(curves) == 1
    for i, (curve, rate) in enumerate(zip(curves, rates, strict=True)):
        color = "tab:blue" if single else f"C{i % 10}"
        it = curve.iteration
        window = max(1, round(SMOOTH_FRACTION * it.size))
        series = [(axes[0], curve.columns["mean_reward"])]
        if show_rate:
            series.append((axes[1], 100.0 * rate))
        for ax, y in series:
            if window > 1:
                ax.plot(it, y, color=color, alpha=0.25, lw=0.8)
            ax.plot(it, smooth(y, window), color=color, lw=1.6, label=curve.label)
            for b in curve.boundaries:
                ax.axvline(b.iteration, color="k" if single else color, ls="--", lw=1.0)
    axes[0].set_ylabel("mean reward (per step)")
    if show_rate:
        axes[1].set_ylabel("episode success rate (%)")
        axes[1].set_ylim(-3, 103)
    axes[-1].set_xlabel("iteration")
    if single:
        _phase_labels(axes[0], curves[0])
    else:
        axes[0].legend(loc="best", fontsize=8)
    title = "Training curves"
    if single and curves[0].boundaries:
        title += (
            " (dashed: "
            + "; ".join(f"{b.label} at {b.iteration:g}" for b in curves[0].boundaries)
            + ")"
        )
    axes[0].set_title(title, fontsize=9)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def _phase_labels(ax, curve: Curve) -> None:
    """'Phase k' centred between the boundaries, when the run has the three phases."""
    it = curve.iteration
    edges = [float(it[0]), *(b.iteration for b in curve.boundaries), float(it[-1])]
    if len(edges) != 4:
        return
    for k in range(3):
        ax.text((edges[k] + edges[k + 1]) / 2, 0.97, f"Phase {k + 1}", ha="center", va="top",
                transform=ax.get_xaxis_transform(), fontsize=9)  # fmt: skip


def plot_traces(trace: Trace, path: str | os.PathLike, title: str | None = None) -> Path:
    """4 rows (legs RR, FR, RL, FL) x 3 columns (magnet command, contact, EPM state), as the
    paper's Fig. 6; swing windows of the gait clock shaded (the samples' flags are 0 at
    the window's edges, so each shaded span reaches one step beyond its first and last
    swing sample), 0.5 thresholds dotted, the EPM column also shows ``attached`` (EPM on
    and the touchdown draw succeeded)."""
    plt = _pyplot()
    t = trace.time_s
    sig = trace.signals
    source = str(trace.meta.get("contact_source", ""))
    contact_name = {"geometric": "contact (geometric flag)", "estimator": "contact estimate c̃"}
    heads = ("magnet command", contact_name.get(source, "contact c̃"), "EPM state")
    fig, axes = plt.subplots(4, 3, figsize=(11, 7), sharex=True, squeeze=False)
    dt = float(t[1] - t[0]) if t.size > 1 else float(t[0]) if t.size else 0.02
    for i, leg in enumerate(LEGS):
        for j, ax in enumerate(axes[i]):
            _shade_swing(ax, t, sig["swing"][:, i], dt)
            if j == 0:
                m = sig["magnet"][:, i]
                ax.step(t, m, where="post", color="tab:blue", lw=1.2)
                ax.axhline(0.5, color="grey", ls=":", lw=0.8)
                lo, hi = float(np.nanmin(m, initial=0.0)), float(np.nanmax(m, initial=1.0))
                ax.set_ylim(min(lo, 0.0) - 0.1, max(hi, 1.0) + 0.1)
            elif j == 1:
                ax.plot(t, sig["contact"][:, i], color="tab:green", lw=1.2)
                ax.axhline(0.5, color="grey", ls=":", lw=0.8)
                ax.set_ylim(-0.1, 1.1)
            else:
                ax.step(t, sig["epm"][:, i], where="post", color="tab:red", lw=1.4,
                        label="EPM on")  # fmt: skip
                ax.step(t, 0.92 * sig["attached"][:, i], where="post", color="k", lw=0.9,
                        ls="--", label="attached")  # fmt: skip
                ax.set_ylim(-0.1, 1.1)
                ax.set_yticks([0, 1], ["off", "on"])
            if i == 0:
                ax.set_title(heads[j], fontsize=10)
            if j == 0:
                ax.set_ylabel(leg, rotation=0, labelpad=14, fontsize=10, fontweight="bold")
            ax.grid(alpha=0.3)
    axes[0, 2].legend(loc="lower right", fontsize=7, framealpha=0.8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title or _trace_title(trace), fontsize=10)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def _shade_swing(ax, t: np.ndarray, swing: np.ndarray, dt: float) -> None:
    on = np.asarray(swing) > 0.5
    if not on.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(np.int8), [0]))))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[a] - dt, t[b - 1] + dt, color="0.85", lw=0)


def _trace_title(trace: Trace) -> str:
    m = trace.meta
    parts = ["Per-leg traces (shaded: swing window of the gait clock)"]
    if m.get("controller"):
        parts.append(f"controller {m['controller']}")
    for key, fmt in (("theta_deg", "θ = {:g}°"), ("p_attach", "p_attach = {:g}")):
        v = m.get(key)
        if isinstance(v, int | float) and math.isfinite(v):
            parts.append(fmt.format(v))
    if m.get("termination"):
        parts.append(f"ended: {m['termination']}")
    return "; ".join(parts)


__all__ = [
    "REQUIRED_COLUMNS",
    "Boundary",
    "Curve",
    "MetricsCsvError",
    "PlotDependencyError",
    "phase_boundaries",
    "plot_learning_curves",
    "plot_traces",
    "read_metrics_csv",
    "smooth",
    "success_rate",
]
