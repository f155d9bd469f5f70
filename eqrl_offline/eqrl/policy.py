"""Schedulers: what picks (w, K, C) at a query, apart from the algorithm that trains them (SB3's split of policies
from algorithms). The elastic loop (``sim/elastic_loop.py``), the proxy and viz call ``decide``; nothing here
imports the simulator.

- :class:`FixedSchedule`: a fixed (K, C) cell with Gaussian w (the base policy's prior) or w = 0;
- :class:`AdaptorScheduler`: a trained EQRL / DSRL adaptor, with running q_std statistics for s(o).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from eqrl_offline.eqrl.agent import EQRLAgent
from eqrl_offline.errors import EqrlError


@dataclass
class QueryDecision:
    """What a scheduler chose for a batch of queries: latent w, integer K and C, and its difficulty signals."""

    w: np.ndarray
    K: np.ndarray
    C: np.ndarray
    s: np.ndarray
    q_std: np.ndarray
    u: np.ndarray | None = None  # the critic input ũ = [w/m, K̄, C̄] per query, kept for a replay (online training)


class Scheduler(Protocol):
    name: str

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision: ...


@dataclass
class FixedSchedule:
    """A fixed (K, C) cell with Gaussian w (the base policy's prior) or w = 0."""

    K: int
    C: int
    latent: str = "gaussian"
    sampler: object | None = None
    name: str = ""

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        b = obs.shape[0]
        w = self.sampler.gaussian_latent(rng, b) if self.latent == "gaussian" else self.sampler.zero_latent(b)
        return QueryDecision(w=w, K=np.full(b, self.K), C=np.full(b, self.C), s=np.zeros(b), q_std=np.zeros(b))


class AdaptorScheduler:
    """An adaptor acting at eval time, with running q_std statistics for s(o).

    w is the actor's mode w_π(o). The schedule heads z^K, z^C are sampled as in training (``schedule="sample"``,
    from a torch generator seeded per query batch by the rollout's rng): the NFE budget was learned for that
    distribution, and a squashed Gaussian's mode can sit far from its samples (tanh(mean) = −1 while samples
    spread over [−1, 1]). ``schedule="mode"`` takes the mode of those heads too."""

    def __init__(self, agent: EQRLAgent, latent_shape: tuple[int, ...], name: str = "adaptor", schedule: str = "sample"):
        if schedule not in ("sample", "mode"):
            raise EqrlError("--schedule", f"{schedule!r}; expected sample or mode")
        self.agent, self.latent_shape, self.name, self.schedule = agent, tuple(latent_shape), name, schedule
        self._running0 = agent.running.state()

    def reset(self) -> None:
        """Back to the running q_std statistics the adaptor was saved with (called at every wave of envs)."""
        self.agent.running.load(self._running0)

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        torch.manual_seed(int(rng.integers(2**31)))
        d = self.agent.act(obs, deterministic=True, update_stats=True, deterministic_z=self.schedule == "mode")
        w = d.w.numpy().reshape(len(obs), *self.latent_shape).astype(np.float32)
        return QueryDecision(w=w, K=d.K.numpy(), C=d.C.numpy(), s=d.s.numpy(), q_std=d.q_std.numpy())

    def latent_mode(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = torch.as_tensor(obs, dtype=torch.float32).to(self.agent.device)
            w = self.agent.actor.mode_w(self.agent.norm_obs(x))
        return w.cpu().numpy().reshape(len(obs), *self.latent_shape)


def load_adaptor_scheduler(path, sampler, name: str = "adaptor", allow_partial: bool = False,
                           schedule: str = "sample") -> AdaptorScheduler:
    from eqrl_offline.eqrl.policy_io import load_agent

    agent, meta = load_agent(Path(path), sampler, allow_partial=allow_partial)
    return AdaptorScheduler(agent, tuple(meta["latent_shape"]), name=name, schedule=schedule)


def latent_policy(mode: str, sampler) -> AdaptorScheduler | None:
    """The adaptor behind a ``--latent adaptor:DIR`` of ``eqrl score`` (None for gaussian / zero)."""
    if mode.startswith("adaptor:"):
        return load_adaptor_scheduler(mode.split(":", 1)[1], sampler)
    return None
