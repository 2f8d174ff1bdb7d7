"""Evaluation of climbing controllers: the paper's metrics (DESIGN.md section 6).

Modules: ``metrics`` (pure functions on per-episode logs; NumPy only), ``runner`` (runs a
controller in the env and logs its episodes), ``report`` (terminal table, strict JSON,
Table-I markdown). ``magwarp eval`` (cli/commands_eval.py) ties them together; see
docs/evaluation.md. Importing this package imports neither warp nor torch.
"""

from __future__ import annotations

from magwarp.evaluation.metrics import RECOVERY_DT, EpisodeLog, summarize
from magwarp.evaluation.report import check_schema, dumps, markdown

__all__ = ["RECOVERY_DT", "EpisodeLog", "check_schema", "dumps", "markdown", "summarize"]
