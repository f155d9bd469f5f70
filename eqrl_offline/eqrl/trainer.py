"""``eqrl train-offline``: the training loop over the dataset-replay MDP, with exact resume.

Round r: one query in each of ``episodes_per_collection`` replayed expert episodes (the collection), then
``grad_steps_per_collection`` SAC updates once the replay holds ``warmup_queries`` transitions
(the appendix's ``multi_grad_step`` semantics). ``train_steps`` counts gradient steps.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl
import torch
from safetensors.torch import load_file, save_file

from eqrl_offline.data.store import Store
from eqrl_offline.eqrl.agent import EQRLAgent
from eqrl_offline.eqrl.config import EQRLConfig, config_dict
from eqrl_offline.eqrl.offline_mdp import OfflineMDP
from eqrl_offline.eqrl.policy_io import (
    CONFIG,
    load_agent_tensors,
    read_adaptor_config,
    save_adaptor,
)
from eqrl_offline.eqrl.replay import Replay
from eqrl_offline.errors import EqrlError

STATE_T = "train_state.safetensors"
STATE_J = "train_state.json"


class OfflineTrainer:
    def __init__(self, cfg: EQRLConfig, store: Store, sampler, out: Path):
        self.cfg, self.store, self.sampler, self.out = cfg, store, sampler, Path(out)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        st = store.stats("observation.state")
        self.w_dim = int(np.prod(sampler.latent_shape))
        self.agent = EQRLAgent(cfg, store.state_dim, self.w_dim, st["mean"], st["std"])
        self.replay = Replay(cfg.replay_size, store.state_dim, self.agent.u_dim)
        self.mdp = OfflineMDP(store, sampler, cfg, self.rng, cfg.episodes_per_collection)
        self.step = 0
        self.rounds = 0
        self.metrics: list[dict] = []
        self.recent: list = []
        self.last_update: dict = {}

    @property
    def progress(self) -> float:
        return self.step / max(self.cfg.train_steps, 1)

    def meta(self) -> dict:
        return {"sampler_id": self.sampler.sampler_id, "latent_shape": list(self.sampler.latent_shape),
                "obs_dim": self.store.state_dim, "action_dim": self.store.action_dim, "horizon": self.sampler.horizon,
                "store": str(self.store.path), "store_fingerprint": self.store.fingerprint, "step": self.step}

    def run_round(self) -> None:
        """One collection then, past warm-up, grad_steps_per_collection updates."""
        finished = self.mdp.step(self.agent, self.replay, self.progress)
        self.recent = (self.recent + finished)[-50:]
        self.rounds += 1
        if self.replay.size < self.cfg.warmup_queries:
            return
        for _ in range(self.cfg.grad_steps_per_collection):
            if self.step >= self.cfg.train_steps:
                break
            self.last_update = self.agent.update(self.replay.sample(self.cfg.batch, self.rng))
            self.step += 1
            if self.step % self.cfg.log_every == 0:
                self.metrics.append(self.log_row())

    def log_row(self) -> dict:
        r = self.recent
        return {"step": self.step, "round": self.rounds, **self.last_update,
                "episode_nfe": float(np.mean([e.nfe for e in r])) if r else float("nan"),
                "mean_K": float(np.mean([e.mean_k for e in r])) if r else float("nan"),
                "mean_C": float(np.mean([e.mean_c for e in r])) if r else float("nan"),
                "proxy_success": float(np.mean([e.success for e in r])) if r else float("nan"),
                "proxy_err": float(np.mean([e.mean_err for e in r])) if r else float("nan")}

    def train(self, on_progress: Callable[[dict], None] | None = None, stop_at: int | None = None) -> dict:
        """Train until ``train_steps`` (or ``stop_at``) gradient steps; checkpoints every ``checkpoint_every``."""
        stop = min(self.cfg.train_steps, stop_at or self.cfg.train_steps)
        t0 = time.perf_counter()
        next_ckpt = (self.step // self.cfg.checkpoint_every + 1) * self.cfg.checkpoint_every
        while self.step < stop:
            self.run_round()
            if self.step >= next_ckpt:
                self.save(checkpoint=True)
                next_ckpt += self.cfg.checkpoint_every
            if on_progress is not None and self.metrics:
                on_progress(self.metrics[-1] | {"steps_per_s": self.step / max(time.perf_counter() - t0, 1e-9)})
        finished = self.step >= self.cfg.train_steps
        if finished and self.step > 0 and (not self.metrics or self.metrics[-1]["step"] != self.step):
            self.metrics.append(self.log_row())  # a complete run always logs its last step
        self.save(checkpoint=False)
        return self.metrics[-1] if self.metrics else {}

    # ---- checkpoints ---------------------------------------------------------------------------------
    def save(self, checkpoint: bool) -> None:
        """Write the adaptor and everything --resume needs; each file through a temporary sibling."""
        out = self.out
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / ".tmp"
        tmp.mkdir(exist_ok=True)
        save_adaptor(tmp, self.agent, self.meta())
        tensors = {f"replay.{k}": v for k, v in self.replay.tensors().items()}
        opt_meta = {}
        for name, opt in self.agent.optimizers().items():
            sd = opt.state_dict()
            opt_meta[name] = {"param_groups": sd["param_groups"], "steps": {}}
            for pid, st in sd["state"].items():
                opt_meta[name]["steps"][str(pid)] = float(st["step"])
                tensors[f"opt.{name}.{pid}.exp_avg"] = st["exp_avg"].contiguous()
                tensors[f"opt.{name}.{pid}.exp_avg_sq"] = st["exp_avg_sq"].contiguous()
        tensors["torch_rng"] = torch.get_rng_state()
        save_file(tensors, tmp / STATE_T)
        state = {"step": self.step, "rounds": self.rounds, "replay_pos": self.replay.pos, "optimizers": opt_meta,
                 "numpy_rng": self.rng.bit_generator.state, "running": self.agent.running.state(),
                 "mdp": self.mdp.state(), "recent": [e.__dict__ for e in self.recent], "last_update": self.last_update}
        (tmp / STATE_J).write_text(json.dumps(state))
        if self.metrics:
            pl.DataFrame(self.metrics).write_parquet(tmp / "metrics.parquet")
        for f in tmp.iterdir():
            f.replace(out / f.name)
        tmp.rmdir()
        if checkpoint:
            ck = out / "checkpoints" / f"step-{self.step:07d}"
            ck.mkdir(parents=True, exist_ok=True)
            save_adaptor(ck, self.agent, self.meta())
            (ck / STATE_J).write_text(json.dumps({"running": self.agent.running.state(), "step": self.step}))

    def resume(self) -> None:
        """Restore every piece of state so the run continues exactly as if never interrupted."""
        from eqrl_offline.eqrl.offline_mdp import EpisodeStats

        cfg_d, meta = read_adaptor_config(self.out)
        if cfg_d != config_dict(self.cfg):
            diff = sorted(k for k in cfg_d if cfg_d.get(k) != config_dict(self.cfg).get(k))
            raise EqrlError(self.out / CONFIG, f"--resume with a different config (keys {', '.join(diff[:4])}); use the saved one")
        if meta.get("sampler_id") != self.sampler.sampler_id:
            raise EqrlError(self.out / CONFIG, f"checkpoint was trained with sampler {meta.get('sampler_id')}, not {self.sampler.sampler_id}")
        if not (self.out / STATE_T).is_file():
            raise EqrlError(self.out / STATE_T, "missing; nothing to resume from")
        tensors = load_file(self.out / STATE_T)
        state = json.loads((self.out / STATE_J).read_text())
        load_agent_tensors(self.agent, load_file(self.out / "adaptor.safetensors"), self.out / "adaptor.safetensors")
        for name, opt in self.agent.optimizers().items():
            m = state["optimizers"][name]
            opt_state = {int(pid): {"step": torch.tensor(step), "exp_avg": tensors[f"opt.{name}.{pid}.exp_avg"],
                                    "exp_avg_sq": tensors[f"opt.{name}.{pid}.exp_avg_sq"]} for pid, step in m["steps"].items()}
            opt.load_state_dict({"state": opt_state, "param_groups": m["param_groups"]})
        self.replay.load({k.removeprefix("replay."): v for k, v in tensors.items() if k.startswith("replay.")}, state["replay_pos"])
        torch.set_rng_state(tensors["torch_rng"])
        self.rng.bit_generator.state = state["numpy_rng"]
        self.agent.running.load(state["running"])
        self.mdp.load(state["mdp"])
        self.step, self.rounds = state["step"], state["rounds"]
        self.recent = [EpisodeStats(**e) for e in state["recent"]]
        self.last_update = state["last_update"]
        mp = self.out / "metrics.parquet"
        self.metrics = pl.read_parquet(mp).to_dicts() if mp.is_file() else []
