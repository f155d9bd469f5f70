"""Adaptor checkpoints (safetensors + JSON, never pickles) and the adaptor as an eval scheduler.

Layout of an adaptor folder:
    config.json              the resolved EQRLConfig, plus sampler id / latent shape / obs dim it was trained for
    adaptor.safetensors      actor, critic, target critic, log α, observation normalization
    train_state.safetensors  optimizer moments, replay arrays, torch RNG state (for --resume)
    train_state.json         counters, numpy RNG state, running q_std stats, in-flight episodes, metrics so far
    metrics.parquet          the training log
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from eqrl_offline.checkpoint import match_state_dict, read_config
from eqrl_offline.eqrl.agent import EQRLAgent
from eqrl_offline.eqrl.config import config_dict, config_from_dict
from eqrl_offline.errors import EqrlError
from eqrl_offline.sim.rollout import QueryDecision

CONFIG = "config.json"
WEIGHTS = "adaptor.safetensors"


def agent_tensors(agent: EQRLAgent) -> dict[str, torch.Tensor]:
    out = {f"{name}.{k}": v.detach().clone().contiguous() for name, m in agent.modules().items() for k, v in m.state_dict().items()}
    out["log_alpha"] = agent.log_alpha.detach().clone().reshape(1)
    out["obs_mean"] = agent.obs_mean.clone()
    out["obs_std"] = agent.obs_std.clone()
    return out


def load_agent_tensors(agent: EQRLAgent, tensors: dict[str, torch.Tensor], where: Path) -> None:
    for name, m in agent.modules().items():
        m.load_state_dict(match_state_dict(m.state_dict(), tensors, where, CONFIG, prefix=f"{name}.", strict=False))
    with torch.no_grad():
        agent.log_alpha.copy_(tensors["log_alpha"].reshape(()))
    agent.obs_mean = tensors["obs_mean"].clone()
    agent.obs_std = tensors["obs_std"].clone()


def save_adaptor(out: Path, agent: EQRLAgent, meta: dict) -> None:
    out = Path(out)
    (out / CONFIG).write_text(json.dumps({"eqrl": config_dict(agent.cfg), **meta}, indent=2) + "\n")
    save_file(agent_tensors(agent), out / WEIGHTS)


def read_adaptor_config(path: Path) -> tuple[dict, dict]:
    path = Path(path)
    raw = read_config(path, CONFIG, "an adaptor", "eqrl train-offline")
    if "eqrl" not in raw:
        raise EqrlError(path / CONFIG, "not an adaptor config (no 'eqrl' section)")
    return raw["eqrl"], raw


def load_agent(path: Path, sampler=None) -> tuple[EQRLAgent, dict]:
    """Rebuild the agent; refuse it by name if it was trained for another sampler or observation size."""
    path = Path(path)
    cfg_d, meta = read_adaptor_config(path)
    cfg = config_from_dict(cfg_d, path / CONFIG)
    if sampler is not None:
        if meta.get("sampler_id") and meta["sampler_id"] != sampler.sampler_id:
            raise EqrlError(path, f"adaptor was trained for sampler {meta['sampler_id']}, not {sampler.sampler_id}")
        if list(meta.get("latent_shape", [])) != list(sampler.latent_shape):
            raise EqrlError(path, f"adaptor latent shape {meta.get('latent_shape')} does not match the sampler's {list(sampler.latent_shape)}")
        if int(meta.get("obs_dim", -1)) != sampler.obs_dim:
            raise EqrlError(path, f"adaptor observation size {meta.get('obs_dim')} does not match the sampler's {sampler.obs_dim}")
    if not (path / WEIGHTS).is_file():
        raise EqrlError(path / WEIGHTS, "missing from the adaptor")
    agent = EQRLAgent(cfg, int(meta["obs_dim"]), int(np.prod(meta["latent_shape"])), np.zeros(meta["obs_dim"]), np.ones(meta["obs_dim"]))
    load_agent_tensors(agent, load_file(path / WEIGHTS), path / WEIGHTS)
    state_path = path / "train_state.json"
    if state_path.is_file():
        agent.running.load(json.loads(state_path.read_text())["running"])
    return agent, meta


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
            w = self.agent.actor.mode_w(self.agent.norm_obs(torch.as_tensor(obs, dtype=torch.float32)))
        return w.numpy().reshape(len(obs), *self.latent_shape)


def load_adaptor_scheduler(path, sampler, name: str = "adaptor") -> AdaptorScheduler:
    agent, meta = load_agent(Path(path), sampler)
    return AdaptorScheduler(agent, tuple(meta["latent_shape"]), name=name)
