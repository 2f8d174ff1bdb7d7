"""Per-leg traces of one evaluated episode (``magwarp eval --trace PATH``), the paper's Fig. 6.

:class:`TraceRecorder` is driven by :func:`magwarp.evaluation.runner.run_batch`: after every
control step it copies one world's row of the magnet command, the contact probability the
env was given, the EPM state, ``attached`` and ``force_n`` into a preallocated tensor on the
env's device (no host read per step); :meth:`TraceRecorder.finish` copies the rows of the
world's first episode to the host once. :func:`write_trace` writes them as CSV (``.npz``
when the path ends in ``.npz``), :func:`read_trace` reads either back for ``magwarp report``.

Columns (docs/evaluation.md), one row per control step k = 1..L of the episode:
``time_s`` (k * control_dt, the end of the step), then for each leg in the order RR, FR,
RL, FL: ``magnet_<LEG>`` (the raw magnet action of the step, ``env.buf.magnet``; ON when
>= 0.5), ``contact_<LEG>`` (the contact probability c~ the env used: the estimator's for a
policy, the simulator's geometric contact flag ``env.adhesion.contact`` after the step for
controllers without an estimator), ``epm_<LEG>`` (``env.adhesion.epm_on`` after the step,
0/1), ``attached_<LEG>`` (EPM on and the touchdown draw succeeded, 0/1), ``force_<LEG>``
(magnetic normal force of the step's last physics step [N]) and ``swing_<LEG>`` (the gait
clock's swing flag after the step, 0/1).

NumPy and the standard library at import time; torch only inside the recorder.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magwarp.errors import MagwarpError

LEGS: tuple[str, ...] = ("RR", "FR", "RL", "FL")
SIGNALS: tuple[str, ...] = ("magnet", "contact", "epm", "attached", "force", "swing")
"""Per-leg signals, in column order (each followed by ``_<LEG>`` for the four legs)."""

COLUMNS: tuple[str, ...] = ("time_s", *(f"{s}_{leg}" for s in SIGNALS for leg in LEGS))
META_KEYS: tuple[str, ...] = (
    "controller", "contact_source", "theta_deg", "p_attach", "world", "seed", "termination",
    "control_dt",
)  # fmt: skip
"""Metadata stored in a ``.npz`` trace (a CSV trace holds only the columns)."""


class TraceError(MagwarpError):
    """A trace file that is missing, unreadable or lacks the trace columns."""


@dataclass
class Trace:
    """One episode's per-leg signals: ``time_s`` (S,) and ``signals[name]`` (S, 4)."""

    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def table(self) -> np.ndarray:
        """(S, len(COLUMNS)) float64 array in column order."""
        cols = [self.time_s.reshape(-1, 1)] + [self.signals[s] for s in SIGNALS]
        return np.concatenate([np.asarray(c, dtype=np.float64) for c in cols], axis=1)


class TraceRecorder:
    """Records world ``world``'s signals every control step of one batch (see module doc).

    Args:
        env: the ClimbEnv being evaluated.
        controller: the controller's name (metadata only).
        theta_deg, p_attach: the condition (metadata only).
        world: the world to record (0).
    """

    def __init__(self, env, controller: str, theta_deg: float, p_attach: float, world: int = 0):
        import torch
        import warp as wp

        t = wp.to_torch
        self.world = int(world)
        self.dt = float(env.control_dt)
        self._magnet = t(env.buf.magnet)
        self._epm = t(env.adhesion.epm_on)
        self._attached = t(env.adhesion.attached)
        self._force = t(env.adhesion.force_n)
        self._geo = t(env.adhesion.contact)
        self._swing = t(env.buf.swing)
        dev = self._magnet.device
        self._rows = torch.zeros(
            (env.max_episode_steps, len(SIGNALS), 4), dtype=torch.float32, device=dev
        )
        self._steps = 0
        self.source: str | None = None
        self.result: Trace | None = None
        """Set by the runner at the end of the batch (:meth:`finish`)."""
        self.meta: dict[str, Any] = {
            "controller": controller, "theta_deg": float(theta_deg), "p_attach": float(p_attach),
            "world": self.world, "seed": int(env.cfg.seed), "control_dt": self.dt,
        }  # fmt: skip

    def record(self, k: int, contact_prob) -> None:
        """Copy step ``k``'s row (call right after ``env.step(actions, contact_prob)``)."""
        if k >= self._rows.shape[0]:
            return
        w, row = self.world, self._rows[k]
        if contact_prob is None:
            row[1].copy_(self._geo[w])
            src = "geometric"
        else:
            row[1].copy_(contact_prob[w])
            src = "estimator"
        self.source = self.source or src
        row[0].copy_(self._magnet[w])
        row[2].copy_(self._epm[w])
        row[3].copy_(self._attached[w])
        row[4].copy_(self._force[w])
        row[5].copy_(self._swing[w])
        self._steps = max(self._steps, k + 1)

    def finish(self, steps: int, termination: str | None) -> Trace:
        """The first ``steps`` rows (the episode's length in control steps) on the host."""
        n = max(0, min(int(steps), self._steps))
        rows = self._rows[:n].cpu().numpy().astype(np.float64)
        signals = {s: rows[:, i, :] for i, s in enumerate(SIGNALS)}
        meta = {**self.meta, "contact_source": self.source or "", "termination": termination or ""}
        return Trace(time_s=np.arange(1, n + 1, dtype=np.float64) * self.dt, signals=signals,
                     meta=meta)  # fmt: skip


# --------------------------------------------------------------------------- files


def write_trace(trace: Trace, path: str | os.PathLike) -> Path:
    """Write ``trace`` as CSV (header ``COLUMNS``) or, for a ``.npz`` path, as NumPy arrays.

    The ``.npz`` holds ``time_s`` (S,), one (S, 4) array per signal and the metadata
    (``META_KEYS``) as 0-d arrays.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix.lower() == ".npz":
            meta = {k: np.asarray(trace.meta.get(k, "")) for k in META_KEYS}
            with path.open("wb") as f:
                np.savez(f, time_s=trace.time_s, **trace.signals, **meta)
        else:
            with path.open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(COLUMNS)
                for row in trace.table():
                    w.writerow([_fmt(v) for v in row])
    except OSError as e:
        raise TraceError(f"cannot write {path}: {e.strerror or e}") from None
    return path


def _fmt(v: float) -> str:
    if float(v).is_integer():
        return str(int(v))
    return repr(float(v))


def read_trace(path: str | os.PathLike) -> Trace:
    """Read a trace written by :func:`write_trace`; TraceError (one line) if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise TraceError(f"{path}: no such trace file")
    if path.suffix.lower() == ".npz":
        return _read_npz(path)
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as e:
        raise TraceError(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    if not rows:
        raise TraceError(f"{path}: empty file, not a magwarp eval --trace CSV")
    header = [c.strip() for c in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise TraceError(
            f"{path}: not a magwarp eval --trace CSV: missing column(s) {', '.join(missing[:6])}"
            + (" ..." if len(missing) > 6 else "")
        )
    idx = [header.index(c) for c in COLUMNS]
    data = np.zeros((len(rows) - 1, len(COLUMNS)))
    for i, row in enumerate(rows[1:]):
        try:
            data[i] = [float(row[j]) for j in idx]
        except (ValueError, IndexError):
            raise TraceError(f"{path}: line {i + 2}: expected {len(header)} numbers") from None
    if data.shape[0] == 0:
        raise TraceError(f"{path}: the trace has no rows")
    signals = {s: data[:, 1 + 4 * i : 5 + 4 * i] for i, s in enumerate(SIGNALS)}
    return Trace(time_s=data[:, 0], signals=signals)


def _read_npz(path: Path) -> Trace:
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("time_s", *SIGNALS) if k not in z.files]
            if missing:
                raise TraceError(
                    f"{path}: not a magwarp eval --trace file: missing {', '.join(missing)}"
                )
            time_s = np.asarray(z["time_s"], dtype=np.float64).reshape(-1)
            signals = {s: np.asarray(z[s], dtype=np.float64) for s in SIGNALS}
            meta = {k: z[k].item() for k in META_KEYS if k in z.files}
    except (OSError, ValueError) as e:
        raise TraceError(f"{path}: cannot read: {e}") from None
    if any(v.shape != (time_s.shape[0], 4) for v in signals.values()):
        raise TraceError(f"{path}: every signal must be (S, 4) with S = len(time_s)")
    if time_s.shape[0] == 0:
        raise TraceError(f"{path}: the trace has no rows")
    return Trace(time_s=time_s, signals=signals, meta=meta)


__all__ = [
    "COLUMNS",
    "LEGS",
    "META_KEYS",
    "SIGNALS",
    "Trace",
    "TraceError",
    "TraceRecorder",
    "read_trace",
    "write_trace",
]
