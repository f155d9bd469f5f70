"""``eqrl report frontier``: fixed cells, peers and adaptors on one success–NFE frontier, against the best fixed cell."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.analysis.frontier import frontier, on_frontier


def _cell(k, c, s, n=50):
    return {"K": k, "C": c, "success": s, "ci": [max(s - 0.1, 0), min(s + 0.1, 1)], "episodes": n, "rel_nfe": k / c}


def _write(tmp_path, methods, seeds=(0,), task="reach-wall-strict-v3"):
    table = tmp_path / "base-schedule.json"
    table.write_text(json.dumps({"task": task, "seeds": "eval seeds [0], env seeds 1000000..1000049", "sampler": "s",
                                 "cells": [_cell(1, 20, 0.02), _cell(2, 20, 0.74), _cell(10, 20, 0.96), _cell(10, 40, 0.78)]}))
    ev = tmp_path / "ev"
    ev.mkdir()
    ms = {n: {"success": s, "ci": [s - 0.1, s + 0.1], "rel_nfe": nfe, "episodes": 50, "mean_K": 20 * nfe, "mean_C": 20.0}
          for n, (s, nfe) in methods.items()}
    env = [1_000_000 + 10_000 * seeds[0] + i for i in range(50)]
    (ev / "summary.json").write_text(json.dumps({"task": task, "eval_seeds": list(seeds), "env_seeds": env, "methods": ms}))
    return table, ev


def test_points_frontier_and_the_best_fixed_cell_at_no_more_nfe(tmp_path):
    table, ev = _write(tmp_path, {"bid:4,2,20": (0.96, 0.4), "aac:4,10,0.01": (0.70, 1.2), "eqrl": (0.90, 0.2)})
    doc = frontier(table, [ev])
    pts = {p["name"]: p for p in doc["points"]}
    assert [p["nfe"] for p in doc["points"]] == sorted(p["nfe"] for p in doc["points"])
    assert {n for n, p in pts.items() if p["on_frontier"]} == {"fixed:1,20", "fixed:2,20", "eqrl", "bid:4,2,20"}
    v = pts["bid:4,2,20"]["vs_best_fixed_at_nfe"]  # at NFE 0.4 the best cell is (10, 40): 0.78 at 0.25
    assert v["cell"] == "fixed:10,40" and v["diff"] == pytest.approx(0.18) and v["verdict"] == "better"
    assert pts["aac:4,10,0.01"]["vs_best_fixed_at_nfe"]["cell"] == "fixed:10,20"
    assert pts["aac:4,10,0.01"]["vs_best_fixed_at_nfe"]["verdict"] == "worse"
    e = pts["eqrl"]["vs_best_fixed_at_nfe"]  # 45/50 against (2, 20)'s 37/50: Fisher p = 0.066
    assert (e["cell"], e["verdict"]) == ("fixed:2,20", "within noise") and e["p_value"] == pytest.approx(0.0664, abs=1e-3)
    assert pts["bid:4,2,20"]["kind"] == "peer" and pts["eqrl"]["kind"] == "adaptor"


def test_on_frontier_drops_dominated_points():
    pts = [{"name": "a", "success": 0.5, "nfe": 0.1}, {"name": "b", "success": 0.5, "nfe": 0.2},
           {"name": "c", "success": 0.9, "nfe": 0.2}, {"name": "d", "success": 0.8, "nfe": 0.3}]
    assert on_frontier(pts) == {"a", "c"}


def test_frontier_cli_writes_the_report_and_refuses_another_seeds_eval(tmp_path):
    table, ev = _write(tmp_path, {"bid:4,10,5": (0.9, 8.0)})
    r = CliRunner().invoke(app, ["report", "frontier", str(table), "--eval", str(ev), "--report-dir", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "rep" / "frontier-reach-wall-strict.json").read_text())
    assert len(doc["points"]) == 5 and (tmp_path / "rep" / "frontier-reach-wall-strict.png").stat().st_size > 0
    assert "| bid:4,10,5 | peer | 8.000 |" in (tmp_path / "rep" / "frontier-reach-wall-strict.md").read_text()
    other = tmp_path / "o"
    other.mkdir()
    _, ev2 = _write(other, {"bid:4,10,5": (0.9, 8.0)}, seeds=(1,))
    r = CliRunner().invoke(app, ["report", "frontier", str(table), "--eval", str(ev2), "--report-dir", str(tmp_path / "r2")])
    assert r.exit_code == 2 and "same held-out episodes" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "r2").exists()


def test_points_carry_their_mean_schedule_and_land_on_the_fixed_grid_between_its_cells(tmp_path):
    from eqrl_offline.report.frontier_report import grid_positions

    table, ev = _write(tmp_path, {"eqrl": (0.90, 0.2)})
    pts = {p["name"]: p for p in frontier(table, [ev])["points"]}
    assert (pts["fixed:10,40"]["mean_K"], pts["fixed:10,40"]["mean_C"]) == (10.0, 40.0)
    assert (pts["eqrl"]["mean_K"], pts["eqrl"]["mean_C"]) == pytest.approx((4.0, 20.0))
    # K axis (1, 2, 10): K = 2 is index 1, K = sqrt(20) halfway (in log) between 2 and 10; outside, the ends
    assert grid_positions([2.0, 20 ** 0.5, 0.5, 15.0], [1, 2, 10]) == pytest.approx([1.0, 1.5, 0.0, 2.0])
