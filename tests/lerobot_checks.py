"""Checks shared by the LeRobot-policy tests."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch


def assert_scored_mse_is_the_chunks(table: Path, store: Path, smp, chunk_of: Callable, k: int, c: int, seed: int,
                                    draws: int = 2) -> None:
    """The mse ``eqrl score --seed SEED --draws DRAWS`` wrote for (a row, K, C, draw 1) is the mse of the chunk
    ``chunk_of(row, noise, K)`` (LeRobot's own path) gives for that draw's latent (drawn from default_rng([seed, row]))."""
    from eqrl_offline.data import Store
    from eqrl_offline.proxy.metrics import per_step_error

    st, t = Store(store), pl.read_parquet(table)
    row = int(t["row"].unique().sort()[1])
    w = np.random.default_rng([seed, row]).standard_normal((draws, *smp.latent_shape)).astype(np.float32)
    win = st.chunk_windows(np.array([row]), smp.horizon)
    chunk = chunk_of(row, smp.full_noise(torch.as_tensor(w[1:2])), k)
    e = per_step_error(chunk[None], win.actions, st.stats("action")["std"].clip(1e-6), np.arange(st.action_dim))[0]
    got = t.filter((pl.col("row") == row) & (pl.col("K") == k) & (pl.col("C") == c) & (pl.col("seed") == 1))["mse"][0]
    assert got == pytest.approx(float(e[:c][win.mask[0, :c]].mean()), rel=1e-4, abs=1e-6)


def lerobot_train(dataset: Path, out: Path, n_obs_steps: int, repo_id: str = "local/images") -> Path:
    """``lerobot-train`` itself, 2 steps of a tiny DDIM DiffusionPolicy on ``dataset``; its policy folder."""
    exe = Path(sys.executable).with_name("lerobot-train")
    if not exe.exists():
        pytest.skip("lerobot-train is not installed (the 'training' extra)")
    cmd = [str(exe), f"--dataset.root={dataset}", f"--dataset.repo_id={repo_id}", "--policy.type=diffusion",
           "--policy.noise_scheduler_type=DDIM", "--policy.pretrained_backbone_weights=null", "--policy.crop_shape=null",
           "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", "--num_workers=0",
           f"--output_dir={out}", "--steps=2", "--batch_size=4", "--save_freq=2", "--policy.down_dims=[16,32]",
           "--policy.horizon=8", "--policy.n_action_steps=4", f"--policy.n_obs_steps={n_obs_steps}",
           "--policy.diffusion_step_embed_dim=16", "--policy.num_train_timesteps=20", "--policy.num_inference_steps=10"]
    r = subprocess.run(cmd, capture_output=True, text=True, env={"HF_HUB_OFFLINE": "1", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr[-2000:]
    return out / "checkpoints" / "000002" / "pretrained_model"
