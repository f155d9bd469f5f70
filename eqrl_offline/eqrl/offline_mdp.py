"""The offline dataset-replay MDP over a store (paper §5: offline adaptation from expert trajectories).

A query at expert frame t picks (w, K, C); the frozen sampler generates the chunk with K steps from w;
the reward is the proxy over the executed prefix L = min(C, frames left); the next state is the expert
frame t + L, and the episode's end is terminal. When an episode ends its queries receive the budget reward
b_ep and, if the proxy calls the episode a success, the success bonus on the final query; ``step`` returns those
macro transitions (o, ũ, R, o′, L, d) with their full reward, for the training loop to put in the replay.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from eqrl_offline.data.store import Store
from eqrl_offline.eqrl.agent import EQRLAgent
from eqrl_offline.eqrl.budget import budget_rewards, episode_nfe
from eqrl_offline.eqrl.config import EQRLConfig
from eqrl_offline.proxy.metrics import (
    ProxyConfig,
    drift_after_prefix,
    episode_success_proxy,
    per_step_error,
    query_reward,
)
from eqrl_offline.sampler.interface import sample_by_k


@dataclass
class Slot:
    """One expert episode being replayed: its row range, the current row, and its pending transitions."""

    start: int
    end: int
    t: int
    pending: list[dict] = field(default_factory=list)


@dataclass
class EpisodeStats:
    nfe: float
    success: bool
    mean_k: float
    mean_c: float
    queries: int
    mean_err: float


class OfflineMDP:
    def __init__(self, store: Store, sampler, cfg: EQRLConfig, rng: np.random.Generator, parallel: int):
        self.store, self.sampler, self.cfg, self.rng = store, sampler, cfg, rng
        self.states = store.states()
        self.actions = store.actions()
        ep = store.episodes
        self.bounds = list(zip(ep["from_row"].to_list(), ep["to_row"].to_list(), strict=True))
        self.std = store.stats("action")["std"].clip(1e-6)
        self.continuous = np.arange(store.action_dim)
        self.proxy = ProxyConfig(cfg.proxy_reward_scale, cfg.proxy_success_threshold, cfg.proxy_drift_weight)
        self.slots = [self._new_slot() for _ in range(parallel)]

    def _new_slot(self) -> Slot:
        a, b = self.bounds[int(self.rng.integers(len(self.bounds)))]
        return Slot(a, b, a)

    def executed_error(self, chunk: np.ndarray, t: int, end: int, c: int) -> tuple[int, float, float]:
        """L = min(C, frames left), Σ_{h<L} e_h and drift_L of the chunk against the expert's actions t..t+L−1."""
        length = int(min(c, end - t))
        pred, expert = chunk[None, :length], self.actions[None, t:t + length]
        err = per_step_error(pred, expert, self.std, self.continuous)
        drift = drift_after_prefix(pred, expert, np.ones((1, length), bool), self.std, self.continuous, [length])
        return length, float(err.sum()), float(drift[0, 0])

    def step(self, agent: EQRLAgent, progress: float) -> tuple[list[dict], list[EpisodeStats]]:
        """One query in every slot. Finished episodes are rewarded and replaced; returns their transitions (``Replay.add``
        keywords, reward complete) and their stats."""
        rows = np.array([s.t for s in self.slots])
        obs = self.states[rows]
        d = agent.act(obs)
        k = d.K.numpy()
        chunks = sample_by_k(self.sampler, obs, d.w.numpy(), k, inputs=self.store.inputs(rows, self.sampler.input_spec))
        transitions, finished = [], []
        for i, slot in enumerate(self.slots):
            c = int(min(d.C[i], self.sampler.horizon))
            length, err, drift = self.executed_error(chunks[i], slot.t, slot.end, c)
            nxt = slot.t + length
            done = nxt >= slot.end
            slot.pending.append({"obs": obs[i], "u": d.u[i].numpy(), "r": float(query_reward(err, self.sampler.horizon, self.proxy, drift)),
                                 "next_obs": self.states[min(nxt, slot.end - 1)], "L": length, "done": float(done),
                                 "K": int(k[i]), "C": c, "err": err})
            slot.t = nxt
            if done:
                trs, stats = self._finish(slot, progress)
                transitions += trs
                finished.append(stats)
                self.slots[i] = self._new_slot()
        return transitions, finished

    def _finish(self, slot: Slot, progress: float) -> tuple[list[dict], EpisodeStats]:
        """R_j = r_j + b_ep,j (+ the success bonus on the last query, inside ``budget_rewards``) for every query j."""
        ks = np.array([p["K"] for p in slot.pending])
        cs = np.array([p["C"] for p in slot.pending])
        errs = np.array([p["err"] for p in slot.pending])
        lens = np.array([p["L"] for p in slot.pending])
        success = episode_success_proxy(errs, lens, self.proxy)
        bonus = budget_rewards(ks, cs, success, self.cfg, progress)
        transitions = [{"obs": p["obs"], "u": p["u"], "reward": p["r"] + b, "next_obs": p["next_obs"], "length": p["L"],
                        "done": p["done"]} for p, b in zip(slot.pending, bonus, strict=True)]
        return transitions, EpisodeStats(nfe=episode_nfe(ks, cs), success=success, mean_k=float(ks.mean()), mean_c=float(cs.mean()),
                            queries=len(ks), mean_err=float(errs.sum() / max(lens.sum(), 1)))

    # ---- resume --------------------------------------------------------------------------------------
    def state(self) -> list[dict]:
        return [{"start": s.start, "end": s.end, "t": s.t,
                 "pending": [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in p.items()} for p in s.pending]}
                for s in self.slots]

    def load(self, slots: list[dict]) -> None:
        self.slots = [Slot(s["start"], s["end"], s["t"],
                           [{k: (np.asarray(v, np.float32) if isinstance(v, list) else v) for k, v in p.items()} for p in s["pending"]])
                      for s in slots]
