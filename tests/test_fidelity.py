"""Proxy fidelity: each variant's per-cell score, its Spearman against closed-loop success, and the proxy's
fixed-cell pick in the paper table."""

import json

import polars as pl
import pytest

from eqrl_offline.analysis.fidelity import write_fidelity_report
from eqrl_offline.errors import EqrlError
from eqrl_offline.experiments.paper_table import best_fixed_cell, proxy_fixed_cell
from eqrl_offline.proxy.fidelity import cell_scores, fidelity

# Two draws per state. K = 1 is the mode average (both draws mediocre); K = 5 has one draw close to the expert and
# one far off, so its mean is worse but its best draw is better. Closed loop favours K = 5, as on Meta-World.
MSE = {(1, 0): 0.30, (1, 1): 0.30, (5, 0): 0.10, (5, 1): 0.70}
SUCCESS = {(1, 5): 0.4, (1, 10): 0.3, (5, 5): 0.9, (5, 10): 0.8}


def _scores() -> pl.DataFrame:
    rows = [{"row": r, "K": k, "C": c, "draw": w, "mse": MSE[(k, w)] + 0.01 * c + 0.001 * r, "drift": 0.1 * c}
            for r in (0, 1) for k in (1, 5) for c in (5, 10) for w in (0, 1)]
    return pl.DataFrame(rows)


def _base(task="demo-v3"):
    return {"task": task, "cells": [{"K": k, "C": c, "success": s, "rel_nfe": k / c} for (k, c), s in SUCCESS.items()]}


def test_cell_scores_of_each_variant():
    cells = {(r["K"], r["C"]): r for r in cell_scores(_scores()).to_dicts()}
    assert cells[(1, 5)]["mean_draws"] == pytest.approx(0.3505)
    assert cells[(5, 5)]["mean_draws"] == pytest.approx(0.4505) and cells[(5, 5)]["best_of_draws"] == pytest.approx(0.1505)
    assert cells[(5, 10)]["best_of_draws_drift"] == pytest.approx(0.2005 + 1.0 / 10)
    assert cells[(1, 5)]["mean_draws_full"] == cells[(1, 10)]["mean_draws_full"] == pytest.approx(0.4005)  # C = 10 only


def test_best_of_draws_ranks_like_closed_loop_and_the_mean_does_not():
    doc = fidelity(_scores(), _base())
    assert doc["variants"]["best_of_draws"] == pytest.approx(1.0)
    assert doc["variants"]["mean_draws"] < 0 and doc["in_sample_best"] in ("best_of_draws", "best_of_draws_drift")
    assert doc["headline"] == "best_of_draws_drift" and doc["drift_weight"] == 1.0  # fixed in advance, not picked here
    with pytest.raises(EqrlError, match="cells in common"):
        fidelity(_scores().filter(pl.col("K") == 1), _base())


def test_fidelity_report_and_the_proxy_pick(tmp_path):
    _scores().write_parquet(tmp_path / "scores.parquet")
    (tmp_path / "base-schedule-demo.json").write_text(json.dumps(_base()))
    write_fidelity_report(tmp_path / "scores.parquet", tmp_path / "base-schedule-demo.json", tmp_path)
    rep = json.loads((tmp_path / "proxy-fidelity-demo.json").read_text())
    assert rep["task"] == "demo-v3" and rep["variants"]["best_of_draws"] == pytest.approx(1.0)
    assert "`base-schedule-demo.json`" in (tmp_path / "proxy-fidelity-demo.md").read_text()
    # at most NFE 0.5: (1, 5), (1, 10) and (5, 10) qualify; (5, 10) is the best closed loop and the proxy's pick
    best = best_fixed_cell(tmp_path, "demo-v3", 0.5)
    assert (best["K"], best["C"], best["success"]) == (5, 10, 0.8) and best_fixed_cell(tmp_path, "other-v3", 0.5) is None
    assert proxy_fixed_cell(str(tmp_path / "scores.parquet"), 0.5) == (5, 10)
    assert proxy_fixed_cell(str(tmp_path / "scores.parquet"), 0.2) == (1, 5)  # only K = 1 cells are cheap enough
    assert proxy_fixed_cell(str(tmp_path / "scores.parquet"), 0.01) is None
