"""The one elastic query loop (paper §3.3): at every query a scheduler picks (w, K, C); the frozen sampler generates
a chunk with K steps from w; the env executes L = min(C, steps left) of its actions; the next query comes after them.

Eval (local workers and Ray tasks), viz (through :class:`ExpertReplayEnv`, an env that replays an expert episode)
and online training all run episodes through :func:`run_episodes`. Episodes run as waves: a batch of envs stepped
together in one process, so the sampler is batched across envs (one call per distinct K among the envs that query at
the same step). :func:`plan_waves` cuts the episode list into waves once; a wave's numbers depend on the wave alone.
An env that raises or returns a non-finite observation ends that episode as a failure with the reason logged; the
others go on.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from eqrl_offline.data.inputs import Inputs
from eqrl_offline.eqrl.policy import Scheduler
from eqrl_offline.sampler.interface import FrozenSampler, sample_by_k

Episode = tuple[int, int]  # (episode index, env seed)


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

    @property
    def sum_nfe(self) -> int:
        """Σ NFE spent: K per query, N·K for a method that samples N chunks per query."""
        return int(sum(q.get("nfe", q["K"]) for q in self.queries))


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
        if self.result.queries:  # the last query executed what the env took before it failed
            self.result.queries[-1]["L"] = self.cursor

    @property
    def needs_query(self) -> bool:
        return not self.done and (self.plan is None or self.cursor >= self.commit)

    def step(self, max_steps: int, log_steps: bool) -> None:
        action = self.plan[self.cursor]
        t = self.result.length
        if not np.isfinite(action).all():
            self._fail(f"step {t}: the sampler returned a non-finite action (query {len(self.result.queries) - 1})")
            return
        want = getattr(self.env, "want_frames", None)  # an env that can skip rendering the frames nobody reads
        if want is not None:
            want(self.cursor + 1 >= self.commit)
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


def plan_waves(episodes: list[Episode], batch_envs: int) -> list[list[Episode]]:
    """Cut the episodes into waves of ``batch_envs`` (one batched rollout each): the unit every engine deals out."""
    if batch_envs < 1:
        raise ValueError(f"batch_envs must be >= 1, got {batch_envs}")
    return [episodes[i:i + batch_envs] for i in range(0, len(episodes), batch_envs)]


def run_episodes(make_env: Callable, reset: Callable, sampler: FrozenSampler, scheduler: Scheduler,
                 waves: list[list[Episode]], max_steps: int, latent_seed: int = 0, log_steps: bool = True,
                 on_done: Callable[[EpisodeResult], None] | None = None,
                 latency_model: Callable[[int], float] | None = None) -> list[EpisodeResult]:
    """Run the waves of (episode_index, env_seed) episodes with the elastic loop.

    ``latency_model(K)`` gives the modeled batch-1 latency in seconds of a K-step query; the measured batched
    wall time is logged beside it.
    """
    results: list[EpisodeResult] = []
    if not waves:
        return results
    envs = [make_env() for _ in range(max(len(w) for w in waves))]
    try:
        for wave in waves:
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
    finally:
        for e in envs:
            e.close()
    return results


def _policy_inputs(asking: list[_EnvSlot], sampler: FrozenSampler) -> Inputs | None:
    """The asking envs' camera frames and task strings (``env.policy_inputs()``) when the policy takes them."""
    if sampler.input_spec.empty:
        return None
    return Inputs.concat([s.env.policy_inputs() for s in asking])


def _query(asking: list[_EnvSlot], sampler: FrozenSampler, scheduler: Scheduler, rng: np.random.Generator,
           latency_model: Callable[[int], float] | None) -> None:
    """One query for every env that asks: decide (w, K, C), one sampler call per distinct K, commit C ≤ H actions."""
    if getattr(scheduler, "samples", 1) > 1:
        _query_multi(asking, sampler, scheduler, rng, latency_model)
        return
    if getattr(scheduler, "trace_steps", 0):
        _query_trace(asking, sampler, scheduler, rng, latency_model)
        return
    obs = np.stack([s.obs for s in asking]).astype(np.float32)
    d = scheduler.decide(obs, rng)
    calls: list[tuple[np.ndarray, float]] = []
    chunks = sample_by_k(sampler, obs, d.w, d.K, on_call=lambda idx, wall: calls.append((idx, wall)),
                         inputs=_policy_inputs(asking, sampler))
    for idx, wall in calls:
        for i in idx:
            s, k, c = asking[i], int(d.K[i]), int(min(d.C[i], sampler.horizon))
            s.plan, s.cursor, s.commit = chunks[i], 0, c
            s.result.queries.append({
                "j": len(s.result.queries), "t": s.result.length, "K": k, "C": c, "L": 0,
                "s": float(d.s[i]), "q_std": float(d.q_std[i]),
                "latency_s": float(latency_model(k)) if latency_model else wall / len(idx),
                "batch_wall_s": wall, "batch": len(idx), "plan": chunks[i].astype(np.float32), "nfe": k,
                **({"u": d.u[i]} if getattr(d, "u", None) is not None else {}),
            })


def _query_multi(asking: list[_EnvSlot], sampler: FrozenSampler, scheduler, rng: np.random.Generator,
                 latency_model: Callable[[int], float] | None) -> None:
    """A query that samples N chunks per env (``scheduler.samples``) and lets ``scheduler.pick`` choose each env's
    chunk and C from them and from what the previous chunk left unexecuted; it spends N·K NFE."""
    n = int(scheduler.samples)
    obs = np.repeat(np.stack([s.obs for s in asking]).astype(np.float32), n, axis=0)
    d = scheduler.decide(obs, rng)
    walls: list[float] = []
    inputs = _policy_inputs(asking, sampler)
    chunks = sample_by_k(sampler, obs, d.w, d.K, on_call=lambda idx, wall: walls.append(wall),
                         inputs=inputs.repeat(n) if inputs is not None else None)
    chunks = chunks.reshape(len(asking), n, sampler.horizon, sampler.action_dim)
    prev = [s.plan[s.commit:] if s.plan is not None else None for s in asking]
    pick, cs = scheduler.pick(chunks, prev)
    wall = float(sum(walls))
    for i, s in enumerate(asking):
        k, c = int(d.K[i * n]), int(min(cs[i], sampler.horizon))
        s.plan, s.cursor, s.commit = chunks[i, int(pick[i])], 0, c
        s.result.queries.append({
            "j": len(s.result.queries), "t": s.result.length, "K": k, "C": c, "L": 0, "s": 0.0, "q_std": 0.0,
            "latency_s": float(latency_model(n * k)) if latency_model else wall / len(asking),
            "batch_wall_s": wall, "batch": len(asking) * n, "plan": s.plan.astype(np.float32), "nfe": n * k,
        })


def _query_trace(asking: list[_EnvSlot], sampler: FrozenSampler, scheduler, rng: np.random.Generator,
                 latency_model: Callable[[int], float] | None) -> None:
    """A query whose C comes from the denoising steps themselves (``scheduler.chunk_length`` of the clean-chunk
    estimates, ``FrozenSampler.sample_trace``): one chunk per env at one K, K NFE."""
    obs = np.stack([s.obs for s in asking]).astype(np.float32)
    d = scheduler.decide(obs, rng)
    k = int(d.K[0])
    t0 = time.perf_counter()
    chunks, est = sampler.sample_trace(obs, d.w, k, inputs=_policy_inputs(asking, sampler))
    wall = time.perf_counter() - t0
    cs = scheduler.chunk_length(est)
    for i, s in enumerate(asking):
        c = int(min(cs[i], sampler.horizon))
        s.plan, s.cursor, s.commit = chunks[i], 0, c
        s.result.queries.append({
            "j": len(s.result.queries), "t": s.result.length, "K": k, "C": c, "L": 0, "s": 0.0, "q_std": 0.0,
            "latency_s": float(latency_model(k)) if latency_model else wall / len(asking),
            "batch_wall_s": wall, "batch": len(asking), "plan": chunks[i].astype(np.float32), "nfe": k,
        })


class ExpertReplayEnv:
    """An env that replays one recorded episode: observation t is the expert's state t whatever the action, and the
    episode ends after its last frame. Through :func:`run_episodes` it gives a scheduler's choices along the expert's
    states, queried at t_j and jumping by L (viz of a store, offline). ``inputs(t)`` gives frame t's camera frames and
    task string for a policy that takes them."""

    def __init__(self, states: np.ndarray, inputs: Callable[[int], Inputs] | None = None):
        self.states = np.asarray(states)
        self.inputs = inputs
        self.t = 0

    def policy_inputs(self) -> Inputs:
        if self.inputs is None:
            raise ValueError("this replay has no frames or task strings for the policy")
        return self.inputs(min(self.t, len(self.states) - 1))

    def reset(self) -> np.ndarray:
        self.t = 0
        return self.states[0]

    def step(self, action):
        self.t += 1
        end = self.t >= len(self.states)
        return self.states[min(self.t, len(self.states) - 1)], 0.0, end, False, {}

    def close(self) -> None:
        pass
