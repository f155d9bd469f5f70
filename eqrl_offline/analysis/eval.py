"""The reports of one ``eqrl eval --report-dir`` run: the fixed-schedule table of a ``--fixed-grid`` run, and the method
comparison (its frontier shows the task's fixed cells: this run's, or the table an earlier run left in the folder)."""

from __future__ import annotations

import json
from pathlib import Path

from eqrl_offline.naming import task_slug
from eqrl_offline.report.eval_report import base_schedule_name, base_schedule_report, eval_report
from eqrl_offline.sim.eval_io import queries_frame


def prior_fixed_cells(report_dir: Path, task: str, label: str | None = None) -> list[dict] | None:
    """The cells of ``base-schedule-<task>[-<label>].json`` in ``report_dir``, if an earlier run wrote it for this task."""
    path = Path(report_dir) / f"{base_schedule_name(task, label)}.json"
    if not path.is_file():
        return None
    try:
        prior = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return prior.get("cells") if isinstance(prior, dict) and prior.get("task") == task else None


def seeds_note(seeds: list[int], episodes: list[tuple[int, int]]) -> str:
    return f"eval seeds {seeds}, env seeds {episodes[0][1]}..{episodes[-1][1]}" if episodes else ""


def write_eval_reports(report_dir: Path, task: str, summary: dict, info: dict, results: dict, fixed_grid: bool,
                       ref: str | None, note: str, label: str | None = None, sampler: str | None = None) -> list[Path]:
    """Write the reports of an eval run into ``report_dir``; returns the markdown files written."""
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    written = []
    fixed = {n: m for n, m in summary.items() if n.startswith("fixed:")}
    if fixed_grid:
        cells = base_schedule_report(report_dir, task, fixed, info, note, label, sampler)["cells"]
        written.append(report_dir / f"{base_schedule_name(task, label)}.md")
    else:
        cells = prior_fixed_cells(report_dir, task, label)
    others = {n: m for n, m in summary.items() if not n.startswith("fixed:") or not fixed_grid}
    if others:
        first = next((n for n in others if n != ref), next(iter(others)))
        eval_report(report_dir, task, others, queries_frame(results), ref, cells, first, note)
        written.append(report_dir / f"eval-{task_slug(task)}.md")
    return written
