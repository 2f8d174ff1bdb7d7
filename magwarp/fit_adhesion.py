"""Fit the EPM gap law to bench measurements by gradient descent through the Warp kernels.

``magwarp fit-adhesion DATA.csv`` (docs/differentiable.md). The CSV has a header with
``gap_mm`` and ``force_n`` and optionally ``tilt_deg``; each row is one pull-off
measurement: the holding force [N] of the face at a gap [mm] between the steel and the
face's lowest point (its lowest rim point when tilted by ``tilt_deg`` on a wedge).

The model is the env's: the K = 9 point face (``face_sample_points``) posed by
``rim_poses_wp``, each point pulled by the gap law (``face_wrench_wp``), all in float64.
The fitted parameters are F0 and g0 (reluctance) or F0 and lambda (exponential) and, when
some row is tilted, the face's effective radius R (tilt raises the face's far side by
(R - x) sin(tilt), so R sets how fast tilt costs force). The loss is the mean squared
*relative* residual (bench noise is proportional to the force, which spans two decades);
Adam runs on the logarithms of the parameters from a closed-form start (a straight-line
fit of the linearised law to the untilted rows).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

from magwarp.errors import ConfigError
from magwarp.kernels.adhesion import face_wrench_wp, rim_poses_wp, scale_points_wp
from magwarp.kernels.reference.adhesion import (
    LAW_EXPONENTIAL,
    LAW_RELUCTANCE,
    face_sample_points,
)

LAWS = ("reluctance", "exponential")
COLUMNS = ("gap_mm", "force_n", "tilt_deg")
K_POINTS = 9  # the env's face quadrature (docs/adhesion.md)
DEFAULT_RADIUS_M = 0.031  # used when no row is tilted (R has no effect then)
DEFAULT_STEPS = 600


@dataclass(frozen=True)
class BenchData:
    """Measurements in SI units: gap [m], force [N], tilt [rad] (zeros without the column)."""

    gap: np.ndarray
    force: np.ndarray
    tilt: np.ndarray
    has_tilt: bool

    @property
    def rows(self) -> int:
        return int(self.gap.size)

    @property
    def fits_radius(self) -> bool:
        """The radius is identifiable only if some row is tilted."""
        return bool(self.has_tilt and np.any(self.tilt > 0.0))


@dataclass(frozen=True)
class FitResult:
    """Fitted parameters (SI) and the residuals of the fit."""

    law: str
    f0: float
    scale: float  # g0 (reluctance) or lambda (exponential) [m]
    face_radius: float | None  # [m], None when not fitted
    rms_n: float
    rms_rel: float
    steps: int
    rows: int

    @property
    def scale_key(self) -> str:
        return "g0_mm" if self.law == "reluctance" else "lambda_mm"

    def values(self) -> dict[str, float | str]:
        """The TOML keys and values (mm for lengths), as ``load_adhesion_file`` reads them."""
        out: dict[str, float | str] = {
            "law": self.law,
            "f0_n": _round(self.f0),
            self.scale_key: _round(self.scale * 1e3),
        }
        if self.face_radius is not None:
            out["face_radius_mm"] = _round(self.face_radius * 1e3)
        return out


def _round(x: float, digits: int = 6) -> float:
    return float(f"{x:.{digits}g}")


# ------------------------------------------------------------------------------ input


def read_bench_csv(path: str | Path) -> BenchData:
    """Parse and validate a bench CSV; every problem is a one-line :class:`ConfigError`."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"fit-adhesion: no such file {str(p)!r}")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"fit-adhesion: cannot read {str(p)!r} ({exc})") from None
    rows = [r for r in csv.reader(text.splitlines()) if any(c.strip() for c in r)]
    if not rows:
        raise ConfigError(f"{p.name}: empty file (expected a header gap_mm,force_n[,tilt_deg])")
    header = [c.strip() for c in rows[0]]
    unknown = [c for c in header if c not in COLUMNS]
    if unknown:
        raise ConfigError(
            f"{p.name}: unknown column(s) {', '.join(map(repr, unknown))} "
            f"(expected gap_mm, force_n and optionally tilt_deg)"
        )
    if len(set(header)) != len(header):
        raise ConfigError(f"{p.name}: duplicate column in header {','.join(header)}")
    missing = [c for c in COLUMNS[:2] if c not in header]
    if missing:
        raise ConfigError(
            f"{p.name}: missing column(s) {', '.join(missing)} in header {','.join(header)!r}"
        )
    body = rows[1:]
    if not body:
        raise ConfigError(f"{p.name}: no data rows after the header")
    values = np.empty((len(body), len(header)))
    for n, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise ConfigError(f"{p.name}: row {n} has {len(row)} fields, expected {len(header)}")
        for j, cell in enumerate(row):
            try:
                values[n - 2, j] = float(cell)
            except ValueError:
                raise ConfigError(
                    f"{p.name}: row {n}, {header[j]}: not a number: {cell!r}"
                ) from None
    col = {name: values[:, j] for j, name in enumerate(header)}
    for name, v in col.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ConfigError(f"{p.name}: row {bad[0] + 2}, {name}: not finite")
    checks = (
        ("gap_mm", col["gap_mm"] < 0.0, "negative gap"),
        ("force_n", col["force_n"] <= 0.0, "force must be > 0"),
    )
    for name, bad_mask, what in checks:
        bad = np.flatnonzero(bad_mask)
        if bad.size:
            raise ConfigError(f"{p.name}: row {bad[0] + 2}, {name} = {col[name][bad[0]]:g}: {what}")
    has_tilt = "tilt_deg" in col
    tilt = col.get("tilt_deg", np.zeros(len(body)))
    bad = np.flatnonzero((tilt < 0.0) | (tilt >= 90.0))
    if bad.size:
        raise ConfigError(
            f"{p.name}: row {bad[0] + 2}, tilt_deg = {tilt[bad[0]]:g}: must be in [0, 90)"
        )
    data = BenchData(col["gap_mm"] * 1e-3, col["force_n"].copy(), np.radians(tilt), has_tilt)
    need = 3 if data.fits_radius else 2
    if len(np.unique(np.stack([data.gap, data.tilt]), axis=1).T) <= need:
        raise ConfigError(
            f"{p.name}: {data.rows} row(s) give fewer than {need + 1} distinct "
            f"(gap, tilt) points; the fit has {need} parameters"
        )
    return data


# ------------------------------------------------------------------------------ model


def law_index(law: str) -> int:
    """LAW_RELUCTANCE / LAW_EXPONENTIAL for a law name; ConfigError for anything else."""
    if law not in LAWS:
        raise ConfigError(f"--law must be one of {', '.join(LAWS)}, got {law!r}")
    return LAW_RELUCTANCE if law == "reluctance" else LAW_EXPONENTIAL


class _FaceModel:
    """Float64 Warp pipeline: (gap, tilt, R, F0, g0|lambda) -> predicted force and its tape."""

    def __init__(self, data: BenchData, law: str, device: str = "cpu"):
        self.law = law_index(law)
        self.device = device
        n = data.rows
        f64 = wp.float64
        unit, weights = face_sample_points(1.0, K_POINTS)
        self.gap = wp.array(data.gap, dtype=f64, device=device)
        self.tilt = wp.array(data.tilt, dtype=f64, device=device)
        self.force = wp.array(data.force, dtype=f64, device=device)
        self.unit = wp.array(unit, dtype=wp.vec3d, device=device)
        self.weights = wp.array(weights, dtype=f64, device=device)
        self.com = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.foot_body = wp.array(np.arange(n, dtype=np.int32).reshape(n, 1), device=device)
        self.params = wp.zeros(3, dtype=f64, device=device, requires_grad=True)
        self.radius = wp.zeros(1, dtype=f64, device=device, requires_grad=True)
        self.points = wp.zeros(K_POINTS, dtype=wp.vec3d, device=device, requires_grad=True)
        self.poses = wp.zeros(n, dtype=wp.transformd, device=device, requires_grad=True)
        self.body_f = wp.zeros(n, dtype=wp.spatial_vectord, device=device, requires_grad=True)
        self.pred = wp.zeros((n, 1), dtype=f64, device=device, requires_grad=True)
        self.loss = wp.zeros(1, dtype=f64, device=device, requires_grad=True)
        self.inv_n = 1.0 / n

    def set(self, f0: float, scale: float, radius: float) -> None:
        self.params.assign(np.array([f0, scale, scale]))  # g0 and lambda: the law reads one
        self.radius.assign(np.array([radius]))

    def forward(self) -> None:
        self.body_f.zero_()
        self.loss.zero_()
        scale_points_wp(self.unit, self.radius, self.points)
        rim_poses_wp(self.gap, self.tilt, self.radius, self.poses)
        face_wrench_wp(
            self.poses,
            self.com,
            self.foot_body,
            self.points,
            self.weights,
            self.params,
            self.body_f,
            self.pred,
            law=self.law,
        )
        wp.launch(
            _rel_sq_loss,
            dim=self.pred.shape[0],
            inputs=[self.pred, self.force, self.inv_n],
            outputs=[self.loss],
            device=self.device,
        )

    def loss_and_grad(self) -> tuple[float, np.ndarray, float]:
        """Loss, d loss / d[f0, g0, lam] and d loss / d R."""
        tape = wp.Tape()
        with tape:
            self.forward()
        tape.backward(loss=self.loss)
        out = (
            float(self.loss.numpy()[0]),
            self.params.grad.numpy().copy(),
            float(self.radius.grad.numpy()[0]),
        )
        tape.zero()
        return out

    def predict(self) -> np.ndarray:
        self.forward()
        return self.pred.numpy()[:, 0].copy()


@wp.kernel
def _rel_sq_loss(
    pred: wp.array2d(dtype=wp.float64),
    meas: wp.array(dtype=wp.float64),
    inv_n: wp.float64,
    loss: wp.array(dtype=wp.float64),
):
    """loss += ((pred - meas) / meas)^2 / n: the mean squared relative residual."""
    i = wp.tid()
    r = (pred[i, 0] - meas[i]) / meas[i]
    wp.atomic_add(loss, 0, r * r * inv_n)


def initial_guess(data: BenchData, law: str) -> tuple[float, float]:
    """(F0, scale) from a straight line through the linearised law on the untilted rows.

    Reluctance: F^(-1/2) = F0^(-1/2) (1 + g/g0); exponential: ln F = ln F0 - g/lambda.
    """
    flat = data.tilt == 0.0
    g, f = (
        (data.gap[flat], data.force[flat])
        if np.count_nonzero(flat) >= 2
        else (data.gap, data.force)
    )
    if np.ptp(g) <= 0.0:
        return float(f.max()), 0.36e-3
    if law == "reluctance":
        b, a = np.polyfit(g, f**-0.5, 1)
        if a > 0.0 and b > 0.0:
            return float(a**-2), float(a / b)
    else:
        b, a = np.polyfit(g, np.log(f), 1)
        if b < 0.0:
            return float(math.exp(a)), float(-1.0 / b)
    return float(f.max()), 0.36e-3


def fit_adhesion(
    data: BenchData,
    law: str = "reluctance",
    steps: int = DEFAULT_STEPS,
    lr: float = 0.02,
    device: str = "cpu",
) -> FitResult:
    """Fit F0, g0 (or lambda) and, with tilted rows, the face radius; Adam on log-parameters.

    The learning rate decays geometrically from ``lr`` to ``lr / 100`` over ``steps``.
    """
    if steps < 1:
        raise ConfigError(f"--steps must be >= 1, got {steps}")
    model = _FaceModel(data, law, device)
    f0, scale = initial_guess(data, law)
    radius = DEFAULT_RADIUS_M
    fit_r = data.fits_radius
    if fit_r:  # a coarse scan of R first: the loss is not convex in it far from the optimum
        best = None
        for r in np.linspace(0.005, 0.08, 31):
            model.set(f0, scale, r)
            model.forward()
            loss = float(model.loss.numpy()[0])
            if best is None or loss < best[0]:
                best = (loss, r)
        radius = float(best[1])
    theta = np.log([f0, scale, radius])
    mask = np.array([1.0, 1.0, 1.0 if fit_r else 0.0])
    m = np.zeros(3)
    v = np.zeros(3)
    b1, b2, eps = 0.9, 0.999, 1e-12
    decay = 0.01 ** (1.0 / max(steps - 1, 1))
    j = 1 if law == "reluctance" else 2
    for t in range(1, steps + 1):
        p = np.exp(theta)
        model.set(p[0], p[1], p[2])
        _, gp, gr = model.loss_and_grad()
        g = np.array([gp[0], gp[j], gr]) * p * mask  # chain rule through p = exp(theta)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        step = lr * decay ** (t - 1)
        theta = theta - step * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)
    p = np.exp(theta)
    model.set(p[0], p[1], p[2])
    pred = model.predict()
    res = pred - data.force
    return FitResult(
        law=law,
        f0=float(p[0]),
        scale=float(p[1]),
        face_radius=float(p[2]) if fit_r else None,
        rms_n=float(np.sqrt(np.mean(res**2))),
        rms_rel=float(np.sqrt(np.mean((res / data.force) ** 2))),
        steps=steps,
        rows=data.rows,
    )


def predict_force(data: BenchData, result: FitResult, device: str = "cpu") -> np.ndarray:
    """The fitted model's force [N] at every row of ``data`` (same Warp pipeline)."""
    model = _FaceModel(data, result.law, device)
    r = result.face_radius if result.face_radius is not None else DEFAULT_RADIUS_M
    model.set(result.f0, result.scale, r)
    return model.predict()


# ----------------------------------------------------------------------------- output


def params_toml(result: FitResult, source: str = "") -> str:
    """The parameter file ``--set adhesion.file=PATH`` reads (magwarp/adhesion_params.py)."""
    lines = [
        f"# magwarp fit-adhesion: {result.law} law fitted to {source or 'bench data'} "
        f"({result.rows} rows, {result.steps} Adam steps)",
        f"# residual RMS {result.rms_n:.4g} N ({100 * result.rms_rel:.3g} % of the measured "
        "force); use with --set adhesion.file=THIS_FILE",
    ]
    for key, value in result.values().items():
        lines.append(f'{key} = "{value}"' if isinstance(value, str) else f"{key} = {value!r}")
    return "\n".join(lines) + "\n"


def write_params_toml(result: FitResult, path: str | Path, source: str = "") -> None:
    p = Path(path)
    try:
        p.write_text(params_toml(result, source))
    except OSError as exc:
        raise ConfigError(f"--out {str(p)!r}: cannot write ({exc.strerror})") from None


def summary_lines(data: BenchData, result: FitResult, source: str) -> list[str]:
    """What the command prints: the data range, the fitted values, the residuals."""
    tilt = (
        f", tilt {np.degrees(data.tilt.min()):.2f}-{np.degrees(data.tilt.max()):.2f} deg"
        if data.has_tilt
        else ""
    )
    out = [
        f"fit-adhesion: {data.rows} rows from {source} (gap {1e3 * data.gap.min():.3f}-"
        f"{1e3 * data.gap.max():.3f} mm{tilt}), {result.law} law, K = {K_POINTS} face points"
    ]
    for key, value in result.values().items():
        if key != "law":
            out.append(f"  {key:<15}= {value:.6g}")
    if data.has_tilt and result.face_radius is None:
        out.append("  face_radius_mm not fitted: no row is tilted")
    out.append(
        f"  residual RMS   = {result.rms_n:.4g} N ({100 * result.rms_rel:.3g} % of the "
        f"measured force), {result.steps} Adam steps"
    )
    return out


def plot_fit(data: BenchData, result: FitResult, path: str | Path) -> None:
    """Measured points and the fitted curve at every measured tilt, force vs gap (log y)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("--plot needs matplotlib: pip install 'magwarp[plot]'") from None
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    tilts = np.unique(data.tilt)
    grid = np.linspace(0.0, data.gap.max() * 1.05, 120)
    for i, t in enumerate(tilts):
        color = plt.cm.viridis(i / max(len(tilts) - 1, 1))
        sel = data.tilt == t
        label = f"{np.degrees(t):.2f} deg" if data.has_tilt else "measured"
        ax.plot(1e3 * data.gap[sel], data.force[sel], "o", ms=4, color=color, label=label)
        curve = BenchData(grid, np.ones_like(grid), np.full_like(grid, t), data.has_tilt)
        ax.plot(1e3 * grid, predict_force(curve, result), "-", color=color, lw=1.2)
    ax.set_yscale("log")
    ax.set_xlabel("gap [mm]")
    ax.set_ylabel("holding force [N]")
    ax.set_title(
        f"{result.law} fit: "
        + ", ".join(f"{k} {v:.4g}" for k, v in result.values().items() if k != "law"),
        fontsize=9,
    )
    ax.legend(fontsize=7, title="tilt" if data.has_tilt else None)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--plot {str(path)!r}: cannot write ({exc})") from None
    finally:
        plt.close(fig)
