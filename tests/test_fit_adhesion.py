"""`magwarp fit-adhesion`: recovers known gap-law parameters from noisy synthetic bench data,
writes the file `--set adhesion.file=PATH` reads, and rejects bad CSVs with one line."""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest
from magwarp.cli import app as app_mod
from magwarp.cli import commands_fit
from magwarp.kernels.reference.adhesion import (
    LAW_EXPONENTIAL,
    LAW_RELUCTANCE,
    face_sample_points,
    gap_force_law,
)

from magwarp.adhesion_params import load_adhesion_file
from magwarp.errors import ConfigError
from magwarp.fit_adhesion import (
    BenchData,
    fit_adhesion,
    params_toml,
    predict_force,
    read_bench_csv,
)

TRUE = {"reluctance": (697.0, 0.36e-3), "exponential": (640.0, 0.42e-3)}
RADIUS = 0.031


def bench_force(law: str, f0: float, scale: float, radius: float, gap_m, tilt_rad) -> np.ndarray:
    """NumPy model of a pull test on a wedge: the lowest rim point at ``gap``, the far side
    raised by (R - x) sin(tilt); K = 9 face points (independent of the Warp pipeline)."""
    pts, w = face_sample_points(radius, 9)
    h = np.asarray(gap_m)[:, None] + (radius - pts[None, :, 0]) * np.sin(tilt_rad)[:, None]
    idx = LAW_RELUCTANCE if law == "reluctance" else LAW_EXPONENTIAL
    return np.sum(w * gap_force_law(h, idx, f0, scale, scale), axis=1)


def synthetic(law: str, tilts_deg, seed: int, noise: float = 0.02) -> BenchData:
    gaps = np.linspace(0.0, 3.0, 16) if len(tilts_deg) == 1 else np.linspace(0.0, 2.0, 9)
    g, t = (a.ravel() for a in np.meshgrid(gaps * 1e-3, np.radians(tilts_deg)))
    f = bench_force(law, *TRUE[law], RADIUS, g, t)
    f = f * (1.0 + noise * np.random.default_rng(seed).normal(size=f.size))
    return BenchData(g, f, t, has_tilt=len(tilts_deg) > 1)


def write_csv(path, data: BenchData) -> None:
    cols = ["gap_mm", "force_n"] + (["tilt_deg"] if data.has_tilt else [])
    rows = [",".join(cols)]
    for g, f, t in zip(data.gap, data.force, data.tilt, strict=True):
        vals = [f"{1e3 * g:.4f}", f"{f:.4f}"] + ([f"{np.degrees(t):.3f}"] if data.has_tilt else [])
        rows.append(",".join(vals))
    path.write_text("\n".join(rows) + "\n")


def _main(args: list[str]) -> None:
    if not any(c.name == "fit-adhesion" for c in app_mod.app.registered_commands):
        commands_fit.register(app_mod.app)
    app_mod.main(args)


@pytest.mark.parametrize("law", ["reluctance", "exponential"])
def test_recovers_the_gap_law_from_noisy_data(law):
    data = synthetic(law, [0.0], seed=1)
    r = fit_adhesion(data, law)
    f0, scale = TRUE[law]
    assert r.f0 == pytest.approx(f0, rel=0.03) and r.scale == pytest.approx(scale, rel=0.03)
    assert r.face_radius is None  # untilted data says nothing about the radius
    assert 0.01 < r.rms_rel < 0.03  # the 2 % noise, not a misfit


@pytest.mark.parametrize("law", ["reluctance", "exponential"])
def test_recovers_the_face_radius_from_tilted_rows(law):
    data = synthetic(law, [0.0, 0.5, 1.0, 2.0, 3.0], seed=2)
    r = fit_adhesion(data, law)
    f0, scale = TRUE[law]
    assert r.f0 == pytest.approx(f0, rel=0.03) and r.scale == pytest.approx(scale, rel=0.03)
    assert r.face_radius == pytest.approx(RADIUS, rel=0.03)
    # a wrong radius costs: the fit is not indifferent to it
    wrong = dataclasses.replace(r, face_radius=0.8 * RADIUS)

    def rel_rms(res):
        return np.sqrt(np.mean(((predict_force(data, res) - data.force) / data.force) ** 2))

    assert rel_rms(wrong) > 3 * rel_rms(r)


def test_wrong_law_fits_worse():
    data = synthetic("reluctance", [0.0], seed=3, noise=0.0)
    good, bad = fit_adhesion(data, "reluctance"), fit_adhesion(data, "exponential")
    assert good.rms_rel < 1e-3 < 0.05 < bad.rms_rel


def test_toml_roundtrip_through_the_loader_and_env_config(tmp_path):
    r = fit_adhesion(synthetic("exponential", [0.0, 1.0, 2.0], seed=4), "exponential")
    path = tmp_path / "fit.toml"
    path.write_text(params_toml(r, "bench.csv"))
    doc = tomllib.loads(path.read_text())
    assert set(doc) == {"law", "f0_n", "lambda_mm", "face_radius_mm"}
    loaded = load_adhesion_file(path)
    assert loaded["law"] == "exponential"
    assert loaded["f0"] == pytest.approx(r.f0, rel=1e-5)
    assert loaded["lam"] == pytest.approx(r.scale, rel=1e-5)
    from magwarp.config import EnvConfig, apply_overrides
    from magwarp.env import adhesion_config

    cfg = apply_overrides(EnvConfig(), [f"adhesion.file={path}"])
    a = adhesion_config(cfg)
    assert a.law == LAW_EXPONENTIAL and a.f0 == pytest.approx(r.f0, rel=1e-5)
    assert a.lam == pytest.approx(r.scale, rel=1e-5)


def test_cli_fits_writes_and_plots(tmp_path, capsys):
    data = synthetic("reluctance", [0.0, 1.0, 2.5], seed=5)
    csv = tmp_path / "bench.csv"
    write_csv(csv, data)
    out, png = tmp_path / "params.toml", tmp_path / "fit.png"
    _main(["fit-adhesion", str(csv), "--out", str(out), "--plot", str(png)])
    text = capsys.readouterr().out
    loaded = load_adhesion_file(out)
    assert loaded["law"] == "reluctance"
    assert loaded["f0"] == pytest.approx(697.0, rel=0.03)
    assert loaded["g0"] == pytest.approx(0.36e-3, rel=0.03)
    assert tomllib.loads(out.read_text())["face_radius_mm"] == pytest.approx(31.0, rel=0.03)
    assert f"f0_n           = {tomllib.loads(out.read_text())['f0_n']:.6g}" in text
    assert "residual RMS" in text and "face_radius_mm" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("gap_mm,tilt_deg\n0.1,1\n0.2,1\n", "missing column(s) force_n"),
        ("gap_mm,force_n\n0.1,600\n-0.2,400\n0.3,300\n", "row 3, gap_mm = -0.2: negative gap"),
        ("gap_mm,force_n\n", "no data rows"),
        ("", "empty file"),
        ("gap_mm,force_n\n0.1,abc\n", "not a number"),
        ("gap_mm,force_n,temp\n0.1,600,20\n", "unknown column(s) 'temp'"),
        ("gap_mm,force_n\n0.1,600\n0.1,610\n", "distinct"),
    ],
)
def test_bad_csv_is_one_line_exit_2(tmp_path, capsys, text, needle):
    csv = tmp_path / "bad.csv"
    csv.write_text(text)
    with pytest.raises(SystemExit) as exc:
        _main(["fit-adhesion", str(csv)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("magwarp: error: ") and needle in err[-1]
    assert not any("Traceback" in line for line in err)
    with pytest.raises(ConfigError):
        read_bench_csv(csv)


def test_bad_options_exit_2(tmp_path, capsys):
    csv = tmp_path / "ok.csv"
    write_csv(csv, synthetic("reluctance", [0.0], seed=6))
    for args in (["--law", "linear"], ["--steps", "0"]):
        with pytest.raises(SystemExit) as exc:
            _main(["fit-adhesion", str(csv), *args])
        assert exc.value.code == 2
        assert capsys.readouterr().err.strip().splitlines()[-1].startswith("magwarp: error: ")
    with pytest.raises(SystemExit) as exc:
        _main(["fit-adhesion", str(tmp_path / "missing.csv")])
    assert exc.value.code == 2 and "no such file" in capsys.readouterr().err
