"""Proxy fidelity: how well per-cell proxy scores rank the fixed (K, C) cells by closed-loop success.

Each variant reduces a scores table to one number per (K, C) cell (lower = better chunks); its fidelity
is the Spearman rank correlation between −score and the cell's success in ``base-schedule-<task>.json``.

    mean_draws_full    mean over states and draws of the whole-chunk mse (C = max of the grid): K only
    mean_draws         mean over states and draws of the executed-prefix mse at C
    best_of_draws      mean over states of min over draws of the prefix mse (what steering w can reach)
    drift              mean over states and draws of mse_C + drift_C / C (open-loop drift after the prefix)
    best_of_draws_drift  mean over states of min over draws of (mse_C + drift_C / C)
"""

from __future__ import annotations

import numpy as np
import polars as pl
from scipy.stats import spearmanr

from eqrl_offline.errors import EqrlError

VARIANTS = ("mean_draws_full", "mean_draws", "best_of_draws", "drift", "best_of_draws_drift")
DRIFT_WEIGHT_FOR = {"drift": 1.0, "best_of_draws_drift": 1.0}
# The variant every report heads with, fixed before any table is scored (the one ``eqrl recommend`` ranks by); the
# variant that ranks best on a table is picked on that very table (in-sample) and is shown beside it as such.
HEADLINE = "best_of_draws_drift"


def state_scores(scores: pl.DataFrame) -> pl.DataFrame:
    """One row per (state, K, C) with the per-state score of every variant but ``mean_draws_full``."""
    d = scores.with_columns((pl.col("mse") + pl.col("drift") / pl.col("C")).alias("mse_drift"))
    return d.group_by("row", "K", "C").agg(
        pl.col("mse").mean().alias("mean_draws"), pl.col("mse").min().alias("best_of_draws"),
        pl.col("mse_drift").mean().alias("drift"), pl.col("mse_drift").min().alias("best_of_draws_drift"))


def cell_scores(scores: pl.DataFrame) -> pl.DataFrame:
    """One row per (K, C) with every variant's score (the mean over states of the per-state score)."""
    c_max = scores["C"].max()
    cells = state_scores(scores).group_by("K", "C").agg(pl.col(v).mean() for v in VARIANTS[1:])
    full = scores.filter(pl.col("C") == c_max).group_by("K").agg(pl.col("mse").mean().alias("mean_draws_full"))
    return cells.join(full, on="K").sort("K", "C")


def fidelity(scores: pl.DataFrame, base_schedule: dict) -> dict:
    cells = cell_scores(scores)
    succ = pl.DataFrame([{"K": c["K"], "C": c["C"], "success": c["success"]} for c in base_schedule["cells"]],
                        schema={"K": pl.Int32, "C": pl.Int32, "success": pl.Float64})
    joined = cells.with_columns(pl.col("K").cast(pl.Int32), pl.col("C").cast(pl.Int32)).join(succ, on=["K", "C"])
    if joined.height < 3:
        raise EqrlError("scores", f"only {joined.height} (K, C) cells in common with the fixed-schedule table; "
                                  "score with --k 1,2,3,5,10,15 --c 5,10,20,40")
    out = {}
    for v in VARIANTS:
        rho = spearmanr(-joined[v].to_numpy(), joined["success"].to_numpy()).statistic
        out[v] = float(0.0 if np.isnan(rho) else rho)
    return {"variants": out, "headline": HEADLINE, "in_sample_best": max(out, key=out.get), "cells": joined.to_dicts(),
            "drift_weight": DRIFT_WEIGHT_FOR.get(HEADLINE, 0.0)}
