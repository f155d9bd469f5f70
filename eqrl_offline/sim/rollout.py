"""The elastic rollout loop (paper §3.3): at every query a scheduler picks (w, K, C); the frozen sampler
generates a chunk with K steps from w; the env executes the first C actions, fewer if the episode ends.

Episodes run as a batch of envs in one process so the sampler is batched across envs (one call per
distinct K among the envs that query at the same step). Workers (processes) each run a share of the
episodes. An env that raises or returns a non-finite observation ends that episode as a failure with
the reason logged; the others go on.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from eqrl_offline.sampler.interface import FrozenSampler


@dataclass
class QueryDecision:
    """What a scheduler chose for a batch of queries: latent w, integer K and C, and its difficulty signals."""

    w: np.ndarray
    K: np.ndarray
    C: np.ndarray
    s: np.ndarray
    q_std: np.ndarray


class Scheduler(Protocol):
    name: str

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision: ...


@dataclass
class FixedSchedule:
    """A fixed (K, C) cell with Gaussian w (the base policy's prior) or w = 0."""

    K: int
    C: int
    latent: str = "gaussian"
    sampler: FrozenSampler | None = None
    name: str = ""

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        b = obs.shape[0]
        w = self.sampler.gaussian_latent(rng, b) if self.latent == "gaussian" else self.sampler.zero_latent(b)
        return QueryDecision(w=w, K=np.full(b, self.K), C=np.full(b, self.C), s=np.zeros(b), q_std=np.zeros(b))


@dataclass
class EpisodeResult:
    episode: int
    seed: int
    success: bool
    length: int
    failure: str = ""
    queries: list[dict] = field(default_factory=list)
    steps: list[dict] = field(default_factory=list)

    @property
    def sum_k(self) -> int:
        return int(sum(q["K"] for q in self.queries))

    @property
    def sum_c(self) -> int:
        return int(sum(q["C"] for q in self.queries))


class _EnvSlot:
    """One env in the batch with its pending chunk."""

    def __init__(self, env, episode: int, seed: int, reset: Callable):
        self.env = env
        self.result = EpisodeResult(episode=episode, seed=seed, success=False, length=0)
        self.obs = None
        self.done = False
        self.plan: np.ndarray | None = None
        self.cursor = 0
        self.commit = 0
        try:
            self.obs = np.asarray(reset(env, seed), dtype=np.float64)
            if not np.isfinite(self.obs).all():
                self._fail("reset returned a non-finite observation")
        except Exception as e:  # noqa: BLE001 - any env failure ends the episode, evaluation goes on
            self._fail(f"reset raised {type(e).__name__}: {e}")

    def _fail(self, reason: str) -> None:
        self.result.failure = reason
        self.result.success = False
        self.done = True

    @property
    def needs_query(self) -> bool:
        return not self.done and (self.plan is None or self.cursor >= self.commit)

    def step(self, max_steps: int, log_steps: bool) -> None:
        action = self.plan[self.cursor]
        t = self.result.length
        try:
            obs, _, terminated, truncated, info = self.env.step(action)
        except Exception as e:  # noqa: BLE001
            self._fail(f"step {t} raised {type(e).__name__}: {e}")
            return
        obs = np.asarray(obs, dtype=np.float64)
        success = bool(float(info.get("success", 0.0)) > 0.5)
        if log_steps:
            self.result.steps.append({"t": t, "obs": self.obs.astype(np.float32), "action": action.astype(np.float32),
                                      "success": success, **_phase_fields(info)})
        self.result.length = t + 1
        self.cursor += 1
        if not np.isfinite(obs).all():
            self._fail(f"step {t} returned a non-finite observation")
            return
        self.obs = obs
        if success:
            self.result.success = True
        if success or terminated or truncated or self.result.length >= max_steps:
            self.done = True
        if self.done or self.cursor >= self.commit:
            self.result.queries[-1]["L"] = self.cursor


def _phase_fields(info: dict) -> dict:
    keys = ("near_object", "grasp_success", "in_place_reward", "obj_to_target")
    return {k: float(info[k]) for k in keys if k in info}


def run_episodes(make_env: Callable, reset: Callable, sampler: FrozenSampler, scheduler: Scheduler,
                 episodes: list[tuple[int, int]], max_steps: int, latent_seed: int = 0,
                 batch_envs: int = 25, log_steps: bool = True, on_done: Callable[[EpisodeResult], None] | None = None,
                 latency_model: Callable[[int], float] | None = None) -> list[EpisodeResult]:
    """Run (episode_index, env_seed) episodes with the elastic loop, ``batch_envs`` at a time.

    ``latency_model(K)`` gives the modeled batch-1 latency in seconds of a K-step query; the measured batched
    wall time is logged beside it.
    """
    results: list[EpisodeResult] = []
    envs = [make_env() for _ in range(min(batch_envs, len(episodes)))]
    for start in range(0, len(episodes), len(envs)):
        wave = episodes[start:start + len(envs)]
        slots = [_EnvSlot(envs[i], ep, seed, reset) for i, (ep, seed) in enumerate(wave)]
        rng = np.random.default_rng([latent_seed, wave[0][1]])
        if hasattr(scheduler, "reset"):
            scheduler.reset()  # every wave starts from the same scheduler state: results depend on the wave alone
        while any(not s.done for s in slots):
            asking = [s for s in slots if s.needs_query]
            if asking:
                _query(asking, sampler, scheduler, rng, latency_model)
            for s in slots:
                if not s.done:
                    s.step(max_steps, log_steps)
        for s in slots:
            results.append(s.result)
            if on_done is not None:
                on_done(s.result)
    for e in envs:
        e.close()
    return results


def _query(asking: list[_EnvSlot], sampler: FrozenSampler, scheduler: Scheduler, rng: np.random.Generator,
           latency_model: Callable[[int], float] | None) -> None:
    obs = np.stack([s.obs for s in asking]).astype(np.float32)
    d = scheduler.decide(obs, rng)
    for k in np.unique(d.K):
        idx = np.flatnonzero(d.K == k)
        t0 = time.perf_counter()
        chunks = sampler.sample(obs[idx], d.w[idx], int(k))
        wall = time.perf_counter() - t0
        for j, i in enumerate(idx):
            s = asking[i]
            c = int(min(d.C[i], sampler.horizon))
            s.plan, s.cursor, s.commit = chunks[j], 0, c
            s.result.queries.append({
                "j": len(s.result.queries), "t": s.result.length, "K": int(k), "C": c, "L": 0,
                "s": float(d.s[i]), "q_std": float(d.q_std[i]),
                "latency_s": float(latency_model(int(k))) if latency_model else wall / len(idx),
                "batch_wall_s": wall, "batch": len(idx), "plan": chunks[j].astype(np.float32),
            })
