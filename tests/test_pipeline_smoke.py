"""Smoke version of `make demo` (tiny steps, 2 episodes): every artifact is produced and valid."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import polars as pl
import pytest

from eqrl_offline.viz.readback import read_scalars, verify

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_demo_pipeline_smoke(tmp_path):
    out = tmp_path / "demo"
    env = {**os.environ, "DEMO_OUT": str(out), "DEMO_STEPS": "40", "DEMO_EPISODES": "2", "DEMO_SEEDS": "0 1", "HF_HUB_OFFLINE": "1"}
    r = subprocess.run(["bash", "scripts/demo.sh"], cwd=REPO, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Rel. NFE" in r.stdout and "recording:" in r.stdout
    assert json.loads((out / "store" / "manifest.json").read_text())["episodes"] == 100
    scores = pl.read_parquet(out / "scores.parquet")
    assert set(scores["K"].unique().to_list()) == {1, 2, 3, 5, 10, 15} and scores["mse"].is_finite().all()
    assert json.loads((out / "scores.meta.json").read_text())["grid"]["C"] == [5, 10, 20, 40]
    for m in ("eqrl-s0", "dsrl-s0", "eqrl-s1", "dsrl-s1"):
        cfg = json.loads((out / m / "config.json").read_text())
        assert cfg["eqrl"]["train_steps"] == 40 and (out / m / "adaptor.safetensors").is_file()
        assert pl.read_parquet(out / m / "metrics.parquet")["step"].max() == 40
    summary = json.loads((out / "eval" / "summary.json").read_text())
    assert set(summary["methods"]) == {"base", "dsrl-s0", "eqrl-s0", "dsrl-s1", "eqrl-s1"}
    assert all(m["episodes"] == 2 for m in summary["methods"].values())
    assert summary["methods"]["dsrl-s1"]["rel_nfe"] == 0.5
    assert "training seeds: 2 each" in r.stdout and "Fisher p =" in r.stdout
    verify(out / "demo.rrd")
    data = read_scalars(out / "demo.rrd")
    assert "/eqrl-s0/schedule/K" in data and "/dsrl-s0/schedule/K" in data
    # the layout a user opens: camera frames replayed from the episode, the difficulty on its own axis, EQRL's band
    for m in ("eqrl-s0", "dsrl-s0"):
        assert {f"/{m}/camera/corner", f"/{m}/difficulty/s", f"/{m}/difficulty/q_std", f"/{m}/budget/nfe_running"} <= set(data)
    band = json.loads((out / "eqrl-s0" / "config.json").read_text())["eqrl"]
    assert [v[0] for _, v in data["/eqrl-s0/budget/lower"]] == pytest.approx([band["nfe_lower"]] * 2)
    assert "/dsrl-s0/budget/lower" not in data  # DSRL trains without the budget
    for f in ("demo.md", "eval-peg-insert-side.md", "eval-peg-insert-side.json", "eval-peg-insert-side-frontier.png",
              "eval-peg-insert-side-timeline.png", "scores-store.md", "scores-store-heatmap.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
