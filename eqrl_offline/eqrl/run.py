"""A training run's whole state (``eqrl/train.py`` drives it, ``eqrl/resume.py`` saves and restores it)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from eqrl_offline.data.store import Store
from eqrl_offline.eqrl.agent import EQRLAgent
from eqrl_offline.eqrl.config import EQRLConfig
from eqrl_offline.eqrl.offline_mdp import EpisodeStats, OfflineMDP
from eqrl_offline.eqrl.replay import Replay


@dataclass
class Run:
    """Everything a training run holds; ``eqrl/resume.py`` saves and restores it whole."""

    cfg: EQRLConfig
    store: Store
    sampler: object
    agent: EQRLAgent
    replay: Replay
    mdp: OfflineMDP
    rng: np.random.Generator
    step: int = 0
    rounds: int = 0
    metrics: list[dict] = field(default_factory=list)
    recent: list[EpisodeStats] = field(default_factory=list)
    last_update: dict = field(default_factory=dict)
    replace_out: bool = False  # False until this run published its folder (or resumed one): a first save never replaces

    def meta(self) -> dict:
        return {"sampler_id": self.sampler.sampler_id, "latent_shape": list(self.sampler.latent_shape),
                "obs_dim": self.store.state_dim, "action_dim": self.store.action_dim, "horizon": self.sampler.horizon,
                "store": str(self.store.path), "store_fingerprint": self.store.fingerprint, "step": self.step,
                "final": self.step >= self.cfg.train_steps,
                **({"device": str(self.agent.device)} if self.agent.device.type != "cpu" else {})}
