"""The fixed (K, C) cells a table row runs at, picked from the expert data (the offline proxy), from a fixed-schedule
table or from a calibration eval, at no more amortized NFE than EQRL's closed loop; and the share of a privileged
schedule's headroom that a row closes."""

from __future__ import annotations

import json
from pathlib import Path

from eqrl_offline.report.eval_report import base_schedule_name


def matched_cell(scores: str, nfe: float) -> tuple[int, int] | None:
    """The cell the offline proxy ranks best among the scored cells whose K/C is nearest ``nfe``."""
    import polars as pl

    from eqrl_offline.analysis.recommend import ranked
    from eqrl_offline.proxy.score import read_scores

    cells = ranked(read_scores(scores))
    if cells.height == 0:
        return None
    gap = (pl.col("K") / pl.col("C") - nfe).abs()
    near = cells.with_columns(gap.alias("gap")).filter(pl.col("gap") <= pl.col("gap").min() + 1e-9)
    best = near.row(0, named=True)  # ranked keeps the proxy's order
    return int(best["K"]), int(best["C"])


def proxy_fixed_cell(scores: str, max_nfe: float) -> tuple[int, int] | None:
    """The fixed (K, C) with K/C ≤ ``max_nfe`` that the offline proxy ranks best (``eqrl recommend``'s pick, the
    training reward's variant): a schedule chosen from the expert data alone, without simulation."""
    from eqrl_offline.analysis.recommend import ranked
    from eqrl_offline.proxy.score import read_scores

    cells = ranked(read_scores(scores), max_nfe=max_nfe)
    if cells.height == 0:
        return None
    best = cells.row(0, named=True)
    return int(best["K"]), int(best["C"])


def best_fixed_cell(out_dir: Path, task: str, max_nfe: float, label: str | None = None) -> dict | None:
    """The fixed (K, C) with K/C ≤ ``max_nfe`` of best closed-loop success in the task's fixed-schedule table
    (``base-schedule-<task>[-<label>].json``): a cell chosen in hindsight, from simulation (contrast:
    ``proxy_fixed_cell``, chosen offline)."""
    path = out_dir / f"{base_schedule_name(task, label)}.json"
    cells = [c for c in json.loads(path.read_text())["cells"] if c["rel_nfe"] <= max_nfe] if path.is_file() else []
    return {**max(cells, key=lambda c: (c["success"], -c["rel_nfe"])), "table": path.stem} if cells else None


def uniform_cells(folder: Path) -> list[dict]:
    """The uniform cells (``fixed:K,C`` methods, w ~ N(0, I)) of an eval log as ``analysis.headroom`` reads them,
    with their K, C and the log's eval seeds."""
    from eqrl_offline.analysis.headroom import split_methods

    doc = json.loads((Path(folder) / "summary.json").read_text())
    cells = split_methods(doc["methods"], "gaussian")[0]
    return [{**c, **dict(zip(("K", "C"), map(int, c["method"].removeprefix("fixed:").split(",")), strict=True)),
             "eval_seeds": doc["eval_seeds"]} for c in cells]


def best_uniform_cell(folder: Path, max_nfe: float) -> dict | None:
    """argmax_{(K, C): K/C ≤ max_nfe} success(K, C) over the uniform cells of a calibration eval log, ties to the
    cheaper cell (``analysis.headroom.best_uniform_at``): the best uniform schedule at no more NFE, picked on episodes
    (an eval seed) that no row of the table is scored on, e.g. the headroom's held-out log of ``scripts/headroom.sh``."""
    from eqrl_offline.analysis.headroom import best_uniform_at

    best = best_uniform_at(uniform_cells(folder), max_nfe)
    return None if best is None else {**best, "calibration": str(folder)}


def hull_at_rows(folder: Path, rows: dict[str, float]) -> dict[str, dict]:
    """Per row, the uniform cells' time-sharing hull (``analysis.headroom.uniform_hull_at``) of a calibration log at
    that row's own closed-loop NFE: what a uniform schedule reaches at the row's compute, on other episodes."""
    from eqrl_offline.analysis.headroom import uniform_hull_at

    cells = uniform_cells(folder)
    out = {}
    for row, nfe in rows.items():
        h = uniform_hull_at(cells, nfe)
        if h is not None:
            out[row] = {"rel_nfe": nfe, **h}
    return out


def headroom_fraction(row: float, privileged: float, uniform: float) -> float | None:
    """(S_row − S_uniform) / (S_privileged − S_uniform): the share of the privileged schedule's gain over the best
    uniform cell that a row closes (1 = all of it, 0 = none, < 0 = below the uniform cell); None without headroom
    (S_privileged ≤ S_uniform)."""
    gap = privileged - uniform
    return None if gap <= 0 else (row - uniform) / gap
