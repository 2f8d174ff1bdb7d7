"""``magwarp report``: eval JSONs beside the paper's Table I, learning curves, per-leg traces.

Outputs in ``--out DIR`` (docs/evaluation.md): ``table.md`` (from the eval JSONs),
``learning_curves.png`` (from ``--csv``), ``traces.png`` (from ``--trace``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from magwarp.errors import ConfigError, MagwarpError


def register(app: typer.Typer) -> None:
    app.command("report")(report)


class EvalInputError(MagwarpError):
    """An eval JSON that is missing, not strict JSON or not the evaluation contract."""


# --------------------------------------------------------------------------- the paper

# Paper Table I (ablations in simulation, T_hor = 10 s, N = 100, theta = 90 deg), exactly as
# printed: velocity RMSE (m/s), early termination (%), average time (s), retention (%),
# recovery rate (%) at dT = 1.2 / 2.4 / 3.6 s. (mean, std) pairs; None where the paper
# has no entry (no recovery columns at p_attach = 1.0; only two rows at 0.85).
PAPER_TABLE_I: dict[float, list[dict[str, Any]]] = {
    1.0: [
        {"condition": "Full (ours)", "key": "full", "vel_rmse": (0.1021, 0.0890),
         "early_term_pct": 0.00, "avg_time": (10.0000, 0.0000), "retention_pct": (79.67, 8.00),
         "recovery_pct": None},
        {"condition": "w/o Curriculum", "key": "w/o curriculum", "vel_rmse": (0.2055, 0.1803),
         "early_term_pct": 88.00, "avg_time": (5.8724, 1.7620), "retention_pct": (98.50, 9.26),
         "recovery_pct": None},
        {"condition": "w/o Probabilistic", "key": "w/o probabilistic",
         "vel_rmse": (0.0844, 0.0728), "early_term_pct": 3.00, "avg_time": (9.7639, 1.3505),
         "retention_pct": (76.33, 14.70), "recovery_pct": None},
        {"condition": "w/o Modeling", "key": "w/o modeling", "vel_rmse": (5.1106, 26.2067),
         "early_term_pct": 48.00, "avg_time": (6.6430, 3.7370), "retention_pct": (44.36, 35.53),
         "recovery_pct": None},
    ],
    0.85: [
        {"condition": "Full (ours)", "key": "full", "vel_rmse": (0.5567, 7.3437),
         "early_term_pct": 4.00, "avg_time": (9.7300, 1.3699), "retention_pct": (72.93, 18.46),
         "recovery_pct": ((100.00, 0.00), (98.79, 10.08), (97.87, 13.75))},
        {"condition": "w/o Probabilistic", "key": "w/o probabilistic",
         "vel_rmse": (6.4677, 29.1904), "early_term_pct": 66.00, "avg_time": (6.5077, 3.2063),
         "retention_pct": (42.51, 32.31),
         "recovery_pct": ((96.91, 16.99), (58.74, 47.79), (47.93, 48.36))},
    ],
}  # fmt: skip
PAPER_THETA_DEG = 90.0
PAPER_HORIZON_S = 10.0
PAPER_EPISODES = 100
MPC_NOTE = (
    "The paper gives no simulated metrics for the MPC baseline (Hong et al. 2022); on "
    "hardware it fails once adhesion is lost (its Fig. 5)."
)


def ablation_key(doc: dict[str, Any]) -> str | None:
    """The paper row a document belongs to: the checkpoint's ablation, else its label
    ("Full (ours)", "w/o curriculum", "wo-modeling", ... normalised); None for others."""
    if doc.get("controller") == "mpc":
        return "mpc"
    cands = [(doc.get("config") or {}).get("ablation"), doc.get("label")]
    for c in cands:
        if not isinstance(c, str):
            continue
        s = re.sub(r"\(ours\)", "", c.lower())
        s = re.sub(r"^(without|w/o|wo)[\s_\-/]*", "w/o ", s.strip())
        s = re.sub(r"[\s_\-]+", " ", s).strip()
        if s in ("full", "w/o curriculum", "w/o probabilistic", "w/o modeling"):
            return s
    return None


# --------------------------------------------------------------------------- table


def _pm(mean: float | None, std: float | None, digits: int) -> str:
    if mean is None:
        return "—"
    return f"{mean:.{digits}f}" if std is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def _ms(obj: dict[str, Any], scale: float, digits: int) -> str:
    m, s = obj.get("mean"), obj.get("std")
    return _pm(None if m is None else m * scale, None if s is None else s * scale, digits)


def _paper_cells(row: dict[str, Any], rec: bool) -> list[str]:
    cells = [_pm(*row["vel_rmse"], 4), f"{row['early_term_pct']:.2f}", _pm(*row["avg_time"], 4),
             _pm(*row["retention_pct"], 2)]  # fmt: skip
    if rec:
        r = row["recovery_pct"]
        cells += ["—"] * 3 if r is None else [_pm(m, s, 2) for m, s in r]
    return cells


def _our_cells(r: dict[str, Any], rec: bool) -> list[str]:
    et = r["early_termination_rate"]
    cells = [_ms(r["vel_rmse"], 1.0, 4), "—" if et is None else f"{100.0 * et:.2f}",
             _ms(r["avg_walking_time"], 1.0, 4), _ms(r["retention"], 100.0, 2)]  # fmt: skip
    if rec:
        cells += [_ms(r["recovery_rate"][k], 100.0, 2) for k in ("1.2", "2.4", "3.6")]
    return cells


def _row_name(doc: dict[str, Any]) -> str:
    label = str(doc["label"]).replace("|", "\\|")
    if doc.get("controller") == "mpc":
        return f"MPC baseline ({label})" if label.lower() != "mpc" else "MPC baseline"
    return label


def comparison_markdown(docs: Sequence[dict[str, Any]], sources: Sequence[str] = ()) -> str:
    """Table-I-shaped markdown: one table per evaluated (theta, p_attach, T_hor, N), each
    paper row (where the paper has that condition) followed by the documents of the same
    ablation, then the other documents (MPC, hold, other labels).

    Columns: Condition, Source (paper / magwarp), Vel. RMSE (m/s), Early Term. (%), Avg.
    Time (s), Retention (%), and Recovery Rate (%) at dT = 1.2 / 2.4 / 3.6 s where the
    paper's table has them (p_attach < 1) or a document has a recovery value.
    """
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for d in docs:
        for r in d["results"]:
            key = (float(r["theta_deg"]), -float(r["p_attach"]), float(r["horizon_s"]),
                   int(r["episodes"]))  # fmt: skip
            groups.setdefault(key, []).append({"doc": d, "r": r})
    lines = ["# Results beside the paper's Table I", ""]
    if sources:
        lines += ["Evaluation files: " + ", ".join(f"`{s}`" for s in sources), ""]
    has_mpc = False
    for key in sorted(groups):
        theta, p, horizon, episodes = key[0], -key[1], key[2], key[3]
        entries = groups[key]
        paper = PAPER_TABLE_I.get(p) if abs(theta - PAPER_THETA_DEG) < 1e-9 else None
        paper = paper or []
        rec = p < 1.0 or any(
            v["mean"] is not None for e in entries for v in e["r"]["recovery_rate"].values()
        )
        lines.append(f"## Results with p_attach = {float(p)} (θ = {theta:g}°)")
        lines.append("")
        note = f"magwarp rows: T_hor = {horizon:g} s, N = {episodes} episodes."
        if paper:
            note += (f" Paper rows: Table I, T_hor = {PAPER_HORIZON_S:g} s, "
                     f"N = {PAPER_EPISODES} episodes.")  # fmt: skip
        else:
            note += " The paper's Table I has no figures for this condition."
        lines += [note, ""]
        head = ["Condition", "Source", "Vel. RMSE (m/s)", "Early Term. (%)", "Avg. Time (s)",
                "Retention (%)"]  # fmt: skip
        if rec:
            head += [f"Recovery ΔT={w}s (%)" for w in ("1.2", "2.4", "3.6")]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---", "---"] + ["---:"] * (len(head) - 2)) + "|")
        used: set[int] = set()
        for prow in paper:
            lines.append("| " + " | ".join([prow["condition"], "paper",
                                            *_paper_cells(prow, rec)]) + " |")  # fmt: skip
            for i, e in enumerate(entries):
                if i not in used and ablation_key(e["doc"]) == prow["key"]:
                    used.add(i)
                    lines.append("| " + " | ".join([_row_name(e["doc"]), "magwarp",
                                                    *_our_cells(e["r"], rec)]) + " |")  # fmt: skip
        for i, e in enumerate(entries):
            if i in used:
                continue
            if e["doc"].get("controller") == "mpc":
                has_mpc = True
            lines.append("| " + " | ".join([_row_name(e["doc"]), "magwarp",
                                            *_our_cells(e["r"], rec)]) + " |")  # fmt: skip
        lines.append("")
    if has_mpc:
        lines += [MPC_NOTE, ""]
    patches = sorted({str((d.get("config") or {}).get("patches") or "") for d in docs} - {""})
    if patches:
        lines += ["Non-ferromagnetic patches (x0:y0:x1:y1, m): " + "; ".join(patches), ""]
    lines += ["Rates in %, mean ± population std over episodes; — = no value (see "
              "docs/evaluation.md).", ""]  # fmt: skip
    return "\n".join(lines)


# --------------------------------------------------------------------------- inputs


def read_eval_json(path: Path) -> dict[str, Any]:
    """An eval JSON that passes ``check_schema``; EvalInputError (one line) otherwise."""
    from magwarp.evaluation.report import SchemaError, check_schema

    if not path.is_file():
        raise EvalInputError(f"{path}: no such eval JSON")

    def bad(name: str):
        raise ValueError(f"non-strict JSON constant {name}")

    try:
        doc = json.loads(path.read_text(), parse_constant=bad)
    except (OSError, UnicodeDecodeError) as e:
        raise EvalInputError(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    except ValueError as e:  # JSONDecodeError is a ValueError
        raise EvalInputError(f"{path}: not strict JSON: {e}") from None
    try:
        check_schema(doc)
    except SchemaError as e:
        raise EvalInputError(f"{path}: not a magwarp eval JSON: {e}") from None
    return doc


def _write(path: Path, text: str) -> Path:
    from magwarp.evaluation.report import OutputError

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from None
    return path


# --------------------------------------------------------------------------- command


def report(
    evals: Annotated[
        list[Path] | None,
        typer.Argument(
            metavar="EVAL.json", help="magwarp eval --json outputs.", show_default=False
        ),
    ] = None,
    csv: Annotated[
        list[Path] | None,
        typer.Option(
            "--csv",
            metavar="METRICS.csv",
            help="Training metrics.csv for the learning curves (repeatable).",
        ),
    ] = None,
    trace: Annotated[
        Path | None,
        typer.Option(metavar="TRACE", help="A magwarp eval --trace file (.csv or .npz)."),
    ] = None,
    out: Annotated[Path, typer.Option(metavar="DIR", help="Output folder.")] = Path("report"),
) -> None:
    """Compare eval results with the paper's Table I (DIR/table.md) and draw the figures:
    learning curves with phase boundaries (DIR/learning_curves.png, paper Fig. 4) and
    per-leg magnet command / contact / EPM traces (DIR/traces.png, paper Fig. 6).
    """  # fmt: skip
    evals, csvs = list(evals or []), list(csv or [])
    if not evals and not csvs and trace is None:
        raise ConfigError("nothing to report: give EVAL.json files, --csv or --trace")
    # Read and validate every input before writing anything.
    docs = [read_eval_json(p) for p in evals]
    from magwarp.evaluation import plots
    from magwarp.evaluation.trace import read_trace

    curves = [plots.read_metrics_csv(p) for p in csvs]
    tr = read_trace(trace) if trace is not None else None
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if docs:
        text = comparison_markdown(docs, [str(p) for p in evals])
        typer.echo(f"wrote {_write(out / 'table.md', text)}")
    if curves:
        typer.echo(f"wrote {plots.plot_learning_curves(curves, out / 'learning_curves.png')}")
    if tr is not None:
        typer.echo(f"wrote {plots.plot_traces(tr, out / 'traces.png')}")


__all__ = ["PAPER_TABLE_I", "EvalInputError", "comparison_markdown", "read_eval_json", "register"]
