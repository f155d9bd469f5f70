"""The proxy-fidelity report: how well the offline proxy ranks the fixed (K, C) cells against closed-loop success."""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import read_json_object
from eqrl_offline.proxy.fidelity import fidelity
from eqrl_offline.proxy.score import read_scores
from eqrl_offline.report.fidelity_report import write_fidelity


def write_fidelity_report(scores_path: Path, base_schedule_path: Path, out_dir: Path) -> dict:
    """``proxy-fidelity-<task>.md/.json`` from a scores table and the task's ``base-schedule-<task>.json``."""
    bp = Path(base_schedule_path)
    if not bp.is_file():
        raise EqrlError(bp, "missing; run 'eqrl eval --sim ... --fixed-grid --report-dir reports' first")
    base = read_json_object(bp, "a fixed-schedule table")
    if "cells" not in base:
        raise EqrlError(bp, "not a fixed-schedule table (no 'cells'); expected base-schedule-<task>.json")
    doc = fidelity(read_scores(scores_path), base)
    doc["task"] = base.get("task")
    if base.get("label"):
        doc["label"] = base["label"]
    write_fidelity(doc, bp.name, Path(out_dir))
    return doc
