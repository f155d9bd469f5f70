"""Replay of query-level macro transitions (o, ũ, R, o′, L, d) (paper §3.4)."""

from __future__ import annotations

import numpy as np
import torch


class Replay:
    """A ring buffer of macro transitions in preallocated float32 arrays."""

    FIELDS = ("obs", "u", "reward", "next_obs", "length", "done")

    def __init__(self, capacity: int, obs_dim: int, u_dim: int):
        self.capacity = capacity
        self.data = {
            "obs": np.zeros((capacity, obs_dim), np.float32),
            "u": np.zeros((capacity, u_dim), np.float32),
            "reward": np.zeros(capacity, np.float32),
            "next_obs": np.zeros((capacity, obs_dim), np.float32),
            "length": np.zeros(capacity, np.float32),
            "done": np.zeros(capacity, np.float32),
        }
        self.size = 0
        self.pos = 0

    def add(self, obs, u, reward, next_obs, length, done) -> None:
        i = self.pos
        for k, v in zip(self.FIELDS, (obs, u, reward, next_obs, length, done), strict=True):
            self.data[k][i] = v
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator, device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
        """``batch`` transitions drawn uniformly (with replacement) by ``rng``, as tensors on ``device``."""
        idx = rng.integers(0, self.size, size=batch)
        return {k: torch.as_tensor(v[idx]).to(device) for k, v in self.data.items()}

    def tensors(self) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(v[: self.size].copy()) for k, v in self.data.items()}

    def load(self, tensors: dict[str, torch.Tensor], pos: int) -> None:
        n = tensors["obs"].shape[0]
        for k in self.FIELDS:
            self.data[k][:n] = tensors[k].numpy()
        self.size = n
        self.pos = pos
