"""``eqrl train-online``: the adaptor trained in the simulator's closed loop (paper §3.4; Table 1's protocol).

Envs run through the one elastic loop (:func:`~eqrl_offline.sim.elastic_loop.run_episodes`), a wave of ``envs``
episodes at a time, with the agent acting as in training (w, z^K, z^C sampled). Every episode becomes macro
transitions (o_j, ũ_j, R_j, o_{j+1}, L_j, d_j) with

    R_j = b_ep,j + 1[j = N]·1[success]·bonus          (§3.4: b_ep the same budget term as offline, ``eqrl/budget.py``)

where success is the env's own. The critic target discounts by γ^L (``EQRLAgent.critic_loss``). After each wave,
``utd`` SAC updates per collected query (``eqrl/train.sac_update``, the same update as offline).

Offline → online:
- ``init``: start from an offline adaptor (its weights, normalization and running q_std statistics);
- ``offline_store``: RLPD-style symmetric sampling: a fixed replay of ``offline_transitions`` dataset-replay
  transitions (``eqrl/offline_mdp.py``, made with the starting policy) is mixed into every batch at ``offline_ratio``;
- without a store, WSRL-style: the first wave is collected with the starting policy before any update, and the
  observation normalization of a fresh agent is taken from it.

Accounting as the paper's: env steps and gradient steps are counted; every ``eval_every`` env steps a checkpoint is
kept and evaluated deterministically (the mode of every head) on held-out seeds; the curve gives success and
Rel. NFE against env steps, and its AUC. An episode whose env raises counts as a failure; training goes on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from eqrl_offline.eqrl.agent import EQRLAgent
from eqrl_offline.eqrl.budget import budget_rewards
from eqrl_offline.eqrl.compiled import wants_compile
from eqrl_offline.eqrl.config import EQRLConfig
from eqrl_offline.eqrl.policy import AdaptorScheduler
from eqrl_offline.eqrl.replay import Replay
from eqrl_offline.eqrl.train import sac_update
from eqrl_offline.errors import EqrlError
from eqrl_offline.sim.collect import CollectSchedule, EnvPool
from eqrl_offline.sim.elastic_loop import EpisodeResult, plan_waves, run_episodes

TRAIN_SEED_BASE = 500_000  # online training episodes: far above recording seeds, below the held-out eval seeds


@dataclass
class OnlineSpec:
    task: str
    sampler_dir: str
    cfg: EQRLConfig
    env_steps: int = 20_000
    envs: int = 8
    workers: int = 1  # processes the collection waves run over (online/pool.py); 1: this process
    utd: float = 1.0  # SAC updates per collected query
    eval_every: int = 5_000
    eval_episodes: int = 20
    init: str | None = None
    offline_store: str | None = None
    offline_ratio: float = 0.5
    offline_transitions: int = 4096
    max_steps: int = 500
    raw_units: bool = False
    cameras: dict[str, str] = field(default_factory=dict)
    device: str = "cpu"  # the learner's agent and sampler (collection workers act on the CPU)
    sim: str = "metaworld"  # or "lerobot" (LeRobot's own env, sim/lerobot_env.py)


def validate(spec: OnlineSpec) -> None:
    """Every option checked before any work."""
    for name, v, lo in (("--env-steps", spec.env_steps, 1), ("--envs", spec.envs, 1), ("--eval-every", spec.eval_every, 1),
                        ("--eval-episodes", spec.eval_episodes, 1), ("--offline-transitions", spec.offline_transitions, 1),
                        ("--max-steps", spec.max_steps, 1), ("--workers", spec.workers, 1)):
        if v < lo:
            raise EqrlError(name, f"{v}; expected an integer >= {lo}")
    if not spec.utd > 0:
        raise EqrlError("--utd", f"{spec.utd}; expected a number > 0 (SAC updates per collected query)")
    if not 0.0 <= spec.offline_ratio < 1.0:
        raise EqrlError("--offline-ratio", f"{spec.offline_ratio}; expected a fraction in [0, 1)")
    if spec.workers > spec.envs:
        raise EqrlError("--workers", f"{spec.workers} workers for {spec.envs} envs; expected at most one worker per env")


def macro_transitions(r: EpisodeResult, cfg: EQRLConfig, progress: float) -> list[dict]:
    """(o_j, ũ_j, R_j, o_{j+1}, L_j, d_j) of one episode, R_j = b_ep,j + 1[j = N]·1[success]·bonus; the episode's
    last query is terminal (success, failure or the step limit alike, as in the offline MDP). Queries whose chunk was
    never executed (L = 0: the env failed at once) are left out."""
    qs = [q for q in r.queries if q["L"] > 0]
    if not qs or not r.steps:
        return []
    rewards = budget_rewards(np.array([q["K"] for q in qs]), np.array([q["C"] for q in qs]), r.success, cfg, progress)
    obs = [r.steps[q["t"]]["obs"] for q in qs]
    return [{"obs": obs[j], "u": q["u"], "reward": float(rewards[j]), "next_obs": obs[min(j + 1, len(qs) - 1)],
             "length": int(q["L"]), "done": float(j == len(qs) - 1)} for j, q in enumerate(qs)]


def mixed_batch(online: Replay, offline: Replay | None, ratio: float, batch: int, rng: np.random.Generator,
                device: str | torch.device = "cpu") -> dict:
    """RLPD's symmetric sampling: round(ratio·B) offline transitions and the rest online, in one batch on ``device``."""
    n_off = int(round(ratio * batch)) if offline is not None else 0
    b = online.sample(batch - n_off, rng, device)
    if n_off == 0:
        return b
    o = offline.sample(n_off, rng, device)
    return {k: torch.cat([b[k], o[k]]) for k in b}


def auc(curve: list[dict]) -> float:
    """Success AUC over env steps, normalized to [0, 1] (trapezoids over the curve's points)."""
    if len(curve) < 2:
        return float(curve[0]["success"]) if curve else 0.0
    x = np.array([p["env_steps"] for p in curve], float)
    y = np.array([p["success"] for p in curve], float)
    return float(np.trapezoid(y, x) / (x[-1] - x[0]))


@dataclass
class OnlineRun:
    """Everything a run is: the agent, its replays and RNG, the counters and the curve (one point per checkpoint).
    ``online/io.py`` saves and restores all of it, so ``--resume`` continues exactly."""

    agent: EQRLAgent
    replay: Replay
    offline: Replay | None
    rng: np.random.Generator
    meta: dict
    curve: list[dict] = field(default_factory=list)
    env_steps: int = 0
    grad_steps: int = 0
    episodes: int = 0
    next_eval: int = 0


def _start_agent(spec: OnlineSpec, sampler, obs_dim: int) -> tuple[EQRLAgent, str]:
    from eqrl_offline.eqrl.config import config_dict

    if spec.init is not None:
        from eqrl_offline.eqrl.policy_io import load_agent

        agent, _ = load_agent(Path(spec.init), sampler, allow_partial=False, device=spec.device)
        mine, theirs = config_dict(agent.cfg), config_dict(spec.cfg)
        for k in ("k0", "c0", "k_min", "k_max", "c_min", "c_max", "elastic_k", "elastic_c", "num_qs", "hidden"):
            if mine[k] != theirs[k]:
                raise EqrlError("--init", f"{spec.init}: the adaptor has {k} = {mine[k]!r}, the online run {theirs[k]!r}; "
                                          "start from an adaptor of the same preset")
        agent.cfg = spec.cfg  # the online run's budget, seed and training keys
        return agent, "init"
    if spec.offline_store is not None:
        from eqrl_offline.data.store import Store

        st = Store(Path(spec.offline_store)).stats("observation.state")
        return EQRLAgent(spec.cfg, obs_dim, int(np.prod(sampler.latent_shape)), st["mean"], st["std"], spec.device), "store"
    return EQRLAgent(spec.cfg, obs_dim, int(np.prod(sampler.latent_shape)), np.zeros(obs_dim), np.ones(obs_dim),
                     spec.device), "warmup"


def _offline_replay(spec: OnlineSpec, sampler, agent: EQRLAgent, rng: np.random.Generator) -> Replay:
    """A fixed replay of dataset-replay transitions made with the starting policy (RLPD's offline half)."""
    from eqrl_offline.data.store import Store
    from eqrl_offline.eqrl.offline_mdp import OfflineMDP

    store = Store(Path(spec.offline_store))
    for what, mine, theirs in (("observation", sampler.obs_dim, store.state_dim), ("action", sampler.action_dim, store.action_dim)):
        if mine != theirs:
            raise EqrlError("--offline-store", f"{store.path} has {what} dim {theirs}; the sampler has {mine}")
    store.check_inputs(sampler.input_spec, "--offline-store", getattr(sampler, "obs_parts", None))
    mdp = OfflineMDP(store, sampler, spec.cfg, rng, spec.cfg.episodes_per_collection)
    rep = Replay(spec.offline_transitions, sampler.obs_dim, agent.u_dim)
    while rep.size < spec.offline_transitions:
        for tr in mdp.step(agent, progress=0.0)[0]:
            if rep.size < spec.offline_transitions:
                rep.add(**tr)
    return rep


def evaluate_point(agent: EQRLAgent, sampler, make_env: Callable, reset: Callable, episodes: list, envs: int,
                   max_steps: int, fps: float) -> dict:
    """A deterministic eval (the mode of every head) of the agent as it stands; its running statistics are put back."""
    from eqrl_offline.sim.summary import summarize

    running = agent.running.state()
    cuda = [agent.device] if agent.device.type == "cuda" else []
    try:
        with torch.random.fork_rng(devices=cuda):  # the eval leaves training's randomness (CPU and device) as it was
            sched = AdaptorScheduler(agent, sampler.latent_shape, name="online", schedule="mode")
            res = run_episodes(make_env, reset, sampler, sched, plan_waves(episodes, envs), max_steps, log_steps=False)
    finally:
        agent.running.load(running)
    m = summarize(res, fps)
    return {"success": m["success"], "rel_nfe": m["rel_nfe"], "mean_K": m["mean_K"], "mean_C": m["mean_C"],
            "episodes": len(res)}


def train_online(spec: OnlineSpec, on_point: Callable[[dict], None] | None = None,
                 on_checkpoint: Callable[[OnlineRun], None] | None = None,
                 restore: Callable[[OnlineRun], None] | None = None) -> OnlineRun:
    """Train the adaptor in the closed loop until ``env_steps``; a curve point (then ``on_checkpoint``) at env step 0
    and every ``eval_every`` env steps after. ``restore`` puts a saved run's state back before the first wave (resume)."""
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.evaluate import eval_seeds, sim_profile

    validate(spec)
    cfg = spec.cfg
    sampler = load_sampler(spec.sampler_dir, device=spec.device, raw_units=spec.raw_units)
    profile = sim_profile(spec.sim, spec.task, sampler.input_spec, spec.cameras, sampler=sampler)
    for what, mine, env in (("action", sampler.action_dim, profile.action_dim), ("state", sampler.obs_dim, profile.obs_dim)):
        if mine != env:
            raise EqrlError("--sampler", f"{spec.sampler_dir}: sampler {sampler.sampler_id} has {what} dim {mine}; "
                                         f"{spec.sim}:{spec.task} needs {env}")
    if cfg.c_max > sampler.horizon:
        raise EqrlError("--set", f"c_max = {cfg.c_max} exceeds the sampler's horizon H = {sampler.horizon}")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    agent, start = _start_agent(spec, sampler, sampler.obs_dim)
    if wants_compile(cfg.compile_update, int(spec.env_steps * spec.utd / cfg.c0), agent.device):  # about its updates
        agent.compile_losses(strict=cfg.compile_update == "on")
    offline = _offline_replay(spec, sampler, agent, rng) if spec.offline_store is not None and restore is None else None
    if spec.offline_store is not None and restore is not None:
        offline = Replay(spec.offline_transitions, sampler.obs_dim, agent.u_dim)  # filled by restore
    run = OnlineRun(agent, Replay(cfg.replay_size, sampler.obs_dim, agent.u_dim), offline, rng,
                    {"start": start, "sampler_id": sampler.sampler_id, "latent_shape": list(sampler.latent_shape),
                     "obs_dim": sampler.obs_dim, "action_dim": sampler.action_dim, "horizon": sampler.horizon})
    if restore is not None:
        restore(run)
    pool = EnvPool(profile.make_env, spec.envs)
    workers = None
    if spec.workers > 1:
        from eqrl_offline.online.pool import CollectPool

        workers = CollectPool(spec, profile.cameras, spec.workers)
    make = pool.make
    held_out = eval_seeds(spec.eval_episodes, 0)
    sched = CollectSchedule(agent, sampler.latent_shape)
    # updates start once the online replay holds warmup_queries transitions (WSRL's warm-up); with offline data
    # beside it (RLPD) as soon as it holds its share of one batch
    warmup = (max(1, int(round((1 - spec.offline_ratio) * cfg.batch))) if run.offline is not None
              else min(cfg.warmup_queries, cfg.replay_size))

    def point() -> None:
        p = {"env_steps": run.env_steps, "grad_steps": run.grad_steps, "episodes": run.episodes,
             **evaluate_point(agent, sampler, make, profile.reset, held_out, spec.envs, spec.max_steps, profile.control_hz)}
        run.curve.append(p)
        if on_checkpoint is not None:  # published before it is shown: an interrupt from here on keeps this point
            on_checkpoint(run)
        if on_point is not None:
            on_point(p)

    try:
        if not run.curve:
            run.next_eval = spec.eval_every  # set before the point: its checkpoint saves the run as it goes on
            point()
        while run.env_steps < spec.env_steps:
            wave = [(run.episodes + i, TRAIN_SEED_BASE + 10_000 * cfg.seed + run.episodes + i) for i in range(spec.envs)]
            if workers is not None:
                results = workers.collect(agent, wave, cfg.seed, rng)
            else:
                results = run_episodes(make, profile.reset, sampler, sched, [wave], spec.max_steps,
                                       latent_seed=cfg.seed, log_steps=True)
            trs = [t for r in results for t in macro_transitions(r, cfg, run.env_steps / spec.env_steps)]
            if start == "warmup" and run.episodes == 0 and trs:  # WSRL: normalization from the first wave, before updates
                states = np.stack([s["obs"] for r in results for s in r.steps])
                agent.obs_mean = torch.as_tensor(states.mean(0), dtype=torch.float32).to(agent.device)
                agent.obs_std = torch.as_tensor(states.std(0), dtype=torch.float32).clamp_min(1e-2).to(agent.device)
            for t in trs:
                run.replay.add(**t)
            run.episodes += len(results)
            run.env_steps += sum(r.length for r in results)
            if run.replay.size >= warmup:
                for _ in range(int(round(spec.utd * len(trs)))):
                    sac_update(agent, mixed_batch(run.replay, run.offline, spec.offline_ratio, cfg.batch, rng, agent.device))
                    run.grad_steps += 1
            if run.env_steps >= run.next_eval or run.env_steps >= spec.env_steps:
                while run.next_eval <= run.env_steps:
                    run.next_eval += spec.eval_every
                point()
    finally:
        pool.close()
        if workers is not None:
            workers.close()
    return run
