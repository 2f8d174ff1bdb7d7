"""`magwarp report` and `magwarp eval --trace`: the Table-I comparison, the figures, traces.

One module fixture runs a real 0.5 s hold eval with `--trace` (1 world, CPU); the other
tests use synthetic eval JSONs (built with the metrics helpers) and a synthetic metrics CSV.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from magwarp.cli import app as app_mod
from magwarp.cli import commands_eval, commands_report

from magwarp.evaluation.metrics import EpisodeLog, summarize
from magwarp.evaluation.plots import phase_boundaries, read_metrics_csv
from magwarp.evaluation.report import check_schema, dumps
from magwarp.evaluation.trace import COLUMNS, LEGS, SIGNALS, Trace, read_trace, write_trace

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
HORIZON = 0.5
CONTROL_DT = 0.02


def _main(args: list[str]) -> None:
    names = {c.name for c in app_mod.app.registered_commands}
    if "eval" not in names:
        commands_eval.register(app_mod.app)
    if "report" not in names:
        commands_report.register(app_mod.app)
    app_mod.main(args)


def _error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "CUDA" not in ln]
    assert len(err) == 1 and err[0].startswith("magwarp: error:"), err
    return err[0]


def _doc(label: str, controller: str = "policy", ablation: str | None = None) -> dict:
    """A schema-valid eval document with known numbers at p_attach 1.0 and 0.85."""
    fell = EpisodeLog(length_s=6.0, horizon_s=10.0, termination="fell", vel_sq_sum=4.0,
                      vel_samples=100, stance_samples=100, retained_samples=50,
                      failure_times=(1.0, 5.5))  # fmt: skip
    ok = EpisodeLog(length_s=10.0, horizon_s=10.0, vel_sq_sum=1.0, vel_samples=100,
                    stance_samples=100, retained_samples=90, failure_times=(2.0,))  # fmt: skip
    clean = dataclasses.replace(ok, failure_times=())
    results = [
        summarize([clean, clean], p_attach=1.0, theta_deg=90.0, horizon_s=10.0),
        summarize([ok, fell], p_attach=0.85, theta_deg=90.0, horizon_s=10.0),
    ]
    doc = {"label": label, "controller": controller, "seed": 0,
           "config": {"ablation": ablation, "patches": ""}, "results": results}  # fmt: skip
    check_schema(doc)
    return doc


def _write_doc(path: Path, doc: dict) -> Path:
    path.write_text(dumps(doc))
    return path


def _metrics_csv(path: Path) -> Path:
    """A metrics.csv shaped like `magwarp train`'s: flat 0..29, theta ramp 30..179, then
    p_attach ramps down from iteration 181 (the default schedules' one-iteration offset)."""
    it = np.arange(300)
    theta = np.clip((it - 29) / 150.0, 0.0, 1.0) * 90.0
    p = 1.0 - 0.15 * np.clip((it - 180) / 90.0, 0.0, 1.0)
    reward = 0.2 + 0.5 * (1 - np.exp(-it / 40.0)) - 0.1 * theta / 90.0
    data = {"iteration": it, "phase": 1 + (it >= 30) + (it >= 180), "theta_deg": theta,
            "p_attach": p, "kappa": np.ones(300), "mean_reward": reward,
            "episodes": np.full(300, 10), "mean_episode_length": np.full(300, np.nan),
            "termination/time_out": np.full(300, 9)}  # fmt: skip
    names = tuple(data)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(300):
            w.writerow(["" if math.isnan(data[c][i]) else data[c][i] for c in names])
    return path


# --------------------------------------------------------------------------- table


def test_table_holds_both_runs_beside_the_papers_numbers(tmp_path):
    a = _write_doc(tmp_path / "full.json", _doc("Full (mine)", ablation="full"))
    b = _write_doc(tmp_path / "wop.json", _doc("w/o probabilistic"))
    m = _write_doc(tmp_path / "mpc.json", _doc("mpc", controller="mpc"))
    out = tmp_path / "rep"
    _main(["report", str(a), str(b), str(m), "--out", str(out)])
    md = (out / "table.md").read_text()
    assert "## Results with p_attach = 1.0 (θ = 90°)" in md
    assert "## Results with p_attach = 0.85 (θ = 90°)" in md
    lines = md.splitlines()
    p1 = lines[lines.index("## Results with p_attach = 1.0 (θ = 90°)") :]
    p085 = lines[lines.index("## Results with p_attach = 0.85 (θ = 90°)") :]
    row = {ln.split(" | ")[0].lstrip("| ") + "/" + ln.split(" | ")[1]: i
           for i, ln in enumerate(p085) if ln.startswith("| ")}  # fmt: skip
    # each paper row is followed by the run of the same ablation; MPC after the paper rows
    assert row["Full (mine)/magwarp"] == row["Full (ours)/paper"] + 1
    assert row["w/o probabilistic/magwarp"] == row["w/o Probabilistic/paper"] + 1
    assert row["MPC baseline/magwarp"] > row["w/o probabilistic/magwarp"]
    p085_text = "\n".join(p085)
    # the paper's numbers, exactly as printed in Table I
    for s in ("| Full (ours) | paper | 0.5567 ± 7.3437 | 4.00 | 9.7300 ± 1.3699 | 72.93 ± 18.46 "
              "| 100.00 ± 0.00 | 98.79 ± 10.08 | 97.87 ± 13.75 |",
              "| w/o Probabilistic | paper | 6.4677 ± 29.1904 | 66.00 | 6.5077 ± 3.2063 "
              "| 42.51 ± 32.31 | 96.91 ± 16.99 | 58.74 ± 47.79 | 47.93 ± 48.36 |"):  # fmt: skip
        assert s in p085_text
    p1_text = "\n".join(p1[: p1.index("## Results with p_attach = 0.85 (θ = 90°)")])
    for s in ("| Full (ours) | paper | 0.1021 ± 0.0890 | 0.00 | 10.0000 ± 0.0000 | 79.67 ± 8.00 |",
              "| w/o Curriculum | paper | 0.2055 ± 0.1803 | 88.00 | 5.8724 ± 1.7620 "
              "| 98.50 ± 9.26 |",
              "| w/o Probabilistic | paper | 0.0844 ± 0.0728 | 3.00 | 9.7639 ± 1.3505 "
              "| 76.33 ± 14.70 |",
              "| w/o Modeling | paper | 5.1106 ± 26.2067 | 48.00 | 6.6430 ± 3.7370 "
              "| 44.36 ± 35.53 |"):  # fmt: skip
        assert s in p1_text
    # our numbers: 0.85 -> RMSE sqrt(0.01)=0.1 and sqrt(0.04)=0.2 -> 0.15 ± 0.05; one of two
    # fell; time (10 + 6) / 2; retention (90 + 50) / 2 %; recovery at 1.2 s: ok 1/1, fell
    # 1/2 (5.5 + 1.2 < 10 counted, not survived) -> 75 ± 25 %
    assert ("| Full (mine) | magwarp | 0.1500 ± 0.0500 | 50.00 | 8.0000 ± 2.0000 "
            "| 70.00 ± 20.00 | 75.00 ± 25.00 |") in p085_text  # fmt: skip
    assert "| MPC baseline | magwarp | " in md and "no simulated metrics" in md
    assert not (out / "learning_curves.png").exists() and not (out / "traces.png").exists()


def test_conditions_the_paper_does_not_have_get_no_paper_rows():
    doc = _doc("full")
    for r in doc["results"]:
        r["theta_deg"] = 0.0
    md = commands_report.comparison_markdown([doc])
    assert "| paper |" not in md and "has no figures for this condition" in md


# --------------------------------------------------------------------------- learning curves


def test_phase_boundaries_from_the_schedule_columns():
    it = np.arange(300)
    theta = np.clip((it - 29) / 150.0, 0.0, 1.0) * 90.0
    p = 1.0 - 0.15 * np.clip((it - 180) / 90.0, 0.0, 1.0)
    b = phase_boundaries(it, theta, p)
    # theta > 0 first at 30; theta = 90 at 179, p < 1 at 181: merged (within 1 % of 299)
    assert [x.iteration for x in b] == [30.0, 179.0]
    assert b[1].label == "θ = 90°, p_attach < 1"
    # well-separated p ramp: three lines
    p_late = 1.0 - 0.15 * np.clip((it - 250) / 40.0, 0.0, 1.0)
    assert [x.iteration for x in phase_boundaries(it, theta, p_late)] == [30.0, 179.0, 251.0]
    # fixed theta = 90 from the start (no curriculum): only the p_attach line
    b = phase_boundaries(it, np.full(300, 90.0), p)
    assert [(x.iteration, x.label) for x in b] == [(181.0, "p_attach < 1")]
    assert phase_boundaries(it, np.zeros(300), np.ones(300)) == []


def test_learning_curves_png(tmp_path):
    import matplotlib.image as mpimg

    (tmp_path / "run").mkdir()
    path = _metrics_csv(tmp_path / "run" / "metrics.csv")
    curve = read_metrics_csv(path)
    assert curve.label == "run" and math.isnan(curve.columns["mean_episode_length"][0])
    out = tmp_path / "rep"
    _main(["report", "--csv", str(path), "--out", str(out)])
    png = out / "learning_curves.png"
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    img = mpimg.imread(png)
    assert img.ndim == 3 and img.shape[0] > 400 and img.shape[1] > 600
    assert img[..., :3].std() > 0.05  # not a blank canvas
    assert not (out / "table.md").exists()


# --------------------------------------------------------------------------- traces


@pytest.fixture(scope="module")
def hold_trace(tmp_path_factory):
    out = tmp_path_factory.mktemp("trace")
    _main([
        "eval", "--controller", "hold", "--episodes", "1", "--worlds", "1", "--horizon",
        str(HORIZON), "--p-attach", "1.0", "--trace", str(out / "t.csv"),
    ])  # fmt: skip
    return out / "t.csv"


def test_eval_trace_has_the_columns_and_one_row_per_control_step(hold_trace):
    with hold_trace.open(newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == COLUMNS
    assert len(rows) - 1 == round(HORIZON / CONTROL_DT)  # the episode reached the horizon
    tr = read_trace(hold_trace)
    np.testing.assert_allclose(tr.time_s, np.arange(1, 26) * CONTROL_DT, atol=1e-9)
    # hold on the wall at p_attach 1: magnets commanded 1, geometric contact, EPMs on,
    # attached with force
    assert (tr.signals["magnet"] == 1.0).all()
    assert set(np.unique(tr.signals["contact"])) <= {0.0, 1.0}
    assert (tr.signals["epm"] == 1).all() and (tr.signals["attached"] == 1).all()
    assert (tr.signals["force"] > 0).all()
    # swing: the gait clock phi = 2 pi t / 1.2 + (pi / 2) i, i = 1..4 in leg order
    phi = (2 * np.pi * tr.time_s[:, None] / 1.2 + np.pi / 2 * np.arange(1, 5)) % (2 * np.pi)
    clear = (np.abs(phi) > 0.05) & (np.abs(phi - np.pi / 2) > 0.05)
    want = (phi > 0) & (phi < np.pi / 2)
    assert (tr.signals["swing"][clear] == want[clear]).all() and want[:, 3].any()


def test_report_draws_the_traces(hold_trace, tmp_path):
    import matplotlib.image as mpimg

    out = tmp_path / "rep"
    _main(["report", "--trace", str(hold_trace), "--out", str(out)])
    png = out / "traces.png"
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    assert mpimg.imread(png).shape[1] > 1000


def test_npz_trace_round_trip(hold_trace, tmp_path):
    tr = read_trace(hold_trace)
    tr.meta = {"controller": "hold", "contact_source": "geometric", "theta_deg": 90.0}
    back = read_trace(write_trace(tr, tmp_path / "t.npz"))
    np.testing.assert_array_equal(back.table(), tr.table())
    assert back.meta["contact_source"] == "geometric" and back.meta["theta_deg"] == 90.0


def test_trace_records_the_contact_probability_given_to_the_env():
    """A controller with an estimator: its c~ (not the geometric flag) is recorded."""
    import torch

    from magwarp.env import ClimbEnv
    from magwarp.evaluation.runner import EvalOptions, HoldController, eval_env_config, run_batch
    from magwarp.evaluation.trace import TraceRecorder

    class Estimating(HoldController):
        def act(self, env):
            return self._actions, self._prob

    ctl = Estimating()
    opts = EvalOptions(episodes=2, horizon_s=0.1, worlds=2, controller="hold")
    env = ClimbEnv(eval_env_config(ctl.base_env_config(), opts, True, 90.0, 1.0))
    ctl.bind(env)
    ctl._prob = torch.tensor([[0.1, 0.2, 0.3, 0.4], [0.9, 0.9, 0.9, 0.9]])
    rec = TraceRecorder(env, "stub", 90.0, 1.0, world=0)
    logs = run_batch(env, ctl, 2, trace=rec)
    tr = rec.result
    assert len(logs) == 2 and len(tr) == 5 and tr.meta["contact_source"] == "estimator"
    np.testing.assert_allclose(tr.signals["contact"], np.tile([0.1, 0.2, 0.3, 0.4], (5, 1)),
                               rtol=1e-6)  # fmt: skip


# --------------------------------------------------------------------------- bad input


def _trace_missing_column(path: Path) -> Path:
    t = np.arange(1, 4) * CONTROL_DT
    tr = Trace(t, {s: np.zeros((3, 4)) for s in SIGNALS})
    write_trace(tr, path)
    text = path.read_text().replace(f"epm_{LEGS[2]}", "epm_XX")
    path.write_text(text)
    return path


def _text(path: Path, text: str) -> list[str]:
    path.write_text(text)
    return [str(path)]


BAD_INPUTS = {
    "missing json": (lambda d: ["missing.json"], "no such eval JSON"),
    "schema": (lambda d: [str(_write_doc(d / "x.json", {"label": "x"}))],
               "not a magwarp eval JSON"),
    "NaN": (lambda d: _text(d / "nan.json", dumps(_doc("a")).replace('"seed": 0', '"seed": NaN')),
            "not strict JSON"),
    "garbage": (lambda d: _text(d / "t.json", "{not json"), "not strict JSON"),
    "missing csv": (lambda d: ["--csv", "nope.csv"], "no such metrics CSV"),
    "csv columns": (lambda d: ["--csv", *_text(d / "m.csv", "iteration,reward\n0,1.0\n")],
                    "missing column(s) theta_deg, p_attach, mean_reward"),
    "csv value": (lambda d: ["--csv", *_text(d / "m.csv", "iteration,theta_deg,p_attach,"
                                             "mean_reward\n0,0,1,x\n")], "line 2: mean_reward"),
    "missing trace": (lambda d: ["--trace", "nope.csv"], "no such trace file"),
    "trace columns": (lambda d: ["--trace", str(_trace_missing_column(d / "bad.csv"))],
                      "missing column(s) epm_RL"),
    "nothing": (lambda d: [], "nothing to report"),
}  # fmt: skip


@pytest.mark.parametrize("make, needle", BAD_INPUTS.values(), ids=BAD_INPUTS.keys())
def test_bad_input_is_one_line_with_exit_2(make, needle, tmp_path, capsys):
    args = make(tmp_path)
    out = tmp_path / "rep"
    with pytest.raises(SystemExit) as exc:
        _main(["report", *args, "--out", str(out)])
    assert exc.value.code == 2
    assert needle in _error_line(capsys)
    assert not out.exists()  # every input is checked before anything is written


def test_a_bad_input_among_good_ones_writes_nothing(tmp_path, capsys):
    good = _write_doc(tmp_path / "a.json", _doc("a"))
    bad = tmp_path / "b.json"
    bad.write_text(json.dumps({**_doc("b"), "results": "none"}))
    out = tmp_path / "rep"
    with pytest.raises(SystemExit):
        _main(["report", str(good), str(bad), "--out", str(out)])
    assert "b.json" in _error_line(capsys) and not out.exists()
