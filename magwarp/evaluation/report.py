"""Outputs of ``magwarp eval``: the terminal table, the strict JSON contract, Table-I markdown.

The JSON document (docs/evaluation.md) is::

    {"label": str, "controller": str, "seed": int, "config": {...},
     "results": [{"p_attach", "theta_deg", "episodes", "horizon_s",
                  "vel_rmse": {"mean", "std"}, "early_termination_rate",
                  "terminations": {"fell", "stuck"}, "avg_walking_time": {"mean", "std"},
                  "retention": {"mean", "std"},
                  "recovery_rate": {"1.2": {"mean", "std", "n"}, "2.4": .., "3.6": ..},
                  "adhesion_failures",
                  "tracking": {"gain": {"vx", "vy", "wz"}, "speed": {"mean", "std"},
                               "command_speed": {"mean", "std"}},
                  "placement_failures": {"0": {"episodes", "early_terminated"}, .., "4": ..}},
                 ...]}

Rates are fractions in [0, 1]; undefined values are null; the file is strict JSON (no
NaN / Infinity). :func:`check_schema` validates a document (for readers such as
``magwarp report``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from magwarp.errors import MagwarpError
from magwarp.evaluation.metrics import (
    NUM_FEET,
    RECOVERY_DT,
    TERMINATIONS,
    VELOCITY_AXES,
    dt_key,
)

TOP_KEYS = ("label", "controller", "seed", "config", "results")
DIAGNOSTIC_KEYS = ("tracking", "placement_failures")
"""Result keys beside the paper's metrics; documents written before 2026-12-15 lack them."""
LATE_DIAGNOSTIC_KEYS = ("touchdown_tilt",)
"""Result keys added on 2026-12-21; documents with DIAGNOSTIC_KEYS may lack them."""
RESULT_KEYS = (
    "p_attach", "theta_deg", "episodes", "horizon_s", "vel_rmse", "early_termination_rate",
    "terminations", "avg_walking_time", "retention", "recovery_rate", "adhesion_failures",
    *DIAGNOSTIC_KEYS, *LATE_DIAGNOSTIC_KEYS,
)  # fmt: skip
TOUCHDOWN_TILT_KEYS = ("count", "mean_deg", "tilted_fraction", "tilted_above_deg")
TRACKING_KEYS = ("gain", "speed", "command_speed")
PLACEMENT_GROUP_KEYS = ("episodes", "early_terminated")
MEAN_STD_KEYS = ("mean", "std")
RECOVERY_KEYS = ("mean", "std", "n")


class OutputError(MagwarpError):
    """An output file that cannot be written."""


class SchemaError(MagwarpError):
    """An evaluation document that does not follow the JSON contract."""


# --------------------------------------------------------------------------- JSON


def to_strict(obj: Any) -> Any:
    """A copy of ``obj`` with only JSON types: non-finite floats -> None, numpy -> Python."""
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): to_strict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_strict(v) for v in obj]
    if hasattr(obj, "item"):  # numpy / torch scalars
        return to_strict(obj.item())
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"cannot write {type(obj).__name__} to the evaluation JSON")


def dumps(doc: dict[str, Any]) -> str:
    """Strict JSON text of an evaluation document (raises on NaN rather than writing it)."""
    return json.dumps(to_strict(doc), indent=2, allow_nan=False) + "\n"


def _write_text(path: str | os.PathLike, text: str) -> Path:
    path = Path(path)
    try:
        if path.parent and not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from None
    return path


def write_json(doc: dict[str, Any], path: str | os.PathLike) -> Path:
    return _write_text(path, dumps(doc))


def _is_rate(x: Any) -> bool:
    return x is None or (isinstance(x, int | float) and not isinstance(x, bool) and 0 <= x <= 1)


def _is_num(x: Any) -> bool:
    return x is None or (
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
    )


def _keys(obj: Any, keys: Sequence[str], where: str) -> None:
    if not isinstance(obj, dict) or set(obj) != set(keys):
        found = list(obj) if isinstance(obj, dict) else type(obj).__name__
        raise SchemaError(f"{where}: expected keys {list(keys)}, found {found}")


def _count(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


def _check_diagnostics(r: dict[str, Any], where: str) -> None:
    tr = r["tracking"]
    _keys(tr, TRACKING_KEYS, f"{where}.tracking")
    _keys(tr["gain"], VELOCITY_AXES, f"{where}.tracking.gain")
    if not all(_is_num(v) for v in tr["gain"].values()):
        raise SchemaError(f"{where}.tracking.gain: values must be finite numbers or null")
    for k in ("speed", "command_speed"):
        _keys(tr[k], MEAN_STD_KEYS, f"{where}.tracking.{k}")
        if not all(_is_num(v) for v in tr[k].values()):
            raise SchemaError(f"{where}.tracking.{k}: values must be finite numbers or null")
    groups = r["placement_failures"]
    _keys(groups, tuple(str(n) for n in range(NUM_FEET + 1)), f"{where}.placement_failures")
    for n, g in groups.items():
        _keys(g, PLACEMENT_GROUP_KEYS, f"{where}.placement_failures.{n}")
        if not (all(_count(v) for v in g.values()) and g["early_terminated"] <= g["episodes"]):
            raise SchemaError(f"{where}.placement_failures.{n}: not a pair of counts")
    if sum(g["episodes"] for g in groups.values()) != r["episodes"]:
        raise SchemaError(f"{where}.placement_failures: groups do not add up to the episodes")
    if "touchdown_tilt" in r:
        td = r["touchdown_tilt"]
        _keys(td, TOUCHDOWN_TILT_KEYS, f"{where}.touchdown_tilt")
        ok = _count(td["count"]) and _is_num(td["mean_deg"]) and _is_rate(td["tilted_fraction"])
        if not (ok and _is_num(td["tilted_above_deg"]) and td["tilted_above_deg"] is not None):
            raise SchemaError(f"{where}.touchdown_tilt: not a count, a mean, a fraction and a "
                              "threshold")  # fmt: skip


def check_schema(doc: Any) -> None:
    """Raise SchemaError unless ``doc`` follows the evaluation JSON contract exactly (a
    document written before the diagnostics existed may lack all of DIAGNOSTIC_KEYS and
    LATE_DIAGNOSTIC_KEYS, one written before 2026-12-21 LATE_DIAGNOSTIC_KEYS alone)."""
    _keys(doc, TOP_KEYS, "document")
    if not isinstance(doc["results"], list):
        raise SchemaError("results: expected a list")
    optional = (*DIAGNOSTIC_KEYS, *LATE_DIAGNOSTIC_KEYS)
    legacy = tuple(k for k in RESULT_KEYS if k not in optional)
    before_late = tuple(k for k in RESULT_KEYS if k not in LATE_DIAGNOSTIC_KEYS)
    for i, r in enumerate(doc["results"]):
        where = f"results[{i}]"
        if isinstance(r, dict) and not any(k in r for k in optional):
            _keys(r, legacy, where)
        else:
            late = isinstance(r, dict) and any(k in r for k in LATE_DIAGNOSTIC_KEYS)
            _keys(r, RESULT_KEYS if late else before_late, where)
            _check_diagnostics(r, where)
        for k in ("vel_rmse", "avg_walking_time", "retention"):
            _keys(r[k], MEAN_STD_KEYS, f"{where}.{k}")
            if not all(_is_num(v) for v in r[k].values()):
                raise SchemaError(f"{where}.{k}: values must be finite numbers or null")
        if not all(_is_rate(v) for v in r["retention"].values()):
            raise SchemaError(f"{where}.retention: not a fraction in [0, 1]")
        if not _is_rate(r["early_termination_rate"]):
            raise SchemaError(f"{where}.early_termination_rate: not a fraction in [0, 1]")
        _keys(r["terminations"], TERMINATIONS, f"{where}.terminations")
        _keys(r["recovery_rate"], tuple(dt_key(w) for w in RECOVERY_DT), f"{where}.recovery_rate")
        for w, rec in r["recovery_rate"].items():
            _keys(rec, RECOVERY_KEYS, f"{where}.recovery_rate.{w}")
            if not (_is_rate(rec["mean"]) and _is_rate(rec["std"])):
                raise SchemaError(f"{where}.recovery_rate.{w}: not a fraction in [0, 1]")
            if not isinstance(rec["n"], int) or rec["n"] < 0:
                raise SchemaError(f"{where}.recovery_rate.{w}.n: not a count")
        counts = [*r["terminations"].values(), r["adhesion_failures"], r["episodes"]]
        if not all(_count(c) for c in counts):
            raise SchemaError(f"{where}: counts must be non-negative integers")
        if not 0.0 <= r["p_attach"] <= 1.0:
            raise SchemaError(f"{where}.p_attach: outside [0, 1]")


# --------------------------------------------------------------------------- formatting


def _pm(ms: dict[str, float | None], scale: float = 1.0, digits: int = 4) -> str:
    if ms.get("mean") is None:
        return "—"
    std = ms.get("std")
    s = f"{ms['mean'] * scale:.{digits}f}"
    return s if std is None else f"{s} ± {std * scale:.{digits}f}"


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100.0 * x:.2f}"


def _show_recovery(results: Sequence[dict[str, Any]]) -> bool:
    return any(
        r["p_attach"] < 1.0 or any(v["mean"] is not None for v in r["recovery_rate"].values())
        for r in results
    )


def results_table(doc: dict[str, Any]):
    """A rich Table with one row per evaluated condition of ``doc``."""
    from rich.table import Table

    table = Table(title=f"{doc['label']} ({doc['controller']})", title_justify="left")
    for name in ("p_attach", "θ [deg]", "N", "vel RMSE", "early term %", "fell/stuck",
                 "time [s]", "retention %", "rec 1.2 s %", "rec 2.4 s %", "rec 3.6 s %",
                 "failures"):  # fmt: skip
        table.add_column(name, justify="right")
    for r in doc["results"]:
        rec = [_pm(r["recovery_rate"][dt_key(w)], 100.0, 2) for w in RECOVERY_DT]
        table.add_row(
            str(float(r["p_attach"])), f"{r['theta_deg']:g}", str(r["episodes"]),
            _pm(r["vel_rmse"]), _pct(r["early_termination_rate"]),
            f"{r['terminations']['fell']}/{r['terminations']['stuck']}",
            _pm(r["avg_walking_time"], digits=2), _pm(r["retention"], 100.0, 2), *rec,
            str(r["adhesion_failures"]),
        )  # fmt: skip
    return table


def _num(x: float | None, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def diagnostic_lines(doc: dict[str, Any]) -> list[str]:
    """One line per condition with the diagnostics beside Table I (absent in old files)."""
    lines = []
    for r in doc["results"]:
        if "tracking" not in r:
            continue
        tr = r["tracking"]
        gain = " ".join(f"{k} {_num(v)}" for k, v in tr["gain"].items())
        groups = ", ".join(
            f"{n}: {g['early_terminated']}/{g['episodes']}"
            for n, g in r["placement_failures"].items()
            if g["episodes"]
        )
        line = (
            f"p_attach {float(r['p_attach'])}, θ {r['theta_deg']:g}°: tracking gain {gain}; "
            f"speed {_num(tr['speed']['mean'], 3)} m/s for commands of "
            f"{_num(tr['command_speed']['mean'], 3)} m/s; early terminated / episodes by "
            f"failed placement draws {groups}"
        )
        td = r.get("touchdown_tilt")  # absent in files before 2026-12-21
        if td is not None and td["count"]:
            line += (
                f"; touchdowns {td['count']}, tilt {_num(td['mean_deg'], 1)}° on average, "
                f"{_num(100.0 * td['tilted_fraction'], 0)} % over {td['tilted_above_deg']:g}°"
            )
        lines.append(line)
    return lines


def print_table(doc: dict[str, Any], console=None) -> None:
    from rich.console import Console

    console = console or Console()
    console.print(results_table(doc))
    for line in diagnostic_lines(doc):
        console.print(line, markup=False)


def _condition_key(r: dict[str, Any]) -> tuple:
    return (r["theta_deg"], -r["p_attach"], r["horizon_s"], r["episodes"])


def markdown(docs: Sequence[dict[str, Any]]) -> str:
    """Table-I-shaped markdown: one table per (theta, p_attach), one row per document.

    Columns as in the paper: Vel. RMSE (mean ± std), Early Term. (%), Avg. Time (s),
    Retention (%), and Recovery Rate (%) at dT = 1.2 / 2.4 / 3.6 s where p_attach < 1 or
    a recovery value exists. Missing values print as "—".
    """
    groups: dict[tuple, list[tuple[str, dict[str, Any]]]] = {}
    patches = {str(d.get("config", {}).get("patches") or "") for d in docs}
    for d in docs:
        for r in d["results"]:
            groups.setdefault(_condition_key(r), []).append((str(d["label"]), r))
    lines: list[str] = []
    for key in sorted(groups):
        rows = groups[key]
        theta, p, horizon, episodes = key[0], -key[1], key[2], key[3]
        lines.append(
            f"**Results with p_attach = {float(p)}** (θ = {theta:g}°; metrics over "
            f"T_hor = {horizon:g} s and N = {episodes} episodes)"
        )
        lines.append("")
        head = ["Condition", "Vel. RMSE (m/s)", "Early Term. (%)", "Avg. Time (s)",
                "Retention (%)"]  # fmt: skip
        show_rec = _show_recovery([r for _, r in rows])
        if show_rec:
            head += [f"Recovery ΔT={w:g}s (%)" for w in RECOVERY_DT]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|")
        for label, r in rows:
            cells = [label.replace("|", "\\|"), _pm(r["vel_rmse"]),
                     _pct(r["early_termination_rate"]), _pm(r["avg_walking_time"]),
                     _pm(r["retention"], 100.0, 2)]  # fmt: skip
            if show_rec:
                cells += [_pm(r["recovery_rate"][dt_key(w)], 100.0, 2) for w in RECOVERY_DT]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    patches.discard("")
    if patches:
        lines.append("Non-ferromagnetic patches (x0:y0:x1:y1, m): " + "; ".join(sorted(patches)))
        lines.append("")
    return "\n".join(lines)


def write_markdown(docs: Sequence[dict[str, Any]], path: str | os.PathLike) -> Path:
    return _write_text(path, markdown(docs))


__all__ = [
    "DIAGNOSTIC_KEYS",
    "LATE_DIAGNOSTIC_KEYS",
    "RESULT_KEYS",
    "TOP_KEYS",
    "OutputError",
    "SchemaError",
    "check_schema",
    "diagnostic_lines",
    "dumps",
    "markdown",
    "print_table",
    "results_table",
    "to_strict",
    "write_json",
    "write_markdown",
]
