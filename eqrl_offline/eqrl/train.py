"""``eqrl train-offline``: the EQRL / DSRL training loop over the dataset-replay MDP, top to bottom (CleanRL's
``sac_continuous_action.py`` is the model).

A round: one query in each of ``episodes_per_collection`` replayed expert episodes (the collection); the episodes that
end come back as macro transitions (o, ũ, R, o′, L, d) with their full reward (paper §3.4); they enter the replay;
then, once the replay holds ``warmup_queries`` transitions, G = ``grad_steps_per_collection`` SAC updates (the
appendix's ``multi_grad_step``). ``train_steps`` counts gradient steps. Resume is exact (``eqrl/resume.py``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from eqrl_offline.data.store import Store
from eqrl_offline.eqrl.agent import EQRLAgent, as_floats
from eqrl_offline.eqrl.compiled import wants_compile
from eqrl_offline.eqrl.config import EQRLConfig
from eqrl_offline.eqrl.offline_mdp import OfflineMDP
from eqrl_offline.eqrl.replay import Replay
from eqrl_offline.eqrl.resume import save_run
from eqrl_offline.eqrl.run import Run
from eqrl_offline.errors import EqrlError


def new_run(cfg: EQRLConfig, store: Store, sampler) -> Run:
    """Seed every RNG from ``cfg.seed`` and build the agent, the replay and the MDP (a sampler whose observation or
    action size is not the store's is refused first)."""
    for what, mine, theirs in (("observation", sampler.obs_dim, store.state_dim), ("action", sampler.action_dim, store.action_dim)):
        if mine != theirs:
            raise EqrlError("--sampler", f"sampler {sampler.sampler_id} has {what} dim {mine}, store {store.path} has {theirs}")
    store.check_inputs(sampler.input_spec, obs_parts=getattr(sampler, "obs_parts", None))  # frames or task strings the policy needs and the store lacks
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    st = store.stats("observation.state")
    w_dim = int(np.prod(sampler.latent_shape))
    agent = EQRLAgent(cfg, store.state_dim, w_dim, st["mean"], st["std"], getattr(sampler, "device", "cpu"))
    if wants_compile(cfg.compile_update, cfg.train_steps, agent.device):
        agent.compile_losses(strict=cfg.compile_update == "on")
    replay = Replay(cfg.replay_size, store.state_dim, agent.u_dim)
    mdp = OfflineMDP(store, sampler, cfg, rng, cfg.episodes_per_collection)
    return Run(cfg, store, sampler, agent, replay, mdp, rng)


def sac_update(agent: EQRLAgent, b: dict[str, torch.Tensor]) -> dict:
    """One SAC update of the critic ensemble, the actor, the temperature and the target critics (paper §3.4).

    ``experiments/reference_update.py`` keeps the first version of this update (the same numbers, more work);
    ``make bench`` times the two against each other."""
    # critic: L = Σ_i mean (Q^(i)(o, ũ) − y)²,  y = R + γ^L (1 − d) · (1/M) Σ_i Q_targ^(i)(o′, ũ′),  ũ′ ~ π(·|o′)
    #         (cfg.backup_entropy False, the paper's target: no −α log π(ũ′|o′) in y; see EQRLAgent.critic_loss)
    critic_loss, info = agent.critic_loss(b)
    agent.opt_critic.zero_grad(set_to_none=True)
    critic_loss.backward()
    agent.opt_critic.step()
    # actor: L = E[α log π(u|o) − Q̄(o, ũ)] + λ_align · L_align(a_alloc, s),  a_alloc = K̄01 − C̄01
    actor_loss, logp, actor_info = agent.actor_loss(b)
    agent.opt_actor.zero_grad(set_to_none=True)
    actor_loss.backward()
    agent.opt_actor.step()
    # alpha: L = −E[log α · (log π(u|o) + H_target)]
    alpha_loss = agent.temperature_loss(logp)
    agent.opt_alpha.zero_grad(set_to_none=True)
    alpha_loss.backward()
    agent.opt_alpha.step()
    # target: θ_targ ← (1 − τ) θ_targ + τ θ
    agent.polyak()
    return {**info, **actor_info, "alpha": agent.alpha.detach()}  # 0-d tensors (as_floats when logged)


def log_row(run: Run) -> dict:
    r = run.recent

    def mean(key: str) -> float:
        return float(np.mean([getattr(e, key) for e in r])) if r else float("nan")

    return {"step": run.step, "round": run.rounds, **as_floats(run.last_update), "episode_nfe": mean("nfe"), "mean_K": mean("mean_k"),
            "mean_C": mean("mean_c"), "proxy_success": mean("success"), "proxy_err": mean("mean_err")}


def silent_success(metrics: list[dict], cfg: EQRLConfig) -> str | None:
    """One line when every logged proxy_success is 0 (each the mean over the last 50 finished episodes at its log
    step): then R_j held no success bonus there, and the band's under-use and saving terms (``budget.py``: both need
    a success) did not act, so only the over-budget term shaped the schedule. None otherwise."""
    if not metrics or any(m["proxy_success"] > 0 for m in metrics):
        return None
    low = min(m["proxy_err"] for m in metrics)
    return (f"the proxy called no logged replayed episode a success: the smallest mean executed error logged, {low:.3g}, is "
            f"above θ_succ = {cfg.proxy_success_threshold:g} (proxy_success_threshold), so the success bonus and the "
            "band's under-use and saving terms never acted")


def train(run: Run, out: Path, on_progress: Callable[[dict], None] | None = None, stop_at: int | None = None) -> dict:
    """Train until ``train_steps`` (or ``stop_at``) gradient steps, publishing a checkpoint every ``checkpoint_every``
    steps and the adaptor at the end (``eqrl/resume.py``: each one rename). Returns the last logged metrics."""
    cfg, agent, replay, mdp, rng = run.cfg, run.agent, run.replay, run.mdp, run.rng
    stop = min(cfg.train_steps, stop_at or cfg.train_steps)
    next_ckpt = (run.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    t0 = time.perf_counter()
    while run.step < stop:
        # act + MDP step: one query per replayed episode; ended episodes return their transitions with
        # R_j = r_proxy(o_j, ũ_j) + b_ep,j + 1[j = N]·1[proxy success]·success_bonus  (offline_mdp.py, budget.py)
        transitions, finished = mdp.step(agent, progress=run.step / max(cfg.train_steps, 1))
        # replay
        for tr in transitions:
            replay.add(**tr)
        run.recent = (run.recent + finished)[-50:]
        run.rounds += 1
        # G updates, past warm-up
        if replay.size >= cfg.warmup_queries:
            for _ in range(cfg.grad_steps_per_collection):
                if run.step >= cfg.train_steps:
                    break
                run.last_update = sac_update(agent, replay.sample(cfg.batch, rng, agent.device))
                run.step += 1
                if run.step % cfg.log_every == 0:
                    run.metrics.append(log_row(run))
        if run.step >= next_ckpt:
            save_run(run, out, checkpoint=True)
            next_ckpt += cfg.checkpoint_every
        if on_progress is not None and run.metrics:
            on_progress(run.metrics[-1] | {"steps_per_s": run.step / max(time.perf_counter() - t0, 1e-9)})
    finished_run = run.step >= cfg.train_steps
    if finished_run and run.step > 0 and (not run.metrics or run.metrics[-1]["step"] != run.step):
        run.metrics.append(log_row(run))  # a complete run always logs its last step
    save_run(run, out, checkpoint=False)
    return run.metrics[-1] if run.metrics else {}
