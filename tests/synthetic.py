"""Small real-format data with a known answer: a LeRobot dataset (written by LeRobotDataset) of easy and
hard states, and a frozen sampler whose error is known in closed form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from eqrl_offline.sampler.interface import FrozenSampler


def write_easy_hard_dataset(root: Path, episodes: int = 6, length: int = 80, block: int = 20) -> Path:
    """state = [hard flag, t / length]; the flag alternates every ``block`` frames; expert action = expert_action(t)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {"observation.state": {"dtype": "float32", "shape": (2,), "names": None},
             "action": {"dtype": "float32", "shape": (2,), "names": None}}
    ds = LeRobotDataset.create(repo_id="eqrl/easy-hard", fps=10, features=feats, root=root, use_videos=False)
    for _ in range(episodes):
        for t in range(length):
            hard = float((t // block) % 2)
            ds.add_frame({"observation.state": np.array([hard, t / length], np.float32),
                          "action": expert_action(np.array([t / length]))[0].astype(np.float32), "task": "easy and hard"})
        ds.save_episode()
    ds.finalize()
    return root


def expert_action(phase: np.ndarray, length: int = 80) -> np.ndarray:
    """The expert's action at phase t / length: a slow circle, so actions have a nonzero std."""
    ang = 2 * np.pi * 2 * np.asarray(phase, dtype=np.float64)
    return 0.5 * np.stack([np.sin(ang), np.cos(ang)], -1)


class EasyHardSampler(FrozenSampler):
    """In hard states (state[0] = 1) the chunk drifts away from the expert: a_h = κ·(h+1)/K, so the error rises
    steeply with the executed length C and falls with K. In easy states the chunk is exact. w adds a tiny offset."""

    def __init__(self, horizon: int = 40, kappa: float = 0.1, length: int = 80):
        super().__init__()
        self.horizon, self.action_dim, self.obs_dim = horizon, 2, 2
        self.latent_shape = (2,)
        self.kappa = kappa
        self.sampler_id = "easy-hard"
        self.device = torch.device("cpu")
        self.length = length

    def _generate(self, obs, w, k):
        h = torch.arange(1, self.horizon + 1, dtype=torch.float32)
        phase = obs[:, 1:2] + (h[None, :] - 1) / self.length
        expert = torch.as_tensor(expert_action(phase.numpy(), self.length), dtype=torch.float32)
        drift = obs[:, :1, None] * self.kappa * h[None, :, None] / k
        return expert + drift.expand(-1, -1, 2) + 0.01 * w[:, None, :]


def write_tiny_flow(out: Path, obs_dim: int = 39, action_dim: int = 4, horizon: int = 16, hidden: int = 32,
                    latent: str = "full", layers: int = 1, store=None, obs_stats: dict | None = None,
                    act_stats: dict | None = None, seed: int = 0) -> Path:
    """A random-weight built-in flow sampler written to ``out`` (safetensors + JSON), with the normalization of
    ``store`` when given, else of ``obs_stats`` / ``act_stats`` (default: zero mean, unit std; actions std 0.5)."""
    from eqrl_offline.sampler.flow import FlowConfig, Normalizer, VelocityNet, save_checkpoint

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if store is not None:
        obs_dim, action_dim = store.state_dim, store.action_dim
        obs_stats, act_stats = store.manifest["stats"]["observation.state"], store.manifest["stats"]["action"]
    obs_stats = obs_stats or {"mean": [0.0] * obs_dim, "std": [1.0] * obs_dim}
    act_stats = act_stats or {"mean": [0.0] * action_dim, "std": [0.5] * action_dim}
    cfg = FlowConfig(obs_dim=obs_dim, action_dim=action_dim, horizon=horizon, latent=latent, hidden=hidden, layers=layers)
    torch.manual_seed(seed)
    save_checkpoint(out, cfg, VelocityNet(cfg), Normalizer.from_stats(obs_stats, act_stats))
    return out
