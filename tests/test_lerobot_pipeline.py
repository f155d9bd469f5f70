"""`make lerobot-pipeline` in small: the tutorial's commands (docs/tutorial-own-policy.md) as written, with the shipped
DDIM DiffusionPolicy that lerobot-train wrote (models/reach-wall-strict-v3-ddim) as the frozen sampler of score ->
recommend -> train-offline -> eval --sim -> viz trajectory."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import polars as pl
import pytest

from eqrl_offline.viz.readback import read_scalars, verify

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "models" / "reach-wall-strict-v3-ddim"


def test_the_shipped_lerobot_policy_is_a_lerobot_train_folder():
    """Weights, config and both processor pipelines with their normalizer state, as lerobot-train saved them."""
    cfg = json.loads((POLICY / "config.json").read_text())
    assert cfg["type"] == "diffusion" and cfg["noise_scheduler_type"] == "DDIM"
    assert cfg["input_features"]["observation.environment_state"]["shape"] == [35]
    assert cfg["input_features"]["observation.state"]["shape"] == [4]
    for f in ("model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json", "train_config.json"):
        assert (POLICY / f).is_file(), f
    assert sum(f.stat().st_size for f in POLICY.iterdir()) < 20e6
    assert not list(POLICY.glob("*.pt")) and not list(POLICY.glob("*.pkl"))


def test_the_ddim_policys_denoising_trace_is_its_scheduler_estimates_ending_at_its_chunk():
    """DVAC reads the clean-sample estimate of every DDIM step (``pred_original_sample``), post-processed like the
    chunk; the last one is the chunk, and the scheduler's own ``step`` is back afterwards."""
    import numpy as np

    from eqrl_offline.sampler import load_sampler

    s = load_sampler(POLICY)
    sched = s.policy.diffusion.noise_scheduler
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((2, s.obs_dim)).astype(np.float32)
    w = s.gaussian_latent(rng, 2)
    chunk = s.sample(obs, w, 4)
    same, est = s.sample_trace(obs, w, 4)
    assert est.shape == (2, 4, s.horizon, s.action_dim) and np.array_equal(same, chunk)
    assert np.allclose(est[:, -1], chunk, atol=1e-4) and np.abs(est[:, 0] - chunk).max() > 1e-3
    assert "step" not in vars(sched)  # the recording hook is gone


@pytest.mark.slow
def test_lerobot_policy_runs_the_whole_pipeline(tmp_path):
    out = tmp_path / "lr"
    env = {**os.environ, "OUT": str(out), "STEPS": "40", "EPISODES": "2", "HF_HUB_OFFLINE": "1"}
    r = subprocess.run(["bash", "scripts/run_doc.sh", "docs/tutorial-own-policy.md"], cwd=REPO, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    import re

    pick = re.search(r"recommended: K = (\d+) denoising steps, C = (\d+)", r.stdout)  # step 3, under --max-nfe 0.5
    assert pick and int(pick[1]) / int(pick[2]) <= 0.5, r.stdout[-2000:]
    meta = json.loads((out / "scores.meta.json").read_text())
    assert meta["sampler_id"].startswith("lerobot-diffusion:") and "+raw" not in meta["sampler_id"]
    assert meta["sampler_id"].endswith("+full")  # steered in its whole initial noise
    scores = pl.read_parquet(out / "scores.parquet")
    assert set(scores["K"].unique().to_list()) == {1, 3, 10} and scores["mse"].is_finite().all()
    mse = {k: scores.filter(pl.col("K") == k)["mse"].mean() for k in (1, 10)}
    # dataset units, and DDIM's step curve: one step from pure noise (LeRobot's DDIM schedule puts it at t = 0) is
    # far from the expert, ten steps are close
    assert mse[10] < 0.5 * mse[1], mse
    cfg = json.loads((out / "eqrl" / "config.json").read_text())
    assert cfg["eqrl"]["train_steps"] == 40 and (out / "eqrl" / "adaptor.safetensors").is_file()
    summary = json.loads((out / "eval" / "summary.json").read_text())
    assert set(summary["methods"]) == {"base", "eqrl"}
    assert all(m["episodes"] == 2 for m in summary["methods"].values())
    assert summary["methods"]["base"]["rel_nfe"] == 0.5  # K0 / C0 = 10 / 20
    verify(out / "trajectory.rrd")
    assert "/eqrl/schedule/K" in read_scalars(out / "trajectory.rrd")
