"""Adaptor checkpoints (safetensors + JSON, never pickles); the adaptor as a scheduler is ``eqrl/policy.py``.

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
from safetensors.torch import save_file

from eqrl_offline.checkpoint import load_tensors, match_state_dict, read_config
from eqrl_offline.eqrl.agent import EQRLAgent
from eqrl_offline.eqrl.config import config_dict, config_from_dict
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import file_digest
from eqrl_offline.numerics import numerics

CONFIG = "config.json"
WEIGHTS = "adaptor.safetensors"


def agent_tensors(agent: EQRLAgent) -> dict[str, torch.Tensor]:
    """Every tensor of the adaptor, on the CPU (a checkpoint reads the same wherever it was trained)."""
    out = {f"{name}.{k}": v.detach().cpu().clone().contiguous() for name, m in agent.modules().items()
           for k, v in m.state_dict().items()}
    out["log_alpha"] = agent.log_alpha.detach().cpu().clone().reshape(1)
    out["obs_mean"] = agent.obs_mean.cpu().clone()
    out["obs_std"] = agent.obs_std.cpu().clone()
    return out


def load_agent_tensors(agent: EQRLAgent, tensors: dict[str, torch.Tensor], where: Path) -> None:
    for name, m in agent.modules().items():
        m.load_state_dict(match_state_dict(m.state_dict(), tensors, where, CONFIG, prefix=f"{name}.", strict=False))
    with torch.no_grad():
        agent.log_alpha.copy_(tensors["log_alpha"].reshape(()))
    agent.obs_mean = tensors["obs_mean"].clone().to(agent.device)
    agent.obs_std = tensors["obs_std"].clone().to(agent.device)


def save_adaptor(out: Path, agent: EQRLAgent, meta: dict) -> None:
    out = Path(out)
    doc = {"eqrl": config_dict(agent.cfg), **meta, "numerics": numerics(),  # numerics: why numbers may not repeat
           "compiled_update": agent.compiled_update}
    (out / CONFIG).write_text(json.dumps(doc, indent=2) + "\n")
    save_file(agent_tensors(agent), out / WEIGHTS)


def read_adaptor_config(path: Path) -> tuple[dict, dict]:
    path = Path(path)
    raw = read_config(path, CONFIG, "an adaptor", "eqrl train-offline")
    if "eqrl" not in raw:
        raise EqrlError(path / CONFIG, "not an adaptor config (no 'eqrl' section)")
    return raw["eqrl"], raw


def load_agent(path: Path, sampler=None, allow_partial: bool = True, device: str = "cpu") -> tuple[EQRLAgent, dict]:
    """Rebuild the agent; refuse it by name if it was trained for another sampler or observation size, or (unless
    ``allow_partial``) if its run stopped before ``train_steps``."""
    path = Path(path)
    cfg_d, meta = read_adaptor_config(path)
    cfg = config_from_dict(cfg_d, path / CONFIG)
    if not allow_partial and meta.get("final") is False:
        raise EqrlError(path, f"an unfinished run (step {meta.get('step')} of {cfg.train_steps}); finish it with "
                              "'eqrl train-offline --resume' or pass --allow-partial")
    if sampler is not None:
        if meta.get("sampler_id") and meta["sampler_id"] != sampler.sampler_id:
            raise EqrlError(path, f"adaptor was trained for sampler {meta['sampler_id']}, not {sampler.sampler_id}")
        if list(meta.get("latent_shape", [])) != list(sampler.latent_shape):
            raise EqrlError(path, f"adaptor latent shape {meta.get('latent_shape')} does not match the sampler's {list(sampler.latent_shape)}")
        if int(meta.get("obs_dim", -1)) != sampler.obs_dim:
            raise EqrlError(path, f"adaptor observation size {meta.get('obs_dim')} does not match the sampler's {sampler.obs_dim}")
    if not (path / WEIGHTS).is_file():
        raise EqrlError(path / WEIGHTS, "missing from the adaptor")
    agent = EQRLAgent(cfg, int(meta["obs_dim"]), int(np.prod(meta["latent_shape"])), np.zeros(meta["obs_dim"]),
                      np.ones(meta["obs_dim"]), device)
    load_agent_tensors(agent, load_tensors(path / WEIGHTS), path / WEIGHTS)
    state_path = path / "train_state.json"
    if state_path.is_file():
        agent.running.load(json.loads(state_path.read_text())["running"])
    return agent, meta


def adaptor_digest(adaptor: str | Path) -> str:
    """sha256 of an adaptor's weights (16 hex digits): what an eval log records to say which adaptor it evaluated."""
    return file_digest(Path(adaptor) / WEIGHTS)


def adaptor_band(adaptor: str | Path) -> tuple[float, float] | None:
    """The NFE band an adaptor was trained under, (nfe_lower, the upper band at the end of training), or None when it
    was trained without the budget (DSRL, steps-only)."""
    from eqrl_offline.eqrl.budget import upper_band

    path = Path(adaptor)
    cfg = config_from_dict(read_adaptor_config(path)[0], path / CONFIG)
    return (float(cfg.nfe_lower), float(upper_band(cfg, 1.0))) if cfg.use_budget else None
